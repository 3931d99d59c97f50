"""Speed of the matcher on the reference sensor size, and a check of the depth-noise model (eq. 1).

Run: ``python -m bifocal_reid_ros.stereo.bench`` (prints JSON).
"""
from __future__ import annotations

import json
import time

import cv2
import numpy as np

from bifocal_reid_ros.stereo.points import disparity_to_points
from bifocal_reid_ros.stereo.sgm import SgmMatcher, SgmParameters, create_opencv_matcher

WIDTH, HEIGHT = 1936, 1216


def synthetic_pair(width: int, height: int, shift: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Random texture (blurred noise) and the same texture shifted so that d = shift everywhere
    except the leftmost ``shift`` columns, which the right view does not see."""
    rng = np.random.default_rng(seed)
    noise = rng.random((height, width + shift)).astype(np.float32) * 255
    texture = cv2.GaussianBlur(noise, (0, 0), 1.0).astype(np.uint8)
    left = np.ascontiguousarray(texture[:, :width])
    right = np.ascontiguousarray(texture[:, shift:shift + width])  # x_right = x_left - shift
    return left, right


def _median_ms(fn, repeats: int) -> float:
    fn()  # warm-up: first calls allocate OpenCV buffers
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return 1000.0 * float(np.median(times))


def person_boxes(width: int, height: int, count: int = 3, box_height: int = 300,
                 box_width: int = 120) -> list[tuple[int, int, int, int]]:
    """``count`` person boxes spread over the image (a 1.75 m person at ~5 m is ~300 px tall)."""
    xs = np.linspace(0.2 * width, 0.8 * width, count)
    ys = np.linspace(0.2 * height, 0.6 * height, count)
    return [(int(x - box_width / 2), int(y), int(x + box_width / 2), int(y + box_height)) for x, y in zip(xs, ys)]


def bench_sgm(repeats: int = 5, disparity_range: int = 128, shift: int = 40) -> dict:
    """Median milliseconds on a synthetic 1936x1216 pair:

    * ``opencv_ms``: bare cv2 matcher; ``wrapper_ms``: SgmMatcher with the same OpenCV settings
      and all extra steps off; ``overhead_ratio`` = wrapper / opencv.
    * ``default_ms``: SgmMatcher with the default pipeline (left-right check, filling, median).
    * ``roi_ms``: default pipeline on three person boxes; ``roi_speedup`` = default / roi.
    """
    left, right = synthetic_pair(WIDTH, HEIGHT, shift)
    params = SgmParameters(disparity_range=disparity_range)
    bare = SgmParameters(disparity_range=disparity_range, left_right_check=False, fill_holes=False,
                         median_radius=0, match_left_border=False)
    opencv = create_opencv_matcher(bare)
    wrapper, full = SgmMatcher(bare), SgmMatcher(params)
    boxes = person_boxes(WIDTH, HEIGHT)
    result = {
        "image": [WIDTH, HEIGHT],
        "disparity_range": disparity_range,
        "repeats": repeats,
        "opencv_ms": _median_ms(lambda: opencv.compute(left, right), repeats),
        "wrapper_ms": _median_ms(lambda: wrapper.compute(left, right), repeats),
        "default_ms": _median_ms(lambda: full.compute(left, right), repeats),
        "roi_ms": _median_ms(lambda: full.compute_boxes(left, right, boxes), repeats),
        "roi_boxes": boxes,
        "roi_matched_fraction": sum((x1 - x0) * (y1 - y0) for x0, y0, x1, y1
                                    in full.match_windows(boxes, WIDTH, HEIGHT)) / (WIDTH * HEIGHT),
    }
    result["overhead_ratio"] = result["wrapper_ms"] / result["opencv_ms"]
    result["roi_speedup"] = result["default_ms"] / result["roi_ms"]
    return result


def depth_noise_check(depth_m: float = 5.0, sigma_m: float = 0.25, focal_px: float = 853.0,
                      baseline_m: float = 0.21, size: tuple[int, int] = (400, 300), seed: int = 0) -> dict:
    """Fronto-parallel plane at ``depth_m``: disparity f*B/Z plus Gaussian noise sigma_m, turned
    back into points; the measured spread of Z against sigma_Z = Z^2 / (f B) * sigma_m (eq. 1).
    ``relative_error`` = |measured / predicted - 1| (first-order model, so it grows with
    sigma_m / d)."""
    if depth_m <= 0 or sigma_m <= 0:
        raise ValueError(f"depth_m and sigma_m must be > 0, got {depth_m}, {sigma_m}")
    width, height = size
    rng = np.random.default_rng(seed)
    d_true = focal_px * baseline_m / depth_m
    disp = (d_true + rng.normal(0.0, sigma_m, (height, width))).astype(np.float32)
    pts = disparity_to_points(disp, focal_px, focal_px, width / 2, height / 2, baseline_m)
    z = pts[..., 2][np.isfinite(pts[..., 2])]
    measured = float(np.std(z))
    predicted = depth_m ** 2 / (focal_px * baseline_m) * sigma_m
    return {
        "depth_m": depth_m, "sigma_m_px": sigma_m, "disparity_px": d_true,
        "sigma_z_measured_m": measured, "sigma_z_predicted_m": predicted,
        "mean_z_m": float(np.mean(z)), "relative_error": abs(measured / predicted - 1.0),
    }


if __name__ == "__main__":
    print(json.dumps({"sgm": bench_sgm(),
                      "depth_noise": [depth_noise_check(z) for z in (2.0, 5.0, 10.0, 20.0)]}, indent=2))
