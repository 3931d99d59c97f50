"""Pair messages of several topics by identical header stamps (exact-time policy).

Pending stamps are bounded: when a set never completes (a dropped best-effort frame),
the oldest is discarded, so memory stays flat and the newest frames win.
"""
from collections import OrderedDict


def stamp_key(header) -> tuple[int, int]:
    return header.stamp.sec, header.stamp.nanosec


class ExactTimeSync:
    """``on_reject(key, reason)``, if given, hears of out-of-order and duplicate messages."""

    def __init__(self, keys, max_pending: int = 4, on_reject=None):
        self.keys = tuple(keys)
        self.max_pending = max_pending
        self.on_reject = on_reject
        self._pending: OrderedDict[tuple, dict] = OrderedDict()
        self.dropped = 0      # incomplete sets discarded
        self.duplicates = 0   # second message of one key for one stamp
        self.late = 0         # not newer than the newest completed set
        self._last_complete = None

    def add(self, key: str, stamp: tuple[int, int], item):
        """Add ``item``; return {key: item} when the set for ``stamp`` is complete, else None."""
        if self._last_complete is not None and stamp <= self._last_complete:
            self.late += 1
            self._rejected(key, f"stamp {stamp[0]}.{stamp[1]:09d} is not after the last paired frame "
                                f"({self._last_complete[0]}.{self._last_complete[1]:09d}): out of order or repeated")
            return None
        entry = self._pending.setdefault(stamp, {})
        if key in entry:
            self.duplicates += 1
            self._rejected(key, f"duplicate stamp {stamp[0]}.{stamp[1]:09d}: the newer message replaces the earlier")
        entry[key] = item
        if len(entry) == len(self.keys):
            del self._pending[stamp]
            # Sets older than a completed one can only complete out of order: drop them.
            for old in [s for s in self._pending if s < stamp]:
                del self._pending[old]
                self.dropped += 1
            self._last_complete = stamp
            return entry
        while len(self._pending) > self.max_pending:
            self._pending.popitem(last=False)
            self.dropped += 1
        return None

    def _rejected(self, key, reason):
        if self.on_reject is not None:
            self.on_reject(key, reason)
