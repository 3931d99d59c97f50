"""Bifocal stereo person re-identification for ROS 2: ROS-free core packages plus thin nodes."""
