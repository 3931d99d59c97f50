"""bifocal_experiment: end-to-end experiments of the multipath system on the simulator (ROS-free).

distance: rank-1 versus distance for the dewarped fisheye, the rectilinear and the multipath
system; height: stereo height error versus distance against eq. (4); rejection: candidates
rejected by eq. (5) and the effect on rank-1 (runs the distance experiment for its re-id
distances); all: the three. Each writes <name>.md, <name>.json and <name>.png into --out.
paper: the paper's experiments by their own protocols (resolution sweep on every re-id data set
present, overlap, working distance, candidate rejection; bifocal_reid_ros.experiments.paper),
written as paper.md, paper.json and plots into --out.
height_error: experiment 4, 3D and height error versus distance under realistic conditions
(calibration error, articulated people, sensor noise at 300 and 1000 lx) for each mounting,
light level and image region, single and track-filtered over 1 s and 3 s, against eqs.
(1)-(4); writes into --out/height_error/ (not part of 'all').
"""
from __future__ import annotations

import argparse
import json
import os
import shlex
import sys
import time
from pathlib import Path

from bifocal_reid_ros.cli.parser import ArgumentParser
from bifocal_reid_ros.cli.progress import progress_bar
from bifocal_reid_ros.experiments import report
from bifocal_reid_ros.experiments.distance import overlap_gain, rank1_table, run_distance, working_ranges
from bifocal_reid_ros.experiments.height import SIGMA_M_PX, SIGMA_ROW_PX, run_height
from bifocal_reid_ros.experiments import height_error
from bifocal_reid_ros.experiments.identities import ReidSetup, load_identities
from bifocal_reid_ros.experiments.paper import SECTIONS, PaperConfig, run_paper
from bifocal_reid_ros.experiments.rejection import gates_from_trials, rejection_counts, rerank
from bifocal_reid_ros.experiments.scene import BOX_SOURCES, DETECTOR_BOXES, Scene
from bifocal_reid_ros.sim.realism import PRESETS

EXPERIMENTS = ("distance", "height", "rejection", "all", "paper", "height_error")
DEFAULT_DATASET = Path("../shared/data/reid/pku_reid_62")
DEFAULT_REID_ROOT = Path("../shared/data/reid")
_PAPER_SECTIONS = {f.__name__.removesuffix("_section"): f for f in SECTIONS}
DISTANCES_M = (1.5, 2, 3, 4, 5, 6, 8, 10, 12, 15, 20, 25)


def _floats(text: str) -> list[float]:
    try:
        values = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {text!r}") from None
    if not values or min(values) <= 0:
        raise argparse.ArgumentTypeError(f"expected positive numbers, got {text!r}")
    return values


def build_parser() -> ArgumentParser:
    """Return the argument parser of bifocal_experiment."""
    p = ArgumentParser(prog="bifocal_experiment", description=__doc__)
    a = p.add_argument
    a("experiment", choices=EXPERIMENTS)
    a("--dataset", default=None, help=f"PKU-layout data set (default: {DEFAULT_DATASET} if present, "
      "else procedural people)")
    a("--seed", type=int, default=0, help="seed of the split, trials, noise and heights")
    a("--trials", type=int, default=31, help="probes (test identity x orientation) per distance")
    a("--scale", type=float, default=1.0, help="render a rig scaled by this factor (pixel counts scale "
      "with it: distance Z then looks like Z / scale on the full rig)")
    a("--out", default="docs/results/experiments", help="directory for the .md, .json and .png files")
    a("--format", choices=("markdown", "json"), default="markdown", help="what is printed on stdout")
    a("--feature", choices=("lomo", "gog"), default="lomo", help="re-id feature (XQDA metric)")
    a("--test-ids", type=int, default=None, help="test identities (default: half)")
    a("--distances", type=_floats, default=None,
      help=f"probe distances [m] (distance/rejection default: {','.join(f'{d:g}' for d in DISTANCES_M)}; "
      f"paper: {','.join(f'{d:g}' for d in PaperConfig.distances)})")
    a("--boxes", choices=BOX_SOURCES, default=DETECTOR_BOXES,
      help="person boxes of the re-id and height_error experiments: the image detector's (stereo backend) "
      "or, as the ablation, the renderer's true boxes")
    a("--height-distances", type=_floats, default=[2, 3, 4, 5, 6, 8, 10, 12, 15, 20],
      help="distances for the height experiment [m]")
    a("--tracks", type=int, default=8, help="height: tracks per distance")
    a("--frames", type=int, default=5, help="height: frames per track")
    a("--rejection-distances", type=_floats, default=[3, 5, 8],
      help="rejection: distances of the distance experiment whose heights gate (the middle one also "
      "for the assumed errors)")
    a("--threshold", type=float, default=0.5,
      help="working range: rank-1 level as a fraction of the better single view's best")
    a("--error-distances", type=_floats, default=list(height_error.DISTANCES_M),
      help="height_error: ground distances from the rig [m]")
    a("--error-tracks", type=int, default=height_error.DEFAULT_TRACKS,
      help="height_error: tracks (3 s each) per condition, track j using calibration draw j")
    a("--mountings", default=",".join(height_error.MOUNTINGS),
      help=f"height_error: comma-separated mountings out of {', '.join(height_error.MOUNTINGS)}")
    a("--lux", type=_floats, default=list(height_error.LUX_LEVELS), help="height_error: light levels [lx]")
    a("--regions", default=",".join(height_error.REGIONS),
      help=f"height_error: comma-separated image regions out of {', '.join(height_error.ALL_REGIONS)}")
    a("--realism", choices=tuple(PRESETS), default="realistic",
      help="height_error: simulator realism (ideal: the ablation with exact calibration, cylinders, ideal sensor)")
    a("--progress", action="store_true", help="progress bar even when stderr is no terminal")
    a("--reid-root", default=None, help=f"paper: folder of re-id data sets to sweep (default: {DEFAULT_REID_ROOT})")
    a("--splits", type=int, default=10, help="paper: random identity splits of the resolution sweep")
    a("--sweep-methods", nargs="+", default=["lomo+xqda", "gog+xqda"], help="paper: methods of the sweep")
    a("--errors-cm", type=_floats, default=[1, 2, 5, 10, 20],
      help="paper: height precisions e of the rejection [cm]")
    a("--gallery-size", type=int, default=316, help="paper: gallery and probe size of the rejection")
    a("--monte-carlo-trials", type=int, default=2000, help="paper: simulated galleries per e")
    a("--overlap-identities", type=int, default=PaperConfig.overlap_identities,
      help="paper: fine-detail identities of experiments 2/3 (each split tests half)")
    a("--overlap-splits", type=int, default=PaperConfig.overlap_splits,
      help="paper: random identity splits of experiments 2/3")
    a("--large-gallery", type=int, default=PaperConfig.large_gallery,
      help="paper: size of experiment 2's large gallery (test identities, PKU, further fine-detail ones)")
    a("--workers", type=int, default=PaperConfig.workers,
      help="paper: processes rendering experiments 2/3's frames (results do not depend on it)")
    a("--sections", default=",".join(_PAPER_SECTIONS),
      help=f"paper: comma-separated sections to run, of {','.join(_PAPER_SECTIONS)}")
    return p


def _height_error_options(args, dataset) -> dict:
    """Return run_height_error's keyword arguments from the command line (height_error and paper)."""
    return {"distances": args.error_distances, "mountings": tuple(m for m in args.mountings.split(",") if m),
            "lux_levels": tuple(args.lux), "regions": tuple(r for r in args.regions.split(",") if r),
            "tracks": args.error_tracks, "realism": PRESETS[args.realism], "boxes": args.boxes, "dataset": dataset}


def _height_error(args, dataset, command: str, out: Path, progress) -> str:
    """Run experiment 4 and write height_error.{md,json,png} into ``out``/height_error; the markdown."""
    realism = PRESETS[args.realism]
    start = time.perf_counter()
    rows = height_error.run_height_error(**_height_error_options(args, dataset), seed=args.seed, progress=progress)
    seconds = time.perf_counter() - start
    folder = out / "height_error"
    folder.mkdir(parents=True, exist_ok=True)
    height_error.height_error_plot(rows, folder / "height_error.png")
    notes = [f"Realism: {args.realism} ({json.dumps(realism.describe())})",
             f"{args.error_tracks} tracks per condition, each {height_error.TRACK_FRAMES} frames at "
             f"{height_error.RATE_HZ:.2f} Hz (3 s first to last; the 1 s filter: the middle "
             f"{height_error.SHORT_FRAMES}) walking across the line of sight at {height_error.WALK_MPS:g} m/s; "
             "track j of a mounting uses that mounting's calibration draw j (drawn errors per row in the JSON)",
             "People wear " + (f"random {dataset.name} identities (camera-02 images)" if dataset else
                               "procedural clothes"),
             "Boxes: " + ("the default stereo detector's (on the estimated rig; the detection with IoU >= "
                          f"{height_error.MATCH_IOU:g} against the true box is the person's, none: a missed frame)"
                          if args.boxes == DETECTOR_BOXES else "the renderer's true boxes (the ablation)"),
             "Rectified pair at dewarp_node's default scale (the fisheye's, as in the graph); disparity: SGM "
             "(project defaults) on the rectified torso band only, height and points from "
             "HeightEstimator with the mounting ground (of the estimated rig) and its default sigma_m 0.5 px, "
             "head-row sigma 1 px; HeightFilter over the middle 1 s and the whole 3 s",
             "Predictions: eqs. (1)-(4) with the same sigmas at the middle frame's true head; filters "
             "sigma / sqrt(frames), i.e. independent errors", f"Seed {args.seed}"]
    data = {"command": command, "run_time_s": seconds, "realism": realism.describe(), "boxes": args.boxes,
            "dataset": dataset.name if dataset else "procedural", "rows": rows}
    return _write(folder, "height_error", "3D and height error versus distance (experiment 4)", command, seconds,
                  notes, height_error.height_error_markdown(rows), data)


def _header(title: str, command: str, seconds: float, notes: list[str]) -> str:
    return "\n".join([f"# {title}", "", f"Command (from the repository root; {seconds:.0f} s on this run):", "",
                      "```", command, "```", ""] + [f"* {n}" for n in notes] + [""])


def _write(out: Path, name: str, title: str, command: str, seconds: float, notes, body: str, data: dict) -> str:
    text = _header(title, command, seconds, notes) + body + f"\n\n![{name}]({name}.png)\n"
    (out / f"{name}.md").write_text(text)
    (out / f"{name}.json").write_text(json.dumps(data, indent=1, default=float) + "\n")
    return text


def _cpu_seconds() -> float:
    """CPU time [s] of this process and its finished children (the paper's worker processes), all threads."""
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system


def _paper(args, dataset, command: str, out: Path) -> int:
    names = [n.strip() for n in args.sections.split(",") if n.strip()]
    unknown = sorted(set(names) - set(_PAPER_SECTIONS))
    if unknown or not names:
        print(f"error: --sections: unknown {unknown or 'none given'}; known: {','.join(_PAPER_SECTIONS)}",
              file=sys.stderr)
        return 1
    if min(args.splits, args.gallery_size, args.monte_carlo_trials, args.overlap_splits, args.workers) < 1 or \
            args.overlap_identities < 4:
        print("error: --splits, --gallery-size, --monte-carlo-trials, --overlap-splits and --workers must be >= 1, "
              "--overlap-identities >= 4", file=sys.stderr)
        return 1
    reid_root = Path(args.reid_root) if args.reid_root else DEFAULT_REID_ROOT
    config = PaperConfig(reid_root=reid_root if reid_root.is_dir() else None, dataset=dataset, seed=args.seed,
                         splits=args.splits, methods=tuple(args.sweep_methods), errors_cm=tuple(args.errors_cm),
                         gallery_size=args.gallery_size, monte_carlo_trials=args.monte_carlo_trials,
                         distances=tuple(args.distances or PaperConfig.distances),
                         overlap_identities=args.overlap_identities, overlap_splits=args.overlap_splits,
                         large_gallery=args.large_gallery, boxes=args.boxes, workers=args.workers, scale=args.scale,
                         feature=args.feature, height_error=_height_error_options(args, dataset))
    load = os.getloadavg()
    start, start_cpu = time.perf_counter(), _cpu_seconds()
    try:
        data, sections = run_paper(config, out, [_PAPER_SECTIONS[n] for n in names], progress_bar(args.progress))
    except (ValueError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    seconds, cpu_seconds = time.perf_counter() - start, _cpu_seconds() - start_cpu
    load = [round(v, 1) for v in load + os.getloadavg()]
    data["meta"] = {"command": command, "seed": args.seed, "dataset": dataset.name if dataset else "procedural",
                    "reid_root": str(reid_root), "run_time_s": seconds, "cpu_time_s": cpu_seconds,
                    "load_average_start_end": load}
    overlap = data.get("overlap", {})
    notes = [f"Seed {args.seed}; sweep: {args.splits} splits, methods {', '.join(args.sweep_methods)}; "
             f"experiments 2/3: {args.overlap_identities} fine-detail identities, {args.overlap_splits} splits, "
             f"{overlap.get('trials_per_distance', '–')} trials per distance, galleries "
             f"{overlap.get('gallery_size', '–')} and {args.large_gallery}, {args.feature}+XQDA, boxes "
             f"{args.boxes}, rig scale {args.scale:g}, PKU part {dataset.name if dataset else 'none'}; "
             f"rejection: s = {args.gallery_size}, {args.monte_carlo_trials} Monte-Carlo galleries per e",
             f"Run: {seconds / 60:.1f} min wall, {cpu_seconds / 60:.1f} CPU-minutes (all threads and "
             f"{args.workers} worker processes; {cpu_seconds / 120:.1f} min is the bound on 2 idle cores); "
             "load average (1, 5, 15 min) "
             f"{load[:3]} at the start, {load[3:]} at the end (the run's own work included)",
             "Section run times [s]: " + ", ".join(f"{s.key} {s.seconds:.0f}" for s in sections)]
    titles = {"sweep": "1. Resolution sweep (Fig. 8 protocol)", "overlap": "2. Overlap gain",
              "working_distance": "3. Working distance",
              "height_error": "4. 3D and height error versus distance (realistic conditions)",
              "rejection": "5. Candidate rejection (Fig. 13 protocol)"}
    body = "\n\n".join(f"## {titles.get(s.key, s.key)}\n\n{s.markdown}" for s in sections)
    text = _header("The paper's experiments by their own protocols", command, seconds, notes) + "\n" + body + "\n"
    (out / "paper.md").write_text(text)
    (out / "paper.json").write_text(json.dumps(data, indent=1, default=float) + "\n")
    print(json.dumps(data, indent=1, default=float) if args.format == "json" else text)
    return 0


def main(argv=None) -> int:
    """Run the bifocal_experiment command; return its exit code (0 on success, 1 for bad arguments or data)."""
    argv = sys.argv[1:] if argv is None else list(argv)
    args = build_parser().parse_args(argv)
    command = "python -m bifocal_reid_ros.cli.experiment " + shlex.join(argv)
    dataset = Path(args.dataset) if args.dataset else (DEFAULT_DATASET if DEFAULT_DATASET.is_dir() else None)
    if dataset is not None and not dataset.is_dir():
        print(f"error: --dataset {dataset}: not a directory", file=sys.stderr)
        return 1
    if args.experiment == "paper":
        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        return _paper(args, dataset, command, out)
    if args.trials < 1 or args.tracks < 1 or args.frames < 1 or not 0 < args.threshold < 1:
        print("error: --trials, --tracks and --frames must be >= 1 and --threshold within (0, 1)", file=sys.stderr)
        return 1
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    progress = progress_bar(args.progress)
    if args.experiment == "height_error":
        try:
            print(_height_error(args, dataset, command, out, progress))
        except ValueError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 1
        return 0
    try:
        scene = Scene(args.scale, boxes=args.boxes)
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    notes = [f"Data: {dataset.name} (cam-02 textures rendered, cam-01 images enrolled)" if dataset else
             "Data: procedural people (no data set found): a pipeline check, not re-id figures",
             f"Rig: default bifocal rig at {scene.rig.mounting.height_m:g} m, pitch "
             f"{scene.rig.mounting.pitch_deg:g} deg, rendered at scale {args.scale:g}" +
             ("" if args.scale == 1 else f" (pixel counts of the full rig at distance / {args.scale:g})"),
             f"Seed {args.seed}"]
    meta = {"command": command, "dataset": dataset.name if dataset else "procedural", "scale": args.scale,
            "seed": args.seed, "feature": args.feature}
    printed, payload = [], {}
    run = args.experiment
    trials = None
    if run in ("distance", "rejection", "all"):
        start = time.perf_counter()
        try:
            reid = ReidSetup(load_identities(dataset, args.seed), args.seed, args.feature, args.test_ids)
        except (ValueError, OSError) as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 1
        trials = run_distance(scene, reid, args.distances or DISTANCES_M, args.trials, args.seed, progress)
        rows = rank1_table(trials)
        ranges = working_ranges(rows, args.threshold)
        gains = overlap_gain(rows)
        seconds = time.perf_counter() - start
        distance_notes = notes + [
            f"{args.feature}+XQDA trained on {len(reid.train)} identities; gallery: all enrolled images of "
            f"the {len(reid.test)} other (test) identities, person distance = smallest over its images",
            f"{args.trials} probes per distance (each test identity in turn, random orientation); one "
            f"rank-1 miss is {100 / args.trials:.1f} points",
            "Gallery heights drawn from N(1.75, 0.07) m (PKU has no heights); the probe is rendered "
            "with its identity's height",
            ("Boxes: the image detector's (stereo backend, its best detection per view; no box: a miss); "
             "the height is measured by SGM on its rectilinear box of a rigid cylinder with exact calibration"
             if args.boxes == DETECTOR_BOXES else
             "Boxes: the renderer's true boxes (ablation); the height measured on the true box of a rigid "
             "cylinder with exact calibration is millimetres (height.md), far below a real system's, so "
             "'multipath' (with height rejection) is an upper bound") +
            "; 'multipath, no height rejection' isolates the path choice and the score fusion"]
        data = dict(meta, run_time_s=seconds, rows=rows, working_range=ranges, overlap_gain=gains,
                    threshold=args.threshold, trials=[t.as_dict() for t in trials])
        if run != "rejection":
            report.distance_plot(rows, out / "distance.png")
            printed.append(_write(out, "distance", "Rank-1 versus distance", command, seconds, distance_notes,
                                  report.distance_markdown(rows, ranges, gains), data))
            payload["distance"] = data
    if run in ("height", "all"):
        start = time.perf_counter()
        people = load_identities(dataset, args.seed)
        rows = [r.as_dict() for r in run_height(scene, people, args.height_distances, args.tracks, args.frames,
                                                args.seed, progress=progress)]
        seconds = time.perf_counter() - start
        report.height_plot(rows, out / "height.png")
        data = dict(meta, run_time_s=seconds, sigma_m_px=SIGMA_M_PX, sigma_row_px=SIGMA_ROW_PX, rows=rows)
        printed.append(_write(out, "height", "Height error versus distance", command, seconds, notes + [
            f"{args.tracks} tracks of {args.frames} frames per distance (walking sideways at 1 m/s, 10 Hz)",
            f"Estimator sigma (eq. 4): sigma_m = {SIGMA_M_PX} px, head row sigma = 1/sqrt(12) px; "
            "'true_depth': rendered depth with one N(0, sigma_m) disparity offset per frame"],
            report.height_markdown(rows), data))
        payload["height"] = data
    if run in ("rejection", "all"):
        start = time.perf_counter()
        distances = args.rejection_distances
        gates = gates_from_trials(trials, distances, distances[len(distances) // 2])
        counts = rejection_counts(gates, seed=args.seed)
        reranked = rerank(trials, gates, seed=args.seed)
        seconds = time.perf_counter() - start
        report.rejection_plot(counts, reranked, out / "rejection.png")
        data = dict(meta, run_time_s=seconds, gates=[g.__dict__ for g in gates], counts=counts, rerank=reranked)
        printed.append(_write(out, "rejection", "Candidate rejection by height", command, seconds, notes + [
            "Re-id distances and measured heights from the distance experiment's overlap trials (same "
            "arguments); its run time is not included above"], report.rejection_markdown(counts, reranked), data))
        payload["rejection"] = data
    print(json.dumps(payload, indent=1, default=float) if args.format == "json" else "\n\n".join(printed))
    return 0


if __name__ == "__main__":
    sys.exit(main())
