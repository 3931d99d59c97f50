"""rosbag2 recording, replay and summaries (rosbags); rclpy only in bags/live.py and bags/scenario_bag.py."""
