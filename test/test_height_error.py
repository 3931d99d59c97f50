"""Experiment 4 (height_error): predictions by hand, placement in the image, and one small run."""
import dataclasses
import math
from types import SimpleNamespace

import numpy as np
import pytest

from bifocal_reid_ros.experiments.height_error import (BORDER_FRACTION, MOUNTINGS, TORSO_Z_M, TRACK_FRAMES,
                                                       _person_box, predicted_sigmas, region_azimuth,
                                                       run_height_error)
from bifocal_reid_ros.perception.detection import Detection
from bifocal_reid_ros.perception.height import HeightSettings
from bifocal_reid_ros.rig.rig import default_rig
from bifocal_reid_ros.sim.world import camera_poses


def test_predictions_follow_eqs_1_to_4_by_hand():
    rig = dataclasses.replace(default_rig(), mounting=MOUNTINGS["security_30"])
    settings = HeightSettings(sigma_m_px=0.5, sigma_row_px=1.0)
    f, baseline = rig.rectilinear.fx, 0.21
    head = np.array([0.5, -0.8, 10.0])  # rectilinear frame: 0.5 m right, 0.8 m up, 10 m ahead
    p = predicted_sigmas(rig, settings, head)
    sigma_z = 10.0 ** 2 / (f * baseline) * 0.5
    x, y = f * 0.5 / 10.0, f * -0.8 / 10.0  # pixel offsets from the principal point
    sigma_x = math.hypot(x / f * sigma_z, 10.0 / f * 1.0)
    sigma_y = math.hypot(y / f * sigma_z, 10.0 / f * 1.0)
    b = math.radians(30.0)
    assert p["z"] == pytest.approx(sigma_z) and p["x"] == pytest.approx(sigma_x) and p["y"] == pytest.approx(sigma_y)
    assert p["height"] == pytest.approx(math.hypot(math.sin(b) * sigma_z, math.cos(b) * sigma_y))


@pytest.mark.parametrize("mounting", ["robot", "security_45"])
def test_regions_put_the_torso_at_the_centre_column_and_near_the_border(mounting):
    rig = dataclasses.replace(default_rig(), mounting=MOUNTINGS[mounting])
    cam = rig.rectilinear
    pose = camera_poses(rig)["rectilinear"]
    for region, column in (("centre", cam.cx), ("centre_occluded", cam.cx),
                           ("border", cam.cx + BORDER_FRACTION * cam.width / 2)):
        a = region_azimuth(rig, 8.0, region)
        u = cam.project(pose.to_camera([8 * math.cos(a), 8 * math.sin(a), TORSO_Z_M])[None])[0, 0]
        assert u == pytest.approx(column, abs=0.5), region


def test_the_person_box_is_the_detection_overlapping_the_true_box():
    truth = (100, 50, 40, 120)

    def est(*boxes):
        detector = SimpleNamespace(detect=lambda *_: {"rectilinear": [Detection(b, 0.9) for b in boxes]})
        return SimpleNamespace(detector=detector)
    assert _person_box(SimpleNamespace(detector=None), None, None, None, truth) == truth  # the ablation
    shifted = (104, 56, 40, 120)  # IoU 0.75 with the truth
    assert _person_box(est((400, 50, 40, 120), shifted), None, None, None, truth) == shifted
    assert _person_box(est((125, 50, 40, 120)), None, None, None, truth) is None  # IoU 0.23: missed
    assert _person_box(est(), None, None, None, truth) is None


def test_a_small_run_reports_every_key_and_the_calibration_draws():
    rows = run_height_error(distances=(8.0,), mountings=("robot",), lux_levels=(1000.0,), regions=("centre",),
                            tracks=2, seed=1, boxes="true")
    assert len(rows) == 1
    r = rows[0]
    assert r["boxes"] == "true" and r["missed"] == 0
    for key in ("distance_m", "region", "pitch_deg", "lux", "single_sigma_m", "track_1s_sigma_m",
                "track_3s_sigma_m", "predicted_sigma_m"):
        assert key in r and r[key] == r[key], key  # present and not NaN
    assert r["frames"] == 2 * TRACK_FRAMES and r["failed"] < 5
    assert len(r["calibration_errors"]) == 2 and all(e["reprojection_rms_px"] > 0 for e in r["calibration_errors"])
    assert r["predicted_track_3s_sigma_m"] < r["predicted_track_1s_sigma_m"] < r["predicted_sigma_m"]
    assert abs(r["single_bias_m"]) < 0.3  # a height, not a failure of the pipeline


def test_by_default_the_stereo_detector_boxes_the_person(pku_reid):
    # PKU-Reid people: the detector's HOG knows them (the procedural ones it mostly does not, README).
    rows = run_height_error(distances=(5.0,), mountings=("robot",), lux_levels=(1000.0,), regions=("centre",),
                            tracks=2, seed=2, dataset=pku_reid)
    r = rows[0]
    assert r["boxes"] == "detector"
    assert r["missed"] <= 4 and r["failed"] <= 6, r  # PKU people at 5 m: recall 95-100 % (README)
    assert abs(r["single_bias_m"]) < 0.15 and r["single_sigma_m"] < 0.15
