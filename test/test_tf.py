"""/tf_static from camera_node over real DDS, and the tf2_msgs/TFMessage type (tf2's own hash)."""
import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest
from ament_index_python.packages import get_package_share_directory
from rosbags.typesys import Stores, get_typestore
from scipy.spatial.transform import Rotation
from tf2_msgs.msg import TFMessage

from bifocal_reid_ros.rig.rig import Mounting, save_rig
from bifocal_reid_ros.rig.rig import RIG_PARAMETER_DEFAULTS
from bifocal_reid_ros.ros_io.tf import BASE_FRAME_PARAM, TF_STATIC_SUBSCRIBER, rig_frames_error
from rigs import rig_for_size
from test_camera_node import image_folder
from test_frames import expected_base_point

# RIHS01 of tf2_msgs/msg/TFMessage in ROS 2 Jazzy (share/tf2_msgs/msg/TFMessage.json of a Jazzy
# install, as quoted by third-party code that lists Jazzy's hashes). Independently, rosbags
# computes the same value from its own copy of Jazzy's definitions (checked below).
UPSTREAM_HASH = "RIHS01_e369d0f05a23ae52508854b66f6aa0437f3449d652e8cbf22d5abe85d020f087"
W, H = 40, 30


def test_tfmessage_definition_and_type_hash_are_upstreams():
    assert get_typestore(Stores.ROS2_JAZZY).hash_rihs01("tf2_msgs/msg/TFMessage") == UPSTREAM_HASH
    share = Path(get_package_share_directory("tf2_msgs"))
    description = json.loads((share / "msg" / "TFMessage.json").read_text())
    hashes = {h["type_name"]: h["hash_string"] for h in description["type_hashes"]}
    assert hashes["tf2_msgs/msg/TFMessage"] == UPSTREAM_HASH
    fields = description["type_description_msg"]["type_description"]["fields"]
    assert [(f["name"], f["type"]["nested_type_name"]) for f in fields] == \
        [("transforms", "geometry_msgs/msg/TransformStamped")]


def test_fresh_subscriber_receives_the_rig_tree_with_the_right_transforms(ros, tmp_path):
    g = math.radians(5.0)
    rig = dataclasses.replace(rig_for_size(W, H), mounting=Mounting(1.5, 20.0),
                              rotation=Rotation.from_euler("y", 5.0, degrees=True).as_matrix(),
                              translation=np.array([0.21, 0.0, 0.0]))
    save_rig(rig, tmp_path / "rig.yaml")
    folder, _ = image_folder(tmp_path, 3, (W, H))
    node = ros.start("camera_node", params_file=tmp_path / "rig.yaml",
                     params={"fisheye.source": str(folder), "rectilinear.source": str(folder), "rate_hz": 5.0,
                             "base_frame": "robot_base"})
    # The publisher is up and has published (it does so once at start) before anyone listens.
    assert ros.wait_for(lambda: ros.node.count_publishers("/tf_static") == 1, 20, process=node), node.output()
    (info,) = ros.node.get_publishers_info_by_topic("/tf_static")
    assert info.topic_type == "tf2_msgs/msg/TFMessage" and str(info.topic_type_hash) == UPSTREAM_HASH
    ros.wait_for(lambda: False, 1.0)
    tree = ros.collect(TFMessage, "/tf_static", TF_STATIC_SUBSCRIBER)
    assert ros.wait_for(lambda: len(tree) >= 1, 10, process=node), node.output()
    (msg,) = tree.messages[:1]
    links = {(t.header.frame_id, t.child_frame_id): t.transform for t in msg.transforms}
    assert set(links) == {("robot_base", "rectilinear_optical_frame"),
                          ("rectilinear_optical_frame", "fisheye_optical_frame")}

    def apply(transform, p):
        q, t = transform.rotation, transform.translation
        return Rotation.from_quat([q.x, q.y, q.z, q.w]).apply(p) + [t.x, t.y, t.z]

    # A point 3 m along the fisheye's axis: R (0, 0, 3) + t in the rectilinear frame, by hand.
    in_rect = apply(links[("rectilinear_optical_frame", "fisheye_optical_frame")], [0.0, 0.0, 3.0])
    assert in_rect == pytest.approx([3 * math.sin(g) + 0.21, 0.0, 3 * math.cos(g)], abs=1e-9)
    in_base = apply(links[("robot_base", "rectilinear_optical_frame")], in_rect)
    assert in_base == pytest.approx(expected_base_point(in_rect, 1.5, 20.0), abs=1e-9)
    # The camera's own origin is 1.5 m above the base origin.
    assert apply(links[("robot_base", "rectilinear_optical_frame")], [0, 0, 0]) == pytest.approx([0, 0, 1.5])
    # A new mounting, set live, is published again as the whole tree.
    result = ros.set_parameters("camera_node", {"rig.mounting.height_m": 2.5})
    assert result.successful, result.reason
    assert ros.wait_for(lambda: len(tree) >= 2, 10, process=node), node.output()
    newest = {(t.header.frame_id, t.child_frame_id): t.transform for t in tree.messages[-1].transforms}
    assert len(newest) == 2
    assert apply(newest[("robot_base", "rectilinear_optical_frame")], [0, 0, 0]) == pytest.approx([0, 0, 2.5])


def test_publish_tf_off_leaves_tf_static_to_the_robot(ros, tmp_path):
    save_rig(rig_for_size(W, H), tmp_path / "rig.yaml")
    folder, _ = image_folder(tmp_path, 3, (W, H))
    node = ros.start("camera_node", params_file=tmp_path / "rig.yaml",
                     params={"fisheye.source": str(folder), "rectilinear.source": str(folder), "rate_hz": 5.0,
                             "publish_tf": False})
    assert ros.wait_for(lambda: ros.node.count_publishers("fisheye/camera_info") == 1, 20, process=node), \
        node.output()
    assert ros.node.count_publishers("/tf_static") == 0


def test_frame_parameters_are_checked():
    assert rig_frames_error(dict(RIG_PARAMETER_DEFAULTS, base_frame="base_link")) is None
    assert "distinct" in rig_frames_error(dict(RIG_PARAMETER_DEFAULTS, base_frame="rectilinear_optical_frame"))
    assert "leading '/'" in BASE_FRAME_PARAM.reason("/base_link")
    assert BASE_FRAME_PARAM.reason("") is not None
