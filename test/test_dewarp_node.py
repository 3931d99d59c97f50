"""dewarp_node end to end over DDS: outputs equal the core's remaps, bad frames are rejected,
the calibration comes from the CameraInfos received."""
import dataclasses

import cv2
import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from sensor_msgs.msg import CameraInfo, Image
from std_msgs.msg import Header

from bifocal_reid_ros.rectify.dewarp import PerspectiveDewarper
from bifocal_reid_ros.rectify.stereo_rectify import StereoRectifier
from bifocal_reid_ros.ros_io.camera_info import raw_camera_infos
from bifocal_reid_ros.ros_io.image import array_to_image, image_to_array
from bifocal_reid_ros.ros_io.qos import PUBLISHER
from rigs import rig_for_size

W, H = 320, 240
DEWARP = {"dewarp.width": 200, "dewarp.height": 150, "dewarp.hfov_deg": 100.0}


class RawPublisher:
    """Plays the camera: raw images and CameraInfo with one stamp per pair."""

    def __init__(self, ros, rig):
        self.rig, self.ros = rig, ros
        self.pubs = {cam: (ros.node.create_publisher(Image, f"{cam}/image_raw", PUBLISHER),
                           ros.node.create_publisher(CameraInfo, f"{cam}/camera_info", PUBLISHER))
                     for cam in ("fisheye", "rectilinear")}

    def publish(self, sec, images, infos=None):
        for cam, (image_pub, info_pub) in self.pubs.items():
            header = Header(frame_id=self.rig.camera(cam).frame_id)
            header.stamp.sec = sec
            info = (infos or {}).get(cam) or raw_camera_infos(self.rig)[cam]
            info.header = header
            info_pub.publish(info)
            image_pub.publish(array_to_image(images[cam], "rgb8", header))


def scene(seed=0, size=(H, W)):
    rng = np.random.default_rng(seed)
    return {cam: rng.integers(0, 256, (*size, 3), dtype=np.uint8) for cam in ("fisheye", "rectilinear")}


@pytest.fixture
def dewarp(ros):
    node = ros.start("dewarp_node", params=DEWARP)  # no rig: the calibration is the CameraInfos'
    return node, RawPublisher(ros, rig_for_size(W, H))


def publish_until(ros, node, publisher, images, done, infos=None, timeout=20):
    """Publish pairs with increasing stamps until ``done()`` (discovery takes a moment)."""
    for sec in range(1, 10 * timeout):
        publisher.publish(sec, images, infos)
        if ros.wait_for(done, 0.1, process=node):
            return True
    return False


def test_outputs_equal_the_core_remaps_with_copied_headers(ros, dewarp):
    node, publisher = dewarp
    out = {topic: ros.collect(Image, topic) for topic in
           ("fisheye/dewarped/image", "stereo/rectilinear/image_rect", "stereo/fisheye/image_rect")}
    infos = {topic: ros.collect(CameraInfo, topic) for topic in
             ("fisheye/dewarped/camera_info", "stereo/rectilinear/camera_info", "stereo/fisheye/camera_info")}
    images = scene()
    assert publish_until(ros, node, publisher, images,
                         lambda: all(len(c) for c in out.values()) and all(len(c) for c in infos.values())), \
        node.output()
    rig = rig_for_size(W, H)
    expected_dewarp = PerspectiveDewarper(rig.fisheye, 200, 150, hfov_deg=100.0).apply(images["fisheye"])
    rectifier = StereoRectifier(rig)
    grey = {cam: cv2.cvtColor(image, cv2.COLOR_RGB2GRAY) for cam, image in images.items()}
    expected_left, expected_right = rectifier.apply(grey["rectilinear"], grey["fisheye"])  # mono8 default
    np.testing.assert_array_equal(image_to_array(out["fisheye/dewarped/image"].messages[-1]), expected_dewarp)
    np.testing.assert_array_equal(image_to_array(out["stereo/rectilinear/image_rect"].messages[-1]), expected_left)
    np.testing.assert_array_equal(image_to_array(out["stereo/fisheye/image_rect"].messages[-1]), expected_right)
    left, right = out["stereo/rectilinear/image_rect"].messages[-1], out["stereo/fisheye/image_rect"].messages[-1]
    assert left.header.stamp == right.header.stamp and left.header.stamp.sec >= 1
    assert left.header.frame_id == rig.rectilinear.frame_id
    right_info = infos["stereo/fisheye/camera_info"].messages[-1]
    fx = right_info.p[0]
    assert right_info.p[3] == pytest.approx(-fx * 0.21)
    assert infos["stereo/rectilinear/camera_info"].messages[-1].p[3] == 0.0
    dewarp_info = infos["fisheye/dewarped/camera_info"].messages[-1]
    assert (dewarp_info.width, dewarp_info.height) == (200, 150)
    assert dewarp_info.k[0] == pytest.approx(100.0 / np.tan(np.radians(50.0)))


def test_wrong_size_and_contradicting_camera_info_are_rejected(ros, dewarp):
    node, publisher = dewarp
    dewarped = ros.collect(Image, "fisheye/dewarped/image")
    diagnostics = ros.collect(DiagnosticArray, "/diagnostics")
    small = scene(size=(H // 2, W // 2))
    assert publish_until(ros, node, publisher, small,
                         lambda: "160x120 differs from fisheye/camera_info 320x240" in node.output())
    wrong = raw_camera_infos(rig_for_size(W, H))["fisheye"]
    wrong.distortion_model = "fisheye"  # no model this project (or ROS) defines
    assert publish_until(ros, node, publisher, scene(), lambda: "'fisheye' is not supported" in node.output(),
                         infos={"fisheye": wrong})
    assert len(dewarped) == 0

    def warned():
        return [s for m in diagnostics.messages for s in m.status if s.hardware_id == "/dewarp_node"
                and s.name.endswith(": rejected input") and s.level == DiagnosticStatus.WARN]

    def counted_both(status):
        counts = {v.key: int(v.value) for v in status.values}
        return counts.get("rejected fisheye/image_raw", 0) >= 1 and counts.get("rejected fisheye/camera_info", 0) >= 1
    assert ros.wait_for(lambda: any("fisheye/image_raw" in s.message for s in warned()), 5)
    # Diagnostics are sampled once a second: a later status counts the camera_info rejection too.
    assert ros.wait_for(lambda: any(counted_both(s) for s in warned()), 5), [s.values for s in warned()[-2:]]
    # The node keeps running and later good frames are processed.
    assert publish_until(ros, node, publisher, scene(), lambda: len(dewarped)), node.output()
    assert node.returncode is None


def test_parameter_change_rebuilds_maps_and_bad_values_are_refused(ros, dewarp):
    node, publisher = dewarp
    dewarped = ros.collect(Image, "fisheye/dewarped/image")
    assert ros.set_parameters("dewarp_node", {"dewarp.width": 96}).successful
    assert publish_until(ros, node, publisher, scene(), lambda: any(m.width == 96 for m in dewarped.messages))
    refused = ros.set_parameters("dewarp_node", {"dewarp.hfov_deg": 200.0})
    assert not refused.successful and "dewarp.hfov_deg" in refused.reason


def test_a_calibration_change_in_the_camera_infos_rebuilds_every_output(ros, dewarp):
    """No parameter changes: new intrinsics and a new baseline arrive in the raw CameraInfos
    and the dewarped view, the rectified pair and their CameraInfos follow them."""
    node, publisher = dewarp
    images = scene(seed=4)
    out = {topic: ros.collect(Image, topic) for topic in ("fisheye/dewarped/image", "stereo/fisheye/image_rect")}
    right = ros.collect(CameraInfo, "stereo/fisheye/camera_info")
    dewarped_info = ros.collect(CameraInfo, "fisheye/dewarped/camera_info")
    assert publish_until(ros, node, publisher, images, lambda: len(right) and all(len(c) for c in out.values()))
    before = right.messages[-1]
    rig = rig_for_size(W, H)
    fisheye = dataclasses.replace(rig.fisheye, fx=rig.fisheye.fx * 0.8, fy=rig.fisheye.fy * 0.8, cx=150.0)
    changed = dataclasses.replace(rig, fisheye=fisheye, translation=np.array([0.30, 0.0, 0.0]))
    infos = raw_camera_infos(changed)
    # The rectified focal length defaults to the coarser camera's central one, now the changed fisheye's.
    focal = fisheye.fx / (1.0 + fisheye.xi)
    assert focal < rig.rectilinear.fx and before.p[0] != pytest.approx(focal)

    def followed():
        return right.messages and right.messages[-1].p[0] == pytest.approx(focal)
    assert publish_until(ros, node, publisher, images, followed, infos=infos), node.output()
    info = right.messages[-1]
    assert info.p[3] == pytest.approx(-focal * 0.30)  # the new baseline
    expected_right = StereoRectifier(changed).apply_right(cv2.cvtColor(images["fisheye"], cv2.COLOR_RGB2GRAY))
    assert publish_until(ros, node, publisher, images, lambda: np.array_equal(
        image_to_array(out["stereo/fisheye/image_rect"].messages[-1]), expected_right), infos=infos)
    expected_dewarp = PerspectiveDewarper(fisheye, 200, 150, hfov_deg=100.0).apply(images["fisheye"])
    np.testing.assert_array_equal(image_to_array(out["fisheye/dewarped/image"].messages[-1]), expected_dewarp)
    assert dewarped_info.messages[-1].k[2] == pytest.approx(99.5)  # the view's own centre, not the raw cx
    assert node.output().count("rectification maps built") == 2  # once per calibration, not per frame


def test_dewarped_image_and_its_camera_info_are_siblings(ros, dewarp):
    """image_transport's rule: <ns>/image and <ns>/camera_info; the old name is gone."""
    node, publisher = dewarp
    image = ros.collect(Image, "fisheye/dewarped/image")
    info = ros.collect(CameraInfo, "fisheye/dewarped/camera_info")
    old = ros.collect(Image, "fisheye/image_dewarped")
    assert publish_until(ros, node, publisher, scene(), lambda: len(image) and len(info))
    assert image.messages[-1].header == info.messages[-1].header
    assert (image.messages[-1].width, image.messages[-1].height) == (info.messages[-1].width, info.messages[-1].height)
    assert ros.node.count_publishers("/fisheye/dewarped/image") == 1
    assert ros.node.count_publishers("/fisheye/image_dewarped") == 0 and len(old) == 0
