"""Chessboard calibration of the bifocal rig: Mei fisheye, pinhole (or Mei) rectilinear, stereo pose.

Intrinsics: the fisheye with ``cv2.omnidir.calibrate`` (Mei unified model); a pinhole with
``cv2.calibrateCamera`` (k1, k2, p1, p2; k3 fixed at 0). OpenCV's pinhole radtan polynomial is
exactly omnidir's with xi = 0, and calibrateCamera's closed-form initialisation is far more
robust for a narrow lens than omnidir's, whose initialisation assumes a wide field of view.
Stereo pose: both cameras' corners are undistorted to normalised image coordinates with the
calibrated intrinsics, then ``cv2.stereoCalibrate`` (identity K, no distortion, intrinsics
fixed) estimates X_rectilinear = R X_fisheye + t. Reported errors are in raw pixels, from
the OpenCV projection of each model (cv2.omnidir for Mei, which takes 4 coefficients only;
cv2.projectPoints for a pinhole with 4, 5 or 8; cv2.fisheye for equidistant).
"""
from __future__ import annotations

import glob
import re
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from .camera_model import CameraModel

CAMERAS = ("fisheye", "rectilinear")
_CRITERIA = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 200, 1e-10)
_SUBPIX_CRITERIA = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 50, 1e-4)


class InsufficientViewsError(ValueError):
    """Fewer usable chessboard views than required."""

    def __init__(self, found: int, needed: int, what: str):
        super().__init__(f"only {found} usable chessboard view(s) {what}, need at least {needed} (--min-views)")
        self.found = found
        self.needed = needed


@dataclass(frozen=True)
class BoardViews:
    """Board corners over several views; ``image_points[camera][i]`` is None where not found."""

    names: tuple
    object_points: tuple  # (N, 3) float64 per view [m]
    image_points: dict  # camera -> tuple of (N, 2) float64 or None
    image_size: dict  # camera -> (width, height)

    def found(self, *cameras: str) -> list[int]:
        """Return the indices of the views whose board was found in all given cameras."""
        return [i for i in range(len(self.names))
                if all(self.image_points[c][i] is not None for c in cameras)]


@dataclass(frozen=True)
class CameraCalibration:
    """Intrinsics of one camera with its reprojection errors [px] and board poses."""

    camera: CameraModel
    rms: float
    views: np.ndarray  # indices into BoardViews of the views used
    view_rms: np.ndarray
    rvecs: tuple
    tvecs: tuple


@dataclass(frozen=True)
class StereoCalibration:
    """Pose ``X_rectilinear = rotation @ X_fisheye + translation`` and its errors [px]."""

    rotation: np.ndarray
    translation: np.ndarray
    rms: float
    views: np.ndarray
    view_rms: np.ndarray  # per view, over the corners of both cameras


def board_points(cols: int, rows: int, square_size: float) -> np.ndarray:
    """Inner-corner coordinates (cols*rows, 3) [m] in findChessboardCorners order (row-major)."""
    if cols < 2 or rows < 2:
        raise ValueError(f"pattern: need at least 2x2 inner corners, got {cols}x{rows}")
    if not square_size > 0:
        raise ValueError(f"square_size: must be > 0, got {square_size!r}")
    grid = np.mgrid[0:cols, 0:rows].T.reshape(-1, 2)
    return np.hstack([grid * float(square_size), np.zeros((grid.shape[0], 1))])


def parse_pattern(text: str) -> tuple[int, int]:
    """Parse 'COLSxROWS' into (cols, rows)."""
    match = re.fullmatch(r"\s*(\d+)\s*[xX]\s*(\d+)\s*", text)
    if not match:
        raise ValueError(f"pattern: expected COLSxROWS inner corners such as 9x6, got {text!r}")
    return int(match.group(1)), int(match.group(2))


def detect_chessboard(gray: np.ndarray, pattern: tuple[int, int]) -> np.ndarray | None:
    """Sub-pixel inner corners (N, 2) of a chessboard in a grayscale image, or None."""
    flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
    ok, corners = cv2.findChessboardCorners(gray, pattern, flags=flags)
    if not ok:
        return None
    corners = cv2.cornerSubPix(gray, corners, (5, 5), (-1, -1), _SUBPIX_CRITERIA)
    return corners.reshape(-1, 2).astype(np.float64)


def pair_image_folder(directory) -> tuple[list[str], list[Path], list[Path]]:
    """``fisheye_<s>.png`` / ``rectilinear_<s>.png`` pairs matched by the suffix <s>."""
    directory = Path(directory)
    if not directory.is_dir():
        raise ValueError(f"images: not a directory: {directory}")
    sides = {cam: {p.name[len(cam) + 1:]: p for p in directory.glob(f"{cam}_*.png")} for cam in CAMERAS}
    suffixes = sorted(set(sides["fisheye"]) & set(sides["rectilinear"]))
    return ([Path(s).stem for s in suffixes], [sides["fisheye"][s] for s in suffixes],
            [sides["rectilinear"][s] for s in suffixes])


def expand_glob(pattern: str) -> list[Path]:
    """Sorted files matching a glob pattern."""
    return [Path(p) for p in sorted(glob.glob(pattern))]


def views_from_images(paths: dict, pattern: tuple[int, int], square_size: float,
                      names=None) -> BoardViews:
    """Detect the board in the images of each camera (``paths[camera]`` lists view i's files)."""
    counts = {len(v) for v in paths.values()}
    if len(counts) != 1:
        raise ValueError(f"images: cameras have different numbers of images: "
                         f"{ {c: len(v) for c, v in paths.items()} }")
    n = counts.pop()
    obj = board_points(*pattern, square_size)
    image_points, image_size = {}, {}
    for cam, files in paths.items():
        found = []
        for path in files:
            gray = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
            if gray is None:
                raise ValueError(f"images: cannot read image {path}")
            size = (gray.shape[1], gray.shape[0])
            if image_size.setdefault(cam, size) != size:
                raise ValueError(f"images: {path} is {size[0]}x{size[1]}, other {cam} images are "
                                 f"{image_size[cam][0]}x{image_size[cam][1]}")
            found.append(detect_chessboard(gray, pattern))
        image_points[cam] = tuple(found)
    names = tuple(names) if names is not None else tuple(Path(p).stem for p in next(iter(paths.values())))
    return BoardViews(names, (obj,) * n, image_points, image_size)


def _read_mats(node, key: str, path) -> list[np.ndarray]:
    if not node.isSeq():
        raise ValueError(f"corners: {path}: {key} is not a sequence of matrices")
    return [node.at(i).mat().reshape(-1, node.at(i).mat().shape[-1]).astype(np.float64)
            for i in range(node.size())]


def _read_size(node, key: str, path) -> tuple[int, int]:
    if node.isSeq() and node.size() == 2:
        return int(node.at(0).real()), int(node.at(1).real())
    mat = node.mat()
    if mat is None or mat.size != 2:
        raise ValueError(f"corners: {path}: {key} must be [width, height]")
    return tuple(int(v) for v in mat.ravel())


def views_from_corner_file(path, object_scale: float = 1.0, single_camera: str = "fisheye") -> BoardViews:
    """Corners from an OpenCV FileStorage file (cv2.omnidir sample format).

    Stereo files hold ``imagePoints1`` (the fisheye) and ``imagePoints2`` (the rectilinear)
    with ``imageSize1/2``; single-camera files ``imagePoints`` and ``imageSize``, assigned to
    ``single_camera``. Object points are multiplied by ``object_scale`` to give metres.
    """
    if not object_scale > 0:
        raise ValueError(f"object_scale: must be > 0, got {object_scale!r}")
    if single_camera not in CAMERAS:
        raise ValueError(f"single_camera: must be one of {', '.join(CAMERAS)}, got {single_camera!r}")
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"corners: no such file: {path}")
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    try:
        root = fs.root()
        keys = set(root.keys())
        if {"imagePoints1", "imagePoints2"} <= keys:
            layout = {"fisheye": ("imagePoints1", "imageSize1"), "rectilinear": ("imagePoints2", "imageSize2")}
        elif "imagePoints" in keys:
            layout = {single_camera: ("imagePoints", "imageSize")}
        else:
            raise ValueError(f"corners: {path}: no imagePoints or imagePoints1/imagePoints2 (keys: {sorted(keys)})")
        for needed in ["objectPoints"] + [k for pair in layout.values() for k in pair]:
            if needed not in keys:
                raise ValueError(f"corners: {path}: missing key {needed}")
        obj = [o * object_scale for o in _read_mats(root.getNode("objectPoints"), "objectPoints", path)]
        image_points, image_size = {}, {}
        for cam, (pts_key, size_key) in layout.items():
            pts = _read_mats(root.getNode(pts_key), pts_key, path)
            if len(pts) != len(obj) or any(p.shape != (o.shape[0], 2) for p, o in zip(pts, obj)):
                raise ValueError(f"corners: {path}: {pts_key} does not match objectPoints view by view")
            image_points[cam] = tuple(pts)
            image_size[cam] = _read_size(root.getNode(size_key), size_key, path)
    finally:
        fs.release()
    return BoardViews(tuple(f"view{i:02d}" for i in range(len(obj))), tuple(obj), image_points, image_size)


def project(camera: CameraModel, object_points: np.ndarray, rvec, tvec) -> np.ndarray:
    """Board points (N, 3) -> pixels (N, 2) through the OpenCV projection of the camera's model."""
    obj = object_points.reshape(1, -1, 3).astype(np.float64)
    rvec, tvec = np.asarray(rvec, np.float64), np.asarray(tvec, np.float64)
    if camera.model == "mei":
        pixels, _ = cv2.omnidir.projectPoints(obj, rvec, tvec, camera.K, camera.xi, camera.D)
    elif camera.model == "equidistant":
        pixels, _ = cv2.fisheye.projectPoints(obj, rvec, tvec, camera.K, camera.D)
    else:
        pixels, _ = cv2.projectPoints(obj, rvec, tvec, camera.K, camera.D)
    return pixels.reshape(-1, 2)


def _rms(errors: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum(errors ** 2, axis=-1))))


def calibrate_camera(views: BoardViews, camera: str, model: str, min_views: int = 5,
                     frame_id: str = "") -> CameraCalibration:
    """Calibrate one camera of ``views`` as ``mei`` (cv2.omnidir) or ``pinhole`` (cv2.calibrateCamera)."""
    if camera not in views.image_points:
        raise ValueError(f"camera: no corners for {camera!r} (have {', '.join(views.image_points)})")
    index = views.found(camera)
    if len(index) < min_views:
        raise InsufficientViewsError(len(index), min_views, f"found for the {camera} camera")
    obj = [views.object_points[i] for i in index]
    img = [views.image_points[camera][i] for i in index]
    size = views.image_size[camera]
    if model == "mei":
        _, K, xi, D, rvecs, tvecs, used = cv2.omnidir.calibrate(
            [o.reshape(1, -1, 3) for o in obj], [p.reshape(1, -1, 2) for p in img], size, None, None, None,
            cv2.omnidir.CALIB_FIX_SKEW, _CRITERIA)
        used = np.asarray(used, dtype=int).ravel()  # omnidir drops views its initialisation rejects
        xi, dist = float(np.ravel(xi)[0]), tuple(np.ravel(D)[:4])
    elif model == "pinhole":
        _, K, D, rvecs, tvecs = cv2.calibrateCamera(
            [o.astype(np.float32) for o in obj], [p.astype(np.float32) for p in img], size, None, None,
            flags=cv2.CALIB_FIX_K3, criteria=_CRITERIA)
        used = np.arange(len(obj))
        xi, dist = 0.0, tuple(np.ravel(D)[:4])
    else:
        raise ValueError(f"model: must be 'mei' or 'pinhole', got {model!r}")
    if len(used) < min_views:
        raise InsufficientViewsError(len(used), min_views, f"usable for the {camera} camera")
    cam = CameraModel(model, size[0], size[1], float(K[0, 0]), float(K[1, 1]), float(K[0, 2]),
                      float(K[1, 2]), dist, xi, frame_id)
    errors = [project(cam, obj[u], r, t) - img[u] for u, r, t in zip(used, rvecs, tvecs)]
    return CameraCalibration(cam, _rms(np.concatenate(errors)), np.asarray(index)[used],
                             np.array([_rms(e) for e in errors]), tuple(rvecs), tuple(tvecs))


def normalised_points(camera: CameraModel, pixels: np.ndarray) -> np.ndarray:
    """Pixels (N, 2) -> undistorted normalised image coordinates (x/z, y/z)."""
    pts = pixels.reshape(1, -1, 2).astype(np.float64)
    if camera.model == "mei":
        out = cv2.omnidir.undistortPoints(pts, camera.K, camera.D, np.array([[camera.xi]]), np.eye(3))
    elif camera.model == "equidistant":
        out = cv2.fisheye.undistortPoints(pts, camera.K, camera.D, criteria=_CRITERIA)
    else:
        out = cv2.undistortPoints(pts, camera.K, camera.D, criteria=_CRITERIA)
    return out.reshape(-1, 2)


def calibrate_stereo(views: BoardViews, fisheye: CameraModel, rectilinear: CameraModel,
                     min_views: int = 5) -> StereoCalibration:
    """Pose of the fisheye in the rectilinear frame from views seen by both cameras."""
    index = views.found(*CAMERAS)
    if len(index) < min_views:
        raise InsufficientViewsError(len(index), min_views, "found in both cameras")
    obj = [views.object_points[i].astype(np.float32) for i in index]
    norm = {cam: [normalised_points(model, views.image_points[cam][i]).astype(np.float32) for i in index]
            for cam, model in zip(CAMERAS, (fisheye, rectilinear))}
    # The first camera passed is the source frame: X_2 = R X_1 + T, i.e. fisheye -> rectilinear.
    eye, zero = np.eye(3), np.zeros(5)
    result = cv2.stereoCalibrateExtended(obj, norm["fisheye"], norm["rectilinear"], eye, zero, eye, zero,
                                         views.image_size["rectilinear"], None, None,
                                         flags=cv2.CALIB_FIX_INTRINSIC, criteria=_CRITERIA)
    rotation, translation, rvecs, tvecs = result[5], result[6].ravel(), result[9], result[10]
    errors = []
    for k, i in enumerate(index):
        r_board = cv2.Rodrigues(rvecs[k])[0]
        e_f = project(fisheye, views.object_points[i], rvecs[k], tvecs[k]) - views.image_points["fisheye"][i]
        r_rect = cv2.Rodrigues(rotation @ r_board)[0]
        t_rect = rotation @ np.ravel(tvecs[k]) + translation
        e_r = project(rectilinear, views.object_points[i], r_rect, t_rect) - views.image_points["rectilinear"][i]
        errors.append(np.vstack([e_f, e_r]))
    return StereoCalibration(rotation, translation, _rms(np.concatenate(errors)), np.asarray(index),
                             np.array([_rms(e) for e in errors]))
