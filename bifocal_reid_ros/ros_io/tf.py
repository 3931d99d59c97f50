"""/tf_static: rig frame links <-> tf2_msgs/TFMessage, and the QoS tf2 uses for it.

tf2's static broadcaster publishes every static transform in one message, reliable and
transient local with depth 1, so that a listener starting later still gets the whole tree;
its listener subscribes transient local with depth 100. The topic is absolute (``/tf_static``),
as tf2 has it, so a pushed namespace does not hide it.
"""
from geometry_msgs.msg import TransformStamped
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import Header
from tf2_msgs.msg import TFMessage

from bifocal_reid_ros.rig.frames import Link, Transform, rig_links
from bifocal_reid_ros.ros_io.parameters import Param
from bifocal_reid_ros.ros_io.rig_parameters import rig_error, rig_from_values

TF_STATIC_TOPIC = "/tf_static"
TF_STATIC_PUBLISHER = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                                 durability=DurabilityPolicy.TRANSIENT_LOCAL, history=HistoryPolicy.KEEP_LAST)
TF_STATIC_SUBSCRIBER = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE,
                                  durability=DurabilityPolicy.TRANSIENT_LOCAL, history=HistoryPolicy.KEEP_LAST)


def _frame_id_error(value: str):
    if not value or value.startswith("/") or any(c.isspace() for c in value):
        return f"base_frame = {value!r}: a frame id is non-empty, without a leading '/' or spaces"
    return None


BASE_FRAME_PARAM = Param("base_frame", "base_link", "the robot's base frame (x forward, y left, z up): root of "
                         "camera_node's /tf_static tree, with its origin on the ground below the rectilinear "
                         "camera, and the frame of every fusion_node output", read_only=True,
                         check=_frame_id_error)


def rig_frames_error(values):
    """Cross-parameter check: the rig's parameters, and base and camera frame ids that form a tree."""
    reason = rig_error(values)
    if reason is None:
        try:
            rig_links(rig_from_values(values), values["base_frame"])
        except ValueError as err:
            reason = str(err)
    return reason


def tf_message(links, stamp) -> TFMessage:
    """One TFMessage holding every link, stamped ``stamp``."""
    msg = TFMessage()
    for link in links:
        t = TransformStamped(header=Header(stamp=stamp, frame_id=link.parent), child_frame_id=link.child)
        t.transform.translation.x, t.transform.translation.y, t.transform.translation.z = \
            (float(v) for v in link.transform.translation)
        q = t.transform.rotation
        q.x, q.y, q.z, q.w = (float(v) for v in link.transform.quaternion)
        msg.transforms.append(t)
    return msg


def links_from_message(msg: TFMessage) -> list[Link]:
    """Return the links of a TFMessage; ValueError names the bad transform."""
    links = []
    for t in msg.transforms:
        tr, q = t.transform.translation, t.transform.rotation
        try:
            transform = Transform.from_quaternion((tr.x, tr.y, tr.z), (q.x, q.y, q.z, q.w))
        except ValueError as err:
            raise ValueError(f"transform {t.header.frame_id!r} -> {t.child_frame_id!r}: {err}") from None
        links.append(Link(t.header.frame_id, t.child_frame_id, transform))
    return links
