"""Rig: reference values, parameter and file round trips, bad input, Kalibr import, CameraInfo export."""
import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from bifocal_reid_ros.cli import rig_tool
from bifocal_reid_ros.rig.camera_info import camera_info_fields, read_camera_info, write_camera_info
from bifocal_reid_ros.rig.camera_model import CameraModel
from bifocal_reid_ros.rig.kalibr import load_kalibr, rig_from_kalibr
from bifocal_reid_ros.rig.rig import (RIG_PARAMETER_DEFAULTS, Mounting, Rig, RigError, default_rig, load_rig,
                                      rig_from_parameters, rig_to_parameters, save_rig)

REPO = Path(__file__).resolve().parents[1]
ROT_Z90 = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])


def _same_camera(a: CameraModel, b: CameraModel):
    assert a == b  # dataclass equality over every field


def _same_rig(a: Rig, b: Rig):
    _same_camera(a.fisheye, b.fisheye)
    _same_camera(a.rectilinear, b.rectilinear)
    np.testing.assert_allclose(a.rotation, b.rotation, atol=1e-12)
    np.testing.assert_allclose(a.translation, b.translation, atol=1e-12)
    assert a.mounting == b.mounting


def test_default_rig_matches_the_reference_hardware():
    rig = default_rig()
    assert rig.rectilinear.fx == pytest.approx(5e-3 / 5.86e-6)
    assert rig.baseline_m == pytest.approx(0.21)
    assert rig.camera("fisheye").model == "mei" and rig.camera("rectilinear").model == "pinhole"
    # Ideal equidistant 2.5 mm lens: radius = f * alpha with f = 2.5 mm / 5.86 um.
    alpha = np.radians(np.linspace(0.0, 90.0, 91))
    rays = np.stack([np.sin(alpha), np.zeros_like(alpha), np.cos(alpha)], axis=-1)
    radius = rig.fisheye.project(rays)[:, 0] - rig.fisheye.cx
    assert np.max(np.abs(radius - 2.5e-3 / 5.86e-6 * alpha)) < 0.05
    with pytest.raises(ValueError, match="camera.*'left'"):
        rig.camera("left")


def test_checked_in_rig_file_is_the_reference_rig():
    _same_rig(load_rig(REPO / "config" / "rig.yaml"), default_rig())
    assert "d = [k1, k2, p1, p2, xi]" in (REPO / "config" / "rig.yaml").read_text()


def _custom_rig():
    fish = CameraModel("mei", 1280, 960, 710.0, 712.0, 641.0, 479.0, (-0.2, 0.05, 1e-3, 2e-4), 1.2, "fe")
    rect = CameraModel("pinhole", 1920, 1080, 1000.0, 1001.0, 960.0, 540.0, (-0.1, 0.02, 0.0, 0.0), 0.0, "ri")
    return Rig(fish, rect, ROT_Z90, np.array([0.2, 0.01, -0.003]), Mounting(4.5, 30.0))


def test_parameters_round_trip_and_quaternion_convention():
    rig = _custom_rig()
    params = rig_to_parameters(rig)
    # 90 deg about z as [x, y, z, w].
    np.testing.assert_allclose(params["rig.fisheye_in_rectilinear.rotation"],
                               [0.0, 0.0, math.sqrt(0.5), math.sqrt(0.5)], atol=1e-12)
    assert params["rig.rectilinear.width"] == 1920 and params["rig.fisheye.frame_id"] == "fe"
    _same_rig(rig_from_parameters(params), rig)
    _same_rig(rig_from_parameters(RIG_PARAMETER_DEFAULTS), default_rig())


def test_non_rig_parameters_are_ignored():
    params = dict(RIG_PARAMETER_DEFAULTS, use_sim_time=True, queue_size=5)
    _same_rig(rig_from_parameters(params), default_rig())


def test_file_round_trip(tmp_path):
    rig = _custom_rig()
    save_rig(rig, tmp_path / "rig.yaml")
    doc = yaml.safe_load((tmp_path / "rig.yaml").read_text())
    assert doc["/**"]["ros__parameters"]["rig"]["fisheye"]["xi"] == 1.2
    _same_rig(load_rig(tmp_path / "rig.yaml"), rig)


def test_load_accepts_any_node_name_and_dotted_keys(tmp_path):
    flat = {k[len("rig."):]: v for k, v in rig_to_parameters(_custom_rig()).items()}
    path = tmp_path / "rig.yaml"
    path.write_text(yaml.safe_dump({"camera_node": {"ros__parameters": {"rig": flat}}}))
    _same_rig(load_rig(path), _custom_rig())


def _write_with(tmp_path, key, value=None, delete=False):
    params = rig_to_parameters(default_rig())
    if delete:
        del params[key]
    else:
        params[key] = value
    path = tmp_path / "bad_rig.yaml"
    path.write_text(yaml.safe_dump({"/**": {"ros__parameters": params}}))
    return path


@pytest.mark.parametrize("key, value", [
    ("rig.fisheye.fx", "abc"),
    ("rig.fisheye.width", 1936.5),
    ("rig.rectilinear.distortion", [0.0, 0.0, 0.0]),
    ("rig.fisheye_in_rectilinear.rotation", [0.0, 0.0, 0.0, 2.0]),
    ("rig.fisheye_in_rectilinear.translation", [0.21, 0.0]),
    ("rig.fisheye.xi", float("nan")),
    ("rig.rectilinear.xi", 0.5),
    ("rig.fisheye.model", "kb4"),
    ("rig.mounting.pitch_deg", 120.0),
    ("rig.fisheye.fxx", 1.0),
])
def test_bad_values_name_file_and_key(tmp_path, key, value):
    path = _write_with(tmp_path, key, value)
    with pytest.raises(RigError) as info:
        load_rig(path)
    msg = str(info.value)
    assert str(path) in msg and key in msg


def test_missing_key_is_named(tmp_path):
    path = _write_with(tmp_path, "rig.rectilinear.cy", delete=True)
    with pytest.raises(RigError, match="rig.rectilinear.cy: missing"):
        load_rig(path)


def test_unreadable_files(tmp_path):
    with pytest.raises(RigError, match="cannot read"):
        load_rig(tmp_path / "absent.yaml")
    (tmp_path / "empty.yaml").write_text("{}\n")
    with pytest.raises(RigError, match="no node with ros__parameters.rig"):
        load_rig(tmp_path / "empty.yaml")


CAMCHAIN = """
cam0:
  camera_model: omni
  intrinsics: [1.1, 760.0, 762.0, 640.0, 480.0]
  distortion_model: radtan
  distortion_coeffs: [-0.3, 0.1, 0.001, -0.002]
  resolution: [1280, 960]
  rostopic: /fisheye/image_raw
cam1:
  camera_model: pinhole
  intrinsics: [850.0, 851.0, 968.0, 608.0]
  distortion_model: radtan
  distortion_coeffs: [-0.05, 0.01, 0.0, 0.0]
  resolution: [1936, 1216]
  T_cn_cnm1:
  - [0.0, -1.0, 0.0, 0.2]
  - [1.0, 0.0, 0.0, 0.01]
  - [0.0, 0.0, 1.0, 0.0]
  - [0.0, 0.0, 0.0, 1.0]
"""


def test_kalibr_import_fisheye_is_cam0(tmp_path):
    path = tmp_path / "camchain.yaml"
    path.write_text(CAMCHAIN)
    rig = load_kalibr(path, mounting=Mounting(4.0, 30.0))
    f, r = rig.fisheye, rig.rectilinear
    assert (f.model, f.xi, f.fx, f.fy, f.cx, f.cy, f.width, f.height) == \
        ("mei", 1.1, 760.0, 762.0, 640.0, 480.0, 1280, 960)
    assert f.distortion == (-0.3, 0.1, 0.001, -0.002)
    assert (r.model, r.fx, r.fy, r.cx, r.cy, r.width, r.height) == ("pinhole", 850.0, 851.0, 968.0, 608.0, 1936, 1216)
    # cam1 = rectilinear, so T_cn_cnm1 maps fisheye points to rectilinear ones directly.
    np.testing.assert_allclose(rig.rotation, ROT_Z90, atol=1e-12)
    np.testing.assert_allclose(rig.translation, [0.2, 0.01, 0.0], atol=1e-12)
    assert rig.mounting == Mounting(4.0, 30.0)


def test_kalibr_import_fisheye_is_cam1_inverts_the_transform():
    doc = yaml.safe_load(CAMCHAIN)
    doc["cam0"], doc["cam1"] = doc["cam1"], doc["cam0"]
    doc["cam1"]["T_cn_cnm1"] = doc["cam0"].pop("T_cn_cnm1")
    rig = rig_from_kalibr(doc)
    assert rig.fisheye.model == "mei" and rig.rectilinear.model == "pinhole"
    # X_fish = Rz90 X_rect + [0.2, 0.01, 0]  =>  X_rect = Rz90^T X_fish - Rz90^T [0.2, 0.01, 0].
    np.testing.assert_allclose(rig.rotation, ROT_Z90.T, atol=1e-12)
    np.testing.assert_allclose(rig.translation, [-0.01, 0.2, 0.0], atol=1e-12)


def test_kalibr_choice_of_fisheye_and_errors():
    doc = yaml.safe_load(CAMCHAIN)
    doc["cam0"] = dict(doc["cam1"], camera_model="pinhole")
    del doc["cam0"]["T_cn_cnm1"]
    with pytest.raises(RigError, match="fisheye: cannot tell"):
        rig_from_kalibr(doc)
    assert rig_from_kalibr(doc, fisheye="cam0").fisheye.model == "pinhole"
    doc["cam0"]["camera_model"] = "ds"
    with pytest.raises(RigError, match="cam0.camera_model.*'ds'"):
        rig_from_kalibr(doc, fisheye="cam0")
    doc = yaml.safe_load(CAMCHAIN)
    doc["cam1"]["T_cn_cnm1"][0][0] = 0.5
    with pytest.raises(RigError, match="cam1.T_cn_cnm1"):
        rig_from_kalibr(doc)


def test_camera_info_fields_and_yaml(tmp_path):
    rig = _custom_rig()
    fish = camera_info_fields(rig.fisheye)
    assert fish["distortion_model"] == "mei"
    assert fish["d"] == [-0.2, 0.05, 1e-3, 2e-4, 1.2]
    rect = camera_info_fields(rig.rectilinear)
    assert rect["distortion_model"] == "plumb_bob" and rect["d"] == [-0.1, 0.02, 0.0, 0.0, 0.0]
    assert rect["k"] == [1000.0, 0.0, 960.0, 0.0, 1001.0, 540.0, 0.0, 0.0, 1.0]
    assert rect["p"] == [1000.0, 0.0, 960.0, 0.0, 0.0, 1001.0, 540.0, 0.0, 0.0, 0.0, 1.0, 0.0]
    assert rect["r"] == [1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0]
    write_camera_info(rig.fisheye, tmp_path / "fisheye.yaml", "fisheye")
    doc = yaml.safe_load((tmp_path / "fisheye.yaml").read_text())
    assert doc["image_width"] == 1280 and doc["image_height"] == 960 and doc["camera_name"] == "fisheye"
    assert doc["camera_matrix"] == {"rows": 3, "cols": 3, "data": [710.0, 0.0, 641.0, 0.0, 712.0, 479.0, 0.0, 0.0, 1.0]}
    assert doc["distortion_coefficients"]["cols"] == 5 and doc["projection_matrix"]["cols"] == 4
    assert doc["rectification_matrix"]["data"] == [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
    _same_camera(read_camera_info(tmp_path / "fisheye.yaml", frame_id="fe"), rig.fisheye)


def test_cli_import_show_export_validate(tmp_path, capsys):
    (tmp_path / "camchain.yaml").write_text(CAMCHAIN)
    rig_path = tmp_path / "rig.yaml"
    assert rig_tool.main(["import-kalibr", str(tmp_path / "camchain.yaml"), "-o", str(rig_path),
                          "--height-m", "4.5", "--pitch-deg", "30"]) == 0
    assert load_rig(rig_path).mounting == Mounting(4.5, 30.0)
    assert rig_tool.main(["show", str(rig_path)]) == 0
    out = capsys.readouterr().out
    assert "baseline: 0.2002 m" in out and "fisheye: mei 1280x960" in out
    assert rig_tool.main(["export-camera-info", str(rig_path), "-o", str(tmp_path / "info")]) == 0
    assert sorted(p.name for p in (tmp_path / "info").iterdir()) == ["fisheye.yaml", "rectilinear.yaml"]
    bad = _write_with(tmp_path, "rig.fisheye.fy", -3.0)
    capsys.readouterr()
    assert rig_tool.main(["validate", str(bad)]) == 1
    err = capsys.readouterr().err
    assert err.startswith("error: ") and "rig.fisheye.fy" in err and err.count("\n") == 1
