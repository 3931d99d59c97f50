"""Stereo-guided and appearance people detection on rendered scenes; box calibration; settings refused."""
import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

from bifocal_reid_ros.perception.appearance import (WINDOW_PERSON_PX, AppearanceDetector, AppearanceSettings,
                                                    calibrate_box, window_for)
from bifocal_reid_ros.perception.detection import iou_matrix
from bifocal_reid_ros.perception.stereo_detection import (StereoDetectionSettings, StereoPersonDetector,
                                                          StereoRig)
from bifocal_reid_ros.rectify.dewarp import PerspectiveDewarper
from bifocal_reid_ros.rectify.stereo_rectify import StereoRectifier
from bifocal_reid_ros.rig.rig import Mounting, default_rig
from bifocal_reid_ros.sim.render import renderer_for, scaled_rig
from bifocal_reid_ros.sim.scenario import load_scenario
from bifocal_reid_ros.sim.textures import procedural_appearance
from bifocal_reid_ros.sim.world import Person, WorldState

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
