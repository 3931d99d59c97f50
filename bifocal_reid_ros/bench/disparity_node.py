"""Overhead of disparity_node's per-pair path over the bare OpenCV matcher on the reference size.

Run: ``python -m bifocal_reid_ros.bench.disparity_node`` (prints JSON; needs the ROS environment,
because it times the node's own message conversions).
"""
from __future__ import annotations

import json
import time

import numpy as np

from bifocal_reid_ros.stereo.synthetic import HEIGHT, WIDTH, synthetic_pair
from bifocal_reid_ros.stereo.sgm import SgmMatcher, SgmParameters, create_opencv_matcher


def bench_node_overhead(repeats: int = 5, disparity_range: int = 128, shift: int = 40) -> dict:
    """Return median milliseconds on a synthetic 1936x1216 pair, measured alternately in one run.

    * ``opencv_ms``: ``cv2.StereoSGBM.compute`` on the grey arrays;
    * ``node_mono8_ms`` / ``node_rgb8_ms``: the node's path from two Image messages (mono8 or
      rgb8) through the matcher (same OpenCV settings, extra steps off) to a DisparityImage;
    * ``overhead_mono8`` / ``overhead_rgb8``: node / opencv - 1 (target <= 0.10).
    """
    # The node module imports rclpy; the stereo core itself stays ROS-free.
    from std_msgs.msg import Header

    from bifocal_reid_ros.nodes.disparity_node import disparity_image, match_pair, stereo_geometry
    from bifocal_reid_ros.ros_io.image import array_to_image
    from bifocal_reid_ros.rectify.stereo_rectify import StereoRectifier
    from bifocal_reid_ros.rig.rig import default_rig
    from sensor_msgs.msg import CameraInfo

    left, right = synthetic_pair(WIDTH, HEIGHT, shift)
    params = SgmParameters(disparity_range=disparity_range, left_right_check=False, fill_holes=False,
                           median_radius=0, match_left_border=False)
    opencv, matcher = create_opencv_matcher(params), SgmMatcher(params)
    rig = default_rig()
    rectifier = StereoRectifier(rig, WIDTH, HEIGHT, rig.rectilinear.central_fx)
    header = Header(frame_id="rectilinear_optical")
    infos = [CameraInfo(header=header, **rectifier.camera_info(side)) for side in ("left", "right")]
    messages = {
        "mono8": [array_to_image(img, "mono8", header) for img in (left, right)],
        "rgb8": [array_to_image(np.repeat(img[..., None], 3, axis=2), "rgb8", header) for img in (left, right)],
    }

    def node_path(left_msg, right_msg):
        geometry = stereo_geometry(*infos, left_msg.width, left_msg.height)
        return disparity_image(match_pair(matcher, left_msg, right_msg), matcher, geometry, left_msg.header)

    runs = {"opencv": lambda: opencv.compute(left, right),
            **{f"node_{enc}": (lambda m=msgs: node_path(*m)) for enc, msgs in messages.items()}}
    times = {name: [] for name in runs}
    for name, fn in runs.items():  # warm-up: first calls allocate OpenCV buffers
        fn()
    for _ in range(repeats):  # alternate, so that load from other processes hits all alike
        for name, fn in runs.items():
            start = time.perf_counter()
            fn()
            times[name].append(time.perf_counter() - start)
    result = {"image": [WIDTH, HEIGHT], "disparity_range": disparity_range, "repeats": repeats,
              **{f"{name}_ms": 1000.0 * float(np.median(t)) for name, t in times.items()}}
    for enc in messages:
        result[f"overhead_{enc}"] = result[f"node_{enc}_ms"] / result["opencv_ms"] - 1.0
    return result


def main() -> int:
    """Print the node overhead benchmark as JSON; return 0."""
    print(json.dumps(bench_node_overhead(), indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
