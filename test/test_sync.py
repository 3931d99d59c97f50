"""Stamp pairing, exact and approximate: complete sets, bounded pending sets, out-of-order and
duplicate input, counts."""
from bifocal_reid_ros.ros_io.sync import ApproximateTimeSync, ExactTimeSync, time_sync


def test_pairs_by_identical_stamps_and_drops_incomplete_sets():
    rejected = []
    sync = ExactTimeSync(("a", "b"), max_pending=2, on_reject=lambda key, why: rejected.append((key, why)))
    assert sync.add("a", (1, 0), "a1") is None
    assert sync.add("b", (1, 0), "b1") == {"a": "a1", "b": "b1"}
    for sec in (2, 3, 4, 5):  # b never comes for these: only max_pending stay
        assert sync.add("a", (sec, 0), f"a{sec}") is None
    assert sync.dropped == 2
    assert sync.add("b", (2, 0), "b2") is None  # set 2 was discarded: a2 is gone
    assert sync.add("b", (5, 0), "b5") == {"a": "a5", "b": "b5"}
    assert rejected == []


def test_out_of_order_and_duplicate_messages_are_reported():
    rejected = []
    sync = ExactTimeSync(("a", "b"), on_reject=lambda key, why: rejected.append((key, why)))
    sync.add("a", (5, 0), 1)
    sync.add("b", (5, 0), 2)
    assert sync.add("a", (4, 999), 3) is None
    assert sync.add("b", (5, 0), 4) is None
    assert [key for key, _ in rejected] == ["a", "b"] and all("not after" in why for _, why in rejected)
    sync.add("a", (6, 0), 5)
    sync.add("a", (6, 0), 6)
    assert rejected[-1][0] == "a" and "duplicate stamp" in rejected[-1][1]
    assert sync.add("b", (6, 0), 7) == {"a": 6, "b": 7}
    assert (sync.late, sync.duplicates) == (2, 1)


def test_exact_pairing_counts_received_paired_and_unpaired_messages():
    sync = ExactTimeSync(("a", "b"), max_pending=1)
    sync.add("a", (1, 0), 1)
    sync.add("b", (1, 1_000_000), 2)  # 1 ms later: another stamp, never a set
    sync.add("a", (2, 0), 3)
    assert sync.add("b", (2, 0), 4) == {"a": 3, "b": 4}
    assert sync.paired == 1 and sync.received == {"a": 2, "b": 2}
    assert sync.unpaired == {"a": 1, "b": 1}


MS = 1_000_000


def stamp(ms):
    return ms // 1000, (ms % 1000) * MS


def test_approximate_pairs_streams_offset_by_1_to_20_ms_with_the_primary_stamp():
    for offset in (1, 5, 20):
        sync = ApproximateTimeSync(("a", "b"), tolerance_s=0.025, queue_size=4)
        sets = []
        for i in range(10):
            t = 1000 + 100 * i
            for key, ms in (("a", t), ("b", t + offset)):
                out = sync.add(key, stamp(ms), (key, ms))
                if out is not None:
                    sets.append(out)
        # Each b is at or after its a: the set is known complete as soon as the b arrives.
        assert [s["a"][1] for s in sets] == [1000 + 100 * i for i in range(10)], offset
        assert all(s["b"][1] - s["a"][1] == offset for s in sets)
        assert sync.paired == 10 and not sync.unpaired
    # b 1-20 ms *before* a: each set completes with the next b (the one that proves no closer b comes).
    sync, sets = ApproximateTimeSync(("a", "b"), tolerance_s=0.025), []
    for i in range(10):
        t = 1000 + 100 * i
        for key, ms in (("b", t - 1 - 2 * i), ("a", t)):
            out = sync.add(key, stamp(ms), ms)
            if out is not None:
                sets.append(out)
    assert [(s["a"], s["b"]) for s in sets] == [(1000 + 100 * i, 999 + 98 * i) for i in range(9)]


def test_approximate_prefers_the_closest_partner_and_counts_the_others():
    sync = ApproximateTimeSync(("a", "b"), tolerance_s=0.010, queue_size=8)
    for ms in (995, 998, 1003):
        assert sync.add("b", stamp(ms), ms) is None
    assert sync.add("a", stamp(1000), "a") == {"a": "a", "b": 998}  # 1003 exists: 998 is known closest
    assert sync.unpaired == {"b": 1}   # 995: older than the chosen partner
    # 1003 is still queued for later primaries; a primary at 1100 has nothing within 10 ms.
    assert sync.add("a", stamp(1100), "a2") is None
    assert sync.add("b", stamp(1200), 1200) is None
    assert sync.unpaired == {"a": 1, "b": 2}
    assert sync.paired == 1


def test_approximate_waits_while_a_closer_partner_may_come():
    sync = ApproximateTimeSync(("a", "b"), tolerance_s=0.010)
    sync.add("b", stamp(996), "early")
    assert sync.add("a", stamp(1000), "a") is None     # a b between 996 and 1004 would be closer
    assert sync.add("b", stamp(1002), "close") == {"a": "a", "b": "close"}


def test_approximate_beyond_tolerance_is_unpaired_and_queues_are_bounded():
    sync = ApproximateTimeSync(("a", "b"), tolerance_s=0.001, queue_size=3)
    for i in range(10):
        assert sync.add("a", stamp(1000 + 100 * i), i) is None
        assert sync.add("b", stamp(1000 + 100 * i + 5), i) is None  # 5 ms apart, 1 ms allowed
    assert sync.paired == 0 and sync.received == {"a": 10, "b": 10}
    assert sync.unpaired["a"] == 10 and sync.unpaired["b"] >= 7
    for i in range(20):  # b never comes: a's queue stays at queue_size
        sync.add("a", stamp(5000 + 100 * i), i)
    assert len(sync._queues["a"]) <= 3


def test_approximate_out_of_order_and_duplicates_are_reported():
    rejected = []
    sync = ApproximateTimeSync(("a", "b"), tolerance_s=0.01, on_reject=lambda k, why: rejected.append((k, why)))
    sync.add("a", stamp(1000), 1)
    sync.add("a", stamp(1000), 2)   # replaces the queued one
    sync.add("a", stamp(900), 3)
    assert [k for k, _ in rejected] == ["a", "a"]
    assert "duplicate stamp" in rejected[0][1] and "not after" in rejected[1][1]
    assert sync.add("b", stamp(1001), "b") == {"a": 2, "b": "b"}
    assert (sync.late, sync.duplicates) == (1, 1)


def test_three_inputs_around_a_primary():
    sync = ApproximateTimeSync(("left", "right", "info"), tolerance_s=0.005, primary="right")
    sync.add("left", stamp(1000), "L")
    sync.add("info", stamp(1004), "I")
    assert sync.add("right", stamp(1002), "R") is None  # a left within 1000..1004 would be closer
    assert sync.add("left", stamp(1010), "L2") == {"right": "R", "left": "L", "info": "I"}


def test_time_sync_follows_the_parameters():
    assert isinstance(time_sync(("a", "b"), False, 4, 0.02), ExactTimeSync)
    approx = time_sync(("a", "b"), True, 7, 0.02, primary="b")
    assert isinstance(approx, ApproximateTimeSync) and approx.primary == "b" and approx.queue_size == 7


def images_with_late_detections(sync, frames: int, period_ms: int, lag_frames: int, skipped=()):
    """Feed images every ``period_ms`` and each frame's detections ``lag_frames`` frames later
    (none for the ``skipped`` frames, as a detector dropping stale frames); return the sets."""
    sets = []
    for k in range(frames + lag_frames):
        if k < frames:
            out = sync.add("image", stamp(1000 + k * period_ms), f"image{k}")
            assert out is None
        late = k - lag_frames
        if late >= 0 and late not in skipped:
            out = sync.add("detections", stamp(1000 + late * period_ms), f"det{late}")
            if out is not None:
                sets.append((out["image"], out["detections"]))
    return sets


def test_a_window_pairs_a_slow_input_that_a_count_of_pending_sets_loses():
    # Detections 6 frames behind the images at 30 Hz (0.2 s): four pending stamps lose every one.
    by_count = ExactTimeSync(("image", "detections"), max_pending=4)
    assert images_with_late_detections(by_count, 30, 33, 6) == []
    by_time = ExactTimeSync(("image", "detections"), max_pending=64, window_s=0.3)
    sets = images_with_late_detections(by_time, 30, 33, 6)
    assert sets == [(f"image{k}", f"det{k}") for k in range(30)]
    assert by_time.dropped == 0 and not by_time.unpaired


def test_the_window_bounds_what_waits_by_stamp_and_counts_it():
    sync = ExactTimeSync(("image", "detections"), max_pending=1000, window_s=0.5)
    for k in range(100):  # 10 Hz, no detections at all
        sync.add("image", stamp(1000 + k * 100), k)
        assert len(sync._pending) <= 6  # the stamps within 0.5 s of the newest
    assert sync.dropped == sync.unpaired["image"] == 100 - len(sync._pending)
    # A detection older than the window finds nothing and is counted too.
    assert sync.add("detections", stamp(1000), "old") is None
    assert sync.unpaired["detections"] == 1


def test_frames_the_slow_input_skips_are_dropped_once_a_later_one_pairs():
    sync = ExactTimeSync(("image", "detections"), max_pending=64, window_s=1.0)
    sets = images_with_late_detections(sync, 20, 100, 3, skipped={4, 5, 11})
    assert [d for _, d in sets] == [f"det{k}" for k in range(20) if k not in {4, 5, 11}]
    assert sync.unpaired["image"] == 3 and sync.unpaired["detections"] == 0


def test_the_count_caps_the_memory_under_a_window():
    sync = ExactTimeSync(("image", "detections"), max_pending=3, window_s=10.0)
    for k in range(10):
        sync.add("image", stamp(1000 + k * 100), k)
    assert len(sync._pending) == 3 and sync.dropped == 7


def test_approximate_pairing_with_a_window_keeps_a_lagging_partner():
    # Detections 5 frames late with a 3 ms stamp offset; queue_size alone (4) would lose them.
    def run(sync):
        sets = []
        for k in range(25):
            sync.add("image", stamp(1000 + k * 50), f"image{k}")
            if k >= 5:
                out = sync.add("detections", stamp(1000 + (k - 5) * 50 + 3), f"det{k - 5}")
                if out is not None:
                    sets.append(out["image"])
        return sets
    assert run(ApproximateTimeSync(("image", "detections"), tolerance_s=0.01, queue_size=4)) == []
    windowed = ApproximateTimeSync(("image", "detections"), tolerance_s=0.01, queue_size=64, window_s=0.4)
    assert run(windowed) == [f"image{k}" for k in range(20)]
    for k in range(25, 60):  # no detections any more: what waits stays within the window
        windowed.add("image", stamp(1000 + k * 50), k)
    assert len(windowed._queues["image"]) <= 9
    assert windowed.unpaired["image"] == 60 - 20 - len(windowed._queues["image"])


def test_time_sync_passes_the_window():
    assert time_sync(("a", "b"), False, 4, 0.02, window_s=0.5).window_ns == 500 * MS
    assert time_sync(("a", "b"), True, 4, 0.02, window_s=0.25).window_ns == 250 * MS


def test_dropped_incomplete_sets_reach_on_drop_oldest_first_before_the_newer_set():
    events = []
    sync = ExactTimeSync(("rect", "fish"), max_pending=8, window_s=0.35,
                         on_drop=lambda partial: events.append(("dropped", dict(partial))))
    for k in range(1, 9):  # fish missing for 3 and 5
        sync.add("rect", stamp(1000 + k * 100), f"r{k}")
        if k not in (3, 5):
            out = sync.add("fish", stamp(1000 + k * 100), f"f{k}")
            if out is not None:
                events.append(("set", out["rect"]))
    assert events == [("set", "r1"), ("set", "r2"), ("dropped", {"rect": "r3"}), ("set", "r4"),
                      ("dropped", {"rect": "r5"}), ("set", "r6"), ("set", "r7"), ("set", "r8")]
    # Never completed and older than the window: dropped by time, also handed over.
    sync.add("rect", stamp(2000), "r10")
    for k in range(11, 16):
        sync.add("rect", stamp(2000 + (k - 10) * 100), f"r{k}")
    assert events[8:] == [("dropped", {"rect": "r10"}), ("dropped", {"rect": "r11"})]  # older than 0.35 s
    assert sync.dropped == 4


def test_approximate_primary_without_partners_reaches_on_drop():
    dropped = []
    sync = ApproximateTimeSync(("a", "b"), tolerance_s=0.005, on_drop=dropped.append)
    sync.add("a", stamp(1000), "a1")
    assert sync.add("b", stamp(1050), "b1") is None  # 50 ms: no partner for a1
    assert dropped == [{"a": "a1"}] and sync.unpaired["a"] == 1
