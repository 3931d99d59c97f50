"""Distortion models from CameraInfo: plumb_bob with k3, rational_polynomial, equidistant, mei;
the stereo pose in the raw CameraInfos' R and P.

Each model goes CameraInfo -> CameraModel -> projection and is checked against an
independent OpenCV call (cv2.projectPoints, cv2.fisheye.projectPoints, cv2.omnidir), and
back through unproject and the OpenCV undistortion.
"""
import cv2
import numpy as np
import pytest
import yaml
from scipy.spatial.transform import Rotation
from sensor_msgs.msg import CameraInfo

from bifocal_reid_ros.cli import rig_tool
from bifocal_reid_ros.rectify.stereo_rectify import pose_from_rectification
from bifocal_reid_ros.rig.calibration import normalised_points, project
from bifocal_reid_ros.rig.camera_model import CameraModel
from bifocal_reid_ros.rig.kalibr import rig_from_kalibr
from bifocal_reid_ros.rig.rig import Rig, RigError, default_rig, rig_from_parameters, rig_to_parameters, save_rig
from bifocal_reid_ros.ros_io.camera_info import CameraInfoError, camera_info_from_model, model_from_camera_info, \
    stereo_from_camera_infos

K = [800.0, 0.0, 640.5, 0.0, 805.0, 480.2, 0.0, 0.0, 1.0]
PLUMB_BOB_K3 = [-0.28, 0.09, 1e-3, -5e-4, -0.015]
RATIONAL = [0.45, -0.12, 8e-4, 3e-4, 0.02, 0.75, -0.05, 0.01]
EQUIDISTANT = [0.04, -0.012, 0.003, -0.0006]


def _info(model, d, width=1280, height=960):
    return CameraInfo(width=width, height=height, distortion_model=model, d=d, k=K)


def _points_in_front(n=400, seed=3, max_tan=0.75):
    rng = np.random.default_rng(seed)
    z = rng.uniform(0.5, 5.0, n)
    return np.stack([rng.uniform(-max_tan, max_tan, n) * z, rng.uniform(-max_tan, max_tan, n) * z, z], axis=-1)


def _opencv_pinhole(pts, d):
    pixels, _ = cv2.projectPoints(pts, np.zeros(3), np.zeros(3), np.reshape(K, (3, 3)), np.array(d))
    return pixels.reshape(-1, 2)


def _opencv_fisheye(pts, d):
    pixels, _ = cv2.fisheye.projectPoints(pts.reshape(1, -1, 3), np.zeros(3), np.zeros(3), np.reshape(K, (3, 3)),
                                          np.array(d))
    return pixels.reshape(-1, 2)


@pytest.mark.parametrize("model, d, opencv", [
    ("plumb_bob", PLUMB_BOB_K3, _opencv_pinhole),
    ("rational_polynomial", RATIONAL, _opencv_pinhole),
    ("equidistant", EQUIDISTANT, _opencv_fisheye),
])
def test_camera_info_model_projects_as_opencv(model, d, opencv):
    camera = model_from_camera_info(_info(model, d))
    pts = _points_in_front()
    np.testing.assert_allclose(camera.project(pts), opencv(pts, d), atol=1e-6)
    # unproject inverts it: the rays point at the original points
    rays = camera.unproject(opencv(pts, d))
    np.testing.assert_allclose(rays, pts / np.linalg.norm(pts, axis=-1, keepdims=True), atol=1e-9)
    # and the CameraInfo the model writes is the one it was read from
    back = camera_info_from_model(camera)
    assert back.distortion_model == model and list(back.d) == d and list(back.k) == K


def test_opencv_calls_per_model_in_calibration_agree_with_the_model():
    """calibration.project / normalised_points pick cv2.projectPoints, cv2.fisheye or cv2.omnidir."""
    pts = _points_in_front(100, max_tan=0.6)
    cameras = [model_from_camera_info(_info(m, d)) for m, d in
               (("plumb_bob", PLUMB_BOB_K3), ("rational_polynomial", RATIONAL), ("equidistant", EQUIDISTANT),
                ("mei", [-0.2, 0.05, 1e-3, 2e-4, 1.1]))]
    for camera in cameras:
        pixels = project(camera, pts, np.zeros(3), np.zeros(3))
        np.testing.assert_allclose(pixels, camera.project(pts), atol=1e-6, err_msg=camera.model)
        np.testing.assert_allclose(normalised_points(camera, pixels), pts[:, :2] / pts[:, 2:], atol=1e-6,
                                   err_msg=camera.model)


def test_equidistant_images_beyond_90_degrees():
    """A 180+ deg fisheye: rays behind the image plane still project, and come back."""
    camera = CameraModel("equidistant", 1280, 960, 300.0, 300.0, 640.0, 480.0, (0.01, -0.002, 0.0, 0.0))
    ray = np.array([np.sin(np.radians(95.0)), 0.0, np.cos(np.radians(95.0))])
    pixel = camera.project(ray)
    theta = np.radians(95.0)
    assert pixel[0] == pytest.approx(640.0 + 300.0 * theta * (1 + 0.01 * theta ** 2 - 0.002 * theta ** 4))
    np.testing.assert_allclose(camera.unproject(pixel), ray, atol=1e-9)


def test_plumb_bob_without_k3_stays_the_four_coefficient_radtan():
    camera = model_from_camera_info(_info("plumb_bob", [-0.1, 0.02, 0.0, 0.0, 0.0]))
    assert camera.distortion == (-0.1, 0.02, 0.0, 0.0)
    assert list(camera_info_from_model(camera).d) == [-0.1, 0.02, 0.0, 0.0, 0.0]


@pytest.mark.parametrize("model, d, match", [
    ("kannala_brandt", EQUIDISTANT, "'kannala_brandt' is not supported; supported are plumb_bob, "
                                    "rational_polynomial, equidistant, mei"),
    ("", [], "'' is not supported"),
    ("rational_polynomial", PLUMB_BOB_K3, "rational_polynomial needs"),
    ("equidistant", PLUMB_BOB_K3, "equidistant needs"),
    ("plumb_bob", RATIONAL, "plumb_bob needs"),
])
def test_other_models_and_wrong_lengths_are_refused_by_name(model, d, match):
    with pytest.raises(CameraInfoError, match=match):
        model_from_camera_info(_info(model, d))


def test_rig_parameters_take_five_and_eight_coefficients_and_equidistant():
    params = rig_to_parameters(default_rig())
    params["rig.rectilinear.distortion"] = RATIONAL
    params["rig.fisheye.model"], params["rig.fisheye.xi"] = "equidistant", 0.0
    params["rig.fisheye.distortion"] = EQUIDISTANT
    rig = rig_from_parameters(params)
    assert rig.rectilinear.distortion == tuple(RATIONAL) and rig.fisheye.model == "equidistant"
    params["rig.fisheye.distortion"] = PLUMB_BOB_K3
    with pytest.raises(RigError, match=r"rig.fisheye.distortion: the equidistant model takes \[k1, k2, k3, k4\]"):
        rig_from_parameters(params)
    params["rig.fisheye.distortion"] = [0.0] * 6
    with pytest.raises(RigError, match="rig.fisheye.distortion: expected a list of 4 or 5 or 8 numbers"):
        rig_from_parameters(params)


def test_exported_camera_info_files_carry_the_stereo_pose(tmp_path):
    """bifocal_rig export-camera-info writes R and P of the pair, from which the pose comes back."""
    base = default_rig()
    rotation = Rotation.from_euler("xyz", [2.0, -3.0, 1.5], degrees=True).as_matrix()
    rig = Rig(base.fisheye, base.rectilinear, rotation, np.array([0.21, 0.01, -0.005]), base.mounting)
    save_rig(rig, tmp_path / "rig.yaml")
    assert rig_tool.main(["export-camera-info", str(tmp_path / "rig.yaml"), "-o", str(tmp_path / "info")]) == 0
    docs = {cam: yaml.safe_load((tmp_path / "info" / f"{cam}.yaml").read_text()) for cam in ("fisheye", "rectilinear")}
    r_left, p_left = (docs["rectilinear"][k]["data"] for k in ("rectification_matrix", "projection_matrix"))
    r_right, p_right = (docs["fisheye"][k]["data"] for k in ("rectification_matrix", "projection_matrix"))
    rot, trans = pose_from_rectification(r_left, p_left, r_right, p_right)
    np.testing.assert_allclose(rot, rotation, atol=1e-9)
    np.testing.assert_allclose(trans, [0.21, 0.01, -0.005], atol=1e-9)


def test_pose_from_camera_infos_refuses_a_pair_without_baseline():
    rig = default_rig()
    # Two mono CameraInfos (R = I, P = [K | 0]) describe no stereo pair.
    with pytest.raises(CameraInfoError, match="right P: its 3x3 part differs from the left P's"):
        stereo_from_camera_infos(camera_info_from_model(rig.rectilinear), camera_info_from_model(rig.fisheye))
    left, right = camera_info_from_model(rig.rectilinear), camera_info_from_model(rig.fisheye)
    right.p = left.p
    with pytest.raises(CameraInfoError, match="right P: Tx = 0.0 carries no baseline"):
        stereo_from_camera_infos(left, right)


def test_kalibr_pinhole_equidistant_fisheye_imports_as_equidistant():
    doc = {
        "cam0": {"camera_model": "pinhole", "intrinsics": [430.0, 431.0, 968.0, 608.0],
                 "distortion_model": "equidistant", "distortion_coeffs": EQUIDISTANT, "resolution": [1936, 1216]},
        "cam1": {"camera_model": "pinhole", "intrinsics": [850.0, 851.0, 968.0, 608.0],
                 "distortion_model": "radtan", "distortion_coeffs": [-0.05, 0.01, 0.0, 0.0],
                 "resolution": [1936, 1216],
                 "T_cn_cnm1": [[1.0, 0, 0, 0.21], [0, 1.0, 0, 0], [0, 0, 1.0, 0], [0, 0, 0, 1.0]]},
    }
    rig = rig_from_kalibr(doc)  # the equidistant camera is the fisheye
    assert rig.fisheye.model == "equidistant" and rig.fisheye.distortion == tuple(EQUIDISTANT)
    assert camera_info_from_model(rig.fisheye).distortion_model == "equidistant"
    assert rig.rectilinear.model == "pinhole"
    doc["cam1"]["camera_model"] = "omni"
    doc["cam1"]["intrinsics"] = [1.0, 850.0, 851.0, 968.0, 608.0]
    doc["cam1"]["distortion_model"] = "equidistant"
    with pytest.raises(RigError, match="cam1.distortion_model: equidistant needs camera_model pinhole"):
        rig_from_kalibr(doc, fisheye="cam1")
