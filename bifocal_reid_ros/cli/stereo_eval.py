"""bifocal_stereo_eval: disparity accuracy (bad-1/2/4, MAE, density, run time) of the SGM matcher.

Inputs: LEFT RIGHT GT image files (GT values / --gt-scale are disparities, 0 = unknown), or
--dataset tsukuba (from --data-dir) / motorcycle (scikit-image). bad-N counts invalid output
as bad, over all ground-truth pixels. Without --disparity-range the data set's own search
range is used (the smallest multiple of 16, >= 32, above its largest disparity).
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

from bifocal_reid_ros.cli.parser import ArgumentParser
from bifocal_reid_ros.stereo import datasets, evaluation
from bifocal_reid_ros.stereo.sgm import PARAMETER_RANGES, SGBM_MODE_NAMES, SgmMatcher, SgmParameters

KEYS = ("bad1", "bad2", "bad4", "mae", "density", "seconds")


def _sgbm_mode(text: str) -> int:
    if text.lower() in SGBM_MODE_NAMES:
        return SGBM_MODE_NAMES[text.lower()]
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected 0-3 or one of {', '.join(SGBM_MODE_NAMES)}, got {text!r}") from None


def build_parser() -> ArgumentParser:
    """Return the argument parser of bifocal_stereo_eval."""
    p = ArgumentParser(prog="bifocal_stereo_eval", description=__doc__)
    p.add_argument("images", nargs="*", type=Path, metavar="LEFT RIGHT GT",
                   help="left image, right image, ground-truth disparity image")
    p.add_argument("--gt-scale", type=float, default=1.0, help="GT pixel value per disparity pixel (16 for Tsukuba)")
    p.add_argument("--dataset", choices=("tsukuba", "motorcycle"), help="a built-in pair instead of files")
    p.add_argument("--data-dir", type=Path, default=Path("../shared/data"),
                   help="shared data folder holding stereo/middlebury_tsukuba (default: ../shared/data)")
    p.add_argument("--format", choices=("markdown", "json"), default="markdown", help="stdout format")
    p.add_argument("--repeats", type=int, default=1, help="runs per matcher; the median time is reported")
    p.add_argument("--baseline-opencv", action="store_true",
                   help="also evaluate plain cv2.StereoSGBM with textbook settings")
    defaults = SgmParameters()
    for name, rng in PARAMETER_RANGES.items():
        flag = "--" + name.replace("_", "-")
        default = getattr(defaults, name)
        if isinstance(default, bool):
            p.add_argument(flag, dest=name, action=argparse.BooleanOptionalAction, default=None,
                           help=f"{rng.description} (default {default})")
        else:
            kind = _sgbm_mode if name == "sgbm_mode" else type(default)
            p.add_argument(flag, dest=name, type=kind, default=None,
                           help=f"{rng.description} (default {default})")
    return p


def _timed(fn, repeats: int):
    times, result = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        result = fn()
        times.append(time.perf_counter() - t0)
    return result, sorted(times)[len(times) // 2]


def _load(args, parser) -> datasets.StereoSample:
    if args.dataset and args.images:
        parser.error("give either LEFT RIGHT GT or --dataset, not both")
    if args.dataset == "tsukuba":
        if not (args.data_dir / datasets.TSUKUBA_FOLDER).is_dir():
            raise FileNotFoundError(f"no Tsukuba data under {args.data_dir / datasets.TSUKUBA_FOLDER} (set --data-dir)")
        return datasets.load_tsukuba(args.data_dir)
    if args.dataset == "motorcycle":
        return datasets.load_motorcycle()
    if len(args.images) != 3:
        parser.error(f"expected LEFT RIGHT GT (3 paths) or --dataset, got {len(args.images)} path(s)")
    return datasets.load_files(*args.images, gt_scale=args.gt_scale)


def _markdown(rows: dict[str, dict[str, float]]) -> str:
    lines = ["| matcher | bad1 % | bad2 % | bad4 % | MAE px | density % | seconds |",
             "|---|---:|---:|---:|---:|---:|---:|"]
    for name, r in rows.items():
        lines.append(f"| {name} | {r['bad1']:.2f} | {r['bad2']:.2f} | {r['bad4']:.2f} | "
                     f"{r['mae']:.3f} | {r['density']:.1f} | {r['seconds']:.3f} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    """Run the bifocal_stereo_eval command; return its exit code (0 on success)."""
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.repeats < 1:
        parser.error(f"--repeats {args.repeats} must be >= 1")
    try:
        sample = _load(args, parser)
        overrides = {n: getattr(args, n) for n in PARAMETER_RANGES if getattr(args, n) is not None}
        overrides.setdefault("disparity_range", sample.disparity_range)
        params = SgmParameters().replace(**overrides)
    except (OSError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1

    matcher = SgmMatcher(params)
    disp, seconds = _timed(lambda: matcher.compute(sample.left, sample.right), args.repeats)
    rows = {"sgm": {**evaluation.evaluate(disp, sample.gt, params.min_disparity), "seconds": seconds}}
    if args.baseline_opencv:
        base, seconds = _timed(lambda: evaluation.textbook_sgbm(
            sample.left, sample.right, params.min_disparity, params.disparity_range), args.repeats)
        rows["opencv_textbook"] = {**evaluation.evaluate(base, sample.gt, params.min_disparity), "seconds": seconds}

    if args.format == "json":
        out = rows["sgm"] if len(rows) == 1 else rows
        print(json.dumps(out, indent=2))
    else:
        changed = {k: v for k, v in dataclasses.asdict(params).items() if v != getattr(SgmParameters(), k)}
        print(f"parameters (changed from defaults): {changed or 'none'}\n")
        print(_markdown(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
