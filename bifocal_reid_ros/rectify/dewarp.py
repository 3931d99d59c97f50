"""Perspective (virtual pinhole) view of a fisheye camera for the near path."""
from __future__ import annotations

import math

import numpy as np

from ..rig.camera_model import CameraModel
from .remap import Remap


# The near-path view dewarp_node renders by default (dewarp.width, dewarp.height, dewarp.hfov_deg).
DEFAULT_SIZE = (1280, 960)
DEFAULT_HFOV_DEG = 120.0


def virtual_pinhole(width: int, height: int, focal_px: float, frame_id: str = "") -> CameraModel:
    """Distortion-free pinhole with the principal point at the image centre."""
    if not focal_px > 0:
        raise ValueError(f"focal_px: must be > 0, got {focal_px!r}")
    return CameraModel("pinhole", width, height, focal_px, focal_px, (width - 1) / 2.0, (height - 1) / 2.0,
                       frame_id=frame_id)


def dewarped_camera(camera: CameraModel, width: int, height: int, focal_px: float | None = None,
                    hfov_deg: float | None = None) -> CameraModel:
    """Return the virtual pinhole camera of the dewarped view.

    The virtual pinhole of the dewarped view: focal length ``focal_px``, or from the horizontal
    opening angle ``hfov_deg``, or by default the source's focal length at the image centre.
    """
    if focal_px is not None and hfov_deg is not None:
        raise ValueError(f"focal_px and hfov_deg are exclusive, got {focal_px!r} and {hfov_deg!r}")
    if hfov_deg is not None:
        if not 0.0 < hfov_deg < 180.0:
            raise ValueError(f"hfov_deg: must be within (0, 180), got {hfov_deg!r}")
        focal_px = (width / 2.0) / math.tan(math.radians(hfov_deg) / 2.0)
    elif focal_px is None:
        focal_px = camera.central_fx
    return virtual_pinhole(width, height, focal_px, camera.frame_id)


class PerspectiveDewarper:
    """Resample ``camera`` images to a ``width`` x ``height`` pinhole looking along the same axis.

    The target camera is :func:`dewarped_camera` (the default focal length keeps the
    central resolution).
    """

    def __init__(self, camera: CameraModel, width: int, height: int, focal_px: float | None = None,
                 hfov_deg: float | None = None):
        self.camera = dewarped_camera(camera, width, height, focal_px, hfov_deg)
        self._remap = Remap(camera, self.camera, np.eye(3))

    @property
    def source(self) -> CameraModel:
        """The calibrated camera whose images are dewarped."""
        return self._remap.source

    def apply(self, image: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """Dewarped image (into ``out`` if given); ValueError if ``image`` does not have the calibrated size."""
        return self._remap.apply(image, out)
