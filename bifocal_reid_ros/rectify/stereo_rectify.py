"""Rectify the bifocal pair (rectilinear = left, fisheye = right) to two row-aligned pinholes."""
from __future__ import annotations

import numpy as np

from ..rig.camera_info import camera_info_fields
from ..rig.rig import Rig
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


def native_focal_px(rig: Rig) -> float:
    """Default focal length of the rectified pair: the coarser camera's central focal length.

    A finer pair only interpolates the coarser image (the fisheye, by half on the reference
    rig) while each halving of the pixel size costs 4x the remap and SGM work.
    """
    return min(rig.rectilinear.central_fx, rig.fisheye.central_fx)


def default_rectified_size(rig: Rig, focal_px: float) -> tuple[int, int]:
    """(width, height) of a pair at ``focal_px`` with the rectilinear field of view."""
    scale = focal_px / rig.rectilinear.central_fx
    return round(rig.rectilinear.width * scale), round(rig.rectilinear.height * scale)


class StereoRectifier:
    """Maps for the overlap pair; both outputs share size, focal length and principal point.

    Defaults: focal length :func:`native_focal_px`, size the rectilinear image scaled by that
    focal length over the rectilinear's (the rectilinear field of view).

    In rectified coordinates the right (fisheye) centre is at x = +baseline, so a point at
    depth Z has disparity ``d = x_left - x_right = f * baseline / Z``.
    """

    def __init__(self, rig: Rig, width: int | None = None, height: int | None = None,
                 focal_px: float | None = None):
        left, right = rig.rectilinear, rig.fisheye
        if rig.translation[0] <= 0:
            raise ValueError("rig.fisheye_in_rectilinear.translation: the fisheye must lie to the right "
                             f"(+x) of the rectilinear camera, got {rig.translation.tolist()}")
        focal = native_focal_px(rig) if focal_px is None else focal_px
        default_width, default_height = default_rectified_size(rig, focal)
        width = default_width if width is None else width
        height = default_height if height is None else height
        rect = rectifying_rotation(rig.rotation, rig.translation)
        self.rotation_left = rect
        self.rotation_right = rect @ rig.rotation
        self.baseline_m = rig.baseline_m
        self.left_camera = virtual_pinhole(width, height, focal, left.frame_id)
        self.right_camera = virtual_pinhole(width, height, focal, right.frame_id)
        k = self.left_camera.K
        self.projection_left = np.hstack([k, np.zeros((3, 1))])
        self.projection_right = self.projection_left.copy()
        self.projection_right[0, 3] = -focal * self.baseline_m
        self._left = Remap(left, self.left_camera, self.rotation_left)
        self._right = Remap(right, self.right_camera, self.rotation_right)

    def camera_info(self, side: str) -> dict:
        """CameraInfo fields of the rectified ``left`` or ``right`` image (r and p as stereo_image_proc expects)."""
        if side not in ("left", "right"):
            raise ValueError(f"side: must be left or right, got {side!r}")
        fields = camera_info_fields(getattr(self, f"{side}_camera"))
        fields["r"] = getattr(self, f"rotation_{side}").ravel().tolist()
        fields["p"] = getattr(self, f"projection_{side}").ravel().tolist()
        return fields

    def apply_left(self, rectilinear_image: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """Rectified left image from the raw rectilinear image (into ``out`` if given)."""
        return self._left.apply(rectilinear_image, out)

    def apply_right(self, fisheye_image: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """Rectified right image from the raw fisheye image (into ``out`` if given)."""
        return self._right.apply(fisheye_image, out)

    def apply(self, rectilinear_image: np.ndarray, fisheye_image: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(left_rect, right_rect) from the raw rectilinear and fisheye images."""
        return self.apply_left(rectilinear_image), self.apply_right(fisheye_image)
