"""Person detectors and checks of external detections.

Person detectors: OpenCV's HOG + linear SVM people detector, and boxes from elsewhere (another
detector, the simulator's ground truth) checked as detections.

A detection is ``Detection(box, score)`` with ``box = (x, y, w, h)`` in pixels of the image
that was given (float, top-left corner and size) and ``score`` in 0..1.

HOG runs on a resized copy of the image (``resize``): its 64x128 window finds people of
roughly 100 px and more at the scale of the resized image, so a factor below 1 trades the
smallest detectable person for speed (DESIGN section 3: gallery height is 128 px anyway).
Raw window hits are not grouped by OpenCV; greedy non-maximum suppression on their SVM
margins keeps one box per person and gives each box a score.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Iterable, Sequence

import cv2
import numpy as np

from ..rectify.boxes import rectified_boxes
from ..rig.camera_model import CameraModel

BACKENDS = ("stereo", "appearance", "hog", "onnx", "external")


@dataclass(frozen=True)
class Detection:
    """One detected person: box (x, y, w, h) [px] and score in 0..1."""

    box: tuple          # (x, y, w, h) [px]
    score: float        # 0..1


def boxes_xyxy(boxes: Sequence[Sequence[float]]) -> np.ndarray:
    """(x, y, w, h) rows -> (x0, y0, x1, y1) rows, float64 (N, 4)."""
    b = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    return np.concatenate([b[:, :2], b[:, :2] + b[:, 2:]], axis=1)


def iou_matrix(a: Sequence[Sequence[float]], b: Sequence[Sequence[float]]) -> np.ndarray:
    """Intersection over union of every (x, y, w, h) box of ``a`` with every box of ``b``."""
    xa, xb = boxes_xyxy(a)[:, None, :], boxes_xyxy(b)[None, :, :]
    w = np.clip(np.minimum(xa[..., 2], xb[..., 2]) - np.maximum(xa[..., 0], xb[..., 0]), 0, None)
    h = np.clip(np.minimum(xa[..., 3], xb[..., 3]) - np.maximum(xa[..., 1], xb[..., 1]), 0, None)
    inter = w * h
    area_a = (xa[..., 2] - xa[..., 0]) * (xa[..., 3] - xa[..., 1])
    area_b = (xb[..., 2] - xb[..., 0]) * (xb[..., 3] - xb[..., 1])
    union = area_a + area_b - inter
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(union > 0, inter / union, 0.0)


def non_max_suppression(boxes: Sequence[Sequence[float]], scores: Sequence[float],
                        iou_threshold: float, inside_fraction: float = 0.8) -> list[int]:
    """Suppress overlapping and nested boxes; return the indices of the kept ones.

    Indices of the kept boxes, best score first. A box is dropped when a kept,
    higher-scoring box overlaps it by more than ``iou_threshold`` IoU or when one of the two
    lies inside the other (their intersection covers more than ``inside_fraction`` of the
    smaller): HOG also fires on the upper body of a person it found whole, or on a whole
    person around a body part it scored higher, and nested boxes have a low IoU.
    """
    order = list(np.argsort(-np.asarray(scores, dtype=np.float64), kind="stable"))
    if not order:
        return []
    b = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
    iou = iou_matrix(b, b)
    area = b[:, 2] * b[:, 3]
    union = area[:, None] + area[None, :]
    inter = iou * union / (1.0 + iou)  # from IoU = I / (A + B - I)
    kept: list[int] = []
    for i in order:
        if all(iou[i, k] <= iou_threshold and inter[i, k] <= inside_fraction * min(area[i], area[k]) for k in kept):
            kept.append(int(i))
    return kept


def margin_score(margin: float) -> float:
    """SVM margin -> 0..1 (logistic): 0.5 at the decision boundary."""
    return 1.0 / (1.0 + math.exp(-margin))


@dataclass(frozen=True)
class HogSettings:
    """Settings of the plain HOG people detector; out-of-range values raise ValueError."""

    resize: float = 0.5          # image scale factor before detection
    win_stride: int = 8          # window step [px of the resized image], multiple of the 8 px cell
    scale: float = 1.05          # pyramid step between detection scales
    hit_threshold: float = 0.0   # minimum SVM margin of a window hit
    nms_iou: float = 0.4         # overlap above which the weaker of two boxes is dropped

    def __post_init__(self):
        if not 0.05 <= self.resize <= 4.0:
            raise ValueError(f"resize: must be within [0.05, 4], got {self.resize!r}")
        if self.win_stride < 8 or self.win_stride % 8:
            raise ValueError(f"win_stride: must be a positive multiple of 8, got {self.win_stride!r}")
        if not 1.0 < self.scale <= 2.0:
            raise ValueError(f"scale: must be within (1, 2], got {self.scale!r}")
        if not 0.0 <= self.nms_iou <= 1.0:
            raise ValueError(f"nms_iou: must be within [0, 1], got {self.nms_iou!r}")


class HogDetector:
    """OpenCV's default HOG people detector (Dalal-Triggs, 64x128 window)."""

    def __init__(self, settings: HogSettings = HogSettings()):
        self.settings = settings
        self._hog = cv2.HOGDescriptor()
        self._hog.setSVMDetector(cv2.HOGDescriptor.getDefaultPeopleDetector())

    def detect(self, image: np.ndarray) -> list[Detection]:
        """People in an 8-bit grey or RGB/BGR image (HOG uses gradient magnitudes only)."""
        if image.dtype != np.uint8 or image.ndim not in (2, 3) or (image.ndim == 3 and image.shape[2] not in (1, 3)):
            raise ValueError(f"image: expected uint8 (H, W) or (H, W, 3), got {image.dtype} {image.shape}")
        s = self.settings
        small = image if s.resize == 1.0 else cv2.resize(image, None, fx=s.resize, fy=s.resize,
                                                         interpolation=cv2.INTER_AREA)
        if small.shape[0] < 128 or small.shape[1] < 64:
            return []  # smaller than one detection window
        stride = (s.win_stride, s.win_stride)
        rects, weights = self._hog.detectMultiScale(small, hitThreshold=s.hit_threshold, winStride=stride,
                                                    padding=(8, 8), scale=s.scale, groupThreshold=0)
        if not len(rects):
            return []
        weights = np.ravel(weights)
        kept = non_max_suppression(rects, weights, s.nms_iou)
        return [Detection(tuple(float(v) / s.resize for v in rects[i]), margin_score(float(weights[i])))
                for i in kept]


def groundtruth_detections(boxes: Iterable[Sequence[float]], scores: Iterable[float] | None = None) -> list[Detection]:
    """Ground-truth boxes (e.g. from the simulator) as detections; score 1 unless given.

    The true labels are deliberately not passed on: tracks are formed by the tracker as for
    a real detector, so ground truth isolates the tracker from detection errors.
    """
    boxes = [tuple(float(v) for v in box) for box in boxes]
    scores = [1.0] * len(boxes) if scores is None else [float(s) for s in scores]
    return [Detection(box, score) for box, score in zip(boxes, scores, strict=True)]


def detections_in_view(detections: Iterable[Detection], source: CameraModel, target: CameraModel) -> list[Detection]:
    """Map the detections of ``source`` images into ``target`` images.

    Detections of ``source`` images as boxes of ``target`` images, a camera with the same
    optical frame (e.g. raw fisheye -> its dewarped pinhole view); boxes that leave nothing
    inside ``target`` are dropped.
    """
    projection = np.hstack([target.K, np.zeros((3, 1))])
    out = []
    for d in detections:
        x, y, w, h = d.box
        mapped = rectified_boxes([(x, y, x + w, y + h)], source, np.eye(3), projection, target.width, target.height)
        out += [Detection((x0, y0, x1 - x0, y1 - y0), d.score) for x0, y0, x1, y1 in mapped]
    return out


def external_detections(boxes_scores: Iterable, width: int, height: int) -> tuple[list[Detection], list[str]]:
    """Check boxes from another detector against their image.

    Boxes ``(x, y, w, h)`` with scores from another detector, checked against the image they
    refer to (``width`` x ``height``): (kept detections, reasons for the others). A box must have
    a size, overlap the image and carry a score in 0..1.
    """
    kept, reasons = [], []
    for (x, y, w, h), score in boxes_scores:
        what = f"box ({x}, {y}, {w}, {h})"
        if w <= 0 or h <= 0:
            reasons.append(f"{what} is empty")
        elif x >= width or y >= height or x + w <= 0 or y + h <= 0:
            reasons.append(f"{what} is outside the {width}x{height} image")
        elif not 0.0 <= score <= 1.0:  # also NaN
            reasons.append(f"{what}: score {score} is not in 0..1")
        else:
            kept.append(((x, y, w, h), score))
    return groundtruth_detections([b for b, _ in kept], [s for _, s in kept]), reasons
