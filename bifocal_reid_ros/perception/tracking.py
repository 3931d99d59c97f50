"""Per-view multi-person tracker: constant-velocity Kalman filter + Hungarian assignment.

Each track filters its box as state ``(cx, cy, w, h, vcx, vcy, vw, vh)`` [px, px/s] with a
constant-velocity model; noise scales with the box height, so near (large) and far (small)
people are filtered alike. Time steps come from the frame stamps, so dropped frames and
``use_sim_time`` replays predict correctly.

Per frame, every track is predicted to the frame time and detections are assigned to tracks
by ``scipy.optimize.linear_sum_assignment`` on the cost ``(1 - IoU) + d + |ln(h_det / h_pred)|``
(d: centre distance in predicted box heights). Pairs beyond ``max_distance`` or with a
height ratio above ``max_size_ratio`` are not allowed. The prediction carries a track
through a crossing: the other person's box is far from where this track is expected to be.

Lifecycle: a new track is tentative; after ``min_hits`` consecutive hits it is confirmed and
only then gets an id (ids count up from 1 and are never reused, so a new person always gets
a new id). A tentative track dies at its first miss, a confirmed one after more than
``max_misses`` consecutive misses (the prediction bridges the gap meanwhile).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np
from scipy.optimize import linear_sum_assignment

from .detection import Detection, iou_matrix

# Noise as fractions of the box height (DeepSORT-style weights, per second where a rate).
_MEASUREMENT_STD = 0.05     # box measurement [h]
_POSITION_STD = 0.05        # process noise on position [h / sqrt(s)]
_VELOCITY_STD = 0.5         # process noise on velocity [h / s / sqrt(s)]
_INITIAL_VELOCITY_STD = 1.0  # unknown velocity of a new track [h / s]
_FORBIDDEN = 1e6


@dataclass(frozen=True)
class TrackerSettings:
    """Settings of the tracker; out-of-range values raise ValueError."""

    min_hits: int = 3             # consecutive hits before a track is confirmed and gets an id
    max_misses: int = 5           # consecutive misses a confirmed track survives
    max_distance: float = 1.0     # largest centre distance of a match [predicted box heights]
    max_size_ratio: float = 1.5   # largest height ratio of a match (either way)

    def __post_init__(self):
        if self.min_hits < 1:
            raise ValueError(f"min_hits: must be >= 1, got {self.min_hits!r}")
        if self.max_misses < 0:
            raise ValueError(f"max_misses: must be >= 0, got {self.max_misses!r}")
        if not self.max_distance > 0:
            raise ValueError(f"max_distance: must be > 0, got {self.max_distance!r}")
        if not self.max_size_ratio >= 1.0:
            raise ValueError(f"max_size_ratio: must be >= 1, got {self.max_size_ratio!r}")


@dataclass(frozen=True)
class TrackedBox:
    """One tracked detection of a frame: confirmed track id, the detection's box and score."""

    track_id: int
    box: tuple      # the detection's (x, y, w, h) [px]
    score: float


class BoxFilter:
    """Constant-velocity Kalman filter on (cx, cy, w, h)."""

    def __init__(self, box: Sequence[float]):
        x, y, w, h = (float(v) for v in box)
        self.x = np.array([x + w / 2, y + h / 2, w, h, 0.0, 0.0, 0.0, 0.0])
        pos, vel = (_MEASUREMENT_STD * h) ** 2, (_INITIAL_VELOCITY_STD * h) ** 2
        self.P = np.diag([pos] * 4 + [vel] * 4)

    @property
    def box(self) -> tuple:
        """Return the filtered (x, y, w, h) box."""
        cx, cy, w, h = self.x[:4]
        return (cx - w / 2, cy - h / 2, w, h)

    def predict(self, dt: float) -> None:
        """Advance the filter by ``dt`` seconds (nothing for ``dt`` <= 0)."""
        if dt <= 0:
            return
        F = np.eye(8)
        F[:4, 4:] = dt * np.eye(4)
        h = max(self.x[3], 1.0)
        Q = np.diag([(_POSITION_STD * h) ** 2] * 4 + [(_VELOCITY_STD * h) ** 2] * 4) * dt
        self.x = F @ self.x
        self.P = F @ self.P @ F.T + Q

    def update(self, box: Sequence[float]) -> None:
        """Correct the filter with a measured box (x, y, w, h)."""
        x, y, w, h = (float(v) for v in box)
        z = np.array([x + w / 2, y + h / 2, w, h])
        R = np.eye(4) * (_MEASUREMENT_STD * max(h, 1.0)) ** 2
        S = self.P[:4, :4] + R
        K = np.linalg.solve(S, self.P[:4, :]).T  # P H^T S^-1 with H = [I 0]; S is symmetric
        self.x = self.x + K @ (z - self.x[:4])
        self.P = self.P - K @ self.P[:4, :]


@dataclass(eq=False)
class Track:
    """One track: its box filter, consecutive hits and misses, id once confirmed and last detection."""

    filter: BoxFilter
    hits: int = 1
    misses: int = 0
    track_id: int | None = None          # assigned on confirmation
    last: Detection | None = field(default=None)

    @property
    def confirmed(self) -> bool:
        """Return True once the track has an id."""
        return self.track_id is not None


def assignment_cost(predicted: Sequence[Sequence[float]], detected: Sequence[Sequence[float]],
                    max_distance: float, max_size_ratio: float) -> np.ndarray:
    """Return the cost of matching predicted to detected boxes.

    Cost of matching each predicted box (rows) to each detected box (columns); not
    allowed pairs cost more than any allowed one (``_FORBIDDEN``).
    """
    p = np.asarray(predicted, dtype=np.float64).reshape(-1, 4)
    d = np.asarray(detected, dtype=np.float64).reshape(-1, 4)
    ph = np.maximum(p[:, 3:4], 1.0)
    centre_p, centre_d = p[:, :2] + p[:, 2:] / 2, d[:, :2] + d[:, 2:] / 2
    distance = np.linalg.norm(centre_p[:, None, :] - centre_d[None, :, :], axis=-1) / ph
    log_ratio = np.abs(np.log(np.maximum(d[None, :, 3], 1.0) / ph))
    cost = (1.0 - iou_matrix(p, d)) + distance + log_ratio
    allowed = (distance <= max_distance) & (log_ratio <= math.log(max_size_ratio))
    return np.where(allowed, cost, _FORBIDDEN)


def match(cost: np.ndarray) -> list[tuple[int, int]]:
    """Minimum-cost (row, column) pairs, allowed pairs only."""
    if cost.size == 0:
        return []
    rows, cols = linear_sum_assignment(cost)
    return [(int(r), int(c)) for r, c in zip(rows, cols) if cost[r, c] < _FORBIDDEN]


class Tracker:
    """Tracks of one view. ``update(detections, t)`` once per frame, frame time ``t`` [s]."""

    def __init__(self, settings: TrackerSettings = TrackerSettings()):
        self.settings = settings
        self.tracks: list[Track] = []
        self._next_id = 1
        self._t: float | None = None

    def update(self, detections: Sequence[Detection], t: float) -> list[TrackedBox]:
        """Assign the frame's detections; return the confirmed tracks seen in this frame."""
        dt = 0.0 if self._t is None else t - self._t
        if dt < 0:
            raise ValueError(f"t: frame time {t} is before the previous frame's {self._t}")
        self._t = t
        for track in self.tracks:
            track.filter.predict(dt)
        s = self.settings
        cost = assignment_cost([tr.filter.box for tr in self.tracks], [d.box for d in detections],
                               s.max_distance, s.max_size_ratio)
        pairs = match(cost)
        matched_tracks = {r for r, _ in pairs}
        matched_detections = {c for _, c in pairs}
        for r, c in pairs:
            track = self.tracks[r]
            track.filter.update(detections[c].box)
            track.hits, track.misses, track.last = track.hits + 1, 0, detections[c]
        for r, track in enumerate(self.tracks):
            if r not in matched_tracks:
                track.hits, track.misses = 0, track.misses + 1
        self.tracks = [tr for tr in self.tracks
                       if tr.misses == 0 or (tr.confirmed and tr.misses <= s.max_misses)]
        self.tracks += [Track(BoxFilter(d.box), last=d) for c, d in enumerate(detections)
                        if c not in matched_detections]
        out = []
        for track in self.tracks:
            if track.misses:
                continue
            if not track.confirmed and track.hits >= s.min_hits:
                track.track_id, self._next_id = self._next_id, self._next_id + 1
            if track.confirmed:
                out.append(TrackedBox(track.track_id, track.last.box, track.last.score))
        return out

    def live_ids(self) -> set[int]:
        """Ids of the confirmed tracks still alive (seen now or being bridged)."""
        return {tr.track_id for tr in self.tracks if tr.confirmed}
