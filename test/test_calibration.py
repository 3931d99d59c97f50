"""Rig calibration: real omnidir corner data, synthetic Mei/pinhole rigs, the bifocal_calibrate CLI."""
import dataclasses
from pathlib import Path

import cv2
import numpy as np
import pytest

from bifocal_reid_ros.cli import calibrate as cli
from bifocal_reid_ros.rig import calibration as C
from bifocal_reid_ros.rig.camera_model import CameraModel
from bifocal_reid_ros.rig.rig import Mounting, default_rig, load_rig, save_rig

DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "calib" / "omnidir"
needs_data = pytest.mark.skipif(not DATA.is_dir(), reason=f"shared omnidir corner data not found at {DATA}")

BOARD = C.board_points(9, 6, 0.04)
MEI = CameraModel("mei", 1280, 960, 700.0, 700.0, 640.0, 480.0, (-0.2, 0.05, 0.0, 0.0), 1.2)
PINHOLE = CameraModel("pinhole", 1000, 800, 600.0, 600.0, 500.0, 400.0, (-0.1, 0.02, 0.0, 0.0))


def board_poses(n, max_angle_deg, distance, seed):
    """Boards roughly facing the camera on a spiral of view directions up to max_angle_deg."""
    rng = np.random.default_rng(seed)
    centre = BOARD.mean(axis=0)
    poses = []
    for k in range(n):
        angle = np.radians(max_angle_deg) * np.sqrt((k + 0.5) / n)
        azimuth = 2 * np.pi * 0.618 * k
        d = np.array([np.sin(angle) * np.cos(azimuth), np.sin(angle) * np.sin(azimuth), np.cos(angle)])
        x = np.cross([0.0, 1.0, 0.0], d)
        x /= np.linalg.norm(x)
        facing = np.column_stack([x, np.cross(d, x), d])
        rot = facing @ cv2.Rodrigues(rng.uniform(-0.3, 0.3, 3))[0]
        poses.append((rot, d * rng.uniform(*distance) - rot @ centre))
    return poses


def project_views(camera, poses, noise, seed):
    rng = np.random.default_rng(seed)
    return [C.project(camera, BOARD, cv2.Rodrigues(r)[0], t) + rng.normal(0.0, noise, (len(BOARD), 2))
            for r, t in poses]


def subset(views, index):
    return C.BoardViews(tuple(views.names[i] for i in index), tuple(views.object_points[i] for i in index),
                        {c: tuple(p[i] for i in index) for c, p in views.image_points.items()}, views.image_size)


def write_corner_file(path, object_points, image_points, sizes):
    """FileStorage file in the layout of the cv2.omnidir sample data."""
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    for key, mats in {"objectPoints": object_points, **image_points}.items():
        fs.startWriteStruct(key, cv2.FileNode_SEQ)
        for m in mats:
            fs.write("", m.reshape(-1, 1, m.shape[-1]))
        fs.endWriteStruct()
    for key, (w, h) in sizes.items():
        fs.startWriteStruct(key, cv2.FileNode_SEQ)
        fs.write("", w)
        fs.write("", h)
        fs.endWriteStruct()
    fs.release()


@needs_data
def test_real_single_camera_corners_converge():
    views = C.views_from_corner_file(DATA / "omni_calib_data.xml")
    assert len(views.names) == 15 and views.image_size == {"fisheye": (1280, 960)}
    cal = C.calibrate_camera(views, "fisheye", "mei")
    cam = cal.camera
    assert cal.rms < 1.0 and np.all(cal.view_rms < 2.0)
    assert 0.0 < cam.xi < 3.0
    assert 200.0 < cam.fx < 2000.0 and 0.9 < cam.fy / cam.fx < 1.1
    assert abs(cam.cx - 640) < 0.1 * 1280 and abs(cam.cy - 480) < 0.1 * 960


@needs_data
def test_real_stereo_pose_matches_opencv_omnidir_stereo_calibrate():
    views = subset(C.views_from_corner_file(DATA / "omni_stereocalib_data.xml", object_scale=0.001),
                   range(0, 39, 3))
    cams = {c: C.calibrate_camera(views, c, "mei").camera for c in C.CAMERAS}
    stereo = C.calibrate_stereo(views, cams["fisheye"], cams["rectilinear"])
    assert stereo.rms < 1.0

    obj = [o.reshape(1, -1, 3) for o in views.object_points]
    img = {c: [p.reshape(1, -1, 2) for p in views.image_points[c]] for c in C.CAMERAS}
    criteria = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 200, 1e-8)
    ref = cv2.omnidir.stereoCalibrate(obj, img["fisheye"], img["rectilinear"], (704, 576), (704, 576),
                                      None, None, None, None, None, None, cv2.omnidir.CALIB_FIX_SKEW, criteria)
    ref_rot, ref_t = cv2.Rodrigues(ref[10])[0], ref[11].ravel()
    assert np.linalg.norm(stereo.translation) == pytest.approx(np.linalg.norm(ref_t), rel=0.03)
    cos = stereo.translation @ ref_t / np.linalg.norm(stereo.translation) / np.linalg.norm(ref_t)
    assert np.degrees(np.arccos(min(cos, 1.0))) < 3.0
    residual = cv2.Rodrigues(stereo.rotation @ ref_rot.T)[0]
    assert np.degrees(np.linalg.norm(residual)) < 1.0


def test_synthetic_mei_camera_is_recovered():
    poses = board_poses(12, 80, (0.4, 0.7), seed=0)
    img = project_views(MEI, poses, 0.1, seed=1)
    views = C.BoardViews(tuple(f"v{i}" for i in range(12)), (BOARD,) * 12, {"fisheye": tuple(img)},
                         {"fisheye": (1280, 960)})
    cal = C.calibrate_camera(views, "fisheye", "mei")
    cam = cal.camera
    assert cal.rms == pytest.approx(0.1 * np.sqrt(2), rel=0.25)  # 0.1 px per axis
    assert cam.fx == pytest.approx(700, rel=0.03) and cam.fy == pytest.approx(700, rel=0.03)
    assert cam.xi == pytest.approx(1.2, rel=0.05)
    assert cam.central_fx == pytest.approx(700 / 2.2, rel=0.01)
    assert cam.cx == pytest.approx(640, abs=2) and cam.cy == pytest.approx(480, abs=2)


# X_rectilinear = R X_fisheye + t: the fisheye sits 21 cm right of the rectilinear camera.
STEREO_R = cv2.Rodrigues(np.array([0.02, -0.05, 0.01]))[0]
STEREO_T = np.array([0.21, 0.01, -0.005])


def stereo_views():
    poses = board_poses(12, 25, (1.0, 1.6), seed=3)
    fish = project_views(MEI, poses, 0.1, seed=4)
    rect = project_views(PINHOLE, [(STEREO_R @ r, STEREO_R @ tb + STEREO_T) for r, tb in poses], 0.1, seed=5)
    assert all(np.all((p > 0) & (p < [1000, 800])) for p in rect)  # every board inside the pinhole image
    return fish, rect


def test_stereo_pose_with_known_intrinsics():
    fish, rect = stereo_views()
    views = C.BoardViews(tuple(f"v{i}" for i in range(12)), (BOARD,) * 12,
                         {"fisheye": tuple(fish), "rectilinear": tuple(rect)},
                         {"fisheye": (1280, 960), "rectilinear": (1000, 800)})
    stereo = C.calibrate_stereo(views, MEI, PINHOLE)
    np.testing.assert_allclose(stereo.translation, STEREO_T, atol=0.001)
    assert np.degrees(np.linalg.norm(cv2.Rodrigues(stereo.rotation @ STEREO_R.T)[0])) < 0.05
    assert stereo.rms == pytest.approx(0.1 * np.sqrt(2), rel=0.25)
    assert list(stereo.views) == list(range(12))


def test_cli_recovers_synthetic_stereo_pose_and_keeps_base_rig(tmp_path, capsys):
    fish, rect = stereo_views()
    corners = tmp_path / "corners.xml"
    write_corner_file(corners, [BOARD] * 12, {"imagePoints1": fish, "imagePoints2": rect},
                      {"imageSize1": (1280, 960), "imageSize2": (1000, 800)})
    base = tmp_path / "base.yaml"
    save_rig(dataclasses.replace(default_rig(), mounting=Mounting(4.5, 30.0)), base)
    out = tmp_path / "rig.yaml"

    assert cli.main(["--corners", str(corners), "--base-rig", str(base), "-o", str(out)]) == 0
    report = capsys.readouterr().out
    assert "stereo: 12 views" in report and "| view11 |" in report

    rig = load_rig(out)
    assert rig.mounting == Mounting(4.5, 30.0)
    assert rig.fisheye.model == "mei" and rig.rectilinear.model == "pinhole"
    assert rig.rectilinear.fx == pytest.approx(600, rel=0.01)
    # Boards within 25 deg pin the fisheye intrinsics loosely (xi, k1 and fx trade off; central
    # focal length ~1 %), which scales and tilts the board poses it sees: allow 1 cm and 0.5 deg.
    # test_stereo_pose_with_known_intrinsics checks the pose estimation itself tightly.
    np.testing.assert_allclose(rig.translation, STEREO_T, atol=0.01)
    assert np.degrees(np.linalg.norm(cv2.Rodrigues(rig.rotation @ STEREO_R.T)[0])) < 0.5


def render_board(cols, rows, square, offset, size):
    """Fronto-parallel chessboard: (cols+1) x (rows+1) squares of ``square`` px at ``offset``."""
    img = np.full((size[1], size[0]), 255, np.uint8)
    for j in range(rows + 1):
        for i in range(cols + 1):
            if (i + j) % 2 == 0:
                x, y = offset[0] + i * square, offset[1] + j * square
                img[y:y + square, x:x + square] = 0
    return img


def test_detect_chessboard_finds_rendered_corners():
    img = render_board(9, 6, 40, (120, 100), (640, 480))
    corners = C.detect_chessboard(img, (9, 6))
    # Pixel k covers [k - 0.5, k + 0.5]: the edge after square i lies at offset + (i + 1) * 40 - 0.5.
    gx, gy = np.meshgrid(120 + 40 * np.arange(1, 10) - 0.5, 100 + 40 * np.arange(1, 7) - 0.5)
    expected = np.stack([gx.ravel(), gy.ravel()], axis=1)
    assert corners.shape == (54, 2)
    nearest = np.min(np.linalg.norm(corners[:, None] - expected[None], axis=-1), axis=1)
    assert np.all(nearest < 0.1)
    assert C.detect_chessboard(np.full((480, 640), 128, np.uint8), (9, 6)) is None


def test_too_few_boards_exit_2(tmp_path, capsys):
    for k, name in enumerate(["a", "b", "c"]):
        board = render_board(9, 6, 40, (120 + 10 * k, 100), (640, 480)) if k < 2 else np.zeros((480, 640), np.uint8)
        for cam in C.CAMERAS:
            cv2.imwrite(str(tmp_path / f"{cam}_{name}.png"), board)
    code = cli.main(["--images", str(tmp_path), "--pattern", "9x6", "--square-size", "0.03"])
    err = capsys.readouterr().err
    assert code == 2
    assert err.startswith("error:") and "only 2 usable chessboard view(s)" in err and "need at least 5" in err


def test_image_folder_pairs_by_suffix(tmp_path):
    for name in ["fisheye_001.png", "fisheye_002.png", "rectilinear_002.png", "rectilinear_001.png",
                 "rectilinear_003.png"]:
        (tmp_path / name).write_bytes(b"")
    names, fish, rect = C.pair_image_folder(tmp_path)
    assert names == ["001", "002"]
    assert [p.name for p in fish] == ["fisheye_001.png", "fisheye_002.png"]
    assert [p.name for p in rect] == ["rectilinear_001.png", "rectilinear_002.png"]


@pytest.mark.parametrize("argv, needle", [
    ([], "no input"),
    (["--images", "."], "--pattern"),
    (["--images", ".", "--pattern", "9by6", "--square-size", "0.03"], "COLSxROWS"),
    (["--corners", "missing.xml"], "missing.xml"),
    (["--corners", "x.xml", "--min-views", "0"], "--min-views"),
])
def test_bad_options_exit_2(argv, needle, capsys):
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("error:") and needle in err and err.count("\n") == 1


def test_cli_calibrates_one_camera_from_rendered_images(tmp_path, capsys):
    # Board texture at 10 px per cm, warped into an undistorted pinhole view per pose.
    pinhole = CameraModel("pinhole", 800, 600, 700.0, 700.0, 400.0, 300.0)
    px_per_m, margin = 1000.0, 40
    texture = render_board(9, 6, 40, (margin, margin), (10 * 40 + 2 * margin, 7 * 40 + 2 * margin))
    # texture pixel -> board metres; the first inner corner (board origin) is one square in.
    to_board = np.array([[1 / px_per_m, 0, -(margin + 39.5) / px_per_m],
                         [0, 1 / px_per_m, -(margin + 39.5) / px_per_m], [0, 0, 1]])
    for k, (rot, t) in enumerate(board_poses(8, 20, (1.0, 1.3), seed=6)):
        homography = pinhole.K @ np.column_stack([rot[:, 0], rot[:, 1], t]) @ to_board
        view = cv2.warpPerspective(texture, homography, (800, 600), flags=cv2.INTER_AREA, borderValue=255)
        cv2.imwrite(str(tmp_path / f"rectilinear_{k:02d}.png"), view)
    out = tmp_path / "rig.yaml"
    argv = ["--images", str(tmp_path), "--camera", "rectilinear", "--pattern", "9x6", "--square-size", "0.04",
            "-o", str(out)]
    assert cli.main(argv) == 0
    report = capsys.readouterr().out
    # View 06 runs off the top edge (its corners project to y = -3 ... 156): not detected.
    assert "rectilinear (pinhole, 800x600): 7/8 views" in report and "| rectilinear_06 | - |" in report
    rig = load_rig(out)
    cam = rig.rectilinear
    assert cam.fx == pytest.approx(700, rel=0.01) and cam.fy == pytest.approx(700, rel=0.01)
    assert cam.cx == pytest.approx(400, abs=3) and cam.cy == pytest.approx(300, abs=3)
    assert rig.fisheye == default_rig().fisheye  # the other camera comes from the base rig
