"""Stamping and pairing of two independently streaming cameras, without ROS.

``ClockOffset`` maps a camera's device clock to host time. Each frame gives one sample
``host arrival - device timestamp`` = true offset + transfer delay; the delay is positive
and often near its minimum, so the lower envelope (minimum over a sliding window) tracks
the offset, follows drift within the window, and ignores late frames. The minimum delay
stays in the estimate. A camera that can latch its clock on command (GigE Vision's
GevTimestampControlLatch) gives ``latch`` samples instead: host time around the latch
command minus the latched device time, exact to half the command's round trip; the latched
offset then serves until the next latch. Cameras on one PTP clock share one estimate, so at
least their difference is exact. A jump larger than ``reset_ns`` (camera restarted, clock
reset) restarts the estimate and drops the latched offset until the next latch.

``PairMatcher`` pairs frames whose stamps lie within ``slop_ns``. Both streams are in time
order, so a waiting frame older than the other camera's newest stamp minus the slop can
never be matched: it is dropped and counted.
"""
from __future__ import annotations

from collections import deque


class ClockOffset:
    """Offset from a camera's device clock to host time (module docstring)."""

    def __init__(self, window: int = 100, reset_ns: int = 1_000_000_000):
        self.window, self.reset_ns = window, reset_ns
        self._samples: deque[int] = deque(maxlen=window)
        self.latched_ns: int | None = None
        self.resets = 0

    @property
    def offset_ns(self) -> int | None:
        """Return the offset host minus device time [ns]: the latched one, else the samples' lower envelope, or None."""
        if self.latched_ns is not None:
            return self.latched_ns
        return min(self._samples) if self._samples else None

    def latch(self, device_ns: int, host_before_ns: int, host_after_ns: int) -> None:
        """Latch the clock offset from the device clock read at ``device_ns`` between two host times."""
        self.latched_ns = (host_before_ns + host_after_ns) // 2 - device_ns

    def update(self, device_ns: int, host_ns: int) -> int:
        """Add one frame's timestamps; return the frame's exposure time in host time [ns]."""
        sample = host_ns - device_ns
        envelope = min(self._samples) if self._samples else None
        if envelope is not None and abs(sample - envelope) > self.reset_ns:
            self._samples.clear()
            self.latched_ns = None
            self.resets += 1
        self._samples.append(sample)
        return device_ns + self.offset_ns


class PairMatcher:
    """Pairing of two time-ordered frame streams by stamps within ``slop_ns`` (module docstring)."""

    def __init__(self, names: tuple[str, str], slop_ns: int, max_waiting: int = 16):
        self.names, self.slop_ns, self.max_waiting = names, slop_ns, max_waiting
        self._waiting = {name: deque() for name in names}
        self.dropped = {name: 0 for name in names}
        self.pairs = 0

    def add(self, name: str, stamp_ns: int, item):
        """Offer one frame; return ``(stamp_ns, {name: item})`` when it completes a pair, else None.

        The pair's stamp is the mean of the two frames' stamps.
        """
        other = self.names[1] if name == self.names[0] else self.names[0]
        waiting = self._waiting[other]
        while waiting and waiting[0][0] < stamp_ns - self.slop_ns:
            waiting.popleft()
            self.dropped[other] += 1
        if waiting and abs(waiting[0][0] - stamp_ns) <= self.slop_ns:
            other_stamp, other_item = waiting.popleft()
            self.pairs += 1
            return (stamp_ns + other_stamp) // 2, {name: item, other: other_item}
        mine = self._waiting[name]
        mine.append((stamp_ns, item))
        if len(mine) > self.max_waiting:
            mine.popleft()
            self.dropped[name] += 1
        return None

    def flush(self, name: str) -> None:
        """Drop (and count) every frame of ``name`` waiting for a partner (its partner is gone)."""
        self.dropped[name] += len(self._waiting[name])
        self._waiting[name].clear()
