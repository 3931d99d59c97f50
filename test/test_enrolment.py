"""Enrolment rules without ROS: live-track collections, their heights, forgetting, the stored samples."""
import numpy as np
import pytest

from bifocal_reid_ros.reid.enrolment import EnrolmentError, Enrolments, enroll_request_error


def sample(track_id, value=1.0):
    return track_id, np.full(4, value, np.float32), np.zeros((2, 2, 3), np.uint8)


def test_one_sample_per_frame_until_the_asked_number():
    enrolments = Enrolments()
    alice = enrolments.start("alice", 3, num_samples=2)
    assert enrolments.tracks() == {3}
    assert enrolments.add_frame((1, 0), [sample(3), sample(4)]) == []
    assert enrolments.add_frame((1, 0), [sample(3)]) == []  # the same frame again gives nothing
    assert len(alice.descriptors) == 1
    assert enrolments.add_frame((2, 0), [sample(3, 2.0)]) == [alice]
    assert enrolments.tracks() == set()  # done: its crops are no longer wanted
    enrolments.add_frame((3, 0), [sample(3)])
    assert len(alice.descriptors) == 2
    stored = alice.samples(None, timeout_s=5.0)
    np.testing.assert_array_equal(stored.descriptors[:, 0], [1.0, 2.0])
    assert stored.source == "from track 3; no stereo height of the track received" and stored.height is None


def test_thumbnails_are_made_only_for_the_samples_taken():
    enrolments = Enrolments()
    enrolments.start("alice", 3, num_samples=5)
    made = []
    enrolments.add_frame((1, 0), [sample(3), sample(4)], thumbnail=lambda pixels: made.append(pixels) or b"png")
    assert len(made) == 1 and enrolments.collecting[0].thumbnails == [b"png"]


def test_forget_cancels_only_that_persons_running_collections():
    enrolments = Enrolments()
    alice, bob = enrolments.start("alice", 3, 5), enrolments.start("bob", 4, 5)
    enrolments.add_frame((1, 0), [sample(3), sample(4)])
    assert enrolments.forget("alice") == [alice]
    assert alice.cancelled and not alice.descriptors and not bob.cancelled
    assert enrolments.tracks() == {4}
    enrolments.add_frame((2, 0), [sample(3)])
    assert not alice.descriptors  # a cancelled collection takes nothing more
    with pytest.raises(EnrolmentError, match="'alice' was forgotten while track 3 was collected"):
        alice.samples(None, 5.0)
    assert enrolments.forget("alice") == []  # nothing running any more
    enrolments.end(alice)
    assert enrolments.collecting == [bob]


def test_a_timed_out_collection_keeps_its_samples_and_says_so():
    enrolments = Enrolments()
    alice = enrolments.start("alice", 3, num_samples=4)
    enrolments.add_frame((1, 0), [sample(3)])
    alice.time_out()
    enrolments.add_frame((2, 0), [sample(3)])
    assert len(alice.descriptors) == 1
    assert alice.samples(None, 2.5).source == "from track 3, 4 asked: timeout after 2.5 s; no stereo height of the " \
                                              "track received"
    empty = enrolments.start("bob", 4, num_samples=4)
    empty.time_out()
    with pytest.raises(EnrolmentError, match="no usable crop within 2.5 s"):
        empty.samples(None, 2.5)


def test_the_latest_measured_height_is_combined_with_the_given_one():
    enrolments = Enrolments()
    alice = enrolments.start("alice", 3, num_samples=1)
    enrolments.add_heights([(3, 1.60, 0.10, 2), (4, 1.90, 0.01, 9)])
    enrolments.add_heights([(3, 1.70, 0.02, 5)])  # the filter's newer estimate replaces the older
    enrolments.add_frame((1, 0), [sample(3)])
    stored = alice.samples((1.80, 0.02), 1.0)
    assert stored.height[0] == pytest.approx(1.75)  # equal sigmas: the mean
    assert stored.height[1] == pytest.approx(0.02 / np.sqrt(2))
    assert "measured height 1.700 ± 0.020 m (5 stereo measurements)" in stored.source
    enrolments.add_heights([(3, 9.0, 0.01, 6)])  # done: no later height is taken
    assert alice.height == (1.70, 0.02, 5)


def test_an_implausible_measured_height_is_not_stored():
    enrolments = Enrolments()
    alice = enrolments.start("alice", 3, num_samples=1)
    enrolments.add_heights([(3, 7.0, 0.05, 5)])
    enrolments.add_frame((1, 0), [sample(3)])
    stored = alice.samples(None, 1.0)
    assert stored.height is None and "measured height not stored" in stored.source


def test_request_rules_with_no_live_track_as_none():
    assert enroll_request_error("alice", None, 0, 0.0, 2, 8) is None
    assert "give images or a live track_id" in enroll_request_error("alice", None, 0, 0.0, 0, 8)
    assert enroll_request_error("alice", None, 0, 0.0, 0, 8, height_given=True) is None
    assert "must be >= 0" in enroll_request_error("alice", -5, 1, 1.0, 0, 8)
    assert "not both" in enroll_request_error("alice", 3, 1, 1.0, 2, 8)
    assert enroll_request_error("alice", 3, 4, 1.0, 0, 8) is None
