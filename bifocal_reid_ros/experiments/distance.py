"""(a) Rank-1 versus distance: the dewarped fisheye alone, the rectilinear alone, the multipath system.

A trial is one test identity at one PKU orientation (its camera-02 texture), rendered at
each distance with the identity's gallery height. Each view's crop of its box (the image
detector's by default, the true box as an ablation: scene.py) is ranked against the
gallery of all test identities (ReidSetup); a view without a box misses. "fisheye" and "rectilinear"
use that view whatever it shows (a cut-off person included); "multipath" is the fusion
core's ``decide``: the path from visibility and probe size, in the overlap the fused
distances of both views and eq. (5) rejection with the single-frame stereo height (SGM on
the rectilinear box) and its eq. (4) sigma; "multipath_no_height" is the same without the rejection.
Rank-1: the true identity is first.
"""
from __future__ import annotations

import dataclasses
import math
import multiprocessing
from dataclasses import dataclass, field

import numpy as np

from ..perception.fusion import PATH_OVERLAP, FusionSettings, ViewObservation, choose_path, decide
from ..perception.height import HeightFilter, HeightMeasurement, TrackHeight
from ..sim.body import Body, Build
from ..stereo.sgm import SgmMatcher
from .height import estimator_for, sgm_height
from .identities import Identity, ReidSetup
from .scene import FISHEYE, RECTILINEAR, TRUE_BOXES, Scene

SYSTEMS = (FISHEYE, RECTILINEAR, "multipath_no_height", "multipath")
ORIENTATIONS = 8
ENROL_ORIENTATION = 3  # fine-detail people walk away from the rig (their one texture shows from every side)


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
    split: int = 0
    box_area_px: dict = field(default_factory=dict)  # view -> probe box area [px^2] or None

    def as_dict(self) -> dict:
        """Return the trial as a dict."""
        return dict(self.__dict__)


@dataclass
class Probe:
    """One rendered probe: what each view's box shows and, on the overlap path, the single-frame height."""

    distance: float
    person_id: str
    orientation: int
    true_height: float
    views: dict                      # view -> ViewCrop or None
    height: TrackHeight | None = None
    measurement: HeightMeasurement | None = None


def render_probe(scene: Scene, person, true_height: float, orientation: int, distance: float,
                 rng: np.random.Generator, matcher: SgmMatcher, estimator, settings: FusionSettings,
                 lateral: float = 0.0, body=None) -> Probe:
    """Render one person at ``distance`` and take each view's box; measure its height on the overlap path.

    The height: SGM on the rectilinear box (the detector's or the true one, as the scene's
    boxes), the single measurement through HeightFilter for its eq. (4) sigma.
    """
    frame = scene.render(scene.person(person.person_id, person.appearance, distance, heading_for(orientation),
                                      true_height, lateral, body), rng)
    views = scene.views(frame)
    probe = Probe(distance, person.person_id, orientation, true_height, views)
    seen = {v: ViewObservation(views[v].box, views[v].height_px, ()) for v in (FISHEYE, RECTILINEAR) if views[v]}
    if seen and choose_path(seen.get(FISHEYE), seen.get(RECTILINEAR), settings) == PATH_OVERLAP:
        box = None if scene.boxes == TRUE_BOXES else views[RECTILINEAR].box
        probe.measurement = sgm_height(scene, frame, matcher, estimator, box)
        if probe.measurement is not None:
            probe.height = HeightFilter(max_age_s=1.0).update(0, 0.0, probe.measurement)
    return probe


def _restricted(ranking, ids) -> tuple:
    return tuple(item for item in ranking if item[0] in ids)


def rank_probe(probe: Probe, reid: ReidSetup, settings: FusionSettings, rankings: dict | None = None,
               gallery_ids=None, split: int = 0) -> TrialResult:
    """Rank the probe's true identity by every system against ``reid``'s gallery.

    ``rankings`` (view -> ranking) reuses the views' rankings; ``gallery_ids`` restricts the
    gallery to those identities (a smaller gallery from the same metric).
    """
    views = probe.views
    seen = [v for v in (FISHEYE, RECTILINEAR) if views[v] is not None]
    if rankings is None:
        rankings = dict(zip(seen, reid.rankings([views[v].crop for v in seen]))) if seen else {}
    heights = reid.heights
    if gallery_ids is not None:
        rankings = {v: _restricted(r, gallery_ids) for v, r in rankings.items()}
        heights = {pid: h for pid, h in heights.items() if pid in gallery_ids}
    pid = probe.person_id
    result = TrialResult(probe.distance, pid, probe.orientation,
                         {v: views[v].height_px if views[v] else None for v in (FISHEYE, RECTILINEAR)},
                         {v: _rank(rankings[v], pid) if v in rankings else None for v in (FISHEYE, RECTILINEAR)},
                         "", probe.true_height, split=split,
                         box_area_px={v: float(views[v].box[2] * views[v].box[3]) if views[v] else None
                                      for v in (FISHEYE, RECTILINEAR)})
    if not seen:  # the detector found nobody: every system misses
        result.ranks.update(multipath_no_height=None, multipath=None)
        result.path = "none"
        return result
    obs = {v: ViewObservation(views[v].box, views[v].height_px, rankings[v]) for v in seen}
    decision = decide(0, obs.get(FISHEYE), obs.get(RECTILINEAR), None, {}, settings)
    result.path = decision.path
    result.ranks["multipath_no_height"] = _rank(decision.ranking, pid)
    if decision.path == PATH_OVERLAP:
        result.fused = decision.ranking  # both views fused, nothing rejected yet
        if probe.height is not None:
            result.measured_height, result.height_sigma = probe.height.height, probe.height.sigma
            decision = decide(0, obs[FISHEYE], obs[RECTILINEAR], probe.height, heights, settings)
    result.rejected = len(decision.rejected)
    result.ranks["multipath"] = _rank(decision.ranking, pid)
    return result


def _tools(scene: Scene):
    sizes = scene.sizes
    return (FusionSettings(fisheye_size=sizes[FISHEYE], rectilinear_size=sizes[RECTILINEAR]), SgmMatcher(),
            estimator_for(scene))


def run_distance(scene: Scene, reid: ReidSetup, distances, trials: int, seed: int, progress=None) -> list[TrialResult]:
    """Every trial at every distance (the same trials at each distance: paired comparison)."""
    settings, matcher, estimator = _tools(scene)
    plan = trial_list(len(reid.test), trials, seed)
    results = []
    for i, distance in enumerate(distances):
        rng = np.random.default_rng([seed, i])
        for t, (k, orientation) in enumerate(plan):
            person = reid.test[k]
            probe = render_probe(scene, person, reid.heights[person.person_id], orientation, float(distance), rng,
                                 matcher, estimator, settings)
            results.append(rank_probe(probe, reid, settings))
            if progress:
                progress(i * len(plan) + t + 1, len(distances) * len(plan), "distance")
    return results


LATERAL_M = 0.3  # probes stand up to this far left or right of the axis (fresh pixel phases)
ENROL_DISTANCES_M = (4.0, 7.0)  # the rectilinear view sees the person at 2-3 x gallery height there
ENROL_ATTEMPTS = 4


def _walking(rng: np.random.Generator) -> Body:
    return Body(Build.draw(rng), float(rng.uniform(0.0, 2.0 * math.pi)))


_TASK = None  # the task of the forked workers (set before the fork, so they inherit it and its scene)


def _run_task(item):
    return _TASK(item)


def in_workers(task, items: list, workers: int = 1, progress=None, label: str = "") -> list:
    """Return ``[task(item) for item in items]``, computed in ``workers`` forked processes (1: here).

    The workers inherit the caller's memory (scene caches, trained metrics), so ``task`` may
    be any callable; each item's result must not depend on which process computes it.
    """
    global _TASK
    if workers < 1:
        raise ValueError(f"workers: must be >= 1, got {workers!r}")
    out = []
    if workers == 1:
        results = map(task, items)
        pool = None
    else:
        _TASK = task
        pool = multiprocessing.get_context("fork").Pool(workers)
        results = pool.imap(_run_task, items)
    try:
        for n, result in enumerate(results):
            out.append(result)
            if progress:
                progress(n + 1, len(items), label)
    finally:
        if pool is not None:
            pool.close()
            pool.join()
            _TASK = None
    return out


def enrol_rendered(scene: Scene, people: list[Identity], seed: int, distances=ENROL_DISTANCES_M,
                   progress=None, workers: int = 1) -> list[Identity]:
    """Return ``people`` enrolled from the simulator, as the graph enrols from its camera.

    Per identity and distance one frame (articulated body at a random gait phase, the
    scene's boxes): the rectilinear crop is a gallery image, the dewarped fisheye crop a
    training image of the other camera, and the SGM heights on the overlap path go into the
    gallery height through HeightFilter, as a live-track enrolment stores height_node's track
    (its sigma holds the shared systematic part); none measured: the stature. An identity
    without any rectilinear box gets further frames (new gait phase and offset), up to
    ENROL_ATTEMPTS passes over ``distances``, as enrolment waits for a detection; then
    ValueError.
    """
    settings, matcher, estimator = _tools(scene)

    def enrol(n: int) -> Identity:
        person = people[n]
        enrolled, other, heights = [], [], []
        attempt = 0
        while not enrolled and attempt < ENROL_ATTEMPTS:
            for i, distance in enumerate(distances):
                rng = np.random.default_rng([seed, 104729, n, i, attempt])
                probe = render_probe(scene, person, person.height_m, ENROL_ORIENTATION, float(distance), rng,
                                     matcher, estimator, settings, float(rng.uniform(-LATERAL_M, LATERAL_M)),
                                     _walking(rng))
                if probe.views[RECTILINEAR] is not None:
                    enrolled.append(probe.views[RECTILINEAR].crop)
                if probe.views[FISHEYE] is not None:
                    other.append(probe.views[FISHEYE].crop)
                if probe.measurement is not None:
                    heights.append(probe.measurement)
            attempt += 1
        if not enrolled:
            raise ValueError(f"{person.person_id}: not found in any enrolment frame")
        gallery_height = None
        if heights:
            track = HeightFilter(max_age_s=math.inf)
            for k, m in enumerate(heights):
                last = track.update(0, float(k), m)
            gallery_height = (last.height, last.sigma)
        return dataclasses.replace(person, enrolled=tuple(enrolled), training=tuple(other) or tuple(enrolled),
                                   gallery_height=gallery_height)
    return in_workers(enrol, list(range(len(people))), workers, progress, "enrolment")


def run_splits(scene: Scene, setups: list[ReidSetup], distances, seed: int, progress=None,
               workers: int = 1) -> dict:
    """Experiments 2 and 3's trials: every identity of the splits' pool rendered once per distance.

    Each identity (its own stature, an articulated body at a random gait phase and lateral
    offset, walking away) is rendered once per distance and ranked in every split whose
    test half holds it: against that split's whole gallery (test identities and
    distractors) and against its test identities alone. Returns ``{"test": trials, "all":
    trials}`` (TrialResult with its split index).
    """
    settings, matcher, estimator = _tools(scene)
    pool = {p.person_id: p for reid in setups for p in reid.test}
    order = sorted(pool)
    tested = [{p.person_id for p in reid.test} for reid in setups]

    def trials(item: tuple) -> list:
        i, j = item
        person = pool[order[j]]
        rng = np.random.default_rng([seed, i, j])
        probe = render_probe(scene, person, person.height_m, ENROL_ORIENTATION, float(distances[i]), rng, matcher,
                             estimator, settings, float(rng.uniform(-LATERAL_M, LATERAL_M)), _walking(rng))
        seen = [v for v in (FISHEYE, RECTILINEAR) if probe.views[v] is not None]
        out = []
        for k, reid in enumerate(setups):
            if person.person_id in tested[k]:
                rankings = dict(zip(seen, reid.rankings([probe.views[v].crop for v in seen]))) if seen else {}
                out.append(("all", rank_probe(probe, reid, settings, rankings, split=k)))
                out.append(("test", rank_probe(probe, reid, settings, rankings, tested[k], split=k)))
        return out
    items = [(i, j) for i in range(len(distances)) for j in range(len(order))]
    out = {"test": [], "all": []}
    for results in in_workers(trials, items, workers, progress, "overlap probes"):
        for key, trial in results:
            out[key].append(trial)
    return out


def rank1_table(results: list[TrialResult]) -> list[dict]:
    """Per distance: rank-1 [%] per system, probe size per view, path counts.

    Also per system the standard deviation of rank-1 over the splits (``rank1_std_<system>``,
    None with one split), per view the share of trials with a box (``seen_<view>``) and its
    mean box height (``height_px_<view>``), and where both views have a box the mean ratio
    rectilinear / fisheye of box heights and areas (``pixel_ratio_height``, ``pixel_ratio_area``).
    """
    rows = []
    for distance in sorted({r.distance for r in results}):
        at = [r for r in results if r.distance == distance]
        row = {"distance": distance, "trials": len(at)}
        splits = sorted({r.split for r in at})
        for s in SYSTEMS:
            row[f"rank1_{s}"] = 100.0 * np.mean([r.ranks[s] == 1 for r in at])
            per_split = [100.0 * np.mean([r.ranks[s] == 1 for r in at if r.split == k]) for k in splits]
            row[f"rank1_std_{s}"] = float(np.std(per_split, ddof=1)) if len(splits) > 1 else None
        for v in (FISHEYE, RECTILINEAR):
            px = [r.height_px[v] for r in at if r.height_px[v] is not None]
            row[f"height_px_{v}"] = float(np.mean(px)) if px else None
            row[f"seen_{v}"] = 100.0 * len(px) / len(at)
        both = [r for r in at if r.height_px[FISHEYE] and r.height_px[RECTILINEAR]]
        row["pixel_ratio_height"] = float(np.mean([r.height_px[RECTILINEAR] / r.height_px[FISHEYE]
                                                   for r in both])) if both else None
        areas = [r for r in both if r.box_area_px.get(FISHEYE) and r.box_area_px.get(RECTILINEAR)]
        row["pixel_ratio_area"] = float(np.mean([r.box_area_px[RECTILINEAR] / r.box_area_px[FISHEYE]
                                                 for r in areas])) if areas else None
        row["paths"] = {p: sum(r.path == p for r in at) for p in sorted({r.path for r in at})}
        errors = [r.measured_height - r.true_height for r in at if r.measured_height is not None]
        row["height_error_std"] = float(np.std(errors, ddof=1)) if len(errors) > 1 else None
        row["height_error_mean"] = float(np.mean(errors)) if errors else None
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
