"""Benchmark of dewarp_node's time per frame pair.

dewarp_node per 1936x1216 frame pair: the node's conversion + remap path vs bare OpenCV,
with the node's default outputs and with the rectified pair at the rectilinear's full scale.

Baseline: the same cv2.cvtColor and cv2.remap calls on numpy arrays, same maps. Node path:
``DewarpNode.dewarp`` / ``DewarpNode.rectify`` from received Image messages to outgoing
Image messages (publishing itself is the transport benchmark's subject).
"""
import statistics

import cv2
import numpy as np
import rclpy
from rclpy.parameter import Parameter
from rclpy.serialization import deserialize_message, serialize_message
from sensor_msgs.msg import Image
from std_msgs.msg import Header

from bifocal_reid_ros.bench.timing import median_ms
from bifocal_reid_ros.nodes.dewarp_node import DewarpNode
from bifocal_reid_ros.rig.rig import default_rig
from bifocal_reid_ros.ros_io.camera_info import raw_camera_infos
from bifocal_reid_ros.ros_io.image import array_to_image, image_to_array


def _measure(node: DewarpNode, raw: dict, received: dict, repeats: int) -> dict:
    header = Header()
    dewarper, rectifier = node._dewarper(), node._rectifier()  # the maps of the received calibration
    dewarp_remap = dewarper._remap
    left, right = rectifier._left, rectifier._right
    # Preallocated outputs, as the node's reusable buffers: allocation is not what is compared.
    dewarped, rectified = dewarper.camera, rectifier.left_camera
    dewarped_out = np.empty((dewarped.height, dewarped.width, 3), np.uint8)
    grey = {cam: np.empty(image.shape[:2], np.uint8) for cam, image in raw.items()}
    rectified_out = {cam: np.empty((rectified.height, rectified.width), np.uint8) for cam in raw}
    outputs = {
        "dewarped_rgb8": lambda: cv2.remap(raw["fisheye"], dewarp_remap.map1, dewarp_remap.map2, cv2.INTER_LINEAR,
                                           dst=dewarped_out),
        **{f"rectified_{cam}_mono8": (lambda r=remap, c=cam: cv2.remap(
            cv2.cvtColor(raw[c], cv2.COLOR_RGB2GRAY, dst=grey[c]), r.map1, r.map2, cv2.INTER_LINEAR,
            dst=rectified_out[c]))
           for remap, cam in ((left, "rectilinear"), (right, "fisheye"))},
    }

    def bare():
        for output in outputs.values():
            output()

    def node_path():
        fisheye = image_to_array(received["fisheye"])
        node.dewarp(fisheye, "rgb8", header)
        node.rectify("rectilinear", image_to_array(received["rectilinear"]), "rgb8", header)
        node.rectify("fisheye", fisheye, "rgb8", header)

    bare_ms, node_ms = [], []
    for _ in range(3):  # interleave so that load changes hit both alike
        bare_ms.append(median_ms(bare, repeats))
        node_ms.append(median_ms(node_path, repeats))
    bare_ms, node_ms = statistics.median(bare_ms), statistics.median(node_ms)
    return {"bare_opencv_ms": bare_ms, "node_ms": node_ms, "overhead": node_ms / bare_ms - 1.0,
            "bare_per_output_ms": {name: median_ms(fn, repeats) for name, fn in outputs.items()},
            "dewarped_size": [dewarped.width, dewarped.height],
            "rectified_size": [rectified.width, rectified.height], "rectified_focal_px": rectified.fx}


def bench_dewarp_node(repeats: int = 15) -> dict:
    """Time dewarp_node's conversion and remap path against bare OpenCV.

    The node's defaults (rectified pair at the fisheye's scale) at the top level, and under
    ``full_scale`` the pair rectified at the rectilinear's own focal length and size.
    """
    rclpy.init()
    node = DewarpNode()
    rig = default_rig()
    for cam, info in raw_camera_infos(rig).items():  # as camera_node publishes them
        node._on_info(cam, info)
    try:
        rng = np.random.default_rng(0)
        raw = {cam: rng.integers(0, 256, (1216, 1936, 3), dtype=np.uint8) for cam in ("fisheye", "rectilinear")}
        received = {cam: deserialize_message(serialize_message(array_to_image(img, "rgb8")), Image)
                    for cam, img in raw.items()}
        result = _measure(node, raw, received, repeats)
        node.set_parameters([Parameter("rectify.focal_px", value=rig.rectilinear.central_fx)])
        result["full_scale"] = _measure(node, raw, received, repeats)
        return {**result, "rectified_encoding": "mono8", "repeats": repeats}
    finally:
        node.destroy_node()
        rclpy.try_shutdown()


if __name__ == "__main__":
    import json
    print(json.dumps(bench_dewarp_node(), indent=2))
