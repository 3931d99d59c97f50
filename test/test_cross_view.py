"""Cross-view association on simulated people: ground truth boxes of the rig simulator."""
import dataclasses
import math

import numpy as np
import pytest

from bifocal_reid_ros.perception.cross_view import BifocalTracker, CrossViewMatcher
from bifocal_reid_ros.perception.detection import groundtruth_detections, iou_matrix
from bifocal_reid_ros.perception.tracking import TrackerSettings
from bifocal_reid_ros.rectify.dewarp import PerspectiveDewarper
from bifocal_reid_ros.rig.rig import Mounting, default_rig
from bifocal_reid_ros.sim.render import renderer_for, scaled_rig
from bifocal_reid_ros.sim.textures import procedural_appearance
from bifocal_reid_ros.sim.world import PERSON_RADIUS_M, Person, WorldState

MOUNTINGS = {"robot": Mounting(1.2, 0.0), "security": Mounting(4.0, 30.0)}


def small_rig(mounting):
    return scaled_rig(dataclasses.replace(default_rig(), mounting=mounting), 0.25)


def person(name, x, y, seed=0, height=1.75):
    return Person(name, x, y, math.pi, height, procedural_appearance(np.random.default_rng(seed)))


def render(rig, people, seed=0):
    frame = renderer_for(rig).render(WorldState(tuple(people)), 500.0, np.random.default_rng(seed))
    return {view: {p.label: p for p in frame.people[view]} for view in ("rectilinear", "fisheye")}


@pytest.mark.parametrize("mount", sorted(MOUNTINGS))
def test_people_in_the_overlap_are_paired_with_their_own_fisheye_box(mount):
    rig = small_rig(MOUNTINGS[mount])
    truth = render(rig, [person("a", 3.0, 0.5, 1), person("b", 5.0, -1.2, 2), person("c", 8.0, 3.5, 3)])
    labels = sorted(k for k in set(truth["rectilinear"]) & set(truth["fisheye"])
                    if min(truth[v][k].visible_fraction for v in truth) > 0.9)  # none hidden
    assert len(labels) == 3
    matcher = CrossViewMatcher.from_rig(rig)
    rect = [truth["rectilinear"][k].box for k in labels]
    fish = [truth["fisheye"][k].box for k in reversed(labels)]  # other order than rect
    pairs = matcher.match(rect, fish)
    assert sorted((labels[i], labels[::-1][j]) for i, j in pairs) == [(k, k) for k in labels]
    for k in labels:
        predicted = matcher.predict(truth["rectilinear"][k].box)
        assert iou_matrix([predicted], [truth["fisheye"][k].box])[0, 0] > 0.6


@pytest.mark.parametrize("mount", sorted(MOUNTINGS))
def test_depth_from_the_ground_plane_is_the_true_foot_depth(mount):
    rig = small_rig(MOUNTINGS[mount])
    truth = render(rig, [person("a", 4.0, 0.5), person("b", 8.0, -1.0)])
    matcher = CrossViewMatcher.from_rig(rig)
    for p in truth["rectilinear"].values():
        # The box bottom is the front of the 0.25 m radius body, a little nearer than its axis.
        assert matcher.depth(p.box) == pytest.approx(p.foot[2], abs=0.1 * p.foot[2] + 0.3)


def test_foot_above_the_horizon_has_no_depth():
    rig = small_rig(MOUNTINGS["robot"])  # level: the horizon is the principal row
    matcher = CrossViewMatcher.from_rig(rig)
    cy = rig.rectilinear.cy
    assert matcher.depth((100, cy - 60, 10, 40)) is None
    assert matcher.predict((100, cy - 60, 10, 40)) is None
    assert matcher.depth((100, cy - 20, 10, 40)) > 0


def test_dewarped_view_predictions_match_boxes_seen_there():
    rig = small_rig(MOUNTINGS["security"])
    dewarper = PerspectiveDewarper(rig.fisheye, 320, 240, hfov_deg=120.0)
    truth = render(rig, [person("a", 5.0, -1.0)])
    (p,) = truth["rectilinear"].values()
    # Independent of the matcher: the true head and foot points projected by the dewarped pinhole.

    def to_fisheye(X):
        return rig.rotation.T @ (np.asarray(X) - rig.translation)

    # The box bottom is the body's front on the ground, PERSON_RADIUS_M nearer than the axis foot.
    b = math.radians(rig.mounting.pitch_deg)
    up = np.array([0.0, -math.cos(b), -math.sin(b)])  # world up in the rectilinear frame
    toward = -(p.foot - (p.foot @ up) * up)
    front_foot = p.foot + PERSON_RADIUS_M * toward / np.linalg.norm(toward)
    head, foot, front = (dewarper.camera.project(to_fisheye(X)) for X in (p.head, p.foot, front_foot))
    x, y, w, h = CrossViewMatcher.from_rig(rig, dewarper.camera).predict(p.box)
    assert y - 2 <= head[1] <= y + 0.1 * h
    assert abs(y + h - front[1]) <= 2 and y + 0.8 * h <= foot[1] <= y + h
    assert x <= head[0] <= x + w and x <= foot[0] <= x + w


def walk(rig, paths, frames, dt=0.1):
    """Ground-truth boxes per frame of people walking along straight lines (x0, y0, vx, vy)."""
    for k in range(frames):
        people = [person(str(i), x0 + vx * k * dt, y0 + vy * k * dt, i) for i, (x0, y0, vx, vy) in enumerate(paths)]
        yield k * dt, render(rig, people, k)


def track(rig, paths, frames, link_frames=3):
    tracker = BifocalTracker(("fisheye", "rectilinear"), TrackerSettings(min_hits=2),
                             CrossViewMatcher.from_rig(rig), link_frames)
    history = []
    for t, truth in walk(rig, paths, frames):
        views = {v: list(truth[v].values()) for v in truth}
        out = tracker.update({v: groundtruth_detections([p.box for p in views[v]]) for v in views}, t)
        label_of = {v: {tuple(float(c) for c in p.box): p.label for p in views[v]} for v in views}
        history.append({v: {label_of[v][b.box]: b.track_id for b in out[v]} for v in out})
    return history


def test_two_people_crossing_in_the_overlap_keep_one_id_each_in_both_views():
    rig = small_rig(MOUNTINGS["security"])
    history = track(rig, [(4.0, -1.5, 0.5, 1.4), (6.0, 1.5, -0.5, -1.4)], 22)
    for label in (0, 1):
        ids = {ids[label] for frame in history for ids in frame.values() if label in ids}
        assert len(ids) == 1, (label, ids)
    assert history[-1]["rectilinear"][0] != history[-1]["rectilinear"][1]
    assert history[-1]["fisheye"] == history[-1]["rectilinear"]


def test_person_entering_the_rectilinear_view_from_the_side_takes_the_fisheye_id():
    # Level robot rig, 2 m out: at y = 3.5 m (60 deg) only the fisheye (180 deg) sees the
    # person; the rectilinear view (97 deg) starts near y = 2.2 m.
    rig = small_rig(MOUNTINGS["robot"])
    history = track(rig, [(2.0, 3.5, 0.0, -1.4)], 25)
    first_rect = next(k for k, f in enumerate(history) if 0 in f["rectilinear"])
    fisheye_ids = {f["fisheye"][0] for f in history if 0 in f["fisheye"]}
    assert first_rect > 5 and len(fisheye_ids) == 1
    assert {f["rectilinear"][0] for f in history[first_rect:]} == fisheye_ids


def test_tracks_with_different_ids_merge_after_link_frames_associations_to_the_older_id():
    rig = small_rig(MOUNTINGS["security"])
    matcher = CrossViewMatcher.from_rig(rig)
    rect_box = (200.0, 120.0, 20.0, 60.0)
    x, y, w, h = matcher.predict(rect_box)
    # The fisheye box starts one box width off (no association), then slides into place.

    def offset(k):
        return w * max(0.0, min(1.0, (8 - k) / 4))

    tracker = BifocalTracker(("fisheye", "rectilinear"), TrackerSettings(min_hits=1), matcher, link_frames=3)
    history = []
    for k in range(16):
        # The fisheye track is born a frame earlier, so it holds the older id.
        fisheye = groundtruth_detections([(x + offset(k), y, w, h)])
        rect = groundtruth_detections([rect_box] if k else [])
        out = tracker.update({"fisheye": fisheye, "rectilinear": rect}, 0.1 * k)
        history.append((out["fisheye"][0].track_id, out["rectilinear"][0].track_id if k else None))
    aligned = next(k for k in range(16)
                   if iou_matrix([matcher.predict(rect_box)], [(x + offset(k), y, w, h)])[0, 0] >= 0.3)
    assert 1 < aligned < 10
    fish_id, rect_id = history[1]
    assert fish_id != rect_id and all(f == fish_id for f, _ in history)
    assert all(r == rect_id for _, r in history[1:aligned + 2])  # two associations: not yet
    assert all(r == fish_id for _, r in history[aligned + 2:])   # the third links them
