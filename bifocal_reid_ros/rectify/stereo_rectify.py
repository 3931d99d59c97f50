"""Rectify the bifocal pair (rectilinear = left, fisheye = right) to two row-aligned pinholes.

The stereo pose travels in the raw CameraInfos as in a calibrated ROS stereo pair
(camera_calibration, stereo_image_proc): R is rectified-from-raw, P the rectified projection,
the right P carries ``-fx * baseline``. :func:`raw_camera_info_fields` writes them from the
rig; :func:`pose_from_rectification` recovers the pose from them.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..rig.camera_info import camera_info_fields
from ..rig.camera_model import CameraModel
from ..rig.rig import CAMERAS, StereoCameras
from .dewarp import virtual_pinhole
from .remap import Remap


def rectifying_rotation(rotation: np.ndarray, translation: np.ndarray) -> np.ndarray:
    """Rectified-from-left rotation: x along the baseline, z the mean optical axis made orthogonal.

    ``rotation``/``translation`` give ``X_left = rotation @ X_right + translation``.
    """
    e1 = translation / np.linalg.norm(translation)
    mean_axis = np.array([0.0, 0.0, 1.0]) + rotation[:, 2]
    e2 = np.cross(mean_axis, e1)
    if np.linalg.norm(e2) < 1e-9:
        raise ValueError(f"translation: baseline {translation.tolist()} is along the optical axes; cannot rectify")
    e2 /= np.linalg.norm(e2)
    return np.vstack([e1, e2, np.cross(e1, e2)])


def native_focal_px(rig: StereoCameras) -> float:
    """Return the default focal length of the rectified pair: the coarser camera's central focal length.

    A finer pair only interpolates the coarser image (the fisheye, by half on the reference
    rig) while each halving of the pixel size costs 4x the remap and SGM work.
    """
    return min(rig.rectilinear.central_fx, rig.fisheye.central_fx)


def default_rectified_size(rig: StereoCameras, focal_px: float) -> tuple[int, int]:
    """(width, height) of a pair at ``focal_px`` with the rectilinear field of view."""
    scale = focal_px / rig.rectilinear.central_fx
    return round(rig.rectilinear.width * scale), round(rig.rectilinear.height * scale)


@dataclass(frozen=True)
class Rectification:
    """Rotations (rectified-from-raw), projections and virtual pinholes of a rectified pair."""

    rotation_left: np.ndarray
    rotation_right: np.ndarray
    projection_left: np.ndarray
    projection_right: np.ndarray
    left_camera: CameraModel
    right_camera: CameraModel
    baseline_m: float

    def camera_info(self, side: str) -> dict:
        """Return the rectified ``left`` or ``right`` image's CameraInfo fields (r, p as stereo_image_proc expects)."""
        if side not in ("left", "right"):
            raise ValueError(f"side: must be left or right, got {side!r}")
        fields = camera_info_fields(getattr(self, f"{side}_camera"))
        fields["r"] = getattr(self, f"rotation_{side}").ravel().tolist()
        fields["p"] = getattr(self, f"projection_{side}").ravel().tolist()
        return fields


def rectification(rig: StereoCameras, width: int | None = None, height: int | None = None,
                  focal_px: float | None = None) -> Rectification:
    """Return the rectified pair of ``rig`` (defaults as :class:`StereoRectifier`), without maps."""
    if rig.translation[0] <= 0:
        raise ValueError("rig.fisheye_in_rectilinear.translation: the fisheye must lie to the right "
                         f"(+x) of the rectilinear camera, got {rig.translation.tolist()}")
    focal = native_focal_px(rig) if focal_px is None else focal_px
    default_width, default_height = default_rectified_size(rig, focal)
    width = default_width if width is None else width
    height = default_height if height is None else height
    rect = rectifying_rotation(rig.rotation, rig.translation)
    left = virtual_pinhole(width, height, focal, rig.rectilinear.frame_id)
    right = virtual_pinhole(width, height, focal, rig.fisheye.frame_id)
    projection_left = np.hstack([left.K, np.zeros((3, 1))])
    projection_right = projection_left.copy()
    projection_right[0, 3] = -focal * rig.baseline_m
    return Rectification(rect, rect @ rig.rotation, projection_left, projection_right, left, right, rig.baseline_m)


def raw_camera_info_fields(rig: StereoCameras) -> dict:
    """Return the CameraInfo fields of both raw cameras, R and P of the default rectification carrying the pose."""
    rect = rectification(rig)
    out = {}
    for cam, side in zip(CAMERAS, ("right", "left")):
        fields = camera_info_fields(rig.camera(cam))
        fields["r"] = getattr(rect, f"rotation_{side}").ravel().tolist()
        fields["p"] = getattr(rect, f"projection_{side}").ravel().tolist()
        out[cam] = fields
    return out


def pose_from_rectification(r_left, p_left, r_right, p_right) -> tuple[np.ndarray, np.ndarray]:
    """Return the pose between the cameras of a stereo pair's CameraInfo R and P.

    (rotation, translation) with ``X_left = rotation @ X_right + translation`` from a stereo
    pair's CameraInfo R and P; ValueError (naming R or P) when they describe no stereo pair.
    """
    rots = []
    for name, r in (("left R", r_left), ("right R", r_right)):
        r = np.asarray(r, dtype=np.float64).reshape(3, 3)
        if not np.all(np.isfinite(r)) or not np.allclose(r @ r.T, np.eye(3), atol=1e-6) or np.linalg.det(r) < 0:
            raise ValueError(f"{name}: not a rotation matrix: {np.round(r, 6).tolist()}")
        rots.append(r)
    pl, pr = (np.asarray(p, dtype=np.float64).reshape(3, 4) for p in (p_left, p_right))
    if not (np.all(np.isfinite(pl)) and np.all(np.isfinite(pr)) and pl[0, 0] > 0 and pl[1, 1] > 0):
        raise ValueError(f"left P: fx and fy must be finite and > 0, got {np.round(pl, 6).tolist()}")
    if not np.allclose(pl[:, :3], pr[:, :3], rtol=1e-6, atol=1e-6):
        raise ValueError("right P: its 3x3 part differs from the left P's: not one rectified pair")
    # Rectified right centre at (B_x, B_y, 0): P_right[:, 3] - P_left[:, 3] = -(fx B_x, fy B_y, 0).
    offset = -np.array([(pr[0, 3] - pl[0, 3]) / pl[0, 0], (pr[1, 3] - pl[1, 3]) / pl[1, 1], 0.0])
    if np.linalg.norm(offset) < 1e-9:
        raise ValueError(f"right P: Tx = {pr[0, 3]} carries no baseline (a stereo pair's right P holds "
                         "-fx * baseline)")
    r_left, r_right = rots
    return r_left.T @ r_right, r_left.T @ offset


class StereoRectifier:
    """Maps for the overlap pair; both outputs share size, focal length and principal point.

    Defaults: focal length :func:`native_focal_px`, size the rectilinear image scaled by that
    focal length over the rectilinear's (the rectilinear field of view).

    In rectified coordinates the right (fisheye) centre is at x = +baseline, so a point at
    depth Z has disparity ``d = x_left - x_right = f * baseline / Z``.
    """

    def __init__(self, rig: StereoCameras, width: int | None = None, height: int | None = None,
                 focal_px: float | None = None):
        rect = rectification(rig, width, height, focal_px)
        self.rectification = rect
        self.rotation_left, self.rotation_right = rect.rotation_left, rect.rotation_right
        self.projection_left, self.projection_right = rect.projection_left, rect.projection_right
        self.left_camera, self.right_camera = rect.left_camera, rect.right_camera
        self.baseline_m = rect.baseline_m
        self._left = Remap(rig.rectilinear, self.left_camera, self.rotation_left)
        self._right = Remap(rig.fisheye, self.right_camera, self.rotation_right)

    def camera_info(self, side: str) -> dict:
        """Return the rectified ``left`` or ``right`` image's CameraInfo fields (r, p as stereo_image_proc expects)."""
        return self.rectification.camera_info(side)

    def apply_left(self, rectilinear_image: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """Rectified left image from the raw rectilinear image (into ``out`` if given)."""
        return self._left.apply(rectilinear_image, out)

    def apply_right(self, fisheye_image: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """Rectified right image from the raw fisheye image (into ``out`` if given)."""
        return self._right.apply(fisheye_image, out)

    def apply(self, rectilinear_image: np.ndarray, fisheye_image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(left_rect, right_rect) from the raw rectilinear and fisheye images."""
        return self.apply_left(rectilinear_image), self.apply_right(fisheye_image)
