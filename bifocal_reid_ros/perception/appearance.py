"""Appearance people detector built on OpenCV's HOG.

Appearance people detector: OpenCV's HOG + linear SVM (Dalal-Triggs) used over a chosen
range of person heights, with up-sampling for small people, boxes calibrated to the
person's extent, and non-maximum suppression.

The 64x128 HOG window holds a person about ``WINDOW_PERSON_PX`` (96) pixels tall. A person
``H`` pixels tall is therefore searched on the image resized by ``96 / H``: the pyramid runs
from ``96 / min_height_px`` (up-sampling: people of 48 px are found on a 2x image) down to
``96 / max_height_px``, in steps of ``scale_step``. Each level is one ``HOGDescriptor.detect``
call, so the cost is the sum of the level areas: the smallest people dominate, and the
range (not the full pyramid OpenCV would run) is what keeps the detector fast. The level runs
of an image (and of several searches of it, :meth:`AppearanceDetector.search`) share the
threads, the costliest first, so that both cores stay busy (OpenCV releases the GIL).

The window's box is larger than the person (margins around the body). ``BOX_CALIBRATION``
maps a window to the box of the person's extent. Vertically it is the geometry the people SVM
was trained on (INRIA windows: the person's ``WINDOW_PERSON_PX`` rows centred in the 128, from
16 px below the window top): the box top is the crown, which heights are measured from. The
horizontal part was measured on rendered people of known boxes (``bifocal_detect_eval
--calibrate``: median offsets and width ratios of the true box relative to the matched window;
85 people in every 15th frame of the clutter, security_4m and robot_walk scenarios with
PKU-Reid textures), whose true box bounds the 0.5 m wide body cylinder, so the calibrated box
is that wide. The vertical part measured the same way (top at 0.096, height 0.769 of the
window) described the cylinder's flat top, not a head: on articulated people (sim/body.py) it
put the box top 7-8 cm above the crown at 5-10 m, where the true crown lies at 0.12 of the
window and the soles at 0.87-0.89 (robot rig, 1000 lx, 33 detections).

``verify`` scores one candidate box (from stereo) at exactly the scale it implies: the
image around it is resized so the candidate is 96 px tall and a handful of windows around
its expected position are evaluated.

On a video from one fixed camera the search is narrowed by the scene's perspective: people
stand on a ground plane, so a person's height in the image is close to a linear function of
the row of their feet (``Perspective``; slope and offset fitted to the detector's own
detections by ``SequenceDetector``, nothing given). Each level then runs only on the rows
where feet of its person heights can be, within ``tolerance``, and a box whose height does
not fit its foot row is dropped (before NMS, so that a part of a person cannot suppress the
whole). The small people (the up-sampled levels, most of the cost) are then searched only in
the image band near the horizon. The search is also spread over frames: each frame runs a
third of the levels (``phases``) on their bands, one of them on the whole frame instead (round
robin, so the fit keeps seeing people outside the bands), and re-finds every person of the
previous frame in a small region around them at their own height, so that a person is not
lost on the frames that skip their level.

Limits (monocular): a person must be upright and mostly unoccluded (the HOG template is a
whole standing body), at least ``min_height_px`` tall; groups of people standing close
merge or are split at the window width; the linear SVM fires on some upright textured
clutter (signs, tree trunks) at margins comparable to real people. With the perspective
prior, people not standing on the common ground plane (stairs, balconies, a second floor)
are not reported (their boxes still feed the fit: when the scene changes, it is refused and
every frame searched whole until a new one fits); a person who appears (or whose previous
box was lost) is found when the phase of their level comes round, up to ``phases - 1`` frames
late.
"""
from __future__ import annotations

import math
from collections import deque
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import cv2
import numpy as np

from .detection import Detection, iou_matrix, margin_score, non_max_suppression

WINDOW = (64, 128)          # HOG detection window (w, h) [px]
WINDOW_PERSON_PX = 96.0     # person height inside the window the default people SVM was trained on
# True person box relative to a HOG window (x offset, y offset as fractions of the window size,
# width and height as fractions): x and width measured, y and height the training geometry (module doc).
BOX_CALIBRATION = (0.287, (WINDOW[1] - WINDOW_PERSON_PX) / 2.0 / WINDOW[1], 0.443, WINDOW_PERSON_PX / WINDOW[1])
# Ratio by which a person's height may differ from the perspective's: body heights and detection
# noise (on vtest.avi 90 % of the people are within 0.77..1.18 of the fitted line; 1.35 cut
# small people boxed a little short).
PERSPECTIVE_TOLERANCE = 1.5
# A person of the previous frame is searched again within this fraction of their box width
# (and half of it of their height) around it, at heights within this ratio of theirs.
TRACK_REACH = 1.0
TRACK_SCALE = 1.1


def calibrate_box(window_box, calibration=BOX_CALIBRATION) -> tuple:
    """Return the box of the person inside a HOG window box (x, y, w, h); each may be an array."""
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


# Foot row of the person inside a window, as a fraction of the window height from its top.
_FOOT_IN_WINDOW = BOX_CALIBRATION[1] + BOX_CALIBRATION[3]


@dataclass(frozen=True)
class Perspective:
    """Person height [px] as a linear function of the foot row ``y`` [px]: ``slope * y + offset``.

    ``tolerance`` (> 1) is the ratio by which a person's height may differ from it (body
    heights, detection noise).
    """

    slope: float
    offset: float
    tolerance: float = PERSPECTIVE_TOLERANCE

    def __post_init__(self):
        if not self.slope > 0:
            raise ValueError(f"slope: must be > 0 (people smaller further up the image), got {self.slope!r}")
        if not self.tolerance > 1:
            raise ValueError(f"tolerance: must be > 1, got {self.tolerance!r}")

    def height_at(self, foot_row):
        """Return the expected height [px] of a person whose feet are at ``foot_row``."""
        return self.slope * np.asarray(foot_row, dtype=np.float64) + self.offset

    def foot_rows(self, lo: float, hi: float) -> tuple[float, float]:
        """Rows (first, last) where the feet of a person ``lo``..``hi`` px tall can be."""
        return ((lo / self.tolerance - self.offset) / self.slope, (hi * self.tolerance - self.offset) / self.slope)

    def fits(self, box) -> bool:
        """Whether a person box (x, y, w, h) has a height its foot row allows."""
        expected = float(self.height_at(box[1] + box[3]))
        return expected > 0 and 1.0 / self.tolerance <= box[3] / expected <= self.tolerance

    @classmethod
    def fit(cls, foot_rows, heights, tolerance: float = PERSPECTIVE_TOLERANCE, min_people: int = 12,
            min_inliers: float = 0.7) -> Perspective | None:
        """Fit the line through (foot row, height) of detected people.

        Least squares, refitted on the people within ``tolerance`` of the first line. Returns
        None when there are fewer than ``min_people``, fewer than ``min_inliers`` of them agree,
        or height does not grow down the image (a scene the model does not describe).
        """
        y, h = np.asarray(foot_rows, dtype=np.float64), np.asarray(heights, dtype=np.float64)
        if len(y) < min_people or np.ptp(y) <= 0:
            return None
        inliers = np.ones(len(y), dtype=bool)
        for _ in range(2):
            if inliers.sum() < 2 or np.ptp(y[inliers]) <= 0:
                return None
            slope, offset = np.polyfit(y[inliers], h[inliers], 1)
            expected = slope * y + offset
            with np.errstate(divide="ignore", invalid="ignore"):
                ratio = np.where(expected > 0, h / expected, np.inf)
            inliers = (ratio >= 1.0 / tolerance) & (ratio <= tolerance)
        if slope <= 0 or inliers.mean() < min_inliers:
            return None
        return cls(float(slope), float(offset), tolerance)


@dataclass(frozen=True)
class Search:
    """One part of an image's search (:meth:`AppearanceDetector.search`).

    ``roi`` (x, y, w, h) [image px]: only there (None: the whole image); ``heights`` (min, max)
    [px]: a narrower person-height range than the settings'; ``perspective``: each level only
    on the rows where its people can stand, and boxes whose height does not fit their foot row
    dropped; ``levels``: indices into ``AppearanceSettings.levels()`` to run (None: all).
    """

    roi: tuple | None = None
    heights: tuple | None = None
    perspective: Perspective | None = None
    levels: frozenset | None = None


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

    def _windows(self, grey: np.ndarray, factor: float, threshold: float, rows=None, row_stride=None):
        """Return window boxes (x, y, w, h) in ``grey``'s pixels and margins at one scale ``factor``.

        Only the rows ``rows`` (first, end) are searched when given; ``row_stride``: the window
        grid's step down the rows [level px] (default the settings' stride, as across).
        """
        h, w = grey.shape
        size = (max(1, round(w * factor)), max(1, round(h * factor)))
        if size[0] < WINDOW[0] or size[1] < WINDOW[1]:
            return np.zeros((0, 4)), np.zeros(0)
        level = cv2.resize(grey, size, interpolation=cv2.INTER_LINEAR if factor > 1 else cv2.INTER_AREA)
        sx, sy = size[0] / w, size[1] / h
        stride = self.settings.win_stride
        top = 0
        if rows is not None:
            # The band starts on the window grid of the whole level, so that it holds exactly the
            # whole search's windows there (resizing costs little next to HOG).
            top = int(math.floor(rows[0] * sy / stride)) * stride
            level = level[top:int(math.ceil(rows[1] * sy))]
            if level.shape[0] < WINDOW[1]:
                return np.zeros((0, 4)), np.zeros(0)
        points, margins = self._hog.detect(level, hitThreshold=threshold, winStride=(stride, row_stride or stride),
                                           padding=(0, 0))
        if not len(points):
            return np.zeros((0, 4)), np.zeros(0)
        points = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        boxes = np.column_stack([points[:, 0] / sx, (points[:, 1] + top) / sy,
                                 np.full(len(points), WINDOW[0] / sx), np.full(len(points), WINDOW[1] / sy)])
        return boxes, np.ravel(margins).astype(np.float64)

    def detect(self, image: np.ndarray, roi=None, heights=None, perspective: Perspective | None = None
               ) -> list[Detection]:
        """People in an 8-bit grey or RGB image, boxes calibrated to the person's extent.

        ``roi`` (x, y, w, h): search only there (boxes stay in image pixels); ``heights``
        (min, max) [px]: a narrower person-height range than the settings'; ``perspective``:
        search each level only on the rows where its people can stand, and drop boxes whose
        height does not fit their foot row.
        """
        return self.search(image, [Search(roi, heights, perspective)])

    def search(self, image: np.ndarray, searches) -> list[Detection]:
        """People found by several :class:`Search` es of one image, merged by one NMS.

        All the searches' level runs share the threads, the costliest first, so that both
        cores stay busy to the end.
        """
        grey = _check_image(image)
        tasks = [task for s in searches for task in self._tasks(grey, s)]
        # Longest first: the pool then balances the threads (cost ~ searched area at the level).
        tasks.sort(key=lambda t: -(t[4][1] - t[4][0]) * t[0].shape[1] * t[3] ** 2)
        found = list(self._pool.map(self._run, tasks)) if self._pool is not None else [self._run(t) for t in tasks]
        boxes = [b for b, _ in found if len(b)]
        if not boxes:
            return []
        boxes, margins = np.concatenate(boxes), np.concatenate([m for b, m in found if len(b)])
        kept = non_max_suppression(boxes, margins, self.settings.nms_iou)
        return [Detection(tuple(float(v) for v in boxes[i]), margin_score(float(margins[i]))) for i in kept]

    def _tasks(self, grey: np.ndarray, search: Search) -> list[tuple]:
        """Return the level runs (crop, (x, y) of its origin, perspective, factor, rows) of one search."""
        ox = oy = 0
        if search.roi is not None:
            roi = search.roi
            x0, y0 = max(0, int(math.floor(roi[0]))), max(0, int(math.floor(roi[1])))
            x1 = min(grey.shape[1], int(math.ceil(roi[0] + roi[2])))
            y1 = min(grey.shape[0], int(math.ceil(roi[1] + roi[3])))
            if x1 <= x0 or y1 <= y0:
                return []
            grey, ox, oy = grey[y0:y1, x0:x1], x0, y0
        s = self.settings
        lo, hi = (s.min_height_px, s.max_height_px) if search.heights is None else search.heights
        tasks = []
        for i, f in enumerate(s.levels()):
            if not lo / s.scale_step <= WINDOW_PERSON_PX / f <= hi * s.scale_step \
                    or (search.levels is not None and i not in search.levels):
                continue
            p = search.perspective
            rows = (0, grey.shape[0]) if p is None else self._level_rows(f, p, oy, grey.shape[0])
            if rows[1] - rows[0] >= WINDOW[1] / f:
                tasks.append((grey, (ox, oy), p, f, rows))
        return tasks

    def _run(self, task) -> tuple[np.ndarray, np.ndarray]:
        """Return the calibrated person boxes in image pixels and their margins of one level run."""
        grey, (ox, oy), perspective, factor, rows = task
        boxes, margins = self._windows(grey, factor, self.settings.hit_threshold,
                                       None if rows == (0, grey.shape[0]) else rows)
        if not len(boxes):
            return boxes, margins
        person = np.column_stack(calibrate_box(boxes.T))
        person[:, 0] += ox
        person[:, 1] += oy
        if perspective is not None:
            fits = np.array([perspective.fits(b) for b in person], dtype=bool)
            person, margins = person[fits], margins[fits]
        return person, margins

    def _level_rows(self, factor: float, perspective: Perspective, top: int, height: int) -> tuple[int, int]:
        """Return the rows (first, end) that hold every plausible window of the level ``factor``.

        Plausible: its person's feet are where ``perspective`` lets a person of its height
        stand. Rows count from the searched image's top, which is image row ``top``.
        """
        window_h = WINDOW[1] / factor
        person_h = BOX_CALIBRATION[3] * window_h
        half_step = math.sqrt(self.settings.scale_step)
        first_foot, last_foot = perspective.foot_rows(person_h / half_step, person_h * half_step)
        stride = self.settings.win_stride / factor
        first = math.floor(first_foot - _FOOT_IN_WINDOW * window_h - stride) - top
        end = math.ceil(last_foot + (1.0 - _FOOT_IN_WINDOW) * window_h + stride) - top
        return max(0, first), min(height, end)

    def verify(self, image: np.ndarray, person_box, min_iou: float = 0.5, fine_rows: bool = False
               ) -> Detection | None:
        """Verify a candidate person box with HOG at the scale it implies.

        The best HOG window at the scale ``person_box`` implies (its height is the person's),
        calibrated, overlapping the candidate by ``min_iou``; None when no window fits. The
        score is the logistic of the SVM margin (no hit threshold: the caller decides).
        ``fine_rows``: windows half a stride apart down the rows, which halves the error of the
        best window's top (the grid's rows are 8 % of a person's height apart).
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
        row_stride = self.settings.win_stride // 2 if fine_rows else None
        best = None
        for f in (factor / 1.1, factor, factor * 1.1):
            b, m = self._windows_padded(crop, f, row_stride)
            if not len(b):
                continue
            person = np.column_stack(calibrate_box(b.T))
            person[:, :2] += (x0, y0)
            iou = iou_matrix(person, [person_box])[:, 0]
            ok = iou >= min_iou
            if ok.any():
                i = int(np.argmax(np.where(ok, m, -np.inf)))
                if best is None or m[i] > best[1]:
                    best = (tuple(float(v) for v in person[i]), float(m[i]))
        return None if best is None else Detection(best[0], margin_score(best[1]))

    def _windows_padded(self, crop: np.ndarray, factor: float, row_stride=None):
        """Return every HOG window of a crop padded at its borders.

        As :meth:`_windows` with every margin returned (threshold far below any margin) on a
        crop padded by replication so that a window at its border still fits.
        """
        pad = 16
        padded = cv2.copyMakeBorder(crop, pad, pad, pad, pad, cv2.BORDER_REPLICATE)
        b, m = self._windows(padded, factor, -10.0, row_stride=row_stride)
        if len(b):
            b[:, :2] -= pad
        return b, m


class SequenceDetector:
    """The appearance detector over the frames of one fixed camera, narrowed by the perspective.

    The perspective is learnt from the detector's own detections (see the module doc); until
    one fits, every frame is searched whole. Then the search is spread over frames: frame ``k``
    runs the levels ``i`` with ``i % phases == k % phases`` on their perspective rows, one of
    them (round robin) on the whole frame instead (so every level sees the whole frame once in
    about ``len(levels)`` frames, which keeps the fit seeing people outside the bands), and
    re-finds each person of the previous frame in a small region around them at its own
    height. Once a perspective fits, only boxes that fit it are reported. Detections with a
    score of at least ``min_score`` feed the fit (the last ``memory`` of them).
    """

    def __init__(self, detector: AppearanceDetector, tolerance: float = PERSPECTIVE_TOLERANCE, phases: int = 3,
                 memory: int = 300, min_score: float = 0.62):
        if not tolerance > 1.0:
            raise ValueError(f"tolerance: must be > 1, got {tolerance!r}")
        levels = len(detector.settings.levels())
        if not 1 <= phases <= levels:
            raise ValueError(f"phases: must be within [1, {levels}] (the detector's levels), got {phases!r}")
        self.detector = detector
        self.tolerance = tolerance
        self.phases = phases
        self.min_score = min_score
        self.perspective: Perspective | None = None
        self._people = deque(maxlen=memory)  # (foot row, height) [px]
        self._previous: list[Detection] = []
        self._frames = 0

    def detect(self, image: np.ndarray) -> list[Detection]:
        """Return the people in the next frame (as :meth:`AppearanceDetector.detect`)."""
        prior = self.perspective
        found = self.detector.search(image, self.searches())
        # The whole-frame level's boxes feed the fit (so that it sees a changed scene) but are
        # reported only when they fit the perspective, as every other level's.
        reported = found if prior is None else [d for d in found if prior.fits(d.box)]
        self._frames += 1
        self._previous = reported
        self._people.extend((d.box[1] + d.box[3], d.box[3]) for d in found if d.score >= self.min_score)
        if self._people:
            feet, heights = zip(*self._people)
            self.perspective = Perspective.fit(feet, heights, self.tolerance)
        return reported

    def searches(self) -> list[Search]:
        """Return the searches of the next frame (see the class doc)."""
        p = self.perspective
        if p is None:
            return [Search()]
        k = self._frames
        mine = [i for i in range(len(self.detector.settings.levels())) if i % self.phases == k % self.phases]
        whole = mine[(k // self.phases) % len(mine)]
        searches = [Search(levels=frozenset([whole])), Search(perspective=p, levels=frozenset(mine) - {whole})]
        for d in self._previous:
            w, h = d.box[2:]
            # The person's window, widened by how far a walker can move between frames.
            wx, wy, ww, wh = window_for(d.box)
            reach_x, reach_y = TRACK_REACH * w, 0.5 * TRACK_REACH * h
            searches.append(Search((wx - reach_x, wy - reach_y, ww + 2 * reach_x, wh + 2 * reach_y),
                                   (h / TRACK_SCALE, h * TRACK_SCALE), p))
        return searches
