"""Exact-stamp pairing: complete sets, bounded pending sets, out-of-order and duplicate input."""
from bifocal_reid_ros.ros_io.sync import ExactTimeSync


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
