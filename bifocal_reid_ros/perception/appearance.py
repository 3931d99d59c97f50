"""Appearance people detector built on OpenCV's HOG.

Appearance people detector: OpenCV's HOG + linear SVM (Dalal-Triggs) used over a chosen
range of person heights, with up-sampling for small people, boxes calibrated to the
person's extent, and non-maximum suppression.

The 64x128 HOG window holds a person about ``WINDOW_PERSON_PX`` (96) pixels tall. A person
``H`` pixels tall is therefore searched on the image resized by ``96 / H``: the pyramid runs
from ``96 / min_height_px`` (up-sampling: people of 48 px are found on a 2x image) down to
``96 / max_height_px``, in steps of ``scale_step``. Each level is one ``HOGDescriptor.detect``
call, so the cost is the sum of the level areas: the smallest people dominate, and the
range (not the full pyramid OpenCV would run) is what keeps the detector fast.

The window's box is larger than the person (margins around the body). ``BOX_CALIBRATION``
maps a window to the box of the person's extent; it was measured on rendered people of
known boxes (``bifocal_detect_eval --calibrate``: median offsets and size ratios of the
true box relative to the matched window; 85 people in every 15th frame of the clutter,
security_4m and robot_walk scenarios with PKU-Reid textures). The simulator's true box bounds
the 0.5 m wide body cylinder, so the calibrated box is that wide.

``verify`` scores one candidate box (from stereo) at exactly the scale it implies: the
image around it is resized so the candidate is 96 px tall and a handful of windows around
its expected position are evaluated.

Limits (monocular): a person must be upright and mostly unoccluded (the HOG template is a
whole standing body), at least ``min_height_px`` tall; groups of people standing close
merge or are split at the window width; the linear SVM fires on some upright textured
clutter (signs, tree trunks) at margins comparable to real people.
"""
from __future__ import annotations

import math
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import cv2
import numpy as np

from .detection import Detection, iou_matrix, margin_score, non_max_suppression

WINDOW = (64, 128)          # HOG detection window (w, h) [px]
WINDOW_PERSON_PX = 96.0     # person height inside the window the default people SVM was trained on
# True person box relative to a HOG window (x offset, y offset as fractions of the window size,
# width and height as fractions): measured, see the module doc.
BOX_CALIBRATION = (0.287, 0.096, 0.443, 0.769)


def calibrate_box(window_box, calibration=BOX_CALIBRATION) -> tuple:
    """Return the box of the person inside a HOG window box (x, y, w, h)."""
    x, y, w, h = window_box
    ox, oy, sw, sh = calibration
    return (x + ox * w, y + oy * h, sw * w, sh * h)


def window_for(person_box, calibration=BOX_CALIBRATION) -> tuple:
    """Inverse of :func:`calibrate_box`: the window that holds a person box."""
    x, y, w, h = person_box
    ox, oy, sw, sh = calibration
    ww, wh = w / sw, h / sh
    return (x - ox * ww, y - oy * wh, ww, wh)


@dataclass(frozen=True)
class AppearanceSettings:
    """Settings of the appearance detector; out-of-range values raise ValueError."""

    min_height_px: float = 48.0     # smallest person searched [px of the input image]
    max_height_px: float = 600.0    # largest person searched [px]
    scale_step: float = 1.2         # ratio between successive pyramid levels
    win_stride: int = 8             # window step at each level [px of that level]
    hit_threshold: float = 0.3      # minimum SVM margin of a window hit
    nms_iou: float = 0.4            # IoU above which the weaker of two boxes is dropped

    def __post_init__(self):
        if not 16.0 <= self.min_height_px <= self.max_height_px:
            raise ValueError(f"min_height_px: must be >= 16 and <= max_height_px, got {self.min_height_px!r}"
                             f" and {self.max_height_px!r}")
        if not 1.01 <= self.scale_step <= 2.0:
            raise ValueError(f"scale_step: must be within [1.01, 2], got {self.scale_step!r}")
        if self.win_stride < 8 or self.win_stride % 8:
            raise ValueError(f"win_stride: must be a positive multiple of 8, got {self.win_stride!r}")
        if not 0.0 <= self.nms_iou <= 1.0:
            raise ValueError(f"nms_iou: must be within [0, 1], got {self.nms_iou!r}")

    def levels(self) -> list[float]:
        """Image scale factors, largest (smallest people) first."""
        top, bottom = WINDOW_PERSON_PX / self.min_height_px, WINDOW_PERSON_PX / self.max_height_px
        n = int(math.floor(math.log(top / bottom) / math.log(self.scale_step) + 1e-9)) + 1
        return [top / self.scale_step ** i for i in range(n)]


def _check_image(image: np.ndarray) -> np.ndarray:
    if not isinstance(image, np.ndarray) or image.dtype != np.uint8 or image.ndim not in (2, 3) \
            or (image.ndim == 3 and image.shape[2] not in (1, 3)):
        raise ValueError(f"image: expected uint8 (H, W) or (H, W, 3), got "
                         f"{getattr(image, 'dtype', type(image).__name__)} {getattr(image, 'shape', '')}")
    # Grey is enough (HOG takes the strongest channel's gradient) and a third of the work.
    return image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_RGB2GRAY) if image.shape[2] == 3 \
        else image[..., 0]


class AppearanceDetector:
    """Multi-scale HOG over a person-height range (see the module doc)."""

    def __init__(self, settings: AppearanceSettings = AppearanceSettings(), threads: int = 2):
        self.settings = settings
        self._hog = cv2.HOGDescriptor()
        self._hog.setSVMDetector(cv2.HOGDescriptor.getDefaultPeopleDetector())
        # One HOGDescriptor.detect runs on one core (OpenCV parallelises only its own pyramid);
        # the levels run in threads (OpenCV releases the GIL), the largest first.
        self._pool = ThreadPoolExecutor(max_workers=threads) if threads > 1 else None

    def _windows(self, grey: np.ndarray, factor: float, threshold: float):
        """Window boxes (x, y, w, h) in ``grey``'s pixels and margins, at one scale ``factor``."""
        h, w = grey.shape
        size = (max(1, round(w * factor)), max(1, round(h * factor)))
        if size[0] < WINDOW[0] or size[1] < WINDOW[1]:
            return np.zeros((0, 4)), np.zeros(0)
        level = cv2.resize(grey, size, interpolation=cv2.INTER_LINEAR if factor > 1 else cv2.INTER_AREA)
        stride = self.settings.win_stride
        points, margins = self._hog.detect(level, hitThreshold=threshold, winStride=(stride, stride),
                                           padding=(0, 0))
        if not len(points):
            return np.zeros((0, 4)), np.zeros(0)
        points = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        sx, sy = size[0] / w, size[1] / h
        boxes = np.column_stack([points[:, 0] / sx, points[:, 1] / sy,
                                 np.full(len(points), WINDOW[0] / sx), np.full(len(points), WINDOW[1] / sy)])
        return boxes, np.ravel(margins).astype(np.float64)

    def detect(self, image: np.ndarray, roi=None, heights=None) -> list[Detection]:
        """People in an 8-bit grey or RGB image, boxes calibrated to the person's extent.

        ``roi`` (x, y, w, h): search only there (boxes stay in image pixels); ``heights``
        (min, max) [px]: a narrower person-height range than the settings'.
        """
        grey = _check_image(image)
        ox = oy = 0
        if roi is not None:
            x0, y0 = max(0, int(math.floor(roi[0]))), max(0, int(math.floor(roi[1])))
            x1 = min(grey.shape[1], int(math.ceil(roi[0] + roi[2])))
            y1 = min(grey.shape[0], int(math.ceil(roi[1] + roi[3])))
            if x1 <= x0 or y1 <= y0:
                return []
            grey, ox, oy = grey[y0:y1, x0:x1], x0, y0
        s = self.settings
        lo, hi = (s.min_height_px, s.max_height_px) if heights is None else heights
        factors = [f for f in s.levels() if lo / s.scale_step <= WINDOW_PERSON_PX / f <= hi * s.scale_step]
        run = (lambda f: self._windows(grey, f, s.hit_threshold))
        found = list(self._pool.map(run, factors)) if self._pool is not None else [run(f) for f in factors]
        return self._finish([b for b, _ in found], [m for _, m in found], ox, oy)

    def _finish(self, boxes, margins, ox, oy) -> list[Detection]:
        if not boxes:
            return []
        boxes, margins = np.concatenate(boxes), np.concatenate(margins)
        if not len(boxes):
            return []
        person = np.array([calibrate_box(b) for b in boxes])
        person[:, 0] += ox
        person[:, 1] += oy
        kept = non_max_suppression(person, margins, self.settings.nms_iou)
        return [Detection(tuple(float(v) for v in person[i]), margin_score(float(margins[i]))) for i in kept]

    def verify(self, image: np.ndarray, person_box, min_iou: float = 0.5) -> Detection | None:
        """Verify a candidate person box with HOG at the scale it implies.

        The best HOG window at the scale ``person_box`` implies (its height is the person's),
        calibrated, overlapping the candidate by ``min_iou``; None when no window fits. The
        score is the logistic of the SVM margin (no hit threshold: the caller decides).
        """
        grey = _check_image(image)
        wx, wy, ww, wh = window_for(person_box)
        factor = WINDOW[1] / wh
        # The image around the window, one window size of context each side, at the implied scale.
        x0, y0 = max(0, int(math.floor(wx - 0.5 * ww))), max(0, int(math.floor(wy - 0.25 * wh)))
        x1 = min(grey.shape[1], int(math.ceil(wx + 1.5 * ww)))
        y1 = min(grey.shape[0], int(math.ceil(wy + 1.25 * wh)))
        if x1 - x0 < 2 or y1 - y0 < 2:
            return None
        crop = grey[y0:y1, x0:x1]
        best = None
        for f in (factor / 1.1, factor, factor * 1.1):
            b, m = self._windows_padded(crop, f)
            if not len(b):
                continue
            person = np.array([calibrate_box(bb) for bb in b])
            person[:, :2] += (x0, y0)
            iou = iou_matrix(person, [person_box])[:, 0]
            ok = iou >= min_iou
            if ok.any():
                i = int(np.argmax(np.where(ok, m, -np.inf)))
                if best is None or m[i] > best[1]:
                    best = (tuple(float(v) for v in person[i]), float(m[i]))
        return None if best is None else Detection(best[0], margin_score(best[1]))

    def _windows_padded(self, crop: np.ndarray, factor: float):
        """Return every HOG window of a crop padded at its borders.

        As :meth:`_windows` with every margin returned (threshold far below any margin) on a
        crop padded by replication so that a window at its border still fits.
        """
        pad = 16
        padded = cv2.copyMakeBorder(crop, pad, pad, pad, pad, cv2.BORDER_REPLICATE)
        b, m = self._windows(padded, factor, -10.0)
        if len(b):
            b[:, :2] -= pad
        return b, m
