"""The paper's experiments by their own protocols (``bifocal_experiment paper``).

Each section is one function ``(config, context, out, progress) -> Section`` in ``SECTIONS``;
``paper.json`` holds each section's ``data`` under its key (the shapes the issue fixes) and
its ``details`` under ``details[key]``; ``paper.md`` holds each section's markdown and plots.
``context`` carries results sections share (the trials of overlap and working distance).

Experiments 2 and 3 (``overlap``, ``working_distance``) share one protocol: a pool of
``overlap_identities`` fine-detail procedural people (sim/textures.py), enrolled from the
simulator; ``overlap_splits`` random halves of it are test identities (the metric trained on
the other half); each pool identity is rendered once per distance (single shot, articulated
body, its own stature) and ranked in every split that tests it, against the test
identities alone (31 with the default pool: the size of the PKU test half the other
experiments use) and against the large gallery (316: the test identities, every PKU
identity's camera-01 images and procedural people of the plain generator, enrolled with
second-camera copies of their texture, not rendered; easier than 316 real people, since
neither kind looks like the rendered fine-detail probes). Boxes: the image
detector's (scene.py), the true boxes only as the labelled ablation ``boxes="true"``.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..perception.fusion import PATH_OVERLAP
from ..reid.evaluation import SWEEP_LEVELS
from . import report
from .distance import enrol_rendered, rank1_table, run_splits
from .height_error import height_error_markdown, height_error_plot, run_height_error
from .identities import (MU_HEIGHT_M, SIGMA_HEIGHT_M, ReidSetup, fine_detail_identities, load_identities,
                         procedural_identities)
from .rejection import candidate_rejection
from .scene import DETECTOR_BOXES, FISHEYE, RECTILINEAR, Scene
from .sweep import SWEEP_METHODS, SWEEP_SPLITS, sweep_datasets

GALLERY_HEIGHT_PX = 128
OVERLAP_RANGE_M = (2.0, 12.0)
WITHIN_POINTS = 10.0
PATHS = (FISHEYE, RECTILINEAR)


@dataclass
class PaperConfig:
    """What the paper run does; the defaults are the full protocols."""

    reid_root: Path | None = None       # folder of re-id data sets (sweep)
    dataset: Path | None = None         # PKU-layout data set of the simulator experiments
    seed: int = 0
    splits: int = SWEEP_SPLITS
    methods: tuple = SWEEP_METHODS
    errors_cm: tuple = (1, 2, 5, 10, 20)
    gallery_size: int = 316
    mu_p: float = MU_HEIGHT_M
    sigma_p: float = SIGMA_HEIGHT_M
    monte_carlo_trials: int = 2000
    distances: tuple = (2, 3, 4, 6, 8, 10, 12, 16)
    overlap_identities: int = 62   # fine-detail pool of experiments 2/3; each split tests half
    overlap_splits: int = 3
    large_gallery: int = 316       # test half + PKU identities + plain procedural identities
    boxes: str = DETECTOR_BOXES
    workers: int = 2               # processes rendering experiments 2/3's frames (the 2-core target)
    scale: float = 1.0
    feature: str = "lomo"
    height_error: dict = field(default_factory=dict)  # run_height_error's keyword arguments


@dataclass
class Section:
    """One experiment's contribution to paper.json and paper.md."""

    key: str
    data: object
    markdown: str
    seconds: float
    details: dict = field(default_factory=dict)


def sweep_section(config: PaperConfig, context: dict, out: Path, progress=None) -> Section:
    """Experiment 1: rank-1 per resolution level on every re-id data set present."""
    start = time.perf_counter()
    found = sweep_datasets(config.reid_root, config.splits, config.seed, config.methods, progress) \
        if config.reid_root else {"datasets": {}, "unreadable": []}
    results = found["datasets"]
    if results:
        report.sweep_plot(results, out / "sweep.png")
    text = report.sweep_markdown(results, found["unreadable"], config.splits, config.seed) + \
        ("\n\n![resolution sweep](sweep.png)" if results else "")
    return Section("sweep", {name: r["rank1"] for name, r in results.items()}, text, time.perf_counter() - start,
                   {"levels": [f"{level:g}" for level in SWEEP_LEVELS], "unreadable": found["unreadable"],
                    "datasets": results})


def rejection_section(config: PaperConfig, context: dict, out: Path, progress=None) -> Section:
    """Experiment 5: rank where the candidate-rejection CMC reaches 100 %, per e."""
    start = time.perf_counter()
    rows = candidate_rejection(config.errors_cm, config.gallery_size, config.mu_p, config.sigma_p,
                               config.monte_carlo_trials, config.seed)
    report.rejection_cmc_plot(rows, out / "rejection_cmc.png")
    text = report.candidate_rejection_markdown(rows, config.gallery_size, config.mu_p, config.sigma_p,
                                               config.monte_carlo_trials) + "\n\n![rejection CMC](rejection_cmc.png)"
    data = {e: {"rank_wc": r["rank_wc"], "rank_monte_carlo": r["rank_monte_carlo"]} for e, r in rows.items()}
    return Section("rejection", data, text, time.perf_counter() - start,
                   {"gallery_size": config.gallery_size, "mu_p": config.mu_p, "sigma_p": config.sigma_p,
                    "monte_carlo_trials": config.monte_carlo_trials, "rows": rows})


def _gallery_composition(config: PaperConfig, pku: list) -> dict:
    """Identity counts of the experiments 2/3 protocol: pool, test half, the large gallery's parts."""
    test = config.overlap_identities // 2
    procedural = config.large_gallery - test - len(pku)
    if test < 2 or procedural < 0:
        raise ValueError(f"overlap: a pool of {config.overlap_identities} fine-detail identities and "
                         f"{len(pku)} PKU ones cannot make a gallery of {config.large_gallery}")
    return {"pool": config.overlap_identities, "test": test, "pku": len(pku), "procedural": procedural}


def _split_rows(config: PaperConfig, context: dict, progress) -> dict:
    """Run experiments 2 and 3's trials once for the sections that share them.

    Returns ``{"test": rows, "all": rows, "composition": ..., "trials": ..., "seconds": ...}``
    (rows of rank1_table for the test-identity gallery and the large gallery).
    """
    if "splits" not in context:
        start = time.perf_counter()
        scene = Scene(config.scale, boxes=config.boxes)
        pku = load_identities(config.dataset, config.seed) if config.dataset else []
        composition = _gallery_composition(config, pku)
        pool = enrol_rendered(scene, fine_detail_identities(config.overlap_identities, config.seed), config.seed,
                              progress=progress, workers=config.workers)
        extra = procedural_identities(composition["procedural"], config.seed)
        setups = [ReidSetup(pool, config.seed + k, config.feature, distractors=extra + pku)
                  for k in range(config.overlap_splits)]
        trials = run_splits(scene, setups, config.distances, config.seed, progress, config.workers)
        context["splits"] = {"test": rank1_table(trials["test"]), "all": rank1_table(trials["all"]),
                             "composition": composition, "trials": len(trials["test"]) // len(config.distances),
                             "seconds": time.perf_counter() - start}
    return context["splits"]


def _overlap_rows(rows: list[dict], gallery_size: int) -> dict:
    low, high = OVERLAP_RANGE_M
    keys = ("fisheye", "rectilinear", "multipath_no_height", "multipath")
    return {"gallery_size": gallery_size, "distances": {
        f"{r['distance']:g}": dict(
            {k: r[f"rank1_{k}"] for k in keys}, **{f"{k}_std": r[f"rank1_std_{k}"] for k in keys},
            overlap_path_share=r["paths"].get(PATH_OVERLAP, 0) / r["trials"],
            probe_px_fisheye=r["height_px_fisheye"], probe_px_rectilinear=r["height_px_rectilinear"],
            seen_fisheye=r["seen_fisheye"], seen_rectilinear=r["seen_rectilinear"],
            pixel_ratio_height=r["pixel_ratio_height"], pixel_ratio_area=r["pixel_ratio_area"],
            height_error_std_m=r["height_error_std"], height_error_mean_m=r["height_error_mean"])
        for r in rows if low <= r["distance"] <= high}}


def overlap_section(config: PaperConfig, context: dict, out: Path, progress=None) -> Section:
    """Experiment 2: rank-1 of each view alone, fused, and with the height gate across 2-12 m.

    Fine-detail identities, single shot, every split; gallery of the test identities and
    the large gallery (``large_gallery`` key).
    """
    found = _split_rows(config, context, progress)
    c = found["composition"]
    data = _overlap_rows(found["test"], c["test"])
    data.update(large_gallery=_overlap_rows(found["all"], c["test"] + c["pku"] + c["procedural"]),
                trials_per_distance=found["trials"], splits=config.overlap_splits, boxes=config.boxes,
                composition=c, identities="fine-detail procedural (sim/textures.py fine_detail_appearance)")
    report.overlap_plot(data, out / "overlap.png")
    text = report.overlap_markdown(data, config) + "\n\n![overlap](overlap.png)"
    return Section("overlap", data, text, found["seconds"])


def gallery_height_distance(rows: list[dict], view: str, gallery_px: float = GALLERY_HEIGHT_PX) -> float | None:
    """Distance [m] where ``view``'s probe is ``gallery_px`` tall.

    Z px / gallery_px (pinhole: px proportional to 1 / Z) at the measured distance whose probe
    height is closest to ``gallery_px``; None when the view never saw the probe.
    """
    measured = [(r["distance"], r[f"height_px_{view}"]) for r in rows if r[f"height_px_{view}"]]
    if not measured:
        return None
    z, px = min(measured, key=lambda m: abs(np.log(m[1] / gallery_px)))
    return float(z * px / gallery_px)


def rank1_within_distance(rows: list[dict], view: str, gallery_distance: float | None,
                          points: float = WITHIN_POINTS) -> dict:
    """Distance up to which ``view``'s rank-1 stays within ``points`` of its near value.

    Near value: the best rank-1 at distances where the probe is at least gallery height
    (the view sees all the gallery's detail), or the first distance when none is. From
    there outward, the first distance below ``near - points`` ends the range (linear
    interpolation); ``open``: still within at the last distance.
    """
    d = np.array([r["distance"] for r in rows], float)
    r1 = np.array([r[f"rank1_{view}"] for r in rows], float)
    near_at = np.flatnonzero(d <= gallery_distance) if gallery_distance else np.array([], int)
    i = int(near_at[np.argmax(r1[near_at])]) if near_at.size else 0
    near = float(r1[i])
    level = near - points
    while i + 1 < len(d) and r1[i + 1] >= level:
        i += 1
    if i + 1 == len(d):
        return {"near_rank1": near, "level": level, "distance_m": float(d[i]), "open": True}
    edge = d[i] + (d[i + 1] - d[i]) * (r1[i] - level) / (r1[i] - r1[i + 1])
    return {"near_rank1": near, "level": level, "distance_m": float(edge), "open": False}


def working_distance_section(config: PaperConfig, context: dict, out: Path, progress=None) -> Section:
    """Experiment 3: per path, the gallery-height distance and the rank-1-within-10-points distance.

    On experiment 2's trials (gallery of the test identities), every distance tried.
    """
    rows = _split_rows(config, context, progress)["test"]
    data, details = {}, {}
    for view in PATHS:
        gallery = gallery_height_distance(rows, view)
        within = rank1_within_distance(rows, view, gallery)
        data[view] = {"gallery_height_m": gallery, "rank1_within_10_points_m": within["distance_m"]}
        details[view] = within
    data["ratio_rectilinear_to_fisheye"] = {
        key: (data[RECTILINEAR][key] / data[FISHEYE][key] if data[FISHEYE][key] else None)
        for key in ("gallery_height_m", "rank1_within_10_points_m")}
    text = report.working_distance_markdown(data, details, config)
    return Section("working_distance", data, text, 0.0, details)


HEIGHT_ERROR_KEYS = ("distance_m", "region", "pitch_deg", "lux", "single_sigma_m", "track_1s_sigma_m",
                     "track_3s_sigma_m", "predicted_sigma_m")


def height_error_section(config: PaperConfig, context: dict, out: Path, progress=None) -> Section:
    """Experiment 4: 3D and height error versus distance under realistic conditions, against eqs. (1)-(4)."""
    start = time.perf_counter()
    rows = run_height_error(**config.height_error, seed=config.seed, progress=progress)
    height_error_plot(rows, out / "height_error.png")
    text = height_error_markdown(rows) + "\n\n![height error](height_error.png)"
    data = [{key: row[key] for key in HEIGHT_ERROR_KEYS} for row in rows]
    return Section("height_error", data, text, time.perf_counter() - start, {"rows": rows})


SECTIONS = [sweep_section, overlap_section, working_distance_section, height_error_section, rejection_section]


def run_paper(config: PaperConfig, out: Path, sections=SECTIONS, progress=None) -> tuple[dict, list[Section]]:
    """Every section in turn; returns (paper.json content, the sections)."""
    context, done = {}, []
    for section in sections:
        done.append(section(config, context, out, progress))
    data = {s.key: s.data for s in done}
    data["details"] = {s.key: s.details for s in done}
    data["seconds"] = {s.key: s.seconds for s in done}
    return data, done
