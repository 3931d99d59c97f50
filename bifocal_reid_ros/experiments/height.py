"""(b) Stereo height error versus distance, single frame and filtered over a track, against eq. (4).

A track: the person walks sideways across the rig's axis at ``WALK_MPS`` for ``frames``
frames at ``RATE_HZ``, starting at a random lateral offset, so each frame shows it at a new
image position (fresh matching errors). Per frame, two measurements of the true box with
the HeightEstimator (ground from the mounting):

* ``sgm``: the rectified pair matched by SgmMatcher in ROI mode on the person's box;
* ``true_depth``: the disparity of the rendered depth, shifted by one offset drawn from
  N(0, sigma_m) per frame: the per-measurement matching error eq. (1) models (independent
  per-pixel noise would average out in the box median).

The estimator reports eq. (4)'s sigma with ``sigma_m`` and a head-row sigma of 1/sqrt(12) px
(the true box's edge is only quantised to whole pixels). HeightFilter combines a track's
frames; its sigma is sigma / sqrt(n) when the errors are independent.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..perception.height import HeightError, HeightEstimator, HeightFilter, HeightMeasurement, HeightSettings
from ..stereo.sgm import SgmMatcher
from .identities import MU_HEIGHT_M, SIGMA_HEIGHT_M
from .scene import RECTILINEAR, Scene

SIGMA_M_PX = 0.5
SIGMA_ROW_PX = 1.0 / math.sqrt(12.0)
WALK_MPS = 1.0
RATE_HZ = 10.0
METHODS = ("sgm", "true_depth")


def estimator_for(scene: Scene, sigma_m_px: float = SIGMA_M_PX, **settings) -> HeightEstimator:
    """Return a height estimator for the scene's rig with the experiments' sigmas.

    ``settings``: further HeightSettings fields (default: the graph's, for articulated people
    on a calibrated rig).
    """
    return HeightEstimator(scene.rig.rectilinear, scene.rig.mounting,
                           HeightSettings(sigma_m_px=sigma_m_px, sigma_row_px=SIGMA_ROW_PX, **settings))


def sgm_height(scene: Scene, frame, matcher: SgmMatcher, estimator: HeightEstimator,
               box=None) -> HeightMeasurement | None:
    """Height of the frame's person from SGM disparity on its rectilinear box; None when there is none.

    ``box``: the person's box in the raw rectilinear image (e.g. the detector's); default the true box.
    """
    if box is None:
        people = frame.people[RECTILINEAR]
        if not people:
            return None
        box = people[0].box
    left, right = scene.rectifier.apply(frame.rectilinear, frame.fisheye)
    try:
        rectified = estimator.rectified_box(box, scene.geometry, left.shape[1], left.shape[0])
        disparity = matcher.compute_boxes(left, right, [rectified])
        return estimator.measure(disparity, scene.geometry, box, matcher.params.min_disparity)
    except HeightError:
        return None


def true_depth_height(scene: Scene, frame, offset_px: float, estimator: HeightEstimator) -> HeightMeasurement | None:
    """Height from the rendered depth's disparity shifted by ``offset_px``; None when there is none."""
    people = frame.people[RECTILINEAR]
    if not people:
        return None
    g = scene.geometry
    depth = frame.depth[RECTILINEAR]
    disparity = np.where(np.isfinite(depth), g.fx * g.baseline_m / depth, 0.0).astype(np.float32)
    rectified = scene.rectifier.apply_left(disparity)
    rectified = np.where(rectified > 0, rectified + np.float32(offset_px), np.float32(-1.0))
    try:
        return estimator.measure(rectified, g, people[0].box, 0.0)
    except HeightError:
        return None


@dataclass(frozen=True)
class HeightRow:
    """Statistics at one distance for one method (errors in metres)."""

    distance: float
    method: str
    frames: int
    tracks: int
    mean_error: float
    std_error: float
    sigma_model: float           # mean single-frame sigma the estimator reports (eq. 4)
    filtered_mean_error: float
    filtered_std_error: float
    filtered_sigma_model: float  # mean HeightFilter sigma over the tracks
    failed: int                  # frames without a measurement

    def as_dict(self) -> dict:
        """Return the row as a dict."""
        return dict(self.__dict__)


def _row(distance, method, per_track, failed) -> HeightRow:
    singles = [(m.height - truth, m.sigma) for track in per_track for m, truth in track]
    filtered = []
    for track in per_track:
        if not track:
            continue
        f = HeightFilter(max_age_s=math.inf)
        for k, (m, truth) in enumerate(track):
            last = f.update(0, k / RATE_HZ, m)
        filtered.append((last.height - truth, last.sigma))
    e, s = np.array(singles).reshape(-1, 2).T
    fe, fs = np.array(filtered).reshape(-1, 2).T
    nan = float("nan")

    def stat(values, fn):
        return float(fn(values)) if values.size > 1 else nan
    return HeightRow(distance, method, int(e.size), int(fe.size), stat(e, np.mean),
                     stat(e, lambda v: np.std(v, ddof=1)), stat(s, np.mean), stat(fe, np.mean),
                     stat(fe, lambda v: np.std(v, ddof=1)), stat(fs, np.mean), failed)


def run_height(scene: Scene, identities, distances, tracks: int, frames: int, seed: int,
               sigma_m_px: float = SIGMA_M_PX, methods=METHODS, progress=None) -> list[HeightRow]:
    """Per distance and method, the height error statistics over ``tracks`` tracks of ``frames`` frames."""
    # Rigid cylinders on the scene's exact rig: their top is the stature, the mounting is known exactly.
    estimator = estimator_for(scene, sigma_m_px, crown_over_stature_m=0.0, mounting_height_sigma_m=0.0,
                              mounting_pitch_sigma_deg=0.0)
    matcher = SgmMatcher()
    rows = []
    for i, distance in enumerate(distances):
        rng = np.random.default_rng([seed, i])
        results = {m: [] for m in methods}
        failed = {m: 0 for m in methods}
        for t in range(tracks):
            person = identities[int(rng.integers(len(identities)))]
            height = float(rng.normal(MU_HEIGHT_M, SIGMA_HEIGHT_M))
            direction = 1.0 if rng.random() < 0.5 else -1.0
            start = rng.uniform(-0.5, 0.5)
            track = {m: [] for m in methods}
            for k in range(frames):
                lateral = start + direction * WALK_MPS * k / RATE_HZ
                probe = scene.person(person.person_id, person.appearance, distance,
                                     direction * math.pi / 2.0, height, lateral)
                frame = scene.render(probe, rng)
                offset = float(rng.normal(0.0, sigma_m_px))
                for m in methods:
                    measured = sgm_height(scene, frame, matcher, estimator) if m == "sgm" else \
                        true_depth_height(scene, frame, offset, estimator)
                    if measured is None:
                        failed[m] += 1
                    else:
                        track[m].append((measured, height))
            for m in methods:
                results[m].append(track[m])
            if progress:
                progress(i * tracks + t + 1, len(distances) * tracks, "height")
        rows += [_row(float(distance), m, results[m], failed[m]) for m in methods]
    return rows
