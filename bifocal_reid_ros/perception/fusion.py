"""Multipath fusion: per track, the path from visibility, score fusion, height rejection, identity.

Path rule (geometry, no distance thresholds): a view is usable for a track when its box lies
wholly inside the view (at least ``border_px`` from every edge) and the probe is at least
``min_height_fraction`` of the gallery height tall (smaller probes must be up-sampled too far).
Both usable: ``overlap``; only the dewarped fisheye: ``near``; only the rectilinear: ``long``.
When neither is usable the view with the taller probe decides (near for the fisheye, long for
the rectilinear), so a track seen at all always gets a path.

Fusion: each view's distances are divided by the median of that probe's listed distances
(the views' metrics have different scales; the median of a ranking is a robust scale of
"a typical wrong person"), then averaged over the views. A person missing from one view's
top-k is at least as far as that view's last listed entry: it takes that view's largest
normalised distance.

Rejection (eq. 5): with the track's filtered height h and sigma e, gallery people whose known
height lies outside [h - 2e, h + 2e] are dropped; people of unknown height are never dropped.
A gallery height with its own sigma s_g (measured at enrolment) widens the interval to
e = sqrt(e_track^2 + s_g^2), the sigma of the difference of two independent estimates, and
``height_floor_m`` f adds what neither sigma holds: e = sqrt(e_track^2 + s_g^2 + f^2). The
filter's sigma is the stereo noise and the mounting's calibration uncertainty (perception/height.py:
shared by a track's frames, so it stays in a live-track gallery height's sigma too). A gallery
height measured by the same rig shares that mounting error with the probe, so their difference
holds only its pitch part times the difference of the two distances: adding both sigmas as if
independent makes the gate wider than it has to be, never narrower (the conservative side;
telling the parts apart would need each height's distance in the gallery). Posture,
head bob, hair, shoes and the box's extent shift a person's measured height by centimetres
between two sightings (experiment 4 measures 2-4 cm RMS per measurement with true boxes on the
robot rig), and a gate narrower than that rejects the very person it should keep.
It is applied whenever the track has a height: measured in the overlap, it still holds when
the person walks on into the near or long range under the same track id.

Evidence over time (``TrackEvidence``): a tracked person is the same person from frame to
frame, so each person's fused score for a track is the median over the track's frames of the
last ``window_s`` seconds (a person missing from a frame's ranking takes that frame's largest
score, as across views), before the rejection and the decision. One frame's re-id of a small
or blurred probe is noisy; the median of ten frames is steadier, and unlike the mean one bad
frame (a cut box, a person missing from a view's top-k) does not drag it: a person walking in
from afar, whose older frames are the worse ones, is named as soon as most of the window is good
(the mean lost a fifth of the owner's frames in test_graph_image_detector's walk). A window of
about a second still follows a track the tracker hands over to another person within it.
``window_s`` 0 decides every frame alone.

Decision: the best remaining candidate, with confidence = (s2 - s1) / s2 from the best two
fused scores (1 when only one candidate is left). The track is unknown (empty person id)
when s1 > ``unknown_distance`` (the best is not clearly closer than a typical gallery
person) or the confidence is below ``min_confidence``.
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import Mapping, Sequence

import numpy as np

from ..rig.precision import keep_candidates
from .height import TrackHeight

PATH_NEAR, PATH_OVERLAP, PATH_LONG = "near", "overlap", "long"


@dataclass(frozen=True)
class ViewObservation:
    """One view's re-id of a track.

    One view's re-id of a track: box (x, y, w, h) in that view, probe height [px], ranking
    [(person_id, distance)] best first.
    """

    box: tuple
    probe_height_px: float
    ranking: tuple


@dataclass(frozen=True)
class FusionSettings:
    """Settings of the path rule and the decision (module docstring); view sizes in px."""

    fisheye_size: tuple = (1280, 960)       # dewarped fisheye view (width, height) [px]
    rectilinear_size: tuple = (1936, 1216)  # raw rectilinear image (width, height) [px]
    gallery_height_px: float = 128.0
    min_height_fraction: float = 0.5
    border_px: int = 1
    unknown_distance: float = 0.8
    min_confidence: float = 0.05
    height_floor_m: float = 0.04  # systematic height difference between two sightings [m] (module docstring)


@dataclass(frozen=True)
class Decision:
    """Identity decision of one track: path, person (empty when unknown), confidence, fused ranking."""

    track_id: int
    path: str
    person_id: str                  # "" when unknown
    confidence: float
    ranking: list                   # fused [(person_id, score)], best first, rejected removed
    rejected: list = field(default_factory=list)  # person ids rejected by height
    height: TrackHeight | None = None


def usable(obs: ViewObservation | None, size: tuple, settings: FusionSettings) -> bool:
    """Tell whether the view shows the whole person, large enough to compare with the gallery."""
    if obs is None:
        return False
    x, y, w, h = obs.box
    width, height = size
    b = settings.border_px
    whole = x >= b and y >= b and x + w <= width - b and y + h <= height - b
    return whole and obs.probe_height_px >= settings.min_height_fraction * settings.gallery_height_px


def choose_path(fisheye: ViewObservation | None, rectilinear: ViewObservation | None,
                settings: FusionSettings) -> str:
    """Choose near / overlap / long by the rule in the module docstring."""
    if fisheye is None and rectilinear is None:
        raise ValueError("choose_path: the track is in neither view")
    near_ok = usable(fisheye, settings.fisheye_size, settings)
    long_ok = usable(rectilinear, settings.rectilinear_size, settings)
    if near_ok and long_ok:
        return PATH_OVERLAP
    if near_ok != long_ok:
        return PATH_NEAR if near_ok else PATH_LONG
    if rectilinear is None or (fisheye is not None and fisheye.probe_height_px >= rectilinear.probe_height_px):
        return PATH_NEAR
    return PATH_LONG


def normalised(ranking: Sequence) -> dict:
    """person_id -> distance / median distance of the ranking."""
    distances = np.array([d for _, d in ranking], dtype=np.float64)
    if not np.all(np.isfinite(distances)) or np.any(distances < 0):
        raise ValueError(f"ranking: distances must be finite and >= 0, got {distances.tolist()}")
    scale = float(np.median(distances))
    scale = scale if scale > 0 else 1.0  # all zero: nothing to scale
    return {pid: d / scale for pid, d in ranking}


def fuse_rankings(rankings: Sequence[Sequence]) -> list:
    """Average of the normalised distances over the views; [(person_id, score)] best first."""
    views = [normalised(r) for r in rankings if len(r)]
    people = sorted({pid for v in views for pid in v})
    fused = [(pid, float(np.mean([v.get(pid, max(v.values())) for v in views]))) for pid in people]
    return sorted(fused, key=lambda item: (item[1], item[0]))


def reject_by_height(ranking: Sequence, gallery_heights: Mapping, height: float, sigma: float,
                     floor_m: float = 0.0):
    """Return (kept ranking, rejected person ids) by eq. (5); unknown heights are always kept.

    ``gallery_heights``: person_id -> height [m] (known exactly) or (height, sigma) [m];
    ``floor_m``: the error neither sigma holds, added in quadrature (module docstring).
    """
    known = [pid for pid, _ in ranking if pid in gallery_heights]
    stored = np.array([gallery_heights[p] if np.ndim(gallery_heights[p]) else (gallery_heights[p], 0.0)
                       for p in known], dtype=np.float64).reshape(-1, 2)
    e = np.sqrt(sigma ** 2 + stored[:, 1] ** 2 + floor_m ** 2)
    keep = dict(zip(known, keep_candidates(stored[:, 0], height, e)))
    kept = [(pid, s) for pid, s in ranking if keep.get(pid, True)]
    return kept, [pid for pid, _ in ranking if not keep.get(pid, True)]


class TrackEvidence:
    """Each track's fused rankings of the last ``window_s`` seconds, pooled by the median (module docstring)."""

    def __init__(self, window_s: float):
        if not window_s >= 0:
            raise ValueError(f"window_s: must be >= 0, got {window_s!r}")
        self.window_s = window_s
        self._frames = {}  # track id -> deque of (stamp [s], {person_id: fused score}, largest score)

    def pool(self, track_id: int, stamp: float, ranking: Sequence) -> list:
        """Add the track's fused ``ranking`` of ``stamp``; return the median over its window, best first."""
        frames = self._frames.setdefault(track_id, deque())
        if frames and stamp < frames[-1][0]:
            raise ValueError(f"track {track_id}: stamp {stamp:.9f} s is older than its last {frames[-1][0]:.9f} s")
        if ranking:
            scores = dict(ranking)
            frames.append((stamp, scores, max(scores.values())))
        while frames and frames[0][0] < stamp - self.window_s:
            frames.popleft()
        people = sorted({pid for _, scores, _ in frames for pid in scores})
        pooled = [(pid, float(np.median([scores.get(pid, largest) for _, scores, largest in frames])))
                  for pid in people]
        return sorted(pooled, key=lambda item: (item[1], item[0]))

    def expire(self, stamp: float):
        """Forget the tracks without a frame within the window before ``stamp``."""
        self._frames = {t: f for t, f in self._frames.items() if f and f[-1][0] >= stamp - self.window_s}


def decide(track_id: int, fisheye: ViewObservation | None, rectilinear: ViewObservation | None,
           height: TrackHeight | None, gallery_heights: Mapping, settings: FusionSettings,
           evidence: TrackEvidence | None = None, stamp: float = 0.0) -> Decision:
    """Decide the identity of one track from its views' re-id and its height (see the module docstring).

    With ``evidence`` the frame's fused ranking (at ``stamp`` [s]) is pooled with the track's
    earlier frames first; without, the frame is decided alone.
    """
    path = choose_path(fisheye, rectilinear, settings)
    views = {PATH_NEAR: [fisheye], PATH_LONG: [rectilinear], PATH_OVERLAP: [fisheye, rectilinear]}[path]
    ranking = fuse_rankings([v.ranking for v in views])
    if evidence is not None:
        ranking = evidence.pool(track_id, stamp, ranking)
    rejected = []
    if height is not None and math.isfinite(height.height) and math.isfinite(height.sigma):
        ranking, rejected = reject_by_height(ranking, gallery_heights, height.height, height.sigma,
                                             settings.height_floor_m)
    if not ranking:
        return Decision(track_id, path, "", 0.0, ranking, rejected, height)
    best = ranking[0][1]
    second = ranking[1][1] if len(ranking) > 1 else None
    confidence = 1.0 if second is None else ((second - best) / second if second > 0 else 0.0)
    known = best <= settings.unknown_distance and confidence >= settings.min_confidence
    return Decision(track_id, path, ranking[0][0] if known else "", confidence, ranking, rejected, height)
