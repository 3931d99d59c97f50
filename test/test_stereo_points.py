"""Disparity to points: plane geometry, principal-point offset, Q against OpenCV, packing."""
import cv2
import numpy as np
import pytest

from bifocal_reid_ros.stereo.synthetic import depth_noise_check
from bifocal_reid_ros.stereo.points import (XYZRGB_DTYPE, baseline_from_projection, disparity_to_points,
                                            points_to_xyzrgb, reprojection_matrix)

FX, FY, CX, CY, B = 800.0, 780.0, 60.0, 40.0, 0.21


def test_fronto_parallel_plane():
    z = 4.0
    d = np.full((80, 120), FX * B / z, np.float32)
    d[0, 0] = -1.0  # invalid
    pts = disparity_to_points(d, FX, FY, CX, CY, B)
    assert pts.shape == (80, 120, 3) and pts.dtype == np.float32
    assert np.isnan(pts[0, 0]).all()
    np.testing.assert_allclose(pts[1:, :, 2], z, rtol=1e-6)
    # pixel (x=100, y=70): X = (100-60) * 4 / 800, Y = (70-40) * 4 / 780
    np.testing.assert_allclose(pts[70, 100], [0.2, 120 / 780, z], rtol=1e-6)


def test_principal_point_offset_and_projection_baseline():
    p_right = [FX, 0, 50.0, -FX * B, 0, FY, CY, 0, 0, 0, 1, 0]
    assert baseline_from_projection(p_right) == pytest.approx(B)
    # true disparity of a point at 2 m is f B / Z; with cx_l - cx_r = 10 the measured x_l - x_r is 10 larger
    d = np.full((10, 10), FX * B / 2.0 + 10.0, np.float32)
    pts = disparity_to_points(d, FX, FY, CX, CY, B, cx_right=CX - 10.0)
    np.testing.assert_allclose(pts[..., 2], 2.0, rtol=1e-6)
    with pytest.raises(ValueError, match="P\\[0,3\\]"):
        baseline_from_projection([FX, 0, 0, FX * B, 0, FY, 0, 0, 0, 0, 1, 0])


def test_q_matches_opencv_reprojection():
    rng = np.random.default_rng(1)
    d = rng.uniform(10, 60, (30, 40)).astype(np.float32)
    q = reprojection_matrix(FX, FY, CX, CY, B, cx_right=CX - 3.0)
    ref = cv2.reprojectImageTo3D(d, q)
    ours = disparity_to_points(d, FX, FY, CX, CY, B, cx_right=CX - 3.0)
    np.testing.assert_allclose(ours, ref, rtol=1e-5)


def test_bad_intrinsics():
    with pytest.raises(ValueError, match="baseline_m"):
        disparity_to_points(np.ones((2, 2), np.float32), FX, FY, CX, CY, 0.0)


def test_xyzrgb_packing():
    pts = disparity_to_points(np.array([[16.8, -1.0]], np.float32), FX, FY, 0, 0, B)
    img = np.array([[[255, 128, 1], [0, 0, 0]]], np.uint8)
    cloud = points_to_xyzrgb(pts, img)
    assert cloud.dtype == XYZRGB_DTYPE and cloud.dtype.itemsize == 16 and cloud.shape == (1,)
    assert cloud["rgb"].view(np.uint32)[0] == 0xFF8001
    assert cloud["z"][0] == pytest.approx(FX * B / 16.8)
    organised = points_to_xyzrgb(pts, img, organized=True)
    assert organised.shape == (1, 2) and np.isnan(organised["z"][0, 1])


def test_depth_noise_follows_equation_1():
    for z in (2.0, 10.0):
        r = depth_noise_check(z, sigma_m=0.25, size=(200, 100))
        assert r["relative_error"] < 0.2
