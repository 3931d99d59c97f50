"""reid_node latency per frame and per detection: received Image + detections -> ReIdResultArray.

Runs the node's own frame path (``frame_probes``, ``Matcher.rank``, ``result_array``) on a
deserialised 1936x1216 rgb8 Image, as a subscription callback receives it, against a gallery of
random descriptors; DDS transport is the transport benchmark's subject. This measures the node,
not the core, so ROS is imported on call and the re-id package stays importable without it.
"""
import tempfile
from pathlib import Path

import numpy as np

from bifocal_reid_ros.bench.timing import median_ms
from bifocal_reid_ros.reid.gallery import Gallery
from bifocal_reid_ros.reid.matcher import Matcher


def bench_reid_node(width: int = 1936, height: int = 1216, detections: int = 3, box_height: int = 360,
                    persons: int = 50, samples_per_person: int = 5, top_k: int = 5, model: str = "",
                    feature: str = "lomo", repeats: int = 10) -> dict:
    """Time reid_node's per-frame work (describe and match) on a synthetic frame; return the medians [ms]."""
    from rclpy.serialization import deserialize_message, serialize_message
    from sensor_msgs.msg import Image
    from std_msgs.msg import Header

    from bifocal_reid_ros.nodes.reid_node import frame_probes, result_array
    from bifocal_reid_ros.ros_io.detections import detection_array
    from bifocal_reid_ros.ros_io.image import array_to_image

    matcher = Matcher.load(model, feature)
    rng = np.random.default_rng(0)
    header = Header(frame_id="rectilinear_optical")
    image = rng.integers(0, 256, (height, width, 3), dtype=np.uint8)
    image_msg = deserialize_message(serialize_message(array_to_image(image, "rgb8", header)), Image)
    box_width = box_height * 3 // 8
    step = width // detections
    boxes = [(track, (track * step + 10, (height - box_height) // 2, box_width, box_height), 0.9)
             for track in range(detections)]
    detections_msg = detection_array(header, boxes)

    with tempfile.TemporaryDirectory() as tmp:
        gallery = Gallery.open(Path(tmp) / "gallery.sqlite", matcher.model_id, matcher.dim)
        try:
            vectors = rng.standard_normal((persons * samples_per_person, matcher.dim)).astype(np.float32)
            for person in range(persons):
                gallery.enroll(f"p{person:04d}", vectors[person * samples_per_person:(person + 1) * samples_per_person])
            frame = frame_probes(matcher, image_msg, detections_msg, 1)
            assert len(frame.crops) == detections

            def node_path():
                described = frame_probes(matcher, image_msg, detections_msg, 1)
                rankings = matcher.rank(gallery, described.descriptors, top_k)
                return result_array(image_msg.header, "rectilinear", described.crops, rankings)

            total = median_ms(node_path, repeats)
            describe = median_ms(lambda: frame_probes(matcher, image_msg, detections_msg, 1), repeats)
            match = median_ms(lambda: matcher.rank(gallery, frame.descriptors, top_k), repeats)
        finally:
            gallery.close()
    return {
        "image": f"{width}x{height} rgb8", "detections": detections, "box_px": [box_width, box_height],
        "matcher": matcher.model_id.split(":", 1)[0], "descriptor_dim": matcher.dim,
        "gallery_samples": persons * samples_per_person, "top_k": top_k, "repeats": repeats,
        "frame_ms_median": total, "per_detection_ms_median": total / detections,
        "describe_ms_median": describe, "match_ms_median": match,
    }


if __name__ == "__main__":
    import json
    print(json.dumps(bench_reid_node(), indent=2))
