"""A simulator scenario rendered into a rosbag2 bag, as camera_node would publish it, without DDS.

Both images, CameraInfo, the ground truth, and once at the start the rig's ``/tf_static`` from
``base_link`` (recorded as transient local, so that a replay serves late subscribers too),
stamped with scenario time: message stamps and bag timestamps are ``start_ns`` + t.
"""
from __future__ import annotations

from builtin_interfaces.msg import Time
from rclpy.serialization import serialize_message  # CDR from the generated types, no DDS involved

from bifocal_reid_ros.bags.live import qos_to_bag
from bifocal_reid_ros.bags.storage import BagWriter
from bifocal_reid_ros.rig.frames import rig_links
from bifocal_reid_ros.ros_io.sim_messages import frame_messages
from bifocal_reid_ros.ros_io.tf import TF_STATIC_PUBLISHER, TF_STATIC_TOPIC, tf_message
from bifocal_reid_ros.sim.scenario import iter_frames


def _msgtype(msg) -> str:
    """``pkg/msg/Name`` of a generated rclpy message (module ``pkg.msg._name``)."""
    return f"{type(msg).__module__.split('.')[0]}/msg/{type(msg).__name__}"


def write_scenario_bag(scenario, out, rig, storage="mcap", frames=None, encoding="rgb8", start_ns=0,
                       progress=None, advertised_rig=None) -> dict[str, int]:
    """Render ``scenario`` with ``rig`` into the new bag ``out``; return the message count per topic.

    CameraInfo and TF come from ``advertised_rig`` (default: ``rig``; with calibration error
    the estimated one). ``frames``: only the first N; ``progress(done, total, what)`` is called
    after each frame. Raises BagError when the bag cannot be written (``out`` exists, unknown
    storage).
    """
    advertised_rig = advertised_rig or rig
    total = min(frames or len(scenario.times()), len(scenario.times()))
    with BagWriter(out, storage) as bag:
        bag.add_topic(TF_STATIC_TOPIC, "tf2_msgs/msg/TFMessage", [qos_to_bag(TF_STATIC_PUBLISHER)])
        start = Time(sec=start_ns // 1_000_000_000, nanosec=start_ns % 1_000_000_000)
        links = rig_links(advertised_rig, "base_link")
        bag.write(TF_STATIC_TOPIC, start_ns, serialize_message(tf_message(links, start)))
        for i, (t, frame) in enumerate(iter_frames(scenario, rig)):
            if i == total:
                break
            ns = start_ns + round(t * 1e9)
            stamp = Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)
            for topic, msg in frame_messages(frame, advertised_rig, stamp, encoding):
                bag.add_topic(f"/{topic}", _msgtype(msg))
                bag.write(f"/{topic}", ns, serialize_message(msg))
            if progress:
                progress(i + 1, total, "rendering")
        return dict(bag.counts)
