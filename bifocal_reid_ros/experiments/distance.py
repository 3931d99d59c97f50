"""(a) Rank-1 versus distance: the dewarped fisheye alone, the rectilinear alone, the multipath system.

A trial is one test identity at one PKU orientation (its camera-02 texture), rendered at
each distance with the identity's gallery height. Each view's crop of the true box is
ranked against the gallery of all test identities (ReidSetup). "fisheye" and "rectilinear"
use that view whatever it shows (a cut-off person included); "multipath" is the fusion
core's ``decide``: the path from visibility and probe size, in the overlap the fused
distances of both views and eq. (5) rejection with the single-frame stereo height (SGM on
the box) and its eq. (4) sigma; "multipath_no_height" is the same without the rejection.
Rank-1: the true identity is first.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..perception.fusion import PATH_OVERLAP, FusionSettings, ViewObservation, decide
from ..perception.height import HeightFilter
from ..stereo.sgm import SgmMatcher
from .height import estimator_for, sgm_height
from .identities import ReidSetup
from .scene import FISHEYE, RECTILINEAR, Scene

SYSTEMS = (FISHEYE, RECTILINEAR, "multipath_no_height", "multipath")
ORIENTATIONS = 8


def heading_for(orientation: int) -> float:
    """Heading [rad] that shows PKU ``orientation`` to a rig straight behind the person (-x)."""
    return math.pi + math.radians(-90.0 - 45.0 * (orientation - 1))


def trial_list(n_test: int, trials: int, seed: int) -> list[tuple[int, int]]:
    """(test identity index, orientation) pairs: every identity in turn, orientations at random."""
    rng = np.random.default_rng(seed)
    people = np.concatenate([rng.permutation(n_test) for _ in range(-(-trials // n_test))])[:trials]
    return [(int(k), int(rng.integers(1, ORIENTATIONS + 1))) for k in people]


def _rank(ranking, person_id: str):
    """1-based rank of ``person_id`` in ``ranking``, None when absent (rejected)."""
    return next((i + 1 for i, (pid, _) in enumerate(ranking) if pid == person_id), None)


@dataclass
class TrialResult:
    """One trial of the distance experiment: probe heights, the true identity's rank per system, path, heights."""

    distance: float
    person_id: str
    orientation: int
    height_px: dict          # view -> probe height [px] or None
    ranks: dict              # system -> rank of the true identity or None
    path: str
    true_height: float
    measured_height: float | None = None
    height_sigma: float | None = None
    rejected: int = 0
    fused: list = field(default_factory=list)  # overlap: fused ranking before rejection

    def as_dict(self) -> dict:
        """Return the trial as a dict."""
        return dict(self.__dict__)


def run_trial(scene: Scene, reid: ReidSetup, person, orientation: int, distance: float,
              rng: np.random.Generator, matcher: SgmMatcher, estimator, settings: FusionSettings) -> TrialResult:
    """Render one person at ``distance`` and rank the true identity by every system; return the trial."""
    truth = reid.heights[person.person_id]
    frame = scene.render(scene.person(person.person_id, person.appearance, distance, heading_for(orientation),
                                      truth), rng)
    views = scene.views(frame)
    seen = [v for v in (FISHEYE, RECTILINEAR) if views[v] is not None]
    rankings = dict(zip(seen, reid.rankings([views[v].crop for v in seen])))
    obs = {v: ViewObservation(views[v].box, views[v].height_px, rankings[v]) for v in seen}
    result = TrialResult(distance, person.person_id, orientation,
                         {v: views[v].height_px if views[v] else None for v in (FISHEYE, RECTILINEAR)},
                         {v: _rank(rankings[v], person.person_id) if v in rankings else None
                          for v in (FISHEYE, RECTILINEAR)}, "", truth)
    decision = decide(0, obs.get(FISHEYE), obs.get(RECTILINEAR), None, {}, settings)
    result.path = decision.path
    result.ranks["multipath_no_height"] = _rank(decision.ranking, person.person_id)
    if decision.path == PATH_OVERLAP:
        result.fused = decision.ranking  # both views fused, nothing rejected yet
        measured = sgm_height(scene, frame, matcher, estimator)
        if measured is not None:
            height = HeightFilter(max_age_s=1.0).update(0, 0.0, measured)
            result.measured_height, result.height_sigma = height.height, height.sigma
            decision = decide(0, obs[FISHEYE], obs[RECTILINEAR], height, reid.heights, settings)
    result.rejected = len(decision.rejected)
    result.ranks["multipath"] = _rank(decision.ranking, person.person_id)
    return result


def run_distance(scene: Scene, reid: ReidSetup, distances, trials: int, seed: int, progress=None) -> list[TrialResult]:
    """Every trial at every distance (the same trials at each distance: paired comparison)."""
    sizes = scene.sizes
    settings = FusionSettings(fisheye_size=sizes[FISHEYE], rectilinear_size=sizes[RECTILINEAR])
    matcher, estimator = SgmMatcher(), estimator_for(scene)
    plan = trial_list(len(reid.test), trials, seed)
    results = []
    for i, distance in enumerate(distances):
        rng = np.random.default_rng([seed, i])
        for t, (k, orientation) in enumerate(plan):
            results.append(run_trial(scene, reid, reid.test[k], orientation, float(distance), rng, matcher,
                                     estimator, settings))
            if progress:
                progress(i * len(plan) + t + 1, len(distances) * len(plan), "distance")
    return results


def rank1_table(results: list[TrialResult]) -> list[dict]:
    """Per distance: rank-1 [%] per system, mean probe height [px] per view, path counts."""
    rows = []
    for distance in sorted({r.distance for r in results}):
        at = [r for r in results if r.distance == distance]
        row = {"distance": distance, "trials": len(at)}
        for s in SYSTEMS:
            row[f"rank1_{s}"] = 100.0 * np.mean([r.ranks[s] == 1 for r in at])
        for v in (FISHEYE, RECTILINEAR):
            px = [r.height_px[v] for r in at if r.height_px[v] is not None]
            row[f"height_px_{v}"] = float(np.mean(px)) if px else None
        row["paths"] = {p: sum(r.path == p for r in at) for p in sorted({r.path for r in at})}
        errors = [r.measured_height - r.true_height for r in at if r.measured_height is not None]
        row["height_error_std"] = float(np.std(errors, ddof=1)) if len(errors) > 1 else None
        row["rejected_mean"] = float(np.mean([r.rejected for r in at]))
        rows.append(row)
    return rows


def working_range(distances, rank1, level: float) -> dict:
    """Return the distances around the best rank-1 where rank-1 stays above ``level``.

    Distances around the best rank-1 where rank-1 >= ``level`` [%] (linear interpolation at
    the crossings); ``open_low`` / ``open_high``: still above at the first / last distance.
    """
    d, r = np.asarray(distances, float), np.asarray(rank1, float)
    best = int(np.argmax(r))

    def edge(step):
        i = best
        while 0 <= i + step < len(r) and r[i + step] >= level:
            i += step
        j = i + step
        if not 0 <= j < len(r):
            return float(d[i]), True
        return float(d[i] + (d[j] - d[i]) * (r[i] - level) / (r[i] - r[j])), False
    low, open_low = edge(-1)
    high, open_high = edge(1)
    return {"best": float(r[best]), "best_distance": float(d[best]), "threshold": float(level),
            "low": low, "high": high, "open_low": open_low, "open_high": open_high}


def working_ranges(rows: list[dict], fraction: float) -> dict:
    """Return each system's working range at one common level.

    Per system, the working range at one level for all: ``fraction`` of the better single
    view's best rank-1 (a level per system's own best would favour the system whose best
    is inflated, e.g. by the idealised height rejection).
    """
    level = fraction * max(r[f"rank1_{v}"] for r in rows for v in (FISHEYE, RECTILINEAR))
    return {s: working_range([r["distance"] for r in rows], [r[f"rank1_{s}"] for r in rows], level)
            for s in SYSTEMS}


def overlap_gain(rows: list[dict]) -> list[dict]:
    """Where the multipath system took the overlap path: its rank-1 minus the better single view's."""
    out = []
    for row in rows:
        if row["paths"].get(PATH_OVERLAP, 0) * 2 > row["trials"]:
            single = max(row[f"rank1_{FISHEYE}"], row[f"rank1_{RECTILINEAR}"])
            out.append({"distance": row["distance"], "multipath": row["rank1_multipath"], "best_single": single,
                        "gain": row["rank1_multipath"] - single})
    return out
