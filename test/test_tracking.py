"""Tracker on hand-made box sequences whose true identities are known."""
import numpy as np
import pytest

from bifocal_reid_ros.perception.detection import Detection
from bifocal_reid_ros.perception.tracking import BoxFilter, Tracker, TrackerSettings

DT = 0.1  # 10 Hz


def walk(x0, y0, vx, vy=0.0, w=40.0, h=100.0):
    """Box of a person moving at constant image velocity [px per frame]."""
    return lambda k: (x0 + vx * k, y0 + vy * k, w, h)


def run(tracker, people, frames, missing=lambda name, k: False, shuffle_seed=0):
    """Feed the tracker; return {frame: {true name: published id}}."""
    rng = np.random.default_rng(shuffle_seed)
    seen = {}
    for k in frames:
        names = [n for n, path in people.items() if path(k) is not None and not missing(n, k)]
        rng.shuffle(names)  # detection order must not matter
        out = tracker.update([Detection(people[n](k), 0.9) for n in names], k * DT)
        boxes = {people[n](k): n for n in names}
        seen[k] = {boxes[t.box]: t.track_id for t in out}
    return seen


def ids_of(seen, name):
    return [ids[name] for ids in seen.values() if name in ids]


def test_ids_stay_with_their_person_through_a_crossing():
    # Same size, rows 2 px apart: at frame 10 the boxes nearly coincide; only the motion
    # tells them apart.
    people = {"a": walk(0, 100, 10), "b": walk(200, 102, -10)}
    seen = run(Tracker(TrackerSettings(min_hits=3)), people, range(21))
    a, b = ids_of(seen, "a"), ids_of(seen, "b")
    assert len(a) == len(b) == 19  # published from the third hit on, every frame after
    assert set(a) == {a[0]} and set(b) == {b[0]} and a[0] != b[0]


def test_crossing_with_different_sizes_and_a_miss_at_the_crossing():
    people = {"near": walk(0, 80, 12, w=50, h=130), "far": walk(240, 120, -12, w=32, h=80)}

    def missing(name, k):
        return name == "near" and k in (9, 10, 11)

    seen = run(Tracker(TrackerSettings(min_hits=2, max_misses=3)), people, range(22), missing)
    near, far = ids_of(seen, "near"), ids_of(seen, "far")
    assert len(set(near)) == 1 and len(set(far)) == 1 and near[0] != far[0]
    assert all("near" not in seen[k] for k in (9, 10, 11)) and "near" in seen[12]


def test_gap_up_to_max_misses_is_bridged_a_longer_gap_starts_a_new_id():
    people = {"a": walk(10, 50, 5)}
    tracker = Tracker(TrackerSettings(min_hits=1, max_misses=4))
    bridged = run(tracker, people, range(20), lambda n, k: 5 <= k < 9)  # 4 frames missing
    assert set(ids_of(bridged, "a")) == {1}
    tracker = Tracker(TrackerSettings(min_hits=1, max_misses=4))
    lost = run(tracker, people, range(20), lambda n, k: 5 <= k < 10)   # 5 frames missing
    assert [lost[k]["a"] for k in (4, 10, 19)] == [1, 2, 2]


def test_new_person_gets_a_new_id_and_tentative_tracks_publish_nothing():
    people = {"a": walk(10, 50, 5), "b": lambda k: (300.0, 60.0, 40.0, 100.0) if k >= 6 else None,
              "flicker": lambda k: (500.0, 20.0, 40.0, 100.0) if k == 3 else None}
    seen = run(Tracker(TrackerSettings(min_hits=3)), people, range(12))
    assert all("a" not in seen[k] for k in (0, 1)) and seen[2]["a"] == 1
    assert all("flicker" not in ids for ids in seen.values())
    assert "b" not in seen[7] and seen[8]["b"] == 2 and set(ids_of(seen, "b")) == {2}


def test_filter_learns_the_velocity_and_predicts_through_time():
    f = BoxFilter((0, 0, 40, 100))
    for k in range(1, 15):
        f.predict(DT)
        f.update((10.0 * k, 0, 40, 100))
    f.predict(5 * DT)  # five frames ahead without a measurement
    assert f.box[0] == pytest.approx(10.0 * 19, abs=3.0)
    assert f.x[4] == pytest.approx(100.0, rel=0.05)  # px/s


def test_frames_out_of_order_are_refused():
    tracker = Tracker()
    tracker.update([], 1.0)
    with pytest.raises(ValueError, match="before the previous"):
        tracker.update([], 0.5)
