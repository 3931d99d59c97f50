"""bifocal_eval: re-id CMC/mAP over random identity splits, with an optional resolution sweep.

Trains XQDA on the train half of every split (or applies ``--model`` to all identities),
prints a markdown table or JSON, and with ``--plots`` writes ``cmc.png`` (and ``sweep.png``).
Methods of feature ``onnx`` (e.g. ``onnx+cosine``) take the ONNX embedding file ``--onnx-model``.
"""
from __future__ import annotations

import json
import sys
import time
from pathlib import Path

from bifocal_reid_ros.cli.parser import ArgumentParser
from bifocal_reid_ros.cli.progress import progress_bar
from bifocal_reid_ros.reid.datasets import LAYOUTS, load_dataset
from bifocal_reid_ros.reid.evaluation import (DEFAULT_METHODS, RANKS, SWEEP_LEVELS, camera_pair,
                                              evaluate, fixed_trial, parse_methods, random_trials)
from bifocal_reid_ros.reid.features import make_extractor
from bifocal_reid_ros.reid.model_file import load_model

_SCORES = tuple(f"rank{r}" for r in RANKS) + ("mAP",)


def build_parser() -> ArgumentParser:
    """Return the argument parser of bifocal_eval."""
    p = ArgumentParser(prog="bifocal_eval", description=__doc__)
    p.add_argument("dataset", help="data set directory")
    p.add_argument("--layout", choices=LAYOUTS, help="data set layout (default: detected)")
    p.add_argument("--methods", nargs="+", default=None,
                   help=f"feature+metric names (default: {' '.join(DEFAULT_METHODS)}; "
                        "with --model: <feature>+xqda <feature>+euclidean)")
    p.add_argument("--trials", type=int, default=10, help="random identity splits")
    p.add_argument("--seed", type=int, default=0, help="seed of the splits")
    p.add_argument("--swap-cameras", action="store_true", help="gallery = camera 2, probe = camera 1")
    p.add_argument("--sweep", action="store_true",
                   help=f"also score at {'/'.join(map(str, SWEEP_LEVELS))} %% of the gallery resolution")
    p.add_argument("--model", help="trained model file: no training, every identity is tested")
    p.add_argument("--onnx-model", help="ONNX embedding file for the onnx feature")
    p.add_argument("--plots", help="directory for cmc.png and sweep.png")
    p.add_argument("--format", choices=("markdown", "json"), default="markdown")
    p.add_argument("--progress", action="store_true", help="progress bar even when stderr is no terminal")
    return p


def _cell(score: dict) -> str:
    return f"{score['mean']:.1f} ± {score['std']:.1f}"


def markdown(report: dict) -> str:
    """Return the evaluation ``report`` as markdown: a table of scores per method, and the sweep if any."""
    proto = report["protocol"]
    lines = [f"## Re-id evaluation: {report['dataset']['name']} ({report['dataset']['layout']})", "",
             proto["description"], "",
             "| method | " + " | ".join(s.replace("rank", "rank-") for s in _SCORES) + " |",
             "|---" * (len(_SCORES) + 1) + "|"]
    for name, scores in report["methods"].items():
        lines.append(f"| {name} | " + " | ".join(_cell(scores[s]) for s in _SCORES) + " |")
    if "sweep" in report:
        levels = list(next(iter(report["sweep"].values())))
        lines += ["", "### Resolution sweep: rank-1 (%) vs probe and gallery resolution", "",
                  "| method | " + " | ".join(f"{level} %" for level in levels) + " |",
                  "|---" * (len(levels) + 1) + "|"]
        for name, per_level in report["sweep"].items():
            lines.append(f"| {name} | " + " | ".join(_cell(per_level[level]["rank1"]) for level in levels) + " |")
    seconds = report["seconds"]
    lines += ["", f"Run time {seconds['total']:.0f} s (feature extraction: "
              + ", ".join(f"{f} {s:.0f} s" for f, s in seconds["features"].items()) + ")."]
    return "\n".join(lines) + "\n"


def plot(report: dict, directory: Path) -> None:
    """Plot the CMC curves of ``report`` into ``directory``."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    directory.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(figsize=(6, 4.5))
    for name, scores in report["methods"].items():
        ax.plot(range(1, len(scores["cmc"]) + 1), scores["cmc"], label=f"{name} ({scores['rank1']['mean']:.1f})")
    ax.set(xlabel="rank", ylabel="matching rate (%)", ylim=(0, 100), title=f"CMC: {report['dataset']['name']}")
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right")
    fig.tight_layout()
    fig.savefig(directory / "cmc.png", dpi=120)
    plt.close(fig)
    if "sweep" not in report:
        return
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for name, per_level in report["sweep"].items():
        levels = [float(level) for level in per_level]
        means = [s["rank1"]["mean"] for s in per_level.values()]
        stds = [s["rank1"]["std"] for s in per_level.values()]
        ax.errorbar(levels, means, yerr=stds, marker="o", capsize=3, label=name)
    ax.set(xlabel="resolution (% of gallery size)", ylabel="rank-1 (%)", ylim=(0, 100),
           title=f"Resolution sweep: {report['dataset']['name']}")
    ax.invert_xaxis()
    ax.grid(alpha=0.3)
    ax.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0))  # outside: curves fill the axes
    fig.tight_layout()
    fig.savefig(directory / "sweep.png", dpi=120)
    plt.close(fig)


def run(args) -> dict:
    """Evaluate the methods of ``args`` on the data set; return the report.

    Raises ValueError or OSError for an unusable data set, model or method.
    """
    start = time.perf_counter()
    dataset = load_dataset(args.dataset, args.layout)
    model = load_model(args.model) if args.model else None
    methods = args.methods or ([f"{model.feature_name}+xqda", f"{model.feature_name}+euclidean"]
                               if model else list(DEFAULT_METHODS))
    features = {feature for _, feature, _ in parse_methods(methods)}
    extractors = {}
    for feature in sorted(features):
        located = {"model": args.onnx_model or ""} if feature == "onnx" else {}
        if model is not None and feature == model.feature_name:
            extractors[feature] = make_extractor(feature, **model.feature_settings, **located)
            model.check_extractor(extractors[feature])
        else:
            extractors[feature] = make_extractor(feature, **located)
    if dataset.subsets is not None:
        trials = [fixed_trial(dataset)]
        description = (f"Fixed split of the data set: {trials[0].probe.size} queries, "
                       f"{trials[0].gallery.size} gallery images, junk rules applied.")
    else:
        fraction = 0.0 if model else 0.5
        trials = random_trials(dataset.person_ids, dataset.camera_ids, args.trials, args.seed,
                               fraction, args.swap_cameras)
        gallery_cam, probe_cam = camera_pair(dataset.camera_ids, args.swap_cameras)
        n_train = len(set(dataset.person_ids[trials[0].train]))
        description = (f"{args.trials} random identity splits ({n_train} train / {trials[0].probe.size} test "
                       f"ids, seed {args.seed}); gallery camera {gallery_cam}, probe camera {probe_cam}; "
                       "single shot; mean ± std over trials, in %.")
    if model is not None:
        description += f" Model {Path(args.model).name} trained on {model.training.get('dataset', '?')}."
    levels = SWEEP_LEVELS if args.sweep else (100,)
    result = evaluate(dataset, methods, trials, extractors, levels, model, progress_bar(args.progress))
    report = {"dataset": {"name": dataset.name, "layout": dataset.layout, "n_images": len(dataset),
                          "n_ids": int(len(set(dataset.person_ids.tolist())))},
              "protocol": {"description": description, "trials": len(trials), "seed": args.seed,
                           "swap_cameras": args.swap_cameras, "levels": list(levels),
                           "model": model.training if model else None},
              "methods": result["methods"]}
    if "sweep" in result:
        report["sweep"] = result["sweep"]
    report["seconds"] = {"total": time.perf_counter() - start, "features": result["feature_seconds"]}
    return report


def main(argv=None) -> int:
    """Run the bifocal_eval command; return its exit code (0 on success, 1 on a bad data set or model)."""
    args = build_parser().parse_args(argv)
    try:
        report = run(args)
        if args.plots:
            plot(report, Path(args.plots))
    except (ValueError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    sys.stdout.write(json.dumps(report, indent=2) + "\n" if args.format == "json" else markdown(report))
    return 0


if __name__ == "__main__":
    sys.exit(main())
