"""Resample an image of one camera model into a (rotated) view of another via cv2.remap."""
from __future__ import annotations

import cv2
import numpy as np

from ..rig.camera_model import CameraModel

# Target pixels whose ray the source cannot image point here and are filled with black.
_OUTSIDE = -1000.0


class Remap:
    """Fixed-point cv2.remap maps from ``source`` images to ``target`` images, built once.

    ``rotation`` is target-from-source: a ray r in the source frame is ``rotation @ r`` in
    the target frame (both cameras share the optical centre).
    """

    def __init__(self, source: CameraModel, target: CameraModel, rotation=None):
        self.source = source
        self.target = target
        rot = np.eye(3) if rotation is None else np.asarray(rotation, dtype=np.float64)
        u, v = np.meshgrid(np.arange(target.width, dtype=np.float64),
                           np.arange(target.height, dtype=np.float64))
        rays = target.unproject(np.stack([u, v], axis=-1))
        # Row-vector form of rot.T @ r for every target ray.
        pixels = source.project(rays @ rot)
        pixels[np.isnan(pixels).any(axis=-1)] = _OUTSIDE
        mapx = pixels[..., 0].astype(np.float32)
        mapy = pixels[..., 1].astype(np.float32)
        self.map1, self.map2 = cv2.convertMaps(mapx, mapy, cv2.CV_16SC2)

    def apply(self, image: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """Resample one source image (any channel count) to the target camera, into ``out`` if given."""
        h, w = image.shape[:2]
        if (w, h) != (self.source.width, self.source.height):
            raise ValueError(f"image: size {w}x{h} differs from the calibration "
                             f"{self.source.width}x{self.source.height} ({self.source.frame_id or self.source.model})")
        return cv2.remap(image, self.map1, self.map2, cv2.INTER_LINEAR, dst=out, borderMode=cv2.BORDER_CONSTANT)
