"""Counted, throttled warnings for rejected input, shared by every node.

Throttled per message text rather than per call site (rclpy's throttle): one repeated
problem must not hide a different one arriving in the same second.
"""
import math
import time
from collections import Counter

LOG_PERIOD_S = 2.0
_MAX_TEXTS = 256  # texts name boxes, tracks and stamps: keep the memory bounded


class RejectionLog:
    def __init__(self, logger, period_s: float = LOG_PERIOD_S):
        self.logger, self.period_s = logger, period_s
        self.counts = Counter()
        self._logged = {}

    def __call__(self, what: str, reason: str) -> None:
        self.counts[what] += 1
        now = time.monotonic()
        text = f"{what} rejected: {reason}"
        if now - self._logged.get(text, -math.inf) >= self.period_s:
            if len(self._logged) > _MAX_TEXTS:
                self._logged.clear()
            self._logged[text] = now
            self.logger.warning(f"{text} ({self.counts[what]} so far)")
