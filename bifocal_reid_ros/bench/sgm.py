"""Benchmark of the SGM matcher at the reference sensor size.

SGM speed at the reference sensor size: wrapper overhead over bare OpenCV, ROI speed-up,
and the depth-noise model check (eq. 1). ``python -m bifocal_reid_ros.bench.sgm`` prints JSON.
"""
import json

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


if __name__ == "__main__":
    print(json.dumps({"sgm": bench_sgm(),
                      "depth_noise": [depth_noise_check(z) for z in (2.0, 5.0, 10.0, 20.0)]}, indent=2))
