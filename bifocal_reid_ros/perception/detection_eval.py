"""Detector evaluation against the simulator's true boxes.

Detector evaluation against the simulator's true boxes: matching, precision, recall and AP at
IoU 0.5, per distance band and per view (evaluation only; no detector reads the truth).

A true person counts (must be found) when at least ``MIN_VISIBLE`` of it is visible (occlusion),
its box does not touch the image border (the whole person is in the view) and it is at least
``MIN_HEIGHT_PX`` tall; other true people are *ignored*: a detection on them is neither a hit
nor a false alarm. Detections are matched greedily by score to the unmatched truth of highest
IoU (>= ``iou``), as in PASCAL VOC (a second box on a counted person is a false alarm). A
matched detection belongs to its person's band; a false alarm to the band of the distance its
box implies for a person of 1.75 m (``f * 1.75 / h``).
AP is VOC's all-point interpolated area under the precision-recall curve.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .detection import Detection, iou_matrix

MIN_VISIBLE = 0.7
MIN_HEIGHT_PX = 24.0
REFERENCE_HEIGHT_M = 1.75


@dataclass(frozen=True)
class TruthBox:
    """One true person's box, its ground distance and whether it counts (module docstring)."""

    box: tuple              # (x, y, w, h) [px]
    distance_m: float       # ground distance from the rig
    counted: bool           # False: ignored (occluded, cut by the border, tiny)


def truth_box(box, distance_m: float, visible_fraction: float, width: int, height: int) -> TruthBox:
    """Return a true box with the counting rule of the module doc."""
    x, y, w, h = box
    inside = x > 0 and y > 0 and x + w < width and y + h < height
    return TruthBox(tuple(float(v) for v in box), float(distance_m),
                    bool(inside and visible_fraction >= MIN_VISIBLE and h >= MIN_HEIGHT_PX))


@dataclass
class BandCounts:
    """Scores and hit flags of the band's detections, and its number of counted true people."""

    scores: list = field(default_factory=list)
    hits: list = field(default_factory=list)
    truths: int = 0

    def add(self, other: "BandCounts") -> None:
        """Add the counts of ``other`` to these."""
        self.scores += other.scores
        self.hits += other.hits
        self.truths += other.truths

    def summary(self) -> dict:
        """Return truths, detections, hits, recall, precision and AP of the band (None where undefined)."""
        tp = int(sum(self.hits))
        n = len(self.hits)
        return {"truths": self.truths, "detections": n, "hits": tp,
                "recall": tp / self.truths if self.truths else None,
                "precision": tp / n if n else None,
                "ap": average_precision(self.scores, self.hits, self.truths)}


def band_of(distance_m: float, bands) -> int | None:
    """Index of the band [lo, hi) holding ``distance_m``, None outside all."""
    for i, (lo, hi) in enumerate(bands):
        if lo <= distance_m < hi:
            return i
    return None


def match_frame(detections: list[Detection], truths: list[TruthBox], bands, focal_px: float,
                iou: float = 0.5) -> list[BandCounts]:
    """Per band: the frame's detections as hits or false alarms, and its counted true people."""
    out = [BandCounts() for _ in bands]
    for t in truths:
        b = band_of(t.distance_m, bands)
        if t.counted and b is not None:
            out[b].truths += 1
    if not detections:
        return out
    order = np.argsort([-d.score for d in detections], kind="stable")
    overlap = iou_matrix([d.box for d in detections], [t.box for t in truths]) if truths else \
        np.zeros((len(detections), 0))
    taken = np.zeros(len(truths), bool)
    for i in order:
        d = detections[i]
        candidates = np.where(~taken & (overlap[i] >= iou))[0] if len(truths) else []
        if len(candidates):
            j = int(candidates[np.argmax(overlap[i, candidates])])
            taken[j] = True
            t = truths[j]
            if not t.counted:
                continue  # on an ignored person: neither hit nor false alarm
            b, hit = band_of(t.distance_m, bands), True
        else:
            if any(not truths[j].counted for j in np.where(overlap[i] >= iou)[0]):
                continue  # a second box on an ignored person: not judged
            b, hit = band_of(focal_px * REFERENCE_HEIGHT_M / max(d.box[3], 1e-6), bands), False
        if b is not None:
            out[b].scores.append(float(d.score))
            out[b].hits.append(hit)
    return out


def average_precision(scores, hits, truths: int) -> float | None:
    """VOC all-point interpolated AP; None without true people."""
    if truths == 0:
        return None
    if not len(scores):
        return 0.0
    order = np.argsort(-np.asarray(scores, dtype=np.float64), kind="stable")
    tp = np.cumsum(np.asarray(hits, dtype=np.float64)[order])
    fp = np.cumsum(1.0 - np.asarray(hits, dtype=np.float64)[order])
    recall = tp / truths
    precision = tp / np.maximum(tp + fp, 1e-12)
    r = np.concatenate([[0.0], recall, [1.0]])
    p = np.concatenate([[0.0], precision, [0.0]])
    p = np.maximum.accumulate(p[::-1])[::-1]
    steps = np.nonzero(r[1:] != r[:-1])[0]
    return float(np.sum((r[steps + 1] - r[steps]) * p[steps + 1]))
