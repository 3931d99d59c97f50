"""QoS conventions (REP-2003): sensor subscribers best effort, publishers reliable.

A reliable publisher serves both reliable and best-effort subscribers; shallow depths
keep memory bounded and let the newest frame win when a consumer falls behind.
"""
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data

SENSOR_SUBSCRIBER = qos_profile_sensor_data
PUBLISHER = QoSProfile(depth=2, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST)
# For expensive consumers (SGM): only the newest frame waits, so a slow node never works
# through a backlog of stale frames.
LATEST_ONLY = QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT, history=HistoryPolicy.KEEP_LAST)
# Events that must not be lost (a forgotten person): reliable both ways, a few queued.
EVENTS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST)
