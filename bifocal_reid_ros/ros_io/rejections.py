"""Counted, throttled warnings for rejected input, and the node's ``/diagnostics`` publisher.

Throttled per message text rather than per call site (rclpy's throttle): one repeated
problem must not hide a different one arriving in the same second. Every node publishes
once per period a diagnostic_msgs/DiagnosticArray on ``/diagnostics`` (the standard ROS
topic, absolute so that a pushed namespace does not hide it) holding the rejection status
(``<node>: rejected input``: WARN while input is being rejected, OK otherwise, one key per
kind of rejected input) followed by the status of every source added with
``add_status_source`` (per-input rate and age, pairing, camera frames: ros_io/diagnostics.py).
"""
import math
import time
from collections import Counter

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from std_msgs.msg import Header

from bifocal_reid_ros.ros_io.qos import PUBLISHER

LOG_PERIOD_S = 2.0
DIAGNOSTICS_PERIOD_S = 1.0
_MAX_TEXTS = 256  # texts name boxes, tracks and stamps: keep the memory bounded


class RejectionLog:
    """Counted, throttled warnings for rejected input and the node's ``/diagnostics`` publisher.

    Calling it rejects one input; every ``DIAGNOSTICS_PERIOD_S`` the node's statuses are published.
    """

    def __init__(self, node, period_s: float = LOG_PERIOD_S):
        self.node, self.logger, self.period_s = node, node.get_logger(), period_s
        self.counts = Counter()
        self._logged = {}
        self._reported = Counter()
        self._last_reason = {}
        self._sources = []
        self._publisher = node.create_publisher(DiagnosticArray, "/diagnostics", PUBLISHER)
        node.create_timer(DIAGNOSTICS_PERIOD_S, self.publish_status)

    def __call__(self, what: str, reason: str) -> None:
        """Count one rejected ``what`` and log ``reason``, each distinct text at most once per period."""
        self.counts[what] += 1
        self._last_reason[what] = reason
        now = time.monotonic()
        text = f"{what} rejected: {reason}"
        if now - self._logged.get(text, -math.inf) >= self.period_s:
            if len(self._logged) > _MAX_TEXTS:
                self._logged.clear()
            self._logged[text] = now
            self.logger.warning(f"{text} ({self.counts[what]} so far)")

    def status(self) -> DiagnosticStatus:
        """Return the rejection status: WARN naming what was rejected since the last status, else OK."""
        recent = {what: n - self._reported[what] for what, n in self.counts.items() if n > self._reported[what]}
        self._reported = Counter(self.counts)
        if recent:
            level, message = DiagnosticStatus.WARN, "rejecting input: " + "; ".join(
                f"{what} x{n} ({self._last_reason[what]})" for what, n in recent.items())
        else:
            # Says nothing about whether input arrives: the input statuses do.
            level, message = DiagnosticStatus.OK, "nothing rejected"
        values = [KeyValue(key=f"rejected {what}", value=str(n)) for what, n in sorted(self.counts.items())]
        return DiagnosticStatus(level=level, name=f"{self.node.get_fully_qualified_name()}: rejected input",
                                message=message[:1000], hardware_id=self.node.get_fully_qualified_name(),
                                values=values)

    def add_status_source(self, fn) -> None:
        """Publish ``fn()`` (a DiagnosticStatus) with the node's other statuses every period."""
        self._sources.append(fn)

    def publish_status(self) -> None:
        """Publish the rejection status and every added status source on ``/diagnostics``."""
        # Diagnostics report the node's own time (the one place now() is right).
        header = Header(stamp=self.node.get_clock().now().to_msg())
        statuses = [self.status()] + [fn() for fn in self._sources]
        self._publisher.publish(DiagnosticArray(header=header, status=statuses))
