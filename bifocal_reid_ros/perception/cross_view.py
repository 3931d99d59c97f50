"""Same person, same track id in both views: cross-view association through the rig geometry.

Approach: a rectilinear box's foot point (bottom centre) is unprojected into a ray of the
rectilinear optical frame and intersected with the ground plane known from the mounting
(height above the ground, pitch toward it): that gives the person's depth Z. Points along
the box's edges are placed at that depth (a fronto-parallel plane through the person),
transformed into the fisheye frame with the rig extrinsics (``X_rect = R X_fish + t``) and
projected with the fisheye-side camera model - the raw Mei fisheye or the dewarped
pinhole, which shares the fisheye's optical frame. Their bounding box, clipped to that
image, is where the person should appear; rectilinear and fisheye boxes are then paired
by the Hungarian method on 1 - IoU, pairs below ``min_iou`` not allowed.

The ground plane is a flat-ground assumption; a box whose foot ray does not meet the ground
(foot above the horizon) is not associated and keeps an id of its own. Disparity would
remove the assumption but exists only inside the rectified overlap; the ground plane works
wherever the foot is visible, which is where association matters (people entering and
leaving the overlap).

``BifocalTracker`` runs one ``Tracker`` per view and maps per-view track ids to shared ids.
"""
from __future__ import annotations

import math
from typing import Mapping, Sequence

import numpy as np

from ..rig.camera_model import CameraModel
from ..rig.rig import Mounting, Rig
from .detection import Detection, iou_matrix
from .tracking import TrackedBox, Tracker, TrackerSettings, match

RECTILINEAR, FISHEYE = "rectilinear", "fisheye"
VIEWS = (FISHEYE, RECTILINEAR)
_EDGE_SAMPLES = 7


def ground_up(mounting: Mounting) -> np.ndarray:
    """Return the world's up vector in the rectilinear optical frame.

    Unit 'up' vector of the world in the rectilinear optical frame (x right, y down,
    z forward) for a rig pitched down by ``pitch_deg``.
    """
    b = math.radians(mounting.pitch_deg)
    return np.array([0.0, -math.cos(b), -math.sin(b)])


def _edge_points(box: Sequence[float]) -> np.ndarray:
    x, y, w, h = box
    t = np.linspace(0.0, 1.0, _EDGE_SAMPLES)
    xs, ys = x + t * w, y + t * h
    return np.concatenate([np.stack([xs, np.full_like(xs, y)], -1), np.stack([xs, np.full_like(xs, y + h)], -1),
                           np.stack([np.full_like(ys, x), ys], -1), np.stack([np.full_like(ys, x + w), ys], -1)])


class CrossViewMatcher:
    """Pairs rectilinear and fisheye-side boxes of the same person (see the module doc)."""

    def __init__(self, rectilinear: CameraModel, fisheye: CameraModel, rotation, translation,
                 mounting: Mounting, min_iou: float = 0.3):
        if not 0.0 < min_iou <= 1.0:
            raise ValueError(f"min_iou: must be within (0, 1], got {min_iou!r}")
        self.rectilinear, self.fisheye = rectilinear, fisheye
        self.rotation = np.asarray(rotation, dtype=np.float64)
        self.translation = np.asarray(translation, dtype=np.float64).reshape(3)
        self.up, self.height_m = ground_up(mounting), mounting.height_m
        self.min_iou = min_iou

    @classmethod
    def from_rig(cls, rig: Rig, fisheye: CameraModel | None = None, min_iou: float = 0.3) -> "CrossViewMatcher":
        """Build the matcher from a rig.

        ``fisheye``: the camera of the fisheye-side images (e.g. the dewarped view, same
        optical frame as the raw fisheye); default the raw fisheye.
        """
        return cls(rig.rectilinear, fisheye or rig.fisheye, rig.rotation, rig.translation, rig.mounting, min_iou)

    def depth(self, box: Sequence[float]) -> float | None:
        """Return the depth of the ground point under a box, or None.

        Depth Z [m] of the ground point under the box's bottom centre, None if its ray
        does not go down to the ground.
        """
        x, y, w, h = box
        ray = self.rectilinear.unproject(np.array([[x + w / 2, y + h]]))[0]
        down = float(ray @ self.up)
        if not np.isfinite(down) or down > -1e-6:
            return None
        z = float(ray[2] * self.height_m / -down)
        return z if z > 0 else None

    def predict(self, box: Sequence[float]) -> tuple | None:
        """Predict where a rectilinear box's person appears in the fisheye-side image.

        Where the person of rectilinear ``box`` appears in the fisheye-side image, as
        (x, y, w, h) clipped to it; None when unknown or outside it.
        """
        z = self.depth(box)
        if z is None:
            return None
        rays = self.rectilinear.unproject(_edge_points(box))
        with np.errstate(divide="ignore", invalid="ignore"):
            points = rays * (z / rays[:, 2:3])
        in_fisheye = (points - self.translation) @ self.rotation  # R^T (X - t), row vectors
        pixels = self.fisheye.project(in_fisheye)
        pixels = pixels[np.isfinite(pixels).all(axis=1)]
        if not len(pixels):
            return None
        x0, y0 = np.maximum(pixels.min(axis=0), 0.0)
        x1, y1 = np.minimum(pixels.max(axis=0), [self.fisheye.width, self.fisheye.height])
        if x1 <= x0 or y1 <= y0:
            return None
        return (float(x0), float(y0), float(x1 - x0), float(y1 - y0))

    def match(self, rectilinear_boxes: Sequence[Sequence[float]],
              fisheye_boxes: Sequence[Sequence[float]]) -> list[tuple[int, int]]:
        """(rectilinear index, fisheye index) pairs of the same person."""
        predicted = [self.predict(b) for b in rectilinear_boxes]
        rows = [i for i, p in enumerate(predicted) if p is not None]
        if not rows or not len(fisheye_boxes):
            return []
        iou = iou_matrix([predicted[i] for i in rows], fisheye_boxes)
        cost = np.where(iou >= self.min_iou, 1.0 - iou, np.inf)
        finite = np.where(np.isfinite(cost), cost, 1e6)
        return [(rows[r], c) for r, c in match(finite)]


class BifocalTracker:
    """Per-view trackers with shared ids: a person tracked in both views carries one id.

    Ids come from one counter for all views. A track that gets confirmed while associated
    with a track of the other view takes that track's id. Two tracks that already have
    different ids are merged (both take the older id) only after ``link_frames``
    consecutive associations, so that one wrong association while people cross does not
    change ids; an id is never given to two live tracks of one view.
    """

    def __init__(self, views: Sequence[str], settings: TrackerSettings = TrackerSettings(),
                 matcher: CrossViewMatcher | None = None, link_frames: int = 3):
        unknown = [v for v in views if v not in VIEWS]
        if unknown or not views:
            raise ValueError(f"views: expected some of {', '.join(VIEWS)}, got {list(views)!r}")
        self.views = tuple(dict.fromkeys(views))
        self.trackers = {v: Tracker(settings) for v in self.views}
        self.reconfigure(settings, matcher, link_frames)
        self._ids: dict[str, dict[int, int]] = {v: {} for v in self.views}
        self._streaks: dict[tuple[int, int], int] = {}
        self._next_id = 1

    def reconfigure(self, settings: TrackerSettings, matcher: CrossViewMatcher | None, link_frames: int) -> None:
        """Apply new settings to the running tracks (ids and tracks are kept)."""
        if link_frames < 1:
            raise ValueError(f"link_frames: must be >= 1, got {link_frames!r}")
        for tracker in self.trackers.values():
            tracker.settings = settings
        self.matcher = matcher if {RECTILINEAR, FISHEYE} <= set(self.views) else None
        self.link_frames = link_frames

    def _new_id(self) -> int:
        self._next_id += 1
        return self._next_id - 1

    def _free_in(self, view: str, shared: int, local: int) -> bool:
        return all(g != shared or loc == local for loc, g in self._ids[view].items())

    def update(self, detections: Mapping[str, Sequence[Detection]], t: float) -> dict[str, list[TrackedBox]]:
        """Track the detections of one frame time per view; return tracked boxes with shared ids per view."""
        seen = {v: self.trackers[v].update(detections.get(v, ()), t) for v in self.views}
        for v in self.views:
            live = self.trackers[v].live_ids()
            self._ids[v] = {loc: g for loc, g in self._ids[v].items() if loc in live}
        pairs = []
        if self.matcher is not None:
            rect, fish = seen[RECTILINEAR], seen[FISHEYE]
            pairs = [(rect[i].track_id, fish[j].track_id)
                     for i, j in self.matcher.match([b.box for b in rect], [b.box for b in fish])]
        self._streaks = {p: self._streaks.get(p, 0) + 1 for p in pairs}
        for rl, fl in pairs:
            self._link(rl, fl)
        out = {}
        for v in self.views:
            ids = self._ids[v]
            for box in seen[v]:
                if box.track_id not in ids:
                    ids[box.track_id] = self._new_id()
            out[v] = [TrackedBox(ids[b.track_id], b.box, b.score) for b in seen[v]]
        return out

    def _link(self, rect_local: int, fish_local: int) -> None:
        ids = {RECTILINEAR: (rect_local, self._ids[RECTILINEAR].get(rect_local)),
               FISHEYE: (fish_local, self._ids[FISHEYE].get(fish_local))}
        (_, g_rect), (_, g_fish) = ids[RECTILINEAR], ids[FISHEYE]
        if g_rect is None and g_fish is None:
            shared = self._new_id()
        elif g_rect is None or g_fish is None:
            shared = g_rect if g_fish is None else g_fish
        elif g_rect != g_fish and self._streaks[(rect_local, fish_local)] >= self.link_frames:
            shared = min(g_rect, g_fish)
        else:
            return
        for view, (local, current) in ids.items():
            if current != shared and self._free_in(view, shared, local):
                self._ids[view][local] = shared
