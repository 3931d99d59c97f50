"""ROS-free person detection, per-view tracking and cross-view association."""
