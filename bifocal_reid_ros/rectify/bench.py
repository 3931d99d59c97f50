"""Remap timing for one reference-rig frame pair: dewarped fisheye plus the rectified pair (rgb8)."""
from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

from ..rig.rig import default_rig
from .dewarp import PerspectiveDewarper
from .stereo_rectify import StereoRectifier


def _median_ms(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return float(np.median(times) * 1e3)


def bench_remap(repeats: int = 10, dewarp_hfov_deg: float = 120.0) -> dict:
    """Median milliseconds per output (and for the whole pair) on random 1936x1216 rgb8 frames."""
    rig = default_rig()
    fish, rect = rig.fisheye, rig.rectilinear
    dewarper = PerspectiveDewarper(fish, fish.width, fish.height, hfov_deg=dewarp_hfov_deg)
    rectifier = StereoRectifier(rig)
    rng = np.random.default_rng(0)
    fish_img = rng.integers(0, 256, (fish.height, fish.width, 3), dtype=np.uint8)
    rect_img = rng.integers(0, 256, (rect.height, rect.width, 3), dtype=np.uint8)

    def pair():
        dewarper.apply(fish_img)
        rectifier.apply(rect_img, fish_img)

    return {
        "dewarp_ms": _median_ms(lambda: dewarper.apply(fish_img), repeats),
        "rectified_left_ms": _median_ms(lambda: rectifier.apply_left(rect_img), repeats),
        "rectified_right_ms": _median_ms(lambda: rectifier.apply_right(fish_img), repeats),
        "pair_total_ms": _median_ms(pair, repeats),
    }


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--repeats", type=int, default=10)
    args = parser.parse_args(argv)
    print(json.dumps(bench_remap(args.repeats), indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
