"""People in the rectilinear image by appearance, searched only where the ground lets them stand.

A person of ``min_height_m``..``max_height_m`` standing on the mounting's ground plane at
``near_m``..``far_m`` is imaged ``H * f / d`` pixels tall with the foot on the row the ground
at ``d`` projects to. So each HOG pyramid level (one person height in pixels) only has to
run on the horizontal strip of rows where people of that pixel height can stand, instead of
the whole band at every scale: the strip is a little more than one window tall at the
level's scale. The strips are computed once from the camera model (distortion, pitch and
roll included) by projecting sample people across the view; a window hit whose foot row and
height do not fit a person of the height range on the ground is dropped (HOG firing on the
top of a pole or on a sign above the street).

``phases`` splits the levels into groups of similar work for a search spread over frames;
``refine`` looks for a person known from an earlier frame near its box at its own scale.
``detect`` runs the level images in column chunks (``CHUNK_PX``, overlapping so that the
chunks hold exactly the whole image's windows) and the refinements in two threads (OpenCV
releases the GIL): a wide level of small people is then not one long run on one core.

Boxes are calibrated to the person's extent with the appearance detector's calibration
(``perception/appearance.py``).
"""
from __future__ import annotations

import math
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from functools import partial

import cv2
import numpy as np

from ..rig.camera_model import CameraModel
from .appearance import WINDOW, WINDOW_PERSON_PX, calibrate_box, window_for
from .detection import Detection, iou_matrix, margin_score, non_max_suppression
from .height import GroundPlane

HEIGHT_SLACK = 1.15     # a hit's implied person height may leave the range by this factor (box jitter)
REFINE_STRIDES = 3      # a known person is looked for this many window steps around its box (motion)
CHUNK_PX = 2048         # a level image is searched in column chunks about this wide (threads share the work evenly)
_SAMPLE_COLUMNS = 9     # sample people across the image width, for the strips
_SAMPLE_HEIGHTS = 5     # and over the height range


@dataclass(frozen=True)
class FarSearchSettings:
    """Depth and height range of the people searched, and the HOG search's settings."""

    near_m: float = 12.0            # nearest person searched (the stereo stage covers nearer ones)
    far_m: float = 30.0             # farthest
    min_height_m: float = 1.3
    max_height_m: float = 2.3
    min_height_px: float = 48.0     # smallest person HOG is run for (48 px: a 2x up-sampled window)
    scale_step: float = 1.2         # ratio between the person heights of successive levels
    win_stride: int = 8
    hit_threshold: float = 0.3      # minimum SVM margin of a window hit
    nms_iou: float = 0.4

    def __post_init__(self):
        if not 0 < self.near_m < self.far_m:
            raise ValueError(f"near_m, far_m: need 0 < near < far, got {self.near_m!r}, {self.far_m!r}")
        if not 0 < self.min_height_m < self.max_height_m:
            raise ValueError(f"min_height_m, max_height_m: need 0 < min < max, got {self.min_height_m!r}, "
                             f"{self.max_height_m!r}")
        if not 16.0 <= self.min_height_px:
            raise ValueError(f"min_height_px: must be >= 16, got {self.min_height_px!r}")
        if not 1.01 <= self.scale_step <= 2.0:
            raise ValueError(f"scale_step: must be within [1.01, 2], got {self.scale_step!r}")
        if self.win_stride < 8 or self.win_stride % 8:
            raise ValueError(f"win_stride: must be a positive multiple of 8, got {self.win_stride!r}")


@dataclass(frozen=True)
class Level:
    """One search level: scale factor, person height [px] and strip of rows (y0, y1) [px]."""

    factor: float
    person_px: float
    rows: tuple


class FarPeopleSearch:
    """See the module doc. ``ground`` is the ground plane in ``camera``'s frame."""

    def __init__(self, camera: CameraModel, ground: GroundPlane, settings: FarSearchSettings = FarSearchSettings(),
                 threads: int = 2):
        self.camera, self.ground, self.settings = camera, ground, settings
        self._hog = cv2.HOGDescriptor()
        self._hog.setSVMDetector(cv2.HOGDescriptor.getDefaultPeopleDetector())
        self.levels = self._plan()
        self._pool = ThreadPoolExecutor(max_workers=threads) if threads > 1 else None

    def _sample_people(self):
        """Return boxes (N, 4) of sample people standing over the searched range, across the view."""
        s, cam, up = self.settings, self.camera, self.ground.normal
        columns = np.linspace(0.0, cam.width - 1.0, _SAMPLE_COLUMNS)
        rays = cam.unproject(np.column_stack([columns, np.full(_SAMPLE_COLUMNS, cam.cy)]))
        level = rays - np.outer(rays @ up, up)
        # Scaled to unit depth along the ground's forward direction: the stereo stage's range is a depth.
        level /= (level @ self._ahead())[:, None]
        n = max(8, int(math.ceil(math.log(s.far_m / s.near_m) / math.log(1.02))))
        depths = s.near_m * (s.far_m / s.near_m) ** np.linspace(0.0, 1.0, n)
        heights = np.linspace(s.min_height_m, s.max_height_m, _SAMPLE_HEIGHTS)
        feet = (depths[:, None, None] * level[None, :, :] - self.ground.offset * up).reshape(-1, 3)
        boxes = []
        for h in heights:
            foot_px, head_px = cam.project(feet), cam.project(feet + h * up)
            ok = np.isfinite(foot_px).all(axis=1) & np.isfinite(head_px).all(axis=1)
            top, bottom = np.minimum(foot_px[ok, 1], head_px[ok, 1]), np.maximum(foot_px[ok, 1], head_px[ok, 1])
            boxes.append(np.column_stack([foot_px[ok, 0], top, np.zeros(ok.sum()), bottom - top]))
        return np.concatenate(boxes)

    def _ahead(self) -> np.ndarray:
        """Return the optical axis projected onto the ground plane, unit length."""
        up = self.ground.normal
        ahead = np.array([0.0, 0.0, 1.0]) - up[2] * up
        return ahead / np.linalg.norm(ahead)

    def _plan(self) -> list[Level]:
        s = self.settings
        people = self._sample_people()
        people = people[(people[:, 3] > 0) & (people[:, 1] + people[:, 3] > 0) & (people[:, 1] < self.camera.height)]
        if not len(people):
            return []
        top_px = float(people[:, 3].max())
        levels, px = [], s.min_height_px
        half = math.sqrt(s.scale_step)
        while px <= top_px * half:
            here = people[(people[:, 3] >= px / half) & (people[:, 3] <= px * half)]
            if len(here):
                # The windows of those people at this level's scale, one stride of slack each side.
                wy, wh = window_for((0.0, here[:, 1], 1.0, here[:, 3]))[1::2]
                factor = WINDOW_PERSON_PX / px
                slack = s.win_stride / factor
                y0 = max(0.0, float(np.min(wy)) - slack)
                y1 = min(float(self.camera.height), float(np.max(wy + wh)) + slack)
                if (y1 - y0) * factor >= WINDOW[1]:
                    levels.append(Level(factor, px, (int(math.floor(y0)), int(math.ceil(y1)))))
            px *= s.scale_step
        return levels

    def _level_image(self, grey: np.ndarray, level: Level) -> np.ndarray | None:
        """Return the level's strip of ``grey`` at its scale, None when it holds no window."""
        y0, y1 = level.rows
        strip = grey[y0:y1]
        f = level.factor
        size = (max(1, round(strip.shape[1] * f)), max(1, round(strip.shape[0] * f)))
        if size[0] < WINDOW[0] or size[1] < WINDOW[1]:
            return None
        return cv2.resize(strip, size, interpolation=cv2.INTER_LINEAR if f > 1 else cv2.INTER_AREA)

    def _chunks(self, width: int) -> list[tuple[int, int, int]]:
        """Split a level image ``width`` wide into column chunks (first column, end, first window column kept).

        Each chunk is about ``CHUNK_PX`` wide and overlaps its neighbours by a window and one
        stride: its windows from the kept column on (the previous chunk has the others) see the
        same pixels and gradients as in the whole image, so the chunks' windows are exactly the
        whole image's.
        """
        stride = self.settings.win_stride
        count = max(1, round(width / CHUNK_PX))
        starts = [stride * round(k * width / count / stride) for k in range(count)]
        return [(max(0, x - stride), min(width, (starts[k + 1] if k + 1 < count else width) + WINDOW[0]), x)
                for k, x in enumerate(starts)]

    def _chunk_windows(self, image: np.ndarray, chunk) -> tuple[np.ndarray, np.ndarray]:
        """Return the window origins (x, y) [level px] and margins of one column chunk of a level image."""
        x0, x1, keep = chunk
        stride = self.settings.win_stride
        points, margins = self._hog.detect(np.ascontiguousarray(image[:, x0:x1]),
                                           hitThreshold=self.settings.hit_threshold, winStride=(stride, stride),
                                           padding=(0, 0))
        if not len(points):
            return np.zeros((0, 2)), np.zeros(0)
        points = np.asarray(points, dtype=np.float64).reshape(-1, 2) + (x0, 0)
        margins = np.ravel(margins).astype(np.float64)
        # Windows left of the kept column are the previous chunk's; the last one ends at the chunk's end.
        ours = (points[:, 0] >= keep) & (points[:, 0] + WINDOW[0] <= x1 - (stride if x1 < image.shape[1] else 0))
        return points[ours], margins[ours]

    def standing(self, boxes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Measure the person each box (N, 4) would be if standing on the ground.

        Returns (height [m], depth [m]) per box, from the foot row's ground point and the head
        ray above it; NaN where the foot is above the horizon.
        """
        up = self.ground.normal
        boxes = np.asarray(boxes, dtype=np.float64).reshape(-1, 4)
        feet = np.column_stack([boxes[:, 0] + boxes[:, 2] / 2, boxes[:, 1] + boxes[:, 3]])
        heads = np.column_stack([feet[:, 0], boxes[:, 1]])
        foot_rays, head_rays = self.camera.unproject(feet), self.camera.unproject(heads)
        down = -(foot_rays @ up)
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.where(down > 1e-6, self.ground.offset / down, np.nan)
            foot = foot_rays * t[:, None]
            # The head ray scaled to the foot's horizontal distance: the height above the foot.
            flat_foot = foot - np.outer(foot @ up, up)
            flat_head = head_rays - np.outer(head_rays @ up, up)
            reach = np.linalg.norm(flat_foot, axis=1) / np.linalg.norm(flat_head, axis=1)
            height = (head_rays @ up) * reach + self.ground.offset
        return height, flat_foot @ self._ahead()

    def on_ground(self, boxes: np.ndarray) -> np.ndarray:
        """Mask the person boxes (N, 4) that fit a person of the height range on the ground.

        The depth must be ``near_m / HEIGHT_SLACK`` or more.
        """
        s = self.settings
        height, depth = self.standing(boxes)
        with np.errstate(invalid="ignore"):
            return (np.isfinite(height) & (height >= s.min_height_m / HEIGHT_SLACK)
                    & (height <= s.max_height_m * HEIGHT_SLACK) & (depth >= s.near_m / HEIGHT_SLACK))

    def phases(self, count: int) -> list[tuple[Level, ...]]:
        """Split the levels into ``count`` groups of about equal HOG area (pixels searched).

        Longest first into the least loaded group; fewer groups when there are fewer levels.
        """
        if count < 1:
            raise ValueError(f"count: must be >= 1, got {count!r}")
        groups = [[] for _ in range(min(count, len(self.levels)) or 1)]
        load = [0.0] * len(groups)
        for level in sorted(self.levels, key=lambda v: -self._area(v)):
            k = int(np.argmin(load))
            groups[k].append(level)
            load[k] += self._area(level)
        return [tuple(g) for g in groups]

    def _area(self, level: Level) -> float:
        """Return the pixels HOG runs on at ``level`` (its strip at its scale)."""
        return (level.rows[1] - level.rows[0]) * self.camera.width * level.factor ** 2

    def refine(self, image: np.ndarray, person_box, min_iou: float = 0.3, scales=(1.0,)) -> Detection | None:
        """Score a person box known from an earlier frame by HOG at its scale, nearby only.

        The best window within ``REFINE_STRIDES`` window steps of the box's window at its own
        scale (times each of ``scales``), overlapping the box by ``min_iou``, calibrated; None
        when none does. A small crop: a fraction of ``AppearanceDetector.verify``'s work.
        """
        best = None
        for scale in scales:
            found = self._refined(image, person_box, min_iou, scale)
            if found is not None and (best is None or found.score > best.score):
                best = found
        return best

    def _refined(self, image: np.ndarray, person_box, min_iou: float, scale: float) -> Detection | None:
        wx, wy, ww, wh = window_for(person_box)
        factor = scale * WINDOW[1] / wh
        reach = REFINE_STRIDES * self.settings.win_stride / factor
        x0, y0 = max(0, int(math.floor(wx - reach))), max(0, int(math.floor(wy - reach)))
        x1 = min(image.shape[1], int(math.ceil(wx + ww / scale + reach)))
        y1 = min(image.shape[0], int(math.ceil(wy + wh / scale + reach)))
        size = (round((x1 - x0) * factor), round((y1 - y0) * factor))
        if size[0] < WINDOW[0] or size[1] < WINDOW[1]:
            return None
        crop = cv2.resize(image[y0:y1, x0:x1], size, interpolation=cv2.INTER_LINEAR if factor > 1 else cv2.INTER_AREA)
        stride = self.settings.win_stride
        points, margins = self._hog.detect(crop, hitThreshold=-10.0, winStride=(stride, stride), padding=(0, 0))
        if not len(points):
            return None
        points = np.asarray(points, dtype=np.float64).reshape(-1, 2)
        sx, sy = size[0] / (x1 - x0), size[1] / (y1 - y0)
        windows = np.column_stack([points[:, 0] / sx + x0, points[:, 1] / sy + y0,
                                   np.full(len(points), WINDOW[0] / sx), np.full(len(points), WINDOW[1] / sy)])
        people = np.column_stack(calibrate_box(windows.T))
        margins = np.ravel(margins).astype(np.float64)
        margins = np.where(iou_matrix(people, [person_box])[:, 0] >= min_iou, margins, -np.inf)
        best = int(np.argmax(margins))
        if not np.isfinite(margins[best]):
            return None
        return Detection(tuple(float(v) for v in people[best]), margin_score(float(margins[best])))

    def detect(self, image: np.ndarray, levels=None, known=(), scales=(1.0,)) -> tuple[list[Detection], list]:
        """Find people in an 8-bit grey image of ``camera`` (boxes calibrated to the person).

        ``levels``: search only these (one of :meth:`phases`); default all. ``known``: person
        boxes of an earlier frame, each looked for again by :meth:`refine` at ``scales``, in the
        same threads as the levels' column chunks. Returns (people found by the levels, the
        refined known people: a Detection or None each).
        """
        if image.dtype != np.uint8 or image.ndim != 2:
            raise ValueError(f"image: expected uint8 (H, W) grey, got {image.dtype} {image.shape}")
        levels = self.levels if levels is None else levels
        images = [(level, self._level_image(image, level)) for level in levels]
        chunked = [(level, im, self._chunks(im.shape[1])) for level, im in images if im is not None]
        tasks = [partial(self._chunk_windows, im, chunk) for _, im, chunks in chunked for chunk in chunks]
        tasks += [partial(self.refine, image, box, scales=scales) for box in known]
        results = list(self._pool.map(lambda task: task(), tasks)) if self._pool is not None else [t() for t in tasks]
        refined = results[len(results) - len(known):]
        windows, margins, start = [], [], 0
        for level, im, chunks in chunked:
            found, start = results[start:start + len(chunks)], start + len(chunks)
            points = np.concatenate([p for p, _ in found])
            sx, sy = im.shape[1] / image.shape[1], im.shape[0] / (level.rows[1] - level.rows[0])
            size = np.full((len(points), 2), (WINDOW[0] / sx, WINDOW[1] / sy))
            windows.append(np.column_stack([points[:, 0] / sx, points[:, 1] / sy + level.rows[0], size]))
            margins += [m for _, m in found]
        if not windows or not sum(len(w) for w in windows):
            return [], refined
        windows, margins = np.concatenate(windows), np.concatenate(margins)
        people = np.column_stack(calibrate_box(windows.T))
        keep = self.on_ground(people)
        people, margins = people[keep], margins[keep]
        kept = non_max_suppression(people, margins, self.settings.nms_iou)
        found = [Detection(tuple(float(v) for v in people[i]), margin_score(float(margins[i]))) for i in kept]
        return found, refined
