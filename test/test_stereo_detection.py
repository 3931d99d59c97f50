"""Stereo-guided and appearance people detection on rendered scenes; box calibration; settings refused."""
import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from bifocal_reid_ros.perception import far_people
from bifocal_reid_ros.perception.appearance import (WINDOW_PERSON_PX, AppearanceDetector, AppearanceSettings,
                                                    calibrate_box, window_for)
from bifocal_reid_ros.perception.detection import iou_matrix
from bifocal_reid_ros.perception.stereo_detection import (FAR_NEAR_M, StereoDetectionSettings,
                                                          StereoPersonDetector, StereoRig, StereoSequenceDetector)
from bifocal_reid_ros.rectify.dewarp import DEFAULT_HFOV_DEG, DEFAULT_SIZE, PerspectiveDewarper
from bifocal_reid_ros.rectify.stereo_rectify import StereoRectifier
from bifocal_reid_ros.rig.rig import Mounting, default_rig
from bifocal_reid_ros.sim.body import Body, Build
from bifocal_reid_ros.sim.render import renderer_for, scaled_rig
from bifocal_reid_ros.sim.scenario import load_scenario
from bifocal_reid_ros.sim.textures import dataset_appearance, dataset_identities, procedural_appearance
from bifocal_reid_ros.sim.world import Person, WorldState, rig_centre

SECURITY = Mounting(4.0, 30.0)


def half_rig():
    return scaled_rig(dataclasses.replace(default_rig(), mounting=SECURITY), 0.5)


def stereo_setup(rig):
    rect = StereoRectifier(rig)
    dewarp = PerspectiveDewarper(rig.fisheye, 640, 480, hfov_deg=120)
    srig = StereoRig(rect.left_camera, rect.baseline_m, rect.rotation_left, rig.rectilinear, dewarp.camera,
                     rig.rotation, rig.translation)
    # Coarse disparity at the half rig's own resolution = the full rig's default 0.5.
    return rect, StereoPersonDetector(srig, rig.mounting, StereoDetectionSettings(scale=1.0))


def test_box_calibration_shrinks_a_window_to_the_person_and_inverts():
    window = (100.0, 50.0, 64.0, 128.0)
    person = calibrate_box(window, (0.25, 0.1, 0.5, 0.75))
    assert person == pytest.approx((116.0, 62.8, 32.0, 96.0))
    assert window_for(person, (0.25, 0.1, 0.5, 0.75)) == pytest.approx(window)
    assert window_for(calibrate_box(window)) == pytest.approx(window)


def test_pyramid_spans_the_person_height_range_and_bad_settings_are_refused():
    levels = AppearanceSettings(min_height_px=48.0, max_height_px=192.0, scale_step=2.0).levels()
    assert levels == pytest.approx([WINDOW_PERSON_PX / 48, WINDOW_PERSON_PX / 96, WINDOW_PERSON_PX / 192])
    with pytest.raises(ValueError, match="min_height_px"):
        AppearanceSettings(min_height_px=100.0, max_height_px=50.0)
    with pytest.raises(ValueError, match="win_stride"):
        AppearanceSettings(win_stride=12)
    with pytest.raises(ValueError, match="disparity_range"):
        StereoDetectionSettings(disparity_range=40)
    with pytest.raises(ValueError, match="image"):
        AppearanceDetector().detect(np.zeros((10, 10), np.float32))


def test_stereo_finds_a_rendered_person_at_its_box_and_nothing_on_empty_ground():
    rig = half_rig()
    rect, detector = stereo_setup(rig)
    renderer = renderer_for(rig)
    empty = renderer.render(WorldState(()), 500.0, np.random.default_rng(0))
    assert detector.candidates(detector.disparity(*rect.apply(empty.rectilinear, empty.fisheye))) == []
    person = Person("p", 6.0, 0.5, math.pi, 1.75, procedural_appearance(np.random.default_rng(3)))
    frame = renderer.render(WorldState((person,)), 500.0, np.random.default_rng(0))
    candidates = detector.candidates(detector.disparity(*rect.apply(frame.rectilinear, frame.fisheye)))
    truth = frame.people["rectilinear"][0]
    true_distance = float(np.hypot(*(person.foot[:2])))
    assert any(abs(c.height_m - 1.75) < 0.25 and abs(c.distance_m - truth.foot[2]) < 0.15 * true_distance
               for c in candidates), candidates
    found = detector.detect(*rect.apply(frame.rectilinear, frame.fisheye), frame.rectilinear)
    assert found["rectilinear"] and iou_matrix([d.box for d in found["rectilinear"]], [truth.box]).max() >= 0.5
    assert found["fisheye"]  # the same person in the dewarped view


def test_clutter_is_never_reported_as_a_person_in_a_scene_without_people():
    street = load_scenario(Path(__file__).resolve().parents[1] / "config" / "scenarios" / "clutter.yaml")
    rig = scaled_rig(street.rig, 0.5)
    rect, detector = stereo_setup(rig)
    frame = renderer_for(rig).render(WorldState((), 0.0, street.obstacles), 500.0, np.random.default_rng(0))
    found = detector.detect(*rect.apply(frame.rectilinear, frame.fisheye), frame.rectilinear)
    assert found == {"rectilinear": [], "fisheye": []}
    appearance = AppearanceDetector().detect(frame.rectilinear)
    assert appearance == []
    # The sequence detector over one whole round of its far search: nothing either.
    sequence = StereoSequenceDetector(detector)
    for _ in sequence.groups:
        assert sequence.detect(*rect.apply(frame.rectilinear, frame.fisheye), frame.rectilinear) == found


def test_stereo_finds_near_side_on_walking_people_at_their_box_in_both_views():
    # The robot rig as the graph runs it: full resolution, dewarp_node's default view. Side on,
    # a walking person's leg columns (its tallest) span 0.15-0.6 m over a stride and each of
    # its columns spreads over several disparity bins at 2 m: once missed as too narrow.
    rig = default_rig()
    rect = StereoRectifier(rig)
    dewarp = PerspectiveDewarper(rig.fisheye, *DEFAULT_SIZE, hfov_deg=DEFAULT_HFOV_DEG)
    detector = StereoPersonDetector(StereoRig(rect.left_camera, rect.baseline_m, rect.rotation_left, rig.rectilinear,
                                              dewarp.camera, rig.rotation, rig.translation), rig.mounting)
    renderer = renderer_for(rig)
    lateral = float(rig_centre(rig)[1])  # straight ahead, between the two cameras
    missed = []
    for i, (distance, phase) in enumerate([(2.0, 0.0), (2.0, math.pi / 2), (2.5, 0.0), (3.0, math.pi / 4)]):
        for heading in (math.pi / 2, -math.pi / 2):
            person = Person("p", distance, lateral, heading, 1.75, procedural_appearance(np.random.default_rng(i)),
                            Body(Build(0.02, 0.025), phase))
            frame = renderer.render(WorldState((person,)), 500.0, np.random.default_rng(i))
            truth = frame.people["rectilinear"][0]
            assert truth.fully_visible
            found = detector.detect(*rect.apply(frame.rectilinear, frame.fisheye), frame.rectilinear)
            if not found["rectilinear"] or iou_matrix([d.box for d in found["rectilinear"]], [truth.box]).max() < 0.5:
                missed.append((distance, phase, heading))
            elif len(found["rectilinear"]) != 1 or len(found["fisheye"]) != 1:
                missed.append((distance, phase, heading, "not one person in each view"))
    assert missed == []


def full_rig_detector(rig):
    rect = StereoRectifier(rig)
    srig = StereoRig(rect.left_camera, rect.baseline_m, rect.rotation_left, rig.rectilinear, None, rig.rotation,
                     rig.translation)
    return rect, StereoPersonDetector(srig, rig.mounting)


def test_far_search_strips_hold_every_person_on_the_ground_at_a_level_of_its_height():
    rig = default_rig()
    search = full_rig_detector(rig)[1].far
    # The nearest just inside the search's range (nearer people are the stereo stage's).
    people = [Person(f"p{i}", x, y, math.pi, h, procedural_appearance(np.random.default_rng(i)))
              for i, (x, y, h) in enumerate([(FAR_NEAR_M + 0.5, 0.0, 1.75), (12.0, -2.0, 1.4), (18.0, 3.0, 2.0),
                                             (25.0, -3.0, 1.6)])]
    frame = renderer_for(rig).render(WorldState(tuple(people)), 500.0, np.random.default_rng(0))
    assert len(frame.people["rectilinear"]) == len(people)
    step = search.settings.scale_step
    for truth in frame.people["rectilinear"]:
        x, y, w, h = truth.box
        _, wy, _, wh = window_for(truth.box)
        fits = [lv for lv in search.levels if lv.rows[0] <= wy and wy + wh <= lv.rows[1]
                and lv.person_px / step <= h <= lv.person_px * step]
        assert fits, (truth.box, [(lv.person_px, lv.rows) for lv in search.levels])
    # The strips are a small part of the image: that is what makes the search cheap.
    searched = sum((lv.rows[1] - lv.rows[0]) * lv.factor ** 2 for lv in search.levels)
    pyramid = sum(rig.rectilinear.height * lv.factor ** 2 for lv in search.levels)
    assert searched < 0.3 * pyramid
    # A hit floating above the street (a sign) is no standing person.
    standing = frame.people["rectilinear"][-1].box
    floating = (standing[0], standing[1] - 2 * standing[3], standing[2], standing[3])
    assert search.on_ground(np.array([standing, floating])).tolist() == [True, False]


def test_stereo_detector_finds_far_people_on_the_full_rig(shared_data):
    dataset = shared_data / "reid" / "pku_reid_62"
    ids = dataset_identities(dataset)[:2]
    people = [Person(f"p{i}", x, y, math.pi, h, dataset_appearance(dataset, ids[i]))
              for i, (x, y, h) in enumerate([(16.0, -1.5, 1.8), (21.0, 2.0, 1.75)])]
    rig = default_rig()
    frame = renderer_for(rig).render(WorldState(tuple(people)), 500.0, np.random.default_rng(0))
    rect, detector = full_rig_detector(rig)
    found = detector.detect(*rect.apply(frame.rectilinear, frame.fisheye), frame.rectilinear)["rectilinear"]
    truths = [t.box for t in frame.people["rectilinear"]]
    assert found, "no far person found"
    overlap = iou_matrix([d.box for d in found], truths)
    assert (overlap.max(axis=0) >= 0.5).sum() >= 1, overlap   # a gross floor: at least one of the two
    assert (overlap.max(axis=1) >= 0.5).all(), [d.box for d in found]  # nothing else reported


def test_far_search_phases_split_its_levels_into_groups_of_similar_work():
    search = full_rig_detector(default_rig())[1].far
    groups = search.phases(4)
    assert sorted(lv.person_px for g in groups for lv in g) == sorted(lv.person_px for lv in search.levels)
    work = [sum((lv.rows[1] - lv.rows[0]) * lv.factor ** 2 for lv in g) for g in groups]
    assert max(work) < 2 * min(work), work
    assert len(search.phases(100)) == len(search.levels)
    with pytest.raises(ValueError, match="phases"):
        StereoSequenceDetector(full_rig_detector(default_rig())[1], 0)


def test_sequence_detector_keeps_a_far_person_between_passes_of_its_level(shared_data):
    dataset = shared_data / "reid" / "pku_reid_62"
    ids = dataset_identities(dataset)[:2]
    rig = default_rig()
    rect, detector = full_rig_detector(rig)
    sequence = StereoSequenceDetector(detector, 4)
    renderer, rng = renderer_for(rig), np.random.default_rng(0)
    tracked = []
    for k in range(9):  # walking across the view, 1.5 m/s at 10 Hz
        people = [Person(f"p{i}", x, y - 0.15 * k, math.pi, h, dataset_appearance(dataset, ids[i]))
                  for i, (x, y, h) in enumerate([(16.0, 0.5, 1.8), (21.0, 2.5, 1.75)])]
        frame = renderer.render(WorldState(tuple(people)), 500.0, rng)
        found = sequence.detect(*rect.apply(frame.rectilinear, frame.fisheye), frame.rectilinear)["rectilinear"]
        truths = [t.box for t in frame.people["rectilinear"]]
        overlap = iou_matrix([d.box for d in found], truths) if found else np.zeros((0, len(truths)))
        assert found == [] or (overlap.max(axis=1) >= 0.3).all(), [d.box for d in found]  # nothing else
        tracked.append(overlap.max(axis=0) >= 0.5 if found else np.zeros(len(truths), bool))
    tracked = np.array(tracked)
    # Each far level runs on one frame in four: a person found once stays found on (gross floor:
    # the frames after its first detection, one miss allowed per person).
    assert tracked[:4].any(), "no far person found in a whole round of the far search"
    for person in (col for col in tracked.T if col.any()):
        start = int(np.argmax(person))
        assert person[start:].sum() >= len(person) - start - 1, tracked.astype(int).tolist()


def test_far_search_column_chunks_hold_exactly_the_whole_level_images_windows(monkeypatch):
    rig = default_rig()
    people = [Person(f"p{i}", x, y, math.pi, h, procedural_appearance(np.random.default_rng(i)))
              for i, (x, y, h) in enumerate([(12.0, -1.0, 1.7), (20.0, 2.0, 1.8)])]
    grey = renderer_for(rig).render(WorldState(tuple(people)), 500.0, np.random.default_rng(0)).rectilinear[..., 1]
    search = full_rig_detector(rig)[1].far
    # Every window a hit (threshold far below any margin), chunks much narrower than the default.
    search.settings = dataclasses.replace(search.settings, hit_threshold=-20.0)
    monkeypatch.setattr(far_people, "CHUNK_PX", 300)
    level = search.levels[0]
    image = search._level_image(grey, level)
    chunks = search._chunks(image.shape[1])
    assert len(chunks) >= 8
    parts = [search._chunk_windows(image, c) for c in chunks]
    points = np.concatenate([p for p, _ in parts])
    margins = np.concatenate([m for _, m in parts])
    stride = search.settings.win_stride
    whole, whole_margins = search._hog.detect(image, hitThreshold=-20.0, winStride=(stride, stride), padding=(0, 0))
    whole = np.asarray(whole, dtype=np.float64).reshape(-1, 2)
    order, whole_order = np.lexsort(points.T), np.lexsort(whole.T)
    assert len(points) == len(whole)  # no window lost or counted twice
    assert np.array_equal(points[order], whole[whole_order])
    np.testing.assert_allclose(margins[order], np.ravel(whole_margins)[whole_order], atol=1e-9)


def test_far_search_in_a_thread_finds_what_the_serial_detector_finds(shared_data):
    dataset = shared_data / "reid" / "pku_reid_62"
    ids = dataset_identities(dataset)[:3]
    rig = default_rig()
    rect, threaded = full_rig_detector(rig)
    serial = StereoPersonDetector(threaded.rig, rig.mounting, concurrent=False)
    sequences = [StereoSequenceDetector(threaded), StereoSequenceDetector(serial)]
    renderer, rng = renderer_for(rig), np.random.default_rng(1)
    found_any = False
    for k in range(3):
        people = [Person(f"p{i}", x, y - 0.15 * k, math.pi, h, dataset_appearance(dataset, ids[i]))
                  for i, (x, y, h) in enumerate([(4.0, 0.5, 1.7), (9.0, -1.5, 1.8), (17.0, 2.0, 1.75)])]
        frame = renderer.render(WorldState(tuple(people)), 500.0, rng)
        pair = rect.apply(frame.rectilinear, frame.fisheye)
        a, b = (s.detect(*pair, frame.rectilinear) for s in sequences)
        assert a == b
        found_any = found_any or bool(a["rectilinear"])
    assert found_any
