"""Conversions between ROS messages and the core's numpy/dataclass types; parameter and QoS conventions."""
