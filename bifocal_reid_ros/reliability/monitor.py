"""An rclpy observer for reliability runs: per-topic arrivals, header stamps and sizes.

Subscriptions are raw (nothing is deserialised, so observing images costs nothing); the
stamp is read from the CDR of the leading std_msgs/Header, which every observed type starts
with. Stamps of the sim graph are wall time (camera_node stamps with its clock), so
latency = arrival - stamp.
"""
import importlib
import threading
import time

import numpy as np

from bifocal_reid_ros.bags.header_stamps import header_stamp_ns
from bifocal_reid_ros.ros_io.background import BackgroundNode
from bifocal_reid_ros.ros_io.qos import SENSOR_SUBSCRIBER

# Topic -> message type ("package/Type") of the graph's outputs the runs watch.
GRAPH_TOPICS = {
    "rectilinear/camera_info": "sensor_msgs/CameraInfo",
    "stereo/rectilinear/camera_info": "sensor_msgs/CameraInfo",
    "stereo/rectilinear/image_rect": "sensor_msgs/Image",
    "fisheye/dewarped/image": "sensor_msgs/Image",
    "rectilinear/image_raw": "sensor_msgs/Image",
    "stereo/disparity": "stereo_msgs/DisparityImage",
    "rectilinear/detections": "bifocal_reid_msgs/PersonDetectionArray",
    "fisheye/reid": "bifocal_reid_msgs/ReIdResultArray",
    "rectilinear/reid": "bifocal_reid_msgs/ReIdResultArray",
    "persons/heights": "bifocal_reid_msgs/PersonHeightArray",
    "persons/identities": "bifocal_reid_msgs/IdentityArray",
}
# The output each node of config/graph.yaml is judged by after a restart.
NODE_OUTPUT = {
    "camera_node": "rectilinear/camera_info", "dewarp_node": "stereo/rectilinear/camera_info",
    "disparity_node": "stereo/disparity", "detector_node": "rectilinear/detections",
    "reid_fisheye": "fisheye/reid", "reid_rectilinear": "rectilinear/reid",
    "height_node": "persons/heights", "fusion_node": "persons/identities",
}


def message_type(name: str):
    """Return the message class of a ``package/Type`` name."""
    package, kind = name.split("/")
    return getattr(importlib.import_module(f"{package}.msg"), kind)


class Monitor:
    """Records (arrival, stamp, bytes) of every message on ``topics``, from a background node."""

    def __init__(self, topics, domain_id: int | None = None, name: str = "reliability_monitor"):
        self._background = BackgroundNode(name, domain_id)
        self.node = self._background.node
        self._lock = threading.Lock()
        self.records = {topic: [] for topic in topics}  # (arrival, stamp, bytes)
        for topic in topics:
            self.node.create_subscription(message_type(GRAPH_TOPICS[topic]), topic,
                                          lambda raw, t=topic: self._on(t, raw), SENSOR_SUBSCRIBER, raw=True)

    def _on(self, topic, raw: bytes):
        stamp = header_stamp_ns(raw) * 1e-9
        with self._lock:
            self.records[topic].append((time.time(), stamp, len(raw)))

    def since(self, topic: str, t: float) -> list[tuple]:
        """Return the records of ``topic`` that arrived at or after ``t``."""
        with self._lock:
            return [r for r in self.records[topic] if r[0] >= t]

    def first_after(self, topic: str, t: float, timeout: float) -> float | None:
        """Arrival time of the first message stamped after ``t`` (waits up to ``timeout``)."""
        deadline = time.time() + timeout
        while time.time() < deadline:
            with self._lock:
                hit = next((r[0] for r in self.records[topic] if r[1] > t), None)
            if hit is not None:
                return hit
            time.sleep(0.05)
        return None

    def stats(self, topic: str, t0: float, t1: float) -> dict:
        """Rate, throughput and latency of ``topic`` between wall times t0 and t1."""
        with self._lock:
            rows = [r for r in self.records[topic] if t0 <= r[0] < t1]
        span = max(t1 - t0, 1e-9)
        latency = [a - s for a, s, _ in rows]
        return {"messages": len(rows), "rate_hz": len(rows) / span, "mbit_s": 8e-6 * sum(r[2] for r in rows) / span,
                "latency_p50_s": float(np.median(latency)) if rows else None,
                "latency_p95_s": float(np.percentile(latency, 95)) if rows else None}

    def close(self):
        """Stop the background node."""
        self._background.close()
