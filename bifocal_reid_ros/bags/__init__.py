"""rosbag2 recording, replay and summaries (rosbags); rclpy only in bags/live.py."""
