"""Crops of detection boxes, without ROS: the rules that clip, reject and thumbnail them.

A detection box is clipped to the image; a box that is empty, lies wholly outside or is lower
than the minimum height after clipping is rejected with a reason. The probe height is the
clipped box height, i.e. the pixels the descriptor was computed from before resampling to the
extractor's input size.
"""
from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from bifocal_reid_ros.reid.features import resample_crop


class CropError(ValueError):
    """A detection or image that cannot be described; the message says why."""


@dataclass(frozen=True)
class Crop:
    """A detection's pixels, clipped to the image."""

    track_id: int
    box: tuple[int, int, int, int]  # (x, y, w, h) clipped to the image
    pixels: np.ndarray  # view into the image

    @property
    def probe_height_px(self) -> int:
        """Return the clipped box height: the pixels the descriptor is computed from."""
        return self.box[3]


@dataclass(frozen=True)
class Rejection:
    """A detection that could not be cropped, with the reason."""

    track_id: int
    box: tuple[int, int, int, int]  # as detected
    reason: str


def crop_box(image: np.ndarray, box, min_height_px: int) -> tuple[int, int, int, int]:
    """``box`` = (x, y, w, h) clipped to ``image``, or CropError when nothing usable is left."""
    x, y, w, h = (int(v) for v in box)
    if w <= 0 or h <= 0:
        raise CropError(f"box {w}x{h} at ({x}, {y}) is empty")
    rows, cols = image.shape[:2]
    x0, y0, x1, y1 = max(x, 0), max(y, 0), min(x + w, cols), min(y + h, rows)
    if x1 <= x0 or y1 <= y0:
        raise CropError(f"box {w}x{h} at ({x}, {y}) is outside the {cols}x{rows} image")
    if y1 - y0 < min_height_px:
        raise CropError(f"crop height {y1 - y0} px is below min_crop_height_px {min_height_px}")
    return x0, y0, x1 - x0, y1 - y0


def crop_detections(image: np.ndarray, detections, min_height_px: int, tracks=None):
    """Crop ``detections`` [(track_id, box, score)] (only ``tracks`` unless None).

    Returns (list[Crop], list[Rejection]).
    """
    crops, rejected = [], []
    for track_id, box, _score in detections:
        if tracks is not None and track_id not in tracks:
            continue
        try:
            x, y, w, h = crop_box(image, box, min_height_px)
        except CropError as err:
            rejected.append(Rejection(int(track_id), tuple(box), f"track {track_id}: {err}"))
            continue
        crops.append(Crop(int(track_id), (x, y, w, h), image[y:y + h, x:x + w]))
    return crops, rejected


def thumbnail_png(crop: np.ndarray, size) -> bytes:
    """PNG of an RGB crop at the gallery resolution ``size`` = (height, width)."""
    ok, data = cv2.imencode(".png", cv2.cvtColor(resample_crop(crop, size), cv2.COLOR_RGB2BGR))
    if not ok:
        raise CropError("thumbnail could not be encoded")
    return data.tobytes()
