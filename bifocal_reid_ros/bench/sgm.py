"""Benchmark of the SGM matcher at the reference sensor size.

SGM speed at the reference sensor size: wrapper overhead over bare OpenCV, ROI speed-up,
the CPU of ROI mode as the graph runs it and its weighted median's share, and the depth-noise
model check (eq. 1). ``python -m bifocal_reid_ros.bench.sgm`` prints JSON.
"""
import json
import statistics
import time

from bifocal_reid_ros.bench.timing import median_ms
from bifocal_reid_ros.stereo.sgm import SgmMatcher, SgmParameters, create_opencv_matcher
from bifocal_reid_ros.stereo.synthetic import HEIGHT, WIDTH, depth_noise_check, person_boxes, synthetic_pair


def bench_sgm(repeats: int = 5, disparity_range: int = 128, shift: int = 40) -> dict:
    """Return median milliseconds on a synthetic 1936x1216 pair.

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
        "opencv_ms": median_ms(lambda: opencv.compute(left, right), repeats),
        "wrapper_ms": median_ms(lambda: wrapper.compute(left, right), repeats),
        "default_ms": median_ms(lambda: full.compute(left, right), repeats),
        "roi_ms": median_ms(lambda: full.compute_boxes(left, right, boxes), repeats),
        "roi_boxes": boxes,
        "roi_matched_fraction": sum((x1 - x0) * (y1 - y0) for x0, y0, x1, y1
                                    in full.match_windows(boxes, WIDTH, HEIGHT)) / (WIDTH * HEIGHT),
    }
    result["overhead_ratio"] = result["wrapper_ms"] / result["opencv_ms"]
    result["roi_speedup"] = result["default_ms"] / result["roi_ms"]
    return result


def bench_roi_cpu(repeats: int = 7, disparity_range: int = 64, shift: int = 40) -> dict:
    """Return the median CPU milliseconds (all threads) of ROI matching on three person boxes at 1936x1216.

    ``disparity_range`` 64 is the graph's (config/graph.yaml). The default pipeline
    (``roi_cpu_ms``) and the same without the weighted median (``roi_median_off_cpu_ms``) are
    timed alternately, so that load from other processes hits both alike;
    ``median_cpu_ms`` is their difference.
    """
    left, right = synthetic_pair(WIDTH, HEIGHT, shift)
    boxes = person_boxes(WIDTH, HEIGHT)
    params = SgmParameters(disparity_range=disparity_range)
    matchers = {"roi_cpu_ms": SgmMatcher(params), "roi_median_off_cpu_ms": SgmMatcher(params.replace(median_radius=0))}
    samples = {name: [] for name in matchers}
    for matcher in matchers.values():  # warm-up: first calls allocate OpenCV buffers
        matcher.compute_boxes(left, right, boxes)
    for _ in range(repeats):
        for name, matcher in matchers.items():
            start = time.process_time()
            matcher.compute_boxes(left, right, boxes)
            samples[name].append(1000.0 * (time.process_time() - start))
    result = {"image": [WIDTH, HEIGHT], "disparity_range": disparity_range, "repeats": repeats,
              **{name: statistics.median(values) for name, values in samples.items()}}
    result["median_cpu_ms"] = result["roi_cpu_ms"] - result["roi_median_off_cpu_ms"]
    return result


if __name__ == "__main__":
    print(json.dumps({"sgm": bench_sgm(), "roi_cpu": bench_roi_cpu(),
                      "depth_noise": [depth_noise_check(z) for z in (2.0, 5.0, 10.0, 20.0)]}, indent=2))
