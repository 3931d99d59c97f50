"""Height core on simulator renders: disparity d = f B / Z from the true depth plus noise of
known sigma; errors checked against eq. (1)-(4) computed here by hand."""
import dataclasses
import math

import numpy as np
import pytest

from bifocal_reid_ros.perception.height import (CROWN_OVER_STATURE_M, HeightError, HeightEstimator, HeightFilter,
                                                HeightMeasurement, HeightSettings, robust_disparity)
from bifocal_reid_ros.rectify.stereo_rectify import StereoRectifier
from bifocal_reid_ros.rig.rig import Mounting, default_rig
from bifocal_reid_ros.sim.body import Body, Build
from bifocal_reid_ros.sim.render import render_pair, scaled_rig
from bifocal_reid_ros.sim.textures import procedural_appearance
from bifocal_reid_ros.sim.world import Person, WorldState
from bifocal_reid_ros.stereo.geometry import StereoGeometry

SIGMA_M = 0.5       # per-frame disparity error of the whole person [px]
PIXEL_NOISE = 0.2   # independent per-pixel disparity noise on top [px]
MIN_DISPARITY = 0.5
LEVEL = scaled_rig(default_rig(), 0.25)  # 484 x 304, f = 213 px, robot mounting 1.2 m, pitch 0
PITCHED = dataclasses.replace(LEVEL, mounting=Mounting(1.2, 10.0))
SECURITY = dataclasses.replace(default_rig(), mounting=Mounting(4.5, 45.0))  # full resolution: 1 px is 1 cm at 8 m


def geometry_of(rig):
    info = StereoRectifier(rig, focal_px=rig.rectilinear.central_fx).camera_info("left")  # = the rectilinear view
    p = np.reshape(info["p"], (3, 4))
    return StereoGeometry(p[0, 0], p[1, 1], p[0, 2], p[1, 2], rig.baseline_m, np.reshape(info["r"], (3, 3)))


def scene(rig, distance, height=1.75, lateral=0.3, body=None):
    person = Person("a", distance, lateral, 0.0, height, procedural_appearance(np.random.default_rng(1)), body)
    frame = render_pair(rig, WorldState((person,)), 500.0, np.random.default_rng(0))
    truth = frame.people["rectilinear"][0]
    geometry = geometry_of(rig)
    # The default rig's rectified left view is its rectilinear view: depth maps carry over.
    assert np.allclose(geometry.rotation, np.eye(3))
    depth = frame.depth["rectilinear"]
    ideal = np.where(np.isfinite(depth), geometry.fx * geometry.baseline_m / depth, -1.0).astype(np.float32)
    return ideal, frame.labels["rectilinear"] == truth.label, truth, geometry


def noisy(ideal, person_mask, rng):
    """The person's disparity shifted by one N(0, SIGMA_M) draw, every pixel with its own noise."""
    d = ideal + rng.normal(0.0, PIXEL_NOISE, ideal.shape).astype(np.float32)
    d[person_mask] += np.float32(rng.normal(0.0, SIGMA_M))
    d[ideal < 0] = -1.0
    return d


def eq4_sigma(depth, head_row, geometry, pitch_deg, sigma_m=SIGMA_M, sigma_row=1.0):
    sigma_z = depth ** 2 / (geometry.fx * geometry.baseline_m) * sigma_m                           # (1)
    sigma_y = math.hypot((head_row - geometry.cy) / geometry.fy * sigma_z, depth / geometry.fy * sigma_row)  # (3)
    b = math.radians(pitch_deg)
    return math.hypot(math.sin(b) * sigma_z, math.cos(b) * sigma_y)                                # (4)


def estimator(rig, **settings):
    # The rendered rig is the estimator's exactly and these people have no hair, soles or gait:
    # no mounting uncertainty and no crown over the stature, unless a test sets them.
    exact = dict(sigma_m_px=SIGMA_M, crown_over_stature_m=0.0, mounting_height_sigma_m=0.0,
                 mounting_pitch_sigma_deg=0.0)
    return HeightEstimator(rig.rectilinear, rig.mounting, HeightSettings(**{**exact, **settings}))


@pytest.mark.parametrize("distance", [3.0, 5.0, 8.0])
def test_height_error_within_three_sigma_of_eq4(distance):
    ideal, mask, truth, geometry = scene(LEVEL, distance)
    m = estimator(LEVEL).measure(noisy(ideal, mask, np.random.default_rng(2)), geometry, truth.box, MIN_DISPARITY)
    sigma = eq4_sigma(m.distance, truth.box[1] - 0.5, geometry, 0.0)
    assert m.sigma == pytest.approx(sigma, rel=1e-6)
    assert abs(m.height - truth.height_m) < 3 * sigma
    # The torso point is on the cylinder's visible front, between its nearest point and its axis.
    sigma_z = m.distance ** 2 / (geometry.fx * geometry.baseline_m) * SIGMA_M
    assert truth.head[2] - 0.25 - 3 * sigma_z < m.distance < truth.head[2] + 3 * sigma_z
    assert m.foot[1] > m.head[1]  # y down: feet below the head in the optical frame
    # The foot's covariance in the rectilinear frame: eq. (1) along the depth (the rectified frame of a
    # level rig is the rectilinear one); X and Z err together along the viewing ray (x - ppx)/f.
    assert np.allclose(geometry.rotation, np.eye(3))
    assert math.sqrt(m.foot_covariance[2, 2]) == pytest.approx(sigma_z, rel=1e-6)
    assert m.foot_covariance[0, 2] == pytest.approx(m.foot[0] / m.distance * sigma_z ** 2, rel=1e-6)


@pytest.mark.parametrize("rig, distance", [(SECURITY, 6.0), (SECURITY, 10.0), (LEVEL, 2.5)])
def test_head_and_foot_lie_on_the_body_axis_also_on_a_pitched_camera(rig, distance):
    """Noise-free disparity of an articulated person standing (no hair or soles: the crown is the
    stature): head and foot land on the body's vertical axis and the height is right, on a 45 deg
    security rig too, where the head is 0.45 m nearer along the optical axis than the torso."""
    ideal, mask, truth, geometry = scene(rig, distance, body=Body(Build(0.0, 0.0)))
    m = estimator(rig).measure(ideal, geometry, truth.box, MIN_DISPARITY)
    pixel_m = truth.head[2] / geometry.fy  # one pixel of the box edge at the head
    assert abs(m.height - truth.height_m) < 0.01 + 2 * pixel_m
    # Along the line of sight the disparity measures the torso's front: the axis lies behind it.
    assert np.linalg.norm(m.head - truth.head) < 0.05 + 2 * pixel_m
    assert np.linalg.norm(m.foot - truth.foot) < 0.1 + 2 * pixel_m  # the box bottom is the shoes' front


def test_error_spread_matches_the_disparity_part_of_eq3():
    """Over repeated noise draws the height varies by (y - ppy)/f sigma_Z (the random part of (3)
    for a level camera; the row term is fixed by the render)."""
    ideal, mask, truth, geometry = scene(LEVEL, 5.0)
    est, rng = estimator(LEVEL), np.random.default_rng(3)
    heights = np.array([est.measure(noisy(ideal, mask, rng), geometry, truth.box, MIN_DISPARITY).height
                        for _ in range(300)])
    z = truth.head[2]
    random_part = abs(truth.box[1] - 0.5 - geometry.cy) / geometry.fy * z ** 2 / (geometry.fx * 0.21) * SIGMA_M
    # The sample std of 300 Gaussian draws is within 4 x 1/sqrt(2 * 300) = 16 % of the truth.
    assert heights.std() == pytest.approx(random_part, rel=0.2)
    row_part = z / geometry.fy  # one pixel of the head row at the person's depth
    assert abs(heights.mean() - truth.height_m) < row_part + 3 * heights.std() / math.sqrt(len(heights))


def test_filter_sigma_shrinks_as_one_over_sqrt_n():
    ideal, mask, truth, geometry = scene(LEVEL, 5.0)
    est, rng = estimator(LEVEL), np.random.default_rng(4)
    n, trials = 16, 80
    single, filtered = [], []
    for trial in range(trials):
        f, sigmas = HeightFilter(max_age_s=10.0), []
        for k in range(n):
            m = est.measure(noisy(ideal, mask, rng), geometry, truth.box, MIN_DISPARITY)
            single.append(m.height)
            sigmas.append(m.sigma)
            track = f.update(7, trial * 100.0 + k * 0.1, m)
        assert track.count == n
        assert track.sigma == pytest.approx(1.0 / math.sqrt(np.sum(1.0 / np.square(sigmas))), rel=1e-9)
        assert min(sigmas) / math.sqrt(n) <= track.sigma <= max(sigmas) / math.sqrt(n)
        filtered.append(track.height)
    ratio = np.std(filtered) / np.std(single)
    # Independent frames: std ratio 1/4; the std of 80 draws is within about 4 x 8 % of the truth.
    assert ratio == pytest.approx(1.0 / math.sqrt(n), rel=0.35)


def test_filter_forgets_old_tracks_and_refuses_out_of_order_stamps():
    ideal, mask, truth, geometry = scene(LEVEL, 5.0)
    m = estimator(LEVEL).measure(ideal, geometry, truth.box, MIN_DISPARITY)
    f = HeightFilter(max_age_s=1.0)
    f.update(1, 10.0, m)
    assert f.update(1, 10.5, m).count == 2
    with pytest.raises(HeightError, match="not after"):
        f.update(1, 10.5, m)
    assert f.update(1, 12.0, m).count == 1  # 1.5 s gap > max age: a new track
    f.update(2, 12.0, m)
    assert f.expire(13.5) == [1, 2] and f.tracks() == []


def test_nan_inf_and_background_pixels_do_not_spoil_the_median():
    ideal, mask, truth, geometry = scene(LEVEL, 5.0)
    d = noisy(ideal, mask, np.random.default_rng(5))
    clean = estimator(LEVEL).measure(d, geometry, truth.box, MIN_DISPARITY)
    rng = np.random.default_rng(6)
    spoiled = d.copy()
    x, y, w, h = truth.box
    window = spoiled[y:y + h, x:x + w]
    pick = rng.random(window.shape)
    window[pick < 0.15] = np.nan
    window[(pick >= 0.15) & (pick < 0.25)] = np.inf
    window[(pick >= 0.25) & (pick < 0.35)] = ideal[y:y + h, x:x + w][(pick >= 0.25) & (pick < 0.35)] * 0.3
    m = estimator(LEVEL).measure(spoiled, geometry, truth.box, MIN_DISPARITY)
    assert abs(m.height - truth.height_m) < 3 * m.sigma
    assert abs(m.height - clean.height) < m.sigma
    window[:] = np.nan
    with pytest.raises(HeightError, match="valid disparity pixels"):
        estimator(LEVEL).measure(spoiled, geometry, truth.box, MIN_DISPARITY)


def test_boxes_outside_or_cut_by_the_image_are_refused():
    ideal, mask, truth, geometry = scene(LEVEL, 5.0)
    est = estimator(LEVEL)
    for box, reason in [((400, 100, 100, 50), "leaves the"), ((0, 100, 20, 50), "border"),
                        ((10, 10, 0, 30), "empty")]:
        with pytest.raises(HeightError, match=reason):
            est.measure(ideal, geometry, box, MIN_DISPARITY)


def test_pitched_rig_with_mounting_and_with_fitted_ground_plane():
    ideal, mask, truth, geometry = scene(PITCHED, 5.0)
    d = noisy(ideal, mask, np.random.default_rng(7))
    by_mounting = estimator(PITCHED).measure(d, geometry, truth.box, MIN_DISPARITY)
    sigma = eq4_sigma(by_mounting.distance, truth.box[1] - 0.5, geometry, 10.0)
    assert by_mounting.sigma == pytest.approx(sigma, rel=1e-6)
    assert abs(by_mounting.height - truth.height_m) < 3 * sigma
    by_plane = estimator(PITCHED, ground="plane").measure(d, geometry, truth.box, MIN_DISPARITY)
    assert abs(by_plane.height - truth.height_m) < 3 * by_plane.sigma
    # Only the plane model notices a wrong mounting: the rig 0.3 m lower than configured.
    wrong = dataclasses.replace(PITCHED, mounting=Mounting(1.5, 10.0))
    assert estimator(wrong).measure(d, geometry, truth.box, MIN_DISPARITY).height == \
        pytest.approx(by_mounting.height + 0.3, abs=1e-6)
    assert estimator(wrong, ground="plane").measure(d, geometry, truth.box, MIN_DISPARITY).height == \
        pytest.approx(by_plane.height, abs=1e-9)


def test_ground_fit_needs_ground_pixels():
    ideal, mask, truth, geometry = scene(PITCHED, 5.0)
    d = ideal.copy()
    x, y, w, h = truth.box
    d[y + h:, :] = np.nan
    with pytest.raises(HeightError, match="ground"):
        estimator(PITCHED, ground="plane").measure(d, geometry, truth.box, MIN_DISPARITY)


def test_mad_rejection_drops_one_sided_outliers_before_the_median():
    # 65 % torso pixels uniform in 10 +- 0.2 px, 35 % at 3 px (background seen through the box,
    # still above min_disparity). Their median alone sits at the inliers' 23rd percentile
    # (9.89 px); after dropping pixels beyond 3 scaled MADs it is the inliers' median (10 px).
    rng = np.random.default_rng(8)
    disparity = rng.uniform(9.8, 10.2, (200, 100)).astype(np.float32)
    outliers = rng.random(disparity.shape) < 0.35
    disparity[outliers] = 3.0
    value, used = robust_disparity(disparity, (0, 0, 100, 200), 0.5, 30)
    band = outliers[40:120, 25:75]  # rows 20-60 %, central half of the columns
    assert used == band.size - band.sum()
    assert value == pytest.approx(10.0, abs=0.02)


def test_weighted_mean_follows_the_sigmas():
    # Two measurements, sigma 1 cm and 3 cm: weights 1/sigma^2 are 9 : 1, so the mean is
    # 1.70 + 0.10 / 10 = 1.71 m and sigma = 1 / sqrt(1 / 0.01^2 + 1 / 0.03^2) = 0.03 / sqrt(10) m.
    def measurement(height, sigma):
        return HeightMeasurement(height, sigma, np.zeros(3), np.zeros(3), 5.0, 100)
    f = HeightFilter(max_age_s=10.0)
    f.update(3, 1.0, measurement(1.70, 0.01))
    track = f.update(3, 1.1, measurement(1.80, 0.03))
    assert track.height == pytest.approx(1.71, abs=1e-12)
    assert track.sigma == pytest.approx(0.03 / math.sqrt(10), rel=1e-12)
    # The order does not matter, a sharper later measurement pulls as hard.
    g = HeightFilter(max_age_s=10.0)
    g.update(3, 1.0, measurement(1.80, 0.03))
    assert g.update(3, 1.1, measurement(1.70, 0.01)).height == pytest.approx(1.71, abs=1e-12)


def test_fitted_ground_plane_adds_its_own_variance():
    """The plane's part of sigma (measured sigma^2 minus eq. (4)'s at the plane's pitch) matches
    the spread of the height over independent ground noise with the person's disparity fixed."""
    ideal, mask, truth, geometry = scene(PITCHED, 5.0)
    rng = np.random.default_rng(9)
    heights, plane_parts = [], []
    for k in range(60):
        d = ideal + np.where(mask, 0.0, rng.normal(0.0, SIGMA_M, ideal.shape)).astype(np.float32)
        d[ideal < 0] = -1.0
        m = estimator(PITCHED, ground="plane").measure(d, geometry, truth.box, MIN_DISPARITY)
        same = estimator(PITCHED, ground="plane")  # same seed: the plane the measurement used
        plane = same.ground(d, geometry, same.rectified_box(truth.box, geometry, d.shape[1], d.shape[0]),
                            MIN_DISPARITY)
        eq4 = eq4_sigma(m.distance, truth.box[1] - 0.5, geometry, plane.pitch_deg)
        heights.append(m.height)
        plane_parts.append(m.sigma ** 2 - eq4 ** 2)
    predicted = math.sqrt(np.mean(plane_parts))
    assert predicted > 0
    # Sample std of 60 draws: within 4 x 1/sqrt(2 * 59) = 37 % of the truth.
    assert np.std(heights, ddof=1) == pytest.approx(predicted, rel=0.4)


def test_crown_over_stature_is_the_body_models_walking_mean():
    """The stated correction is what the articulated people (sim/body.py) carry on average while
    walking: mean hair and soles above the stature, less the pelvis drop over a stride."""
    from bifocal_reid_ros.sim.body import HAIR_RANGE_M, SOLE_RANGE_M, top_m
    mean_build = Build(float(np.mean(HAIR_RANGE_M)), float(np.mean(SOLE_RANGE_M)))
    phases = np.linspace(0.0, 2.0 * math.pi, 360, endpoint=False)
    walking = np.mean([top_m(1.75, Body(mean_build, float(p))) for p in phases]) - 1.75
    assert CROWN_OVER_STATURE_M == pytest.approx(walking, abs=0.002)
    # Standing, the whole hair and soles: the correction is for walkers (module doc of perception/height.py).
    assert top_m(1.75, Body(mean_build)) - 1.75 == pytest.approx(mean_build.hair_m + mean_build.sole_m, abs=1e-9)


def test_reported_height_is_the_crown_less_the_crown_over_stature():
    ideal, mask, truth, geometry = scene(LEVEL, 5.0)
    crown = estimator(LEVEL).measure(ideal, geometry, truth.box, MIN_DISPARITY)
    stature = estimator(LEVEL, crown_over_stature_m=0.03).measure(ideal, geometry, truth.box, MIN_DISPARITY)
    assert stature.height == pytest.approx(crown.height - 0.03, abs=1e-12)
    assert np.allclose(stature.head, crown.head)  # the head point stays the crown


@pytest.mark.parametrize("rig, distance", [(LEVEL, 5.0), (LEVEL, 10.0), (SECURITY, 8.0)])
def test_a_mounting_pitch_error_moves_the_height_within_the_systematic_sigma(rig, distance):
    """A pitch error of the mounting's stated sigma moves the height by about the distance times
    that angle, which the measurement's systematic sigma states."""
    ideal, mask, truth, geometry = scene(rig, distance)
    pitch_sigma = 0.3
    settings = dict(mounting_height_sigma_m=0.01, mounting_pitch_sigma_deg=pitch_sigma)
    m = estimator(rig, **settings).measure(ideal, geometry, truth.box, MIN_DISPARITY)
    b = math.radians(rig.mounting.pitch_deg)
    up = np.array([0.0, -math.cos(b), -math.sin(b)])  # world up in the optical frame (rectified = rectilinear)
    horizontal = np.linalg.norm(m.head - (m.head @ up) * up)
    assert m.systematic_sigma == pytest.approx(math.hypot(0.01, horizontal * math.radians(pitch_sigma)), rel=1e-9)
    tilted = dataclasses.replace(rig, mounting=Mounting(rig.mounting.height_m, rig.mounting.pitch_deg - pitch_sigma))
    moved = estimator(tilted).measure(ideal, geometry, truth.box, MIN_DISPARITY)
    shift = moved.height - m.height
    assert shift == pytest.approx(horizontal * math.radians(pitch_sigma), rel=0.15)
    assert abs(shift) < m.systematic_sigma


def test_filter_sigma_keeps_the_systematic_part():
    """Measurements sharing a systematic error: the track's sigma is sqrt(sigma^2 / n + s^2), not sigma / sqrt(n)."""
    f = HeightFilter(max_age_s=10.0)
    for k in range(25):
        track = f.update(1, 0.1 * k, HeightMeasurement(1.7, 0.05, np.zeros(3), np.zeros(3), 5.0, 100,
                                                       systematic_sigma=0.02))
    assert track.sigma == pytest.approx(math.hypot(0.05 / 5.0, 0.02), rel=1e-9)
    # Its systematic part is the weighted mean of the measurements' (fully correlated errors).
    f.update(2, 0.0, HeightMeasurement(1.7, 0.01, np.zeros(3), np.zeros(3), 5.0, 100, systematic_sigma=0.01))
    both = f.update(2, 0.1, HeightMeasurement(1.7, 0.03, np.zeros(3), np.zeros(3), 5.0, 100, systematic_sigma=0.05))
    assert both.sigma == pytest.approx(math.hypot(0.03 / math.sqrt(10), (9 * 0.01 + 0.05) / 10), rel=1e-9)
