"""Pair messages of several topics by their header stamps: exact or approximate time policy.

* ``ExactTimeSync``: a set is the messages of identical stamps (one driver stamps them all,
  as camera_node does). The default.
* ``ApproximateTimeSync``: for independent drivers. Sets are built around the messages of a
  *primary* input: for each primary message, in stamp order, every other input contributes
  its message closest in stamp, if that lies within the tolerance; a primary message without
  such partners is unpaired. The set's output stamp is the primary message's stamp (the
  node publishes with the primary's header).

Both count every message: ``received`` and ``unpaired`` per input, ``paired`` sets, ``late``
(out of order) and ``duplicates``, so that nothing is dropped silently. Pending messages are
bounded (``queue_size`` sets or messages per input): when a set never completes (a dropped
best-effort frame), the oldest is discarded and counted, memory stays flat and the newest
frames win. With a pairing window (``window_s`` > 0) pending messages are kept by time instead:
while their stamp is within the window of the newest stamp received on any input, so a slow
input (a detector some frames behind the images) still finds its partners at any frame rate;
``queue_size`` then only caps the memory. ``on_reject(key, reason)``, if given, hears of
out-of-order and duplicate messages; ``on_drop(partial)``, if given, receives each incomplete
set as it is dropped ({key: item} of the inputs that did arrive; the approximate policy: a
primary message without partners), oldest first and before any newer set is returned, so a
node can still use what arrived (fusion_node decides such a frame on the one view it has).
"""
from collections import Counter, OrderedDict, deque


def stamp_key(header) -> tuple[int, int]:
    """Return the header's stamp as an exact, hashable (sec, nanosec) pair, ordered as time."""
    return header.stamp.sec, header.stamp.nanosec


def stamp_seconds(stamp) -> float:
    """Return a builtin_interfaces Time (a header's ``stamp``) in seconds."""
    return stamp.sec + 1e-9 * stamp.nanosec


def _ns(stamp: tuple[int, int]) -> int:
    return stamp[0] * 1_000_000_000 + stamp[1]


def _text(stamp: tuple[int, int]) -> str:
    return f"{stamp[0]}.{stamp[1]:09d}"


class _Counts:
    """What both policies count; ``newest`` is the latest stamp per input (for diagnostics)."""

    approximate = False

    def __init__(self, keys, on_reject, window_s: float = 0.0, on_drop=None):
        self.keys = tuple(keys)
        self.on_reject, self.on_drop = on_reject, on_drop
        self.window_ns = round(window_s * 1e9)
        self.received = Counter()
        self.unpaired = Counter()   # messages discarded without being part of a set
        self.paired = 0             # sets completed
        self.late = 0               # not newer than what was already paired / received
        self.duplicates = 0         # second message of one input for one stamp
        self.newest: dict[str, tuple[int, int]] = {}

    def _arrived(self, key, stamp):
        self.received[key] += 1
        if key not in self.newest or stamp > self.newest[key]:
            self.newest[key] = stamp

    def _horizon(self) -> int | None:
        """Return the oldest stamp [ns] the pairing window keeps (None: no window)."""
        if not self.window_ns:
            return None
        return max(map(_ns, self.newest.values())) - self.window_ns

    def _rejected(self, key, reason):
        if self.on_reject is not None:
            self.on_reject(key, reason)


class ExactTimeSync(_Counts):
    """Time sync that pairs the inputs whose header stamps are equal.

    At most ``max_pending`` incomplete sets are kept, and with ``window_s`` only those within it
    of the newest stamp; others are dropped (counted in ``dropped``).
    """

    def __init__(self, keys, max_pending: int = 4, on_reject=None, window_s: float = 0.0, on_drop=None):
        super().__init__(keys, on_reject, window_s, on_drop)
        self.max_pending = max_pending
        self._pending: OrderedDict[tuple, dict] = OrderedDict()
        self.dropped = 0      # incomplete sets discarded
        self._last_complete = None

    def add(self, key: str, stamp: tuple[int, int], item):
        """Add ``item``; return {key: item} when the set for ``stamp`` is complete, else None."""
        self._arrived(key, stamp)
        if self._last_complete is not None and stamp <= self._last_complete:
            self.late += 1
            self._rejected(key, f"stamp {_text(stamp)} is not after the last paired frame "
                                f"({_text(self._last_complete)}): out of order or repeated")
            return None
        entry = self._pending.setdefault(stamp, {})
        if key in entry:
            self.duplicates += 1
            self._rejected(key, f"duplicate stamp {_text(stamp)}: the newer message replaces the earlier")
        entry[key] = item
        if len(entry) == len(self.keys):
            del self._pending[stamp]
            self.paired += 1
            # Sets older than a completed one can only complete out of order: drop them.
            for old in [s for s in self._pending if s < stamp]:
                self._drop(self._pending.pop(old))
            self._last_complete = stamp
            return entry
        horizon = self._horizon()
        if horizon is not None:  # by stamp: a late partner may have opened a set after newer ones
            for old in [s for s in self._pending if _ns(s) < horizon]:
                self._drop(self._pending.pop(old))
        while len(self._pending) > self.max_pending:
            self._drop(self._pending.popitem(last=False)[1])
        return None

    def _drop(self, entry: dict):
        self.dropped += 1
        self.unpaired.update(entry.keys())
        if self.on_drop is not None:
            self.on_drop(entry)


class ApproximateTimeSync(_Counts):
    """Sets around ``primary`` (default: the first key) within ``tolerance_s``, closest partner first.

    With ``window_s``, messages older than the window (partners: plus the tolerance) behind the
    newest stamp are dropped as unpaired.
    """

    approximate = True

    def __init__(self, keys, tolerance_s: float, queue_size: int = 4, on_reject=None, primary: str | None = None,
                 window_s: float = 0.0, on_drop=None):
        super().__init__(keys, on_reject, window_s, on_drop)
        self.primary = primary or self.keys[0]
        if self.primary not in self.keys:
            raise ValueError(f"primary input {self.primary!r} is not one of {self.keys}")
        self.tolerance_ns = round(tolerance_s * 1e9)
        self.queue_size = queue_size
        self._queues = {k: deque() for k in self.keys}  # (ns, item), in stamp order

    def add(self, key: str, stamp: tuple[int, int], item):
        """Add ``item``; return {key: item} when it completes a set, else None."""
        newest = self.newest.get(key)
        self._arrived(key, stamp)
        queue, ns = self._queues[key], _ns(stamp)
        if newest is not None and stamp <= newest:
            if stamp == newest and queue and queue[-1][0] == ns:
                self.duplicates += 1
                self._rejected(key, f"duplicate stamp {_text(stamp)}: the newer message replaces the earlier")
                queue[-1] = (ns, item)
                return self._match()
            self.late += 1
            self._rejected(key, f"stamp {_text(stamp)} is not after the last message of this input "
                                f"({_text(newest)}): out of order or repeated")
            return None
        queue.append((ns, item))
        while len(queue) > self.queue_size:
            self._discard(key)
        out = self._match()
        horizon = self._horizon()
        if out is None and horizon is not None:  # not while a set goes out: on_drop sees the older first
            for k, q in self._queues.items():
                oldest = horizon if k == self.primary else horizon - self.tolerance_ns
                while q and q[0][0] < oldest:
                    self._discard(k)
            out = self._match()
        return out

    def _discard(self, key: str):
        """Drop the oldest message of ``key`` as unpaired (a primary one goes to ``on_drop``)."""
        item = self._queues[key].popleft()[1]
        self.unpaired[key] += 1
        if key == self.primary and self.on_drop is not None:
            self.on_drop({key: item})

    def _match(self):
        """Return the set of the oldest primary message, once every partner is known, else None.

        A partner is known when its input has a message at or after the primary stamp: later
        messages can only be farther away. One set per call: a second set that became
        complete is returned by the next call.
        """
        primary = self._queues[self.primary]
        while primary:
            t, chosen = primary[0][0], {}
            for key, queue in self._queues.items():
                if key == self.primary:
                    continue
                while queue and queue[0][0] < t - self.tolerance_ns:  # too old for this and later primaries
                    queue.popleft()
                    self.unpaired[key] += 1
                if not queue or queue[-1][0] < t:
                    return None  # a closer partner may still come
                chosen[key] = min(range(len(queue)), key=lambda i: abs(queue[i][0] - t))
            if all(abs(self._queues[k][i][0] - t) <= self.tolerance_ns for k, i in chosen.items()):
                out = {self.primary: primary.popleft()[1]}
                for key, index in chosen.items():
                    queue = self._queues[key]
                    for _ in range(index):  # older than the chosen partner: later primaries are farther
                        queue.popleft()
                        self.unpaired[key] += 1
                    out[key] = queue.popleft()[1]
                self.paired += 1
                return out
            self._discard(self.primary)  # some input has nothing within the tolerance
        return None


def time_sync(keys, approximate: bool, queue_size: int, tolerance_s: float, on_reject=None,
              primary: str | None = None, window_s: float = 0.0, on_drop=None):
    """Return the time sync policy the parameters ask for.

    The policy the parameters ask for (``approximate_sync``, ``queue_size``,
    ``approximate_sync_tolerance_seconds``, ``pairing_window_s``).
    """
    if approximate:
        return ApproximateTimeSync(keys, tolerance_s, queue_size, on_reject, primary, window_s, on_drop)
    return ExactTimeSync(keys, queue_size, on_reject, window_s, on_drop)
