"""Dewarping and bifocal rectification, checked by rendering dots at true projections."""
import math

import cv2
import numpy as np
import pytest

from bifocal_reid_ros.rectify.dewarp import PerspectiveDewarper, virtual_pinhole
from bifocal_reid_ros.rectify.remap import Remap
from bifocal_reid_ros.rectify.stereo_rectify import StereoRectifier
from bifocal_reid_ros.rig.camera_model import CameraModel
from bifocal_reid_ros.rig.rig import Mounting, Rig, default_rig

SIGMA = 1.0


def _half_size(cam: CameraModel, **changes) -> CameraModel:
    """The same lens on a sensor with pixels twice as large (keeps the tests fast)."""
    fields = dict(model=cam.model, width=cam.width // 2, height=cam.height // 2, fx=cam.fx / 2, fy=cam.fy / 2,
                  cx=(cam.cx - 0.5) / 2, cy=(cam.cy - 0.5) / 2, distortion=cam.distortion, xi=cam.xi,
                  frame_id=cam.frame_id)
    fields.update(changes)
    return CameraModel(**fields)


def _rotation(rx_deg, ry_deg, rz_deg):
    rx, ry, rz = np.radians([rx_deg, ry_deg, rz_deg])
    Rx = np.array([[1, 0, 0], [0, math.cos(rx), -math.sin(rx)], [0, math.sin(rx), math.cos(rx)]])
    Ry = np.array([[math.cos(ry), 0, math.sin(ry)], [0, 1, 0], [-math.sin(ry), 0, math.cos(ry)]])
    Rz = np.array([[math.cos(rz), -math.sin(rz), 0], [math.sin(rz), math.cos(rz), 0], [0, 0, 1]])
    return Rz @ Ry @ Rx


@pytest.fixture(scope="module")
def rig():
    ref = default_rig()
    # A misaligned rig: the fisheye is tilted and offset, the rectilinear lens distorts a little.
    fish = _half_size(ref.fisheye, distortion=(-0.2, 0.15, 4e-4, -3e-4), cx=485.0, cy=300.0)
    rect = _half_size(ref.rectilinear, distortion=(-0.04, 0.01, 2e-4, 1e-4), cx=480.0, cy=306.0)
    return Rig(fish, rect, _rotation(1.5, -3.0, 2.0), np.array([0.21, 0.008, -0.004]), Mounting(1.2, 0.0))


@pytest.fixture(scope="module")
def rectifier(rig):
    # At the rectilinear's own scale: the finest pair, where row errors in px are largest.
    return StereoRectifier(rig, focal_px=rig.rectilinear.central_fx)


def _render_dots(camera: CameraModel, pixels: np.ndarray) -> np.ndarray:
    img = np.zeros((camera.height, camera.width), np.float32)
    r = 6
    for u, v in pixels:
        iu, iv = int(round(u)), int(round(v))
        yy, xx = np.mgrid[iv - r:iv + r + 1, iu - r:iu + r + 1]
        img[iv - r:iv + r + 1, iu - r:iu + r + 1] += np.exp(-((xx - u) ** 2 + (yy - v) ** 2) / (2 * SIGMA ** 2))
    return img


def _centroids(img: np.ndarray, near: np.ndarray, r: int = 10) -> np.ndarray:
    """Intensity centroid of the dot found around each approximate location."""
    out = []
    for u, v in near:
        iu, iv = int(round(u)), int(round(v))
        win = img[iv - r:iv + r + 1, iu - r:iu + r + 1].astype(np.float64)
        yy, xx = np.mgrid[iv - r:iv + r + 1, iu - r:iu + r + 1]
        out.append([(win * xx).sum() / win.sum(), (win * yy).sum() / win.sum()])
    return np.array(out)


def _overlap_points(rig, rectifier, n_side=7):
    """3D points (rectilinear frame) at 2-8 m spread over the rectified view, kept away from its border."""
    cam = rectifier.left_camera
    u, v = np.meshgrid(np.linspace(60, cam.width - 60, n_side), np.linspace(50, cam.height - 50, n_side - 2))
    cu, cv = np.meshgrid(cam.cx + np.array([-60.0, 25.0, 75.0]), cam.cy + np.array([-50.0, 20.0, 65.0]))
    grid = np.concatenate([np.stack([u.ravel(), v.ravel()], axis=-1), np.stack([cu.ravel(), cv.ravel()], axis=-1)])
    rays_rect = cam.unproject(grid)
    depth = np.linspace(2.0, 8.0, rays_rect.shape[0])
    points_rect = rays_rect / rays_rect[:, 2:] * depth[:, None]
    return points_rect @ rectifier.rotation_left  # rectified -> rectilinear frame


def test_rectified_pair_rows_align_and_disparity_gives_depth(rig, rectifier):
    X_rect_frame = _overlap_points(rig, rectifier)
    X_fish_frame = (X_rect_frame - rig.translation) @ rig.rotation  # R^T (X - t)
    pix_left = rig.rectilinear.project(X_rect_frame)
    pix_right = rig.fisheye.project(X_fish_frame)
    assert np.isfinite(pix_left).all() and np.isfinite(pix_right).all()
    left, right = rectifier.apply(_render_dots(rig.rectilinear, pix_left), _render_dots(rig.fisheye, pix_right))
    # Approximate rectified positions only to find the dots; the assertions use the measured centroids.
    f, B = rectifier.left_camera.fx, rectifier.baseline_m
    Xr = X_rect_frame @ rectifier.rotation_left.T
    approx_left = rectifier.left_camera.project(Xr)
    approx_right = approx_left - np.array([f * B, 0.0]) / Xr[:, 2:]
    cl, cr = _centroids(left, approx_left), _centroids(right, approx_right)

    row_error = np.abs(cl[:, 1] - cr[:, 1])
    centre = np.hypot(cl[:, 0] - rectifier.left_camera.cx, cl[:, 1] - rectifier.left_camera.cy) < 120
    assert centre.sum() >= 9
    assert row_error[centre].max() < 0.1
    assert row_error.max() < 0.5

    disparity = cl[:, 0] - cr[:, 0]
    depth = f * B / disparity
    np.testing.assert_allclose(depth, Xr[:, 2], rtol=0.02)
    # Triangulated points map back to the true 3D points in the rectilinear frame.
    cam = rectifier.left_camera
    tri = np.stack([(cl[:, 0] - cam.cx) * depth / f, (cl[:, 1] - cam.cy) * depth / f, depth], axis=-1)
    np.testing.assert_allclose(tri @ rectifier.rotation_left, X_rect_frame, atol=0.02 * 8.0)


def test_default_pair_is_at_the_fisheye_scale_with_the_rectilinear_field_of_view():
    rig = default_rig()  # fisheye 426.6 px at the centre, rectilinear 853.2 px over 1936x1216
    left = StereoRectifier(rig).left_camera
    assert left.fx == pytest.approx(426.57, abs=0.01)
    assert (left.width, left.height) == (968, 608)
    assert StereoRectifier(rig, 640, 480).left_camera.fx == pytest.approx(426.57, abs=0.01)


def test_rectified_cameras_and_projection_matrices(rig, rectifier):
    left, right = rectifier.left_camera, rectifier.right_camera
    assert (left.width, left.height) == (rig.rectilinear.width, rig.rectilinear.height)
    assert left.fx == right.fx == left.fy == rig.rectilinear.fx
    assert left.model == right.model == "pinhole" and not any(left.distortion)
    assert (left.frame_id, right.frame_id) == (rig.rectilinear.frame_id, rig.fisheye.frame_id)
    assert rectifier.baseline_m == pytest.approx(math.sqrt(0.21 ** 2 + 0.008 ** 2 + 0.004 ** 2))
    np.testing.assert_allclose(rectifier.projection_left[:, :3], left.K)
    np.testing.assert_allclose(rectifier.projection_right[:, :3], left.K)
    assert rectifier.projection_right[0, 3] == pytest.approx(-left.fx * rectifier.baseline_m)
    assert rectifier.projection_left[0, 3] == 0.0
    info = rectifier.camera_info("right")
    assert info["p"][3] == pytest.approx(-left.fx * rectifier.baseline_m) and info["distortion_model"] == "plumb_bob"
    np.testing.assert_allclose(np.reshape(info["r"], (3, 3)), rectifier.rotation_right)
    # The baseline becomes the rectified x axis in both rectified frames.
    np.testing.assert_allclose(rectifier.rotation_left @ rig.translation, [rectifier.baseline_m, 0, 0], atol=1e-12)
    for rot in (rectifier.rotation_left, rectifier.rotation_right):
        np.testing.assert_allclose(rot @ rot.T, np.eye(3), atol=1e-12)
        assert np.linalg.det(rot) == pytest.approx(1.0)


def test_rectifier_rejects_wrong_sizes_and_a_fisheye_on_the_left(rig, rectifier):
    good = np.zeros((rig.rectilinear.height, rig.rectilinear.width, 3), np.uint8)
    bad = np.zeros((100, 200, 3), np.uint8)
    with pytest.raises(ValueError, match=f"200x100.*{rig.fisheye.width}x{rig.fisheye.height}"):
        rectifier.apply(good, bad)
    flipped = Rig(rig.fisheye, rig.rectilinear, np.eye(3), np.array([-0.21, 0.0, 0.0]), rig.mounting)
    with pytest.raises(ValueError, match="translation"):
        StereoRectifier(flipped)


def test_dewarped_view_shows_points_where_the_virtual_pinhole_projects_them():
    fisheye = default_rig().fisheye
    dewarper = PerspectiveDewarper(fisheye, 640, 480, hfov_deg=100.0)
    cam = dewarper.camera
    f = 320.0 / math.tan(math.radians(50.0))
    assert (cam.model, cam.fx, cam.fy, cam.cx, cam.cy) == ("pinhole", pytest.approx(f), pytest.approx(f), 319.5, 239.5)
    assert cam.frame_id == fisheye.frame_id
    u, v = np.meshgrid(np.linspace(40, 600, 6), np.linspace(40, 440, 5))
    expected = np.stack([u.ravel(), v.ravel()], axis=-1)
    # Rays through those virtual pixels, by hand: ((u - cx) / f, (v - cy) / f, 1).
    points = np.stack([(expected[:, 0] - 319.5) / f, (expected[:, 1] - 239.5) / f, np.ones(len(expected))],
                      axis=-1) * 3.0
    image = dewarper.apply(_render_dots(fisheye, fisheye.project(points)))
    found = _centroids(image, expected, r=5)
    assert np.abs(found - expected).max() < 0.1


def test_dewarper_defaults_and_errors():
    fisheye = _half_size(default_rig().fisheye)
    assert PerspectiveDewarper(fisheye, 320, 240).camera.fx == pytest.approx(fisheye.fx / (1 + fisheye.xi))
    assert PerspectiveDewarper(fisheye, 320, 240, focal_px=200.0).camera.fx == 200.0
    with pytest.raises(ValueError, match="exclusive"):
        PerspectiveDewarper(fisheye, 320, 240, focal_px=200.0, hfov_deg=90.0)
    with pytest.raises(ValueError, match="focal_px.*-5"):
        PerspectiveDewarper(fisheye, 320, 240, focal_px=-5.0)
    with pytest.raises(ValueError, match="hfov_deg"):
        PerspectiveDewarper(fisheye, 320, 240, hfov_deg=180.0)
    dewarper = PerspectiveDewarper(fisheye, 320, 240)
    with pytest.raises(ValueError, match=r"1936x1216 differs from the calibration 968x608"):
        dewarper.apply(np.zeros((1216, 1936, 3), np.uint8))
    out = dewarper.apply(np.full((608, 968, 3), 200, np.uint8))
    assert out.shape == (240, 320, 3) and out.dtype == np.uint8
    assert (out[100:140, 140:180] == 200).all()


def test_dewarp_map_matches_opencv_omnidir_perspective_map():
    fisheye = _half_size(default_rig().fisheye, distortion=(-0.2, 0.15, 4e-4, -3e-4))
    target = virtual_pinhole(400, 300, 180.0)
    remap = Remap(fisheye, target)
    theirs_x, theirs_y = cv2.omnidir.initUndistortRectifyMap(
        fisheye.K, fisheye.D, np.array([fisheye.xi]), np.eye(3), target.K, (400, 300), cv2.CV_32FC1,
        cv2.omnidir.RECTIFY_PERSPECTIVE)
    # Decode the fixed-point map: integer part in map1, 5-bit x and y fractions in map2.
    frac = remap.map2.astype(np.int32)
    ours_x = remap.map1[..., 0] + (frac & 31) / 32.0
    ours_y = remap.map1[..., 1] + (frac >> 5) / 32.0
    assert np.abs(ours_x - theirs_x).max() < 1 / 32 and np.abs(ours_y - theirs_y).max() < 1 / 32
