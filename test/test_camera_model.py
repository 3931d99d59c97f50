"""CameraModel: agreement with OpenCV, inversion, validity, derived figures, validation."""
import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from bifocal_reid_ros.rig.camera_model import CameraModel, focal_px, working_distance_m

OMNI_DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "calib" / "omnidir" / "omni_calib_data.xml"
MEI = CameraModel("mei", 1280, 960, 700.0, 705.0, 640.5, 480.2, (-0.25, 0.08, 1e-3, -2e-3), 1.3)
PINHOLE = CameraModel("pinhole", 1936, 1216, 853.0, 851.0, 970.0, 600.0, (-0.05, 0.01, 5e-4, -3e-4))


def _points_in_front(n, seed=0):
    rng = np.random.default_rng(seed)
    pts = rng.uniform(-1.0, 1.0, size=(n, 3))
    pts[:, 2] = rng.uniform(0.3, 2.0, size=n)
    return pts


def test_mei_projection_matches_opencv_omnidir():
    pts = _points_in_front(500)
    ours = MEI.project(pts)
    theirs, _ = cv2.omnidir.projectPoints(pts.reshape(1, -1, 3), np.zeros(3), np.zeros(3), MEI.K, MEI.xi, MEI.D)
    np.testing.assert_allclose(ours, theirs.reshape(-1, 2), atol=1e-6)


def test_pinhole_projection_matches_opencv():
    pts = _points_in_front(500, seed=1)
    ours = PINHOLE.project(pts)
    dist5 = np.array(list(PINHOLE.distortion) + [0.0])
    theirs, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), PINHOLE.K, dist5)
    np.testing.assert_allclose(ours, theirs.reshape(-1, 2), atol=1e-6)


@pytest.mark.parametrize("camera", [MEI, PINHOLE])
def test_unproject_inverts_project_over_image(camera):
    u, v = np.meshgrid(np.linspace(0, camera.width - 1, 60), np.linspace(0, camera.height - 1, 40))
    pix = np.stack([u, v], axis=-1)
    rays = camera.unproject(pix)
    assert rays.shape == (40, 60, 3)
    valid = ~np.isnan(rays[..., 0])
    # Every pixel within 450 px of the centre is inside the model's domain.
    assert valid[np.hypot(u - camera.cx, v - camera.cy) < 450].all()
    np.testing.assert_allclose(np.linalg.norm(rays[valid], axis=-1), 1.0, atol=1e-12)
    back = camera.project(rays[valid])
    assert np.max(np.abs(back - pix[valid])) < 1e-3


def test_unproject_matches_opencv_omnidir_undistort():
    pix = np.array([[100.0, 80.0], [640.5, 480.2], [1100.0, 900.0], [300.0, 700.0]])
    undist = cv2.omnidir.undistortPoints(pix.reshape(1, -1, 2), MEI.K, MEI.D, np.array([MEI.xi]), np.eye(3))
    # OpenCV returns the ray's projection onto the z = 1 plane.
    rays = MEI.unproject(pix)
    np.testing.assert_allclose(rays[:, :2] / rays[:, 2:], undist.reshape(-1, 2), atol=1e-6)


def test_points_the_model_cannot_image_are_nan():
    behind = np.array([[0.1, 0.0, -1.0], [0.0, 0.0, 0.0]])
    assert np.isnan(PINHOLE.project(behind)).all()
    mei = CameraModel("mei", 100, 100, 50.0, 50.0, 50.0, 50.0, xi=2.0)  # images z/|X| > -1/xi = -0.5
    ok = np.array([[math.sqrt(1 - 0.4 ** 2), 0.0, -0.4]])
    too_far = np.array([[math.sqrt(1 - 0.6 ** 2), 0.0, -0.6]])
    assert np.isfinite(mei.project(ok)).all()
    assert np.isnan(mei.project(too_far)).all()
    # Beyond the rim (normalised radius > 1/sqrt(xi^2 - 1)) there is no ray.
    assert np.isnan(mei.unproject(np.array([[50.0 + 50.0 * 0.6, 50.0]]))).all()
    assert np.isfinite(mei.unproject(np.array([[50.0 + 50.0 * 0.55, 50.0]]))).all()


def test_pinhole_field_of_view_and_working_distance_by_hand():
    cam = CameraModel("pinhole", 1936, 1216, 853.0, 853.0, 967.5, 607.5)
    h, v = cam.field_of_view_deg()
    assert h == pytest.approx(2 * math.degrees(math.atan(968 / 853.0)), abs=0.01)
    assert v == pytest.approx(2 * math.degrees(math.atan(608 / 853.0)), abs=0.01)
    assert cam.working_distance_m() == pytest.approx(853.0 * 1.75 / 128, rel=1e-12)
    assert working_distance_m(focal_px(5.0, 5.86), 128, 1.75) == pytest.approx(5e-3 * 1.75 / (128 * 5.86e-6))


def test_mei_central_focal_length():
    cam = CameraModel("mei", 200, 200, 300.0, 300.0, 100.0, 100.0, xi=1.0)
    eps = 1e-4  # local slope of pixels per radian at the centre
    assert (cam.project(np.array([[eps, 0.0, 1.0]]))[0, 0] - 100.0) / eps == pytest.approx(150.0, rel=1e-6)
    assert cam.central_fx == cam.central_fy == 150.0


def test_matrices():
    np.testing.assert_array_equal(MEI.K, [[700.0, 0, 640.5], [0, 705.0, 480.2], [0, 0, 1]])
    assert MEI.D.shape == (1, 4) and MEI.D.dtype == np.float64


@pytest.mark.parametrize("field, value", [
    ("model", "kannala"), ("width", 0), ("height", -5), ("width", 10.5), ("fx", 0.0), ("fy", -1.0),
    ("cx", float("nan")), ("xi", -0.1), ("distortion", (0.0, 0.0, 0.0)), ("distortion", (0, 0, float("inf"), 0)),
])
def test_validation_names_the_field(field, value):
    args = dict(model="mei", width=100, height=80, fx=50.0, fy=50.0, cx=50.0, cy=40.0, xi=1.0)
    args[field] = value
    with pytest.raises(ValueError, match=rf"^{field}:") as info:
        CameraModel(**args)
    assert repr(value) in str(info.value) or "inf" in str(info.value)


def test_pinhole_rejects_xi():
    with pytest.raises(ValueError, match="xi.*pinhole"):
        CameraModel("pinhole", 100, 80, 50.0, 50.0, 50.0, 40.0, xi=0.5)


def test_real_omnidir_calibration_reprojects_like_opencv():
    """Real chessboard corners (OpenCV contrib data): our model reproduces cv2.omnidir.calibrate's RMS."""
    if not OMNI_DATA.exists():
        pytest.skip(f"real calibration data not present ({OMNI_DATA}); see ../shared/data/README.md")
    fs = cv2.FileStorage(str(OMNI_DATA), cv2.FILE_STORAGE_READ)
    obj_node, img_node = fs.getNode("objectPoints"), fs.getNode("imagePoints")
    obj = [obj_node.at(i).mat().reshape(-1, 1, 3).astype(np.float64) for i in range(obj_node.size())]
    img = [img_node.at(i).mat().reshape(-1, 1, 2).astype(np.float64) for i in range(img_node.size())]
    criteria = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 200, 1e-8)
    rms, K, xi, D, rvecs, tvecs, used = cv2.omnidir.calibrate(
        obj, img, (1280, 960), None, None, None, cv2.omnidir.CALIB_FIX_SKEW, criteria)
    cam = CameraModel("mei", 1280, 960, K[0, 0], K[1, 1], K[0, 2], K[1, 2], tuple(D.ravel()), float(xi.ravel()[0]))
    errors, detected = [], []
    for view, i in enumerate(used.ravel()):
        R, _ = cv2.Rodrigues(rvecs[view])
        errors.append(cam.project(obj[i].reshape(-1, 3) @ R.T + tvecs[view].reshape(1, 3)) - img[i].reshape(-1, 2))
        detected.append(img[i].reshape(-1, 2))
    err = np.concatenate(errors)
    assert np.sqrt((err ** 2).sum(axis=1).mean()) == pytest.approx(rms, abs=1e-6)
    assert rms < 1.0
    detected = np.concatenate(detected)
    assert np.abs(cam.project(cam.unproject(detected)) - detected).max() < 1e-3
