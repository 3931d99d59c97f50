"""Stereo-guided people detection on the bifocal rig.

1. **Coarse disparity** of the rectified overlap pair at low resolution (``scale``, default
   0.5: SGM over 32 disparities reaches down to ~1.4 m at the default rectified focal length;
   the fast 3-way SGBM without left-right check or median: the clusters do not need them).
2. **Above-ground points**: every valid pixel is back-projected; its height above the ground
   plane known from the mounting (``perception/height.py mounting_ground``) keeps points
   between ``MIN_POINT_HEIGHT_M`` and ``MAX_POINT_HEIGHT_M``.
3. **Upright clusters**: those points are accumulated in a u-disparity grid, each weighted by
   the vertical extent of its pixel [m], so an upright object is a connected blob whatever
   its distance (a cell is upright structure when its column holds ``CELL_MIN_M`` within a
   walking body's depth, ``BODY_HALF_DEPTH_M``, of it: near, one disparity bin is a few cm
   deep and a person's column spreads over several); blobs become clusters with a distance
   (median disparity), a 3D width and a top height. Its core columns hold at least half the
   tallest column's extent (the coarse disparity bleeds past an object's sides); for a person
   those are the legs' columns, so each run of core columns is widened over the adjacent
   columns still holding ``CELL_MIN_M`` (torso and arms) for its width and fill; its distance
   and ground point stay the core's (a person stands on its legs). A cluster of person
   size (``min_height_m``..``max_height_m`` tall, filling ``MIN_FILL`` of its silhouette above
   ``MIN_POINT_HEIGHT_M``: far ground noise is sparse), ``min_width_m``..``max_width_m`` wide, at least
   ``MIN_ASPECT`` x as tall as wide) is a candidate. People side by side are separate when more
   than ``MAX_COLUMN_GAP`` columns between them are lower than half the taller one, and a
   person beside a pole, sign or wall where the columns' top height jumps (``TOP_JUMP_M``);
   two people pressed together are one too-wide cluster and missed.
4. **Appearance verification** at the scale the distance implies: the candidate's box in the
   raw rectilinear image (the person as an upright cylinder on the ground, projected through
   the raw camera model) is scored by HOG around that scale (``AppearanceDetector.verify``,
   three scales);
   ``verify_threshold`` is the lowest accepted score (0: shape alone decides). A sure
   verification (margin from ``REFINE_MARGIN``) gives the rectilinear box: HOG places the
   person more exactly than the coarse cluster, whose distance and centre the disparity's
   bleeding shifts; its windows are half a stride apart vertically (``fine_rows``), so that
   the box top is the crown within 2 % of the height (heights are measured from it).
5. **Boxes in both views**: the same cylinder projected into the raw rectilinear image and into
   the fisheye-side image (the dewarped near-path view, through the rig pose).

Appearance alone (``far_detections``, ``perception/far_people.py``): the rectilinear image is
searched by HOG only in the rows where a person of ``min_height_m``..``max_height_m`` standing
on the ground from ``FAR_NEAR_M`` on can appear, each level at the scale its rows imply
(levels ``FAR_SCALE_STEP`` apart, coarser than the appearance search's: the strips' HOG is most
of the detector's CPU). This
finds people beyond stereo range (smaller than the disparity resolution can cluster) and
people nearer whom the stereo stage boxes badly (merged with an object, wrong median
distance). Window hits are proposals from ``FAR_PROPOSAL_MARGIN`` on; those below the
appearance hit threshold must pass HOG at their exact scale (``AppearanceDetector.verify``).
A hit whose body the coarse disparity places well nearer than its standing depth (the legs
of a near person) is dropped, and so is one inside a stereo box.

On consecutive frames (``StereoSequenceDetector``, detector_node) the far search is spread
over ``FAR_PHASES`` frames and the far people of the previous frame are re-verified near
their box in every frame. The far search runs in a thread beside the coarse disparity and
the stereo stage (``concurrent``): it needs only the raw rectilinear image, the merge both.

Limits: flat ground (the mounting's plane); a person must be separated in depth or laterally
from other above-ground objects by about a body width; people closer than the shortest
matched distance (~1.4 m at scale 0.5) or outside the rectified overlap are not seen by the
stereo stage.
"""
from __future__ import annotations

import math
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import cv2
import numpy as np

from ..rectify.boxes import rectified_boxes
from ..rig.camera_model import CameraModel
from ..rig.rig import Mounting
from ..stereo.sgm import SGBM_MODE_NAMES, SgmMatcher, SgmParameters
from .appearance import AppearanceDetector
from .detection import Detection, margin_score, non_max_suppression
from .far_people import FarPeopleSearch, FarSearchSettings
from .height import mounting_ground

UNIQUENESS = 20.0           # SGM uniqueness ratio: the periodic paving otherwise gives false matches
MIN_TEXTURE_STD = 2.0      # grey-level spread (5x5, after a 1 px blur) a matched pixel needs
FLAT_AREA_PX = 15           # textureless areas at least this wide (coarse pixels) are not matched
MIN_POINT_HEIGHT_M = 0.25   # below: ground (and its disparity noise)
MAX_POINT_HEIGHT_M = 2.6    # above: nothing a person could be part of
CORE_SHARE = 0.5            # columns of an object: at least this share of its tallest column's extent
MAX_COLUMN_GAP = 3          # columns below the core share that still join two runs into one object
TOP_JUMP_M = 0.3            # a step in the columns' top height this large separates two objects
MIN_ASPECT = 1.5            # a person is at least 1.5 x as tall as wide (bushes, bins, cars are not)
TOP_BLEED_PX = 2.5          # coarse pixels the disparity bleeds above an object's top
MIN_POINTS = 20             # an object needs this many matched pixels
MIN_FILL = 0.6              # share of a candidate's silhouette (above the point floor, in pixels) its points fill
CELL_MIN_M = 0.4            # vertical extent a u-disparity cell needs to count as upright structure
BODY_HALF_DEPTH_M = 0.3     # a walking person's surface in one image column spans about +-0.3 m of depth (limbs)
PERSON_RADIUS_M = 0.25      # boxes: a person as a 0.5 m wide cylinder (width is not measured finely enough)
FAR_NEAR_SHARE = 1.15       # a far hit whose body disparity exceeds 1.15 x that its standing depth implies is near
FAR_CANDIDATE_M = 9.0       # beyond, a 1 px disparity error is 2 m: a cluster needs HOG's support
FAR_CANDIDATE_SCORE = 0.45  # a verification score this high
VERIFY_MIN_IOU = 0.3        # HOG windows verifying a candidate overlap its box by this much (its centre is off)
REFINE_MARGIN = 0.0         # a verification this sure gives the candidate its rectilinear box
FAR_NEAR_M = 8.0            # appearance search from this depth on: it finds people the stereo stage misboxes
FAR_SCALE_STEP = 1.25       # person-height ratio between its levels (1.2: ~20 % more CPU, recall within one person)
FAR_PROPOSAL_MARGIN = -0.3  # SVM margin of a window a far search proposes (small people score low on the grid)
FAR_VERIFIED_MARGIN = 0.15  # and the margin its verification at the exact scale must reach
FAR_PHASES = 4              # frames a sequence detector spreads one whole far search over
KNOWN_SCALES = (1 / 1.1, 1.0, 1.1)  # a far person of the last frame is looked for at these scales of its box
_RING = 16                  # cylinder samples around the axis, for boxes
_LEVELS = 5                 # and along it


@dataclass(frozen=True)
class StereoDetectionSettings:
    """Settings of the stereo detector (disparity, person size, range, verification); bad values raise ValueError."""

    scale: float = 0.5               # rectified pair resolution for the coarse disparity
    disparity_range: int = 32        # at that resolution (multiple of 16)
    min_height_m: float = 1.3        # bushes and bins measure up to ~1.2 m (children below are missed)
    max_height_m: float = 2.3
    min_width_m: float = 0.3
    max_width_m: float = 1.0
    max_distance_m: float = 12.0     # stereo candidates only this near (coarse disparity noise beyond)
    verify_threshold: float = 0.0    # lowest HOG verification score (0..1) accepted (0: shape alone decides)
    nms_iou: float = 0.4

    def __post_init__(self):
        if not 0.1 <= self.scale <= 1.0:
            raise ValueError(f"scale: must be within [0.1, 1], got {self.scale!r}")
        if self.disparity_range < 16 or self.disparity_range % 16:
            raise ValueError(f"disparity_range: must be a positive multiple of 16, got {self.disparity_range!r}")
        if not 0 < self.min_height_m < self.max_height_m:
            raise ValueError(f"min_height_m, max_height_m: need 0 < min < max, got {self.min_height_m!r}, "
                             f"{self.max_height_m!r}")
        if not 0 < self.min_width_m < self.max_width_m:
            raise ValueError(f"min_width_m, max_width_m: need 0 < min < max, got {self.min_width_m!r}, "
                             f"{self.max_width_m!r}")
        if not 0.0 <= self.verify_threshold <= 1.0:
            raise ValueError(f"verify_threshold: must be within [0, 1], got {self.verify_threshold!r}")


@dataclass(frozen=True)
class Candidate:
    """An upright cluster of person size: ground point (rectified frame) [m], height, width [m]."""

    ground: np.ndarray
    height_m: float
    width_m: float
    distance_m: float


@dataclass(frozen=True)
class StereoRig:
    """What the stereo detector needs of the rig.

    What the detector needs of the rig, all from CameraInfos: the rectified left pinhole
    (fx, fy, cx, cy, size), the baseline, R of the rectified left info (rectified-from-raw
    rectilinear), the raw rectilinear camera, the fisheye-side image camera and the pose of
    the fisheye in the rectilinear frame (``X_rect = rotation @ X_fish + translation``).
    """

    rectified: CameraModel
    baseline_m: float
    rectified_from_rectilinear: np.ndarray
    rectilinear: CameraModel
    fisheye: CameraModel | None
    rotation: np.ndarray
    translation: np.ndarray


def cylinder_box(camera: CameraModel, points_of, axis_foot: np.ndarray, up: np.ndarray, height_m: float,
                 radius_m: float):
    """Return the image box of an upright cylinder, or None.

    (x, y, w, h) bounding the upright cylinder (foot, up, height, radius) in ``camera``'s
    image, clipped to it; ``points_of`` maps points of the axis' frame into the camera's.
    None when it is behind the camera or outside the image.
    """
    side = np.cross(up, [0.0, 0.0, 1.0])
    side = side / (np.linalg.norm(side) or 1.0)
    ahead = np.cross(side, up)
    a = np.linspace(0.0, 2.0 * math.pi, _RING, endpoint=False)
    z = np.linspace(0.0, height_m, _LEVELS)
    ring = radius_m * (np.cos(a)[:, None] * side + np.sin(a)[:, None] * ahead)
    points = (axis_foot + ring[None, :, :] + z[:, None, None] * up).reshape(-1, 3)
    points = points_of(points)
    if np.any(points[:, 2] <= 0.05):
        return None
    pix = camera.project(points)
    pix = pix[np.isfinite(pix).all(axis=1)]
    if len(pix) < len(points):
        return None
    x0, y0 = np.maximum(pix.min(axis=0), -0.5)
    x1, y1 = np.minimum(pix.max(axis=0), [camera.width - 0.5, camera.height - 0.5])
    if x1 <= x0 or y1 <= y0:
        return None
    return (float(x0), float(y0), float(x1 - x0), float(y1 - y0))


class StereoPersonDetector:
    """People detector on the rectified pair, verified by appearance.

    See the module doc. ``detect`` takes the rectified pair (grey or RGB) and the raw
    rectilinear image (for verification) and returns detections per view. ``concurrent``: the
    far search runs in a thread beside the disparity and the stereo stage, and the candidates'
    verifications in two threads (mostly OpenCV, which releases the GIL): the same work, on
    both cores at once.
    """

    def __init__(self, rig: StereoRig, mounting: Mounting,
                 settings: StereoDetectionSettings = StereoDetectionSettings(),
                 appearance: AppearanceDetector | None = None, concurrent: bool = True):
        self.rig, self.settings = rig, settings
        self._far_thread = ThreadPoolExecutor(max_workers=1) if concurrent else None
        self._verify_pool = ThreadPoolExecutor(max_workers=2) if concurrent else None
        self.appearance = appearance or AppearanceDetector()
        s = settings.scale
        cam = rig.rectified
        self.fx, self.fy = cam.fx * s, cam.fy * s
        self.cx, self.cy = (cam.cx + 0.5) * s - 0.5, (cam.cy + 0.5) * s - 0.5
        self.size = (max(16, round(cam.width * s)), max(16, round(cam.height * s)))
        self.ground = mounting_ground(mounting, rig.rectified_from_rectilinear)
        self.matcher = SgmMatcher(SgmParameters().replace(
            disparity_range=settings.disparity_range, speckle_size=20, fill_holes=False,
            uniqueness_ratio=UNIQUENESS, left_right_check=False, median_radius=0,
            sgbm_mode=SGBM_MODE_NAMES["sgbm_3way"]))
        u, v = np.meshgrid(np.arange(self.size[0], dtype=np.float32), np.arange(self.size[1], dtype=np.float32))
        self._rays = np.stack([(u - self.cx) / self.fx, (v - self.cy) / self.fy, np.ones_like(u)], axis=-1)
        # A point's height above the ground is linear in its depth along its pixel's ray.
        self._ray_up = (self._rays @ self.ground.normal).astype(np.float32)
        # A disparity bin's depth span shrinks with the square of the distance (9 cm at 2 m): each
        # bin's window of the bins within a walking body's depth, for the upright-structure test.
        bins = np.arange(settings.disparity_range + 1)
        half = np.floor(BODY_HALF_DEPTH_M * bins ** 2 / (self.fx * rig.baseline_m) + 0.5).astype(int)
        self._window_lo, self._window_hi = np.maximum(bins - half, 0), np.minimum(bins + half, bins[-1]) + 1
        self.stereo_range_m = settings.max_distance_m
        self._projection = np.array([[self.fx, 0.0, self.cx, 0.0], [0.0, self.fy, self.cy, 0.0], [0.0, 0.0, 1.0, 0.0]])
        a = self.appearance.settings
        self.far = FarPeopleSearch(rig.rectilinear, mounting_ground(mounting, np.eye(3)), FarSearchSettings(
            near_m=FAR_NEAR_M, min_height_m=settings.min_height_m, max_height_m=settings.max_height_m,
            min_height_px=a.min_height_px, scale_step=FAR_SCALE_STEP, win_stride=a.win_stride,
            hit_threshold=min(a.hit_threshold, FAR_PROPOSAL_MARGIN), nms_iou=settings.nms_iou))

    def disparity(self, left: np.ndarray, right: np.ndarray) -> np.ndarray:
        """Coarse disparity [px at ``scale``] of the rectified pair, NaN where invalid."""
        small = [cv2.resize(_grey(im), self.size, interpolation=cv2.INTER_AREA) for im in (left, right)]
        d = self.matcher.compute(*small)
        # Large textureless areas (sky, plain walls) get the disparity of their surroundings
        # smeared into them; a person's head would grow into the sky. Small ones (a plain shirt)
        # are kept: dropping them would cut people in two.
        grey = cv2.GaussianBlur(small[0].astype(np.float32), (0, 0), 1.0)
        mean = cv2.blur(grey, (5, 5))
        std = np.sqrt(np.maximum(cv2.blur(grey * grey, (5, 5)) - mean * mean, 0.0))
        flat = cv2.morphologyEx((std < MIN_TEXTURE_STD).astype(np.uint8), cv2.MORPH_OPEN,
                                np.ones((FLAT_AREA_PX, FLAT_AREA_PX), np.uint8)).astype(bool)
        return np.where((d > 0.5) & ~flat, d, np.nan).astype(np.float32)

    def candidates(self, disparity: np.ndarray) -> list[Candidate]:
        """Upright clusters of person size (see the module doc, steps 2-3)."""
        s = self.settings
        valid = np.isfinite(disparity)
        d = np.where(valid, disparity, 1.0)
        z = self.fx * self.rig.baseline_m / d
        height = z * self._ray_up + np.float32(self.ground.offset)
        upright = valid & (height > MIN_POINT_HEIGHT_M) & (height < MAX_POINT_HEIGHT_M) & (z < s.max_distance_m)
        rows = s.disparity_range + 1
        bins = np.clip(np.round(d).astype(np.int32), 0, rows - 1)
        # The upright pixels as lists sorted by image column: each object below takes a slice.
        rows_up, cols_up = np.nonzero(upright)
        order = np.argsort(cols_up, kind="stable")
        rows_up, cols_up = rows_up[order], cols_up[order]
        pb, ph, pz = bins[rows_up, cols_up], height[rows_up, cols_up], z[rows_up, cols_up]
        cells = pb * self.size[0] + cols_up
        grid = np.bincount(cells, weights=pz / self.fy,  # metres of vertical extent per pixel
                           minlength=rows * self.size[0]).reshape(rows, self.size[0])
        stats = cv2.connectedComponentsWithStats(self._upright_cells(grid), connectivity=4)[2]
        out = []
        # Each blob's bounding cells (first column, first disparity, columns, disparities).
        for u0, d0, width, depth, _ in stats[1:]:
            d1, u1 = d0 + depth - 1, u0 + width - 1
            # The object's columns: those with at least half the tallest column's extent (the
            # coarse disparity bleeds past its sides); separate runs are separate objects.
            profile = grid[d0:d1 + 1, u0:u1 + 1].sum(axis=0)
            core = np.flatnonzero(profile >= CORE_SHARE * profile.max())
            # The upright pixels of the object's columns and disparities.
            lo, hi = np.searchsorted(cols_up, (u0, u1 + 1))
            inside = lo + np.flatnonzero((pb[lo:hi] >= d0) & (pb[lo:hi] <= d1))
            u, h = cols_up[inside], ph[inside]
            if len(h) < MIN_POINTS or h.max() < s.min_height_m:
                continue  # too few points, or too low for a person, whatever its runs
            # Each column's top height (median of 3 against single-pixel spikes): a person beside
            # a taller pole, sign or wall at a similar distance is where the top jumps.
            tops = np.zeros(u1 - u0 + 1)
            np.maximum.at(tops, u - u0, h)
            tops = cv2.medianBlur(tops.astype(np.float32)[None, :], 3)[0] if len(tops) >= 3 else tops
            cuts = (np.diff(core) > MAX_COLUMN_GAP) | (np.abs(np.diff(tops[core])) > TOP_JUMP_M)
            runs = np.split(core, np.flatnonzero(cuts) + 1)
            for run, (first, last) in zip(runs, _widened_runs(runs, profile)):
                # Its size from the widened columns, its place from the core's (a person's legs).
                members = inside[(u >= u0 + first) & (u <= u0 + last)]
                in_core = (cols_up[members] >= u0 + run[0]) & (cols_up[members] <= u0 + run[-1])
                depth = pz[members]
                rays = self._rays[rows_up[members], cols_up[members]]
                out += self._cluster(rays * depth[:, None], ph[members], depth, last - first + 1, in_core)
        return out

    def _upright_cells(self, grid: np.ndarray) -> np.ndarray:
        """Return the u-disparity cells of upright structure (uint8 mask of ``grid``, disparity bins x columns).

        A cell counts when its column holds ``CELL_MIN_M`` of vertical extent within a walking
        body's depth of it (``BODY_HALF_DEPTH_M``; at 2 m a person's column spreads over up to 9
        bins, at 4 m its extent is split between two), and the cell itself at least its even
        share of that: the few pixels of intermediate disparity at a person's edge (the matcher's
        fattening) must not bridge a person to whatever stands behind (hence also 4-connected).
        """
        summed = np.vstack([np.zeros((1, grid.shape[1])), np.cumsum(grid, axis=0)])
        support = summed[self._window_hi] - summed[self._window_lo]
        share = CELL_MIN_M / (self._window_hi - self._window_lo)[:, None]
        return ((support > CELL_MIN_M) & (grid > share)).astype(np.uint8)

    def _cluster(self, pts: np.ndarray, heights: np.ndarray, depths: np.ndarray, columns: int,
                 in_core: np.ndarray) -> list[Candidate]:
        s = self.settings
        if in_core.sum() < MIN_POINTS:
            return []
        distance = float(np.median(depths[in_core]))
        width = columns * distance / self.fx
        # The top from the core columns (through the head), not the lower arms beside them. The
        # coarse disparity bleeds ~2.5 of its pixels above the head (measured on the simulator:
        # +0.03 m at 4 m, +0.15 m at 11 m before this correction).
        top = float(np.percentile(heights[in_core], 98)) - TOP_BLEED_PX * distance / self.fy
        if not (s.min_height_m <= top <= s.max_height_m and s.min_width_m <= width <= s.max_width_m
                and top >= MIN_ASPECT * width):
            return []
        # A solid object fills its silhouette; far ground noise above the threshold height is sparse.
        # Its points are those above MIN_POINT_HEIGHT_M: the silhouette they can fill starts there.
        if len(pts) < MIN_FILL * (top - MIN_POINT_HEIGHT_M) * width * (self.fx / distance) * (self.fy / distance):
            return []
        ground = pts[in_core] - np.outer(pts[in_core] @ self.ground.normal + self.ground.offset, self.ground.normal)
        return [Candidate(np.median(ground, axis=0), top, width, distance)]

    def boxes(self, candidate: Candidate) -> dict:
        """Return the candidate as a box per view.

        The candidate as a box per view (``rectilinear``; ``fisheye`` when the rig has a
        fisheye-side camera and the person is inside it).
        """
        r = self.rig
        to_raw = r.rectified_from_rectilinear.T  # raw rectilinear from rectified
        foot = to_raw @ candidate.ground
        up = to_raw @ self.ground.normal
        out = {"rectilinear": cylinder_box(r.rectilinear, lambda p: p, foot, up, candidate.height_m, PERSON_RADIUS_M)}
        if r.fisheye is not None:
            out["fisheye"] = cylinder_box(r.fisheye, lambda p: (p - r.translation) @ r.rotation, foot, up,
                                          candidate.height_m, PERSON_RADIUS_M)
        return {k: v for k, v in out.items() if v is not None}

    def detect(self, left: np.ndarray, right: np.ndarray, rectilinear: np.ndarray) -> dict:
        """Detect people in the rectified pair and the raw rectilinear image.

        Detections per view from the rectified pair and the raw rectilinear image: verified
        stereo candidates in both views, appearance-only far people in the rectilinear view
        (the whole far search).
        """
        return self.detect_frame(left, right, rectilinear)[0]

    def detect_frame(self, left: np.ndarray, right: np.ndarray, rectilinear: np.ndarray, levels=None,
                     known=()) -> tuple[dict, list[Detection]]:
        """Detect people as :meth:`detect`, the far search as :meth:`far_detections` (``levels``, ``known``).

        Returns (detections per view, the verified far people before the merge with the stereo
        boxes).
        """
        grey = _grey(rectilinear)
        if self._far_thread is not None:
            far_job = self._far_thread.submit(self.far_detections, grey, levels, known)
        disparity = self.disparity(left, right)
        found = self.stereo_detections(disparity, grey)
        far = far_job.result() if self._far_thread is not None else self.far_detections(grey, levels, known)
        return self.merged(found, far, disparity), far

    def stereo_detections(self, disparity: np.ndarray, grey: np.ndarray) -> dict:
        """Return the verified stereo candidates as detections per view (``grey``: the raw rectilinear image)."""
        s = self.settings
        found = {"rectilinear": [], "fisheye": []}
        candidates = self.candidates(disparity)
        all_boxes = [self.boxes(c) for c in candidates]

        def verify(boxes):
            rect = boxes.get("rectilinear")
            # Three scales at every distance: HOG at the implied scale alone (a third of the
            # work) loses walking people at 5 m, whose legs move the best window's scale.
            if rect is None or rect[3] < 24:
                return None
            # On the finer row grid: a clear hit's box is the candidate's (the loop below).
            return self.appearance.verify(grey, rect, min_iou=VERIFY_MIN_IOU, fine_rows=True)
        # The candidates' HOG in two threads (OpenCV releases the GIL): the stereo stage's longest part.
        checks = list((self._verify_pool.map if self._verify_pool is not None else map)(verify, all_boxes))
        for c, boxes, check in zip(candidates, all_boxes, checks):
            rect = boxes.get("rectilinear")
            score = 1.0
            if rect is not None and rect[3] >= 24:
                score = 0.0 if check is None else check.score
                if score < (s.verify_threshold if c.distance_m < FAR_CANDIDATE_M else
                            max(s.verify_threshold, FAR_CANDIDATE_SCORE)):
                    continue
                if score >= margin_score(REFINE_MARGIN):
                    # HOG places the person more exactly than the coarse cluster (its distance
                    # and centre are off by the disparity's bleeding).
                    boxes["rectilinear"] = check.box
            score = max(score, 1e-3)
            for view, box in boxes.items():
                found[view].append(Detection(box, score))
        return found

    def merged(self, found: dict, far: list[Detection], disparity: np.ndarray) -> dict:
        """Add the far people to the stereo detections ``found`` and suppress duplicates per view.

        A far person inside a stereo box, or one the coarse disparity places well nearer than
        its standing depth, is dropped.
        """
        found = {view: list(dets) for view, dets in found.items()}
        found["rectilinear"] += [d for d in far
                                 if not _covered(d, found["rectilinear"]) and self._far_in_disparity(d, disparity)]
        for view, dets in found.items():
            kept = non_max_suppression([d.box for d in dets], [d.score for d in dets], self.settings.nms_iou)
            found[view] = [dets[i] for i in kept]
        return found

    def _far_in_disparity(self, detection: Detection, disparity: np.ndarray) -> bool:
        """Tell whether the coarse disparity allows a person standing with the box.

        False when it places the box's body well nearer than that person would be (HOG firing
        on the legs or a part of a near person or object); True when consistent or unknown.
        """
        x, y, w, h = detection.box
        depth = self.far.standing([detection.box])[1][0]
        body = (x + 0.25 * w, y + 0.2 * h, x + 0.75 * w, y + 0.8 * h)
        mapped = rectified_boxes([body], self.rig.rectilinear, self.rig.rectified_from_rectilinear,
                                 self._projection, self.size[0], self.size[1])
        if not mapped or not np.isfinite(depth) or depth <= 0:
            return True
        u0, v0, u1, v1 = (int(round(c)) for c in mapped[0])
        values = disparity[v0:max(v1, v0 + 1), u0:max(u1, u0 + 1)]
        values = values[np.isfinite(values)]
        if values.size < 3:
            return True
        return float(np.median(values)) < FAR_NEAR_SHARE * self.fx * self.rig.baseline_m / depth

    def far_detections(self, rectilinear: np.ndarray, levels=None, known=()) -> list[Detection]:
        """Find people by appearance alone in the raw rectilinear image (``perception/far_people.py``).

        A proposal above the appearance hit threshold is kept, a weaker one when HOG at its
        exact scale (``AppearanceDetector.verify``) scores it above ``FAR_VERIFIED_MARGIN``,
        with the verified box. ``levels``: search only these far levels (default all);
        ``known``: far people of the previous frame, each kept when HOG near its box at its
        scale (``FarPeopleSearch.refine``, ``KNOWN_SCALES``) still scores it above
        ``FAR_PROPOSAL_MARGIN`` and the refined box stands on the ground.
        """
        grey = _grey(rectilinear)
        accept = margin_score(self.appearance.settings.hit_threshold)
        verified = margin_score(FAR_VERIFIED_MARGIN)
        proposals, refined = self.far.detect(grey, levels, [d.box for d in known], KNOWN_SCALES)
        found = []
        for d in proposals:
            if d.score < accept:
                d = self.appearance.verify(grey, d.box)
                if d is None or d.score < verified:
                    continue
            found.append(d)
        # A person seen in the last frame must only still look like a proposal (hysteresis).
        for d in refined:
            if d is not None and d.score >= margin_score(FAR_PROPOSAL_MARGIN) and self.far.on_ground([d.box])[0]:
                found.append(d)
        # Verification moves boxes: two hits now sharing most of their columns and rows are one
        # person (a whole-body and a lower-body window), whatever their IoU.
        out = []
        for d in sorted(found, key=lambda d: -d.score):
            if not any(_shared(d.box, k.box, 0) > 0.5 and _shared(d.box, k.box, 1) > 0.5 for k in out):
                out.append(d)
        return out


class StereoSequenceDetector:
    """The stereo detector over one rig's consecutive frames, its far search spread over them.

    Each frame runs the stereo stage whole and one of ``phases`` groups of far levels (round
    robin, groups of about equal HOG area, ``FarPeopleSearch.phases``); the far people kept in
    the previous frame are re-verified at their own scale near their box in every frame
    (``FarPeopleSearch.refine``), so a tracked person is not lost between two passes of its
    level. ``phases`` 1: the whole far search every frame. ``detect`` as
    :meth:`StereoPersonDetector.detect`, for the next frame.
    """

    def __init__(self, detector: StereoPersonDetector, phases: int = FAR_PHASES):
        if not 1 <= phases <= 16:
            raise ValueError(f"phases: must be within [1, 16], got {phases!r}")
        self.detector = detector
        self.groups = detector.far.phases(phases)
        self._frame = 0
        self._far_people: list[Detection] = []

    @property
    def rig(self) -> StereoRig:
        """Return the rig of the detector."""
        return self.detector.rig

    def detect(self, left: np.ndarray, right: np.ndarray, rectilinear: np.ndarray) -> dict:
        """Detect people in the next frame (rectified pair, raw rectilinear image); detections per view."""
        found, far = self.detector.detect_frame(left, right, rectilinear, self.groups[self._frame % len(self.groups)],
                                                self._far_people)
        self._frame += 1
        # All verified far people are remembered, also those the merge drops in this frame (a
        # stereo box over them, a disparity spike): one frame's drop must not end the track.
        self._far_people = far
        return found


def _widened_runs(runs: list[np.ndarray], profile: np.ndarray) -> list[tuple[int, int]]:
    """Return the (first, last) column of each core run, widened over its object's adjacent upright columns.

    A person's tallest columns are those through its legs; beside them a column holds the torso
    and an arm alone (about 40 % of the tallest), under the core share: the core spans the legs
    (0.2 m side-on in mid-stance), the person is as wide as its upper body. A run is widened
    while the next column still holds ``CELL_MIN_M`` of vertical extent (``profile``, per
    column), up to the lowest column between it and the neighbouring run, which neither takes.
    """
    upright = profile >= CELL_MIN_M
    out = []
    for i, run in enumerate(runs):
        lo = 0 if i == 0 else _valley(profile, runs[i - 1][-1], run[0]) + 1
        hi = len(profile) - 1 if i == len(runs) - 1 else _valley(profile, run[-1], runs[i + 1][0]) - 1
        first, last = int(run[0]), int(run[-1])
        while first > lo and upright[first - 1]:
            first -= 1
        while last < hi and upright[last + 1]:
            last += 1
        out.append((first, last))
    return out


def _valley(profile: np.ndarray, left_end: int, right_start: int) -> int:
    """Return the lowest column strictly between two runs, or ``right_start`` when they touch (a top jump)."""
    if right_start - left_end < 2:
        return right_start
    return left_end + 1 + int(np.argmin(profile[left_end + 1:right_start]))


def _shared(a, b, axis: int) -> float:
    """Overlap of boxes ``a`` and ``b`` along ``axis`` (0: columns, 1: rows), relative to the shorter."""
    lo, hi = max(a[axis], b[axis]), min(a[axis] + a[axis + 2], b[axis] + b[axis + 2])
    return max(0.0, hi - lo) / max(min(a[axis + 2], b[axis + 2]), 1e-9)


def _covered(d: Detection, others) -> bool:
    x, y, w, h = d.box
    cx, cy = x + w / 2, y + h / 2
    return any(o.box[0] <= cx <= o.box[0] + o.box[2] and o.box[1] <= cy <= o.box[1] + o.box[3] for o in others)


def _grey(image: np.ndarray) -> np.ndarray:
    if image.ndim == 3:
        return cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
    return image
