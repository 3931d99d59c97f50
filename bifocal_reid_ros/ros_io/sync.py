"""Pair messages of several topics by identical header stamps (exact-time policy).

Pending stamps are bounded: when a set never completes (a dropped best-effort frame),
the oldest is discarded, so memory stays flat and the newest frames win.
"""
from collections import OrderedDict


def stamp_key(header) -> tuple[int, int]:
    return header.stamp.sec, header.stamp.nanosec


class ExactTimeSync:
    def __init__(self, keys, max_pending: int = 4):
        self.keys = tuple(keys)
        self.max_pending = max_pending
        self._pending: OrderedDict[tuple, dict] = OrderedDict()
        self.dropped = 0      # incomplete sets discarded
        self.duplicates = 0   # second message of one key for one stamp
        self.late = 0         # older than the newest completed set
        self._last_complete = None

    def add(self, key: str, stamp: tuple[int, int], item):
        """Add ``item``; return {key: item} when the set for ``stamp`` is complete, else None."""
        if self._last_complete is not None and stamp <= self._last_complete:
            self.late += 1
            return None
        entry = self._pending.setdefault(stamp, {})
        if key in entry:
            self.duplicates += 1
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
