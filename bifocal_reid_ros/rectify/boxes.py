"""Image boxes of a raw camera mapped into its rectified image (e.g. detections -> rectified left).

The rectified camera is described as in a rectified CameraInfo: ``rotation`` (R) is
rectified-from-raw (a raw-frame ray r is ``R @ r`` in the rectified frame, as in
``Remap``'s target-from-source rotation) and ``projection`` (P, 3x4) images rectified rays.
Lens distortion bends straight box edges, so each box is mapped through points sampled along
its edges and replaced by their bounding box.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np

from ..rig.camera_model import CameraModel


def _edge_points(box: Sequence[float], samples: int) -> np.ndarray:
    x0, y0, x1, y1 = box
    t = np.linspace(0.0, 1.0, samples)
    xs, ys = x0 + t * (x1 - x0), y0 + t * (y1 - y0)
    return np.concatenate([np.stack([xs, np.full_like(xs, y0)], -1), np.stack([xs, np.full_like(xs, y1)], -1),
                           np.stack([np.full_like(ys, x0), ys], -1), np.stack([np.full_like(ys, x1), ys], -1)])


def rectified_boxes(boxes: Sequence[Sequence[float]], source: CameraModel, rotation, projection,
                    width: int, height: int, samples: int = 9) -> list[tuple[float, float, float, float]]:
    """Map boxes of ``source`` images into the rectified image.

    Boxes ``(x0, y0, x1, y1)`` of ``source`` images as boxes of the rectified image
    (``width`` x ``height``), clipped to it; boxes that leave nothing inside it are dropped.
    """
    rot = np.asarray(rotation, dtype=np.float64).reshape(3, 3)
    k = np.asarray(projection, dtype=np.float64).reshape(3, 4)[:, :3]
    out = []
    for box in boxes:
        if len(box) != 4:
            raise ValueError(f"boxes: expected (x0, y0, x1, y1), got {box!r}")
        rays = source.unproject(_edge_points(box, samples)) @ rot.T @ k.T
        rays = rays[np.isfinite(rays).all(axis=1) & (rays[:, 2] > 0)]
        if not len(rays):
            continue
        pixels = rays[:, :2] / rays[:, 2:]
        # Round-off of an exact mapping (e.g. 149.99999999999997) must not widen the box by a pixel.
        nearest = np.round(pixels)
        pixels = np.where(np.abs(pixels - nearest) < 1e-6, nearest, pixels)
        x0, y0 = np.maximum(pixels.min(axis=0), 0.0)
        x1, y1 = np.minimum(pixels.max(axis=0), [width, height])
        if x1 > x0 and y1 > y0:
            out.append((float(x0), float(y0), float(x1), float(y1)))
    return out
