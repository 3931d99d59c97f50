"""QoS conventions (REP-2003): sensor subscribers best effort, publishers reliable.

A reliable publisher serves both reliable and best-effort subscribers; shallow depths
keep memory bounded and let the newest frame win when a consumer falls behind.
"""
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data

SENSOR_SUBSCRIBER = qos_profile_sensor_data
PUBLISHER = QoSProfile(depth=2, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST)
