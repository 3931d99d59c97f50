"""disparity_node end to end over DDS: a synthetic pair with a known shift gives that disparity,
stereo_image_proc's DisparityImage fields, a plane at Z = f*B/d, ROI boxes, refused parameters."""
import time

import numpy as np
import pytest
from sensor_msgs.msg import CameraInfo, Image, PointCloud2
from std_msgs.msg import Header
from stereo_msgs.msg import DisparityImage

from bifocal_reid_msgs.msg import PersonDetection, PersonDetectionArray
from bifocal_reid_ros.ros_io.image import array_to_image, image_to_array
from bifocal_reid_ros.ros_io.qos import PUBLISHER
from bifocal_reid_ros.stereo.synthetic import synthetic_pair
from bifocal_reid_ros.stereo.sgm import SgmMatcher, SgmParameters
from ros_harness import GRAPH_REMAPS

W, H = 320, 240
SHIFT = 8                 # x_right = x_left - SHIFT everywhere: d = 8 px
FOCAL, BASELINE = 300.0, 0.21
CX, CY = (W - 1) / 2, (H - 1) / 2
FRAME = "rectilinear_optical"
SMALL = {"disparity_range": 32}
REMAPS = GRAPH_REMAPS["disparity_node"]  # the default graph's topics


def rectified_infos():
    """Rectified left/right CameraInfo as dewarp_node publishes them (right P[0,3] = -f*B)."""
    k = [FOCAL, 0.0, CX, 0.0, FOCAL, CY, 0.0, 0.0, 1.0]
    p_left = [FOCAL, 0.0, CX, 0.0, 0.0, FOCAL, CY, 0.0, 0.0, 0.0, 1.0, 0.0]
    p_right = list(p_left)
    p_right[3] = -FOCAL * BASELINE
    common = dict(width=W, height=H, distortion_model="plumb_bob", d=[0.0] * 5, k=k,
                  r=[1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0])
    return {"rectilinear": CameraInfo(p=p_left, **common), "fisheye": CameraInfo(p=p_right, **common)}


class PairPublisher:
    """Plays dewarp_node: rectified images and CameraInfo with one stamp per pair."""

    def __init__(self, ros):
        self.pubs = {cam: (ros.node.create_publisher(Image, f"stereo/{cam}/image_rect", PUBLISHER),
                           ros.node.create_publisher(CameraInfo, f"stereo/{cam}/camera_info", PUBLISHER))
                     for cam in ("rectilinear", "fisheye")}
        self.infos = rectified_infos()
        self.sec = 0  # stamps only increase: the node drops pairs older than its last one

    def connected(self):
        return all(p.get_subscription_count() for pair in self.pubs.values() for p in pair)

    def publish(self, images, encoding="mono8", infos=True):
        self.sec += 1
        header = Header(frame_id=FRAME)
        header.stamp.sec, header.stamp.nanosec = self.sec, 250
        for cam, (image_pub, info_pub) in self.pubs.items():
            if infos:
                info = self.infos[cam]
                info.header = header
                info_pub.publish(info)
            image_pub.publish(array_to_image(images[cam], encoding, header))
        return header


def pair(size=(H, W)):
    left, right = synthetic_pair(size[1], size[0], SHIFT)
    return {"rectilinear": left, "fisheye": right}


def publish_until(ros, node, publisher, images, done, timeout=20, before=None, **kwargs):
    """Publish pairs with increasing stamps until ``done()`` (discovery takes a moment)."""
    for _ in range(10 * timeout):
        if before:
            before(publisher.sec + 1)
        publisher.publish(images, **kwargs)
        if ros.wait_for(done, 0.1, process=node):
            return True
    return False


def interior(disparity):
    """Pixels whose match lies inside both images and away from the correlation border."""
    return disparity[4:-4, SHIFT + 4:-4]


def test_disparity_image_fields_values_and_points(ros):
    node = ros.start("disparity_node", params={**SMALL, "points_organized": True}, remaps=REMAPS)
    disparities = ros.collect(DisparityImage, "stereo/disparity")
    clouds = ros.collect(PointCloud2, "stereo/points2")
    publisher = PairPublisher(ros)
    images = pair()
    assert publish_until(ros, node, publisher, images, lambda: len(disparities) and len(clouds)), node.output()
    msg = disparities.messages[-1]
    assert msg.header.frame_id == FRAME and msg.header.stamp.sec >= 1 and msg.header.stamp.nanosec == 250
    assert msg.image.header == msg.header
    assert msg.image.encoding == "32FC1" and (msg.image.width, msg.image.height) == (W, H)
    assert msg.f == pytest.approx(FOCAL) and msg.t == pytest.approx(BASELINE)
    assert (msg.min_disparity, msg.max_disparity) == (0.0, 31.0)
    assert msg.delta_d == pytest.approx(1 / 16)
    # match_left_border (default) matches the left search border: only the 3x3 window's
    # border of 1 px is lost (stereo_image_proc's right edge: width - 1 - border).
    roi = msg.valid_window
    assert (roi.x_offset, roi.y_offset, roi.width, roi.height) == (1, 1, W - 3, H - 3)
    disparity = image_to_array(msg.image)
    inside = interior(disparity)
    assert np.median(inside) == SHIFT
    assert np.mean(np.abs(inside - SHIFT) <= 0.25) > 0.99
    assert disparity.min() >= msg.min_disparity - 1  # invalid pixels: min_disparity - 1

    # Fronto-parallel plane at Z = f * B / d.
    cloud = clouds.messages[-1]
    assert (cloud.height, cloud.width, cloud.point_step, cloud.is_dense) == (H, W, 16, False)
    assert [(f.name, f.offset, f.datatype) for f in cloud.fields] == [
        ("x", 0, 7), ("y", 4, 7), ("z", 8, 7), ("rgb", 12, 7)]
    assert cloud.header.frame_id == FRAME
    xyz = np.frombuffer(cloud.data, np.float32).reshape(H, W, 4)[..., :3]
    depth = FOCAL * BASELINE / SHIFT
    z = xyz[4:-4, SHIFT + 4:-4, 2]
    assert np.nanmedian(z) == pytest.approx(depth, rel=1e-5)
    assert np.mean(np.abs(z - depth) < 0.05 * depth) > 0.99
    u, v = W - 20, 30
    assert xyz[v, u, 0] == pytest.approx((u - CX) * depth / FOCAL, rel=1e-3)
    assert xyz[v, u, 1] == pytest.approx((v - CY) * depth / FOCAL, rel=1e-3)


def start_roi_mode(ros):
    """disparity_node in ROI mode with its disparity collected; the pair's, the detections' and
    the raw camera_info's publishers."""
    node = ros.start("disparity_node", params={**SMALL, "roi_mode": True}, remaps=REMAPS)
    disparities = ros.collect(DisparityImage, "stereo/disparity")
    detections = ros.node.create_publisher(PersonDetectionArray, "rectilinear/detections", PUBLISHER)
    raw_info = ros.node.create_publisher(CameraInfo, "rectilinear/camera_info", PUBLISHER)
    return node, disparities, PairPublisher(ros), detections, raw_info


def test_roi_mode_matches_only_the_boxes_of_recent_detections(ros):
    node, disparities, publisher, detections, raw_info = start_roi_mode(ros)
    images = pair()
    box = (150, 90, 60, 50)  # x, y, width, height in the raw image = the rectified one here

    def publish_detections(sec, age=0):
        # The raw camera equals the rectified left one (no distortion, same K, identity R).
        raw_info.publish(publisher.infos["rectilinear"])
        array = PersonDetectionArray(detections=[PersonDetection(track_id=3, score=0.9)])
        array.header.frame_id = FRAME
        array.header.stamp.sec, array.header.stamp.nanosec = sec - age, 250
        roi = array.detections[0].roi
        roi.x_offset, roi.y_offset, roi.width, roi.height = box
        detections.publish(array)

    assert ros.wait_for(lambda: publisher.connected() and detections.get_subscription_count(), 20)
    # No detections, then only stale ones: nothing is matched.
    publish_until(ros, node, publisher, images, lambda: False, timeout=1)
    publish_until(ros, node, publisher, images, lambda: False, timeout=1,
                  before=lambda sec: publish_detections(sec, age=5))
    assert len(disparities) == 0
    assert publish_until(ros, node, publisher, images, lambda: len(disparities),
                         before=publish_detections), node.output()
    disparity = image_to_array(disparities.messages[-1].image)
    inside, near = np.zeros((H, W), bool), np.zeros((H, W), bool)
    inside[box[1]:box[1] + box[3], box[0]:box[0] + box[2]] = True
    # The box is mapped through the camera model in floating point: its edges may move by 1e-14 px
    # and so take in the next pixel.
    near[box[1] - 1:box[1] + box[3] + 1, box[0] - 1:box[0] + box[2] + 1] = True
    assert (disparity[~near] == -1).all()
    roi = disparity[inside]
    assert np.mean(np.abs(roi - SHIFT) <= 0.25) > 0.99
    full = SgmMatcher(SgmParameters(**SMALL)).compute(images["rectilinear"], images["fisheye"])
    assert np.mean(roi == full[inside]) > 0.99


def test_roi_mode_waits_for_the_detections_of_each_pairs_own_stamp(ros):
    """A detector one frame behind at 4 Hz (each frame's boxes arrive after the next pair, 0.25 s
    of stamps later): each pair is matched on its own frame's boxes, never on the previous
    frame's; a pair whose detections never come is not matched, and the pairs after it still are."""
    node, disparities, publisher, detections, raw_info = start_roi_mode(ros)
    images = pair()
    boxes = [(30, 60, 60, 80), (200, 100, 60, 80)]  # x, y, width, height: alternating, disjoint
    frames, skipped = 14, 6  # the detector never publishes frame 6's boxes

    def header(frame):
        h = Header(frame_id=FRAME)
        h.stamp.sec, h.stamp.nanosec = 100 + frame // 4, 250_000_000 * (frame % 4)
        return h

    def publish_pair(frame):
        raw_info.publish(publisher.infos["rectilinear"])
        for cam, (image_pub, info_pub) in publisher.pubs.items():
            info = publisher.infos[cam]
            info.header = header(frame)
            info_pub.publish(info)
            image_pub.publish(array_to_image(images[cam], "mono8", header(frame)))

    def publish_detections(frame):
        array = PersonDetectionArray(header=header(frame), detections=[PersonDetection(track_id=1, score=0.9)])
        roi = array.detections[0].roi
        roi.x_offset, roi.y_offset, roi.width, roi.height = boxes[frame % 2]
        detections.publish(array)

    assert ros.wait_for(lambda: publisher.connected() and detections.get_subscription_count()
                        and raw_info.get_subscription_count(), 20)
    for frame in range(frames + 1):
        if frame < frames:
            publish_pair(frame)
        ros.wait_for(lambda: False, 0.15, process=node)
        if frame > 0 and frame - 1 != skipped:
            publish_detections(frame - 1)
        ros.wait_for(lambda: False, 0.15, process=node)
    last = header(frames - 1).stamp
    ros.wait_for(lambda: any(m.header.stamp == last for m in disparities.messages), 5, process=node)
    got = {(m.header.stamp.sec - 100) * 4 + m.header.stamp.nanosec // 250_000_000: image_to_array(m.image)
           for m in disparities.messages}
    assert skipped not in got, sorted(got)
    assert len(got) >= frames - 4 and max(got) == frames - 1, (sorted(got), node.output())
    for frame, disparity in got.items():
        x, y, w, h = boxes[frame % 2]
        near = np.zeros((H, W), bool)
        near[y - 1:y + h + 1, x - 1:x + w + 1] = True
        assert (disparity[~near] == -1).all(), f"frame {frame}: pixels matched outside its own box"
        assert np.mean(np.abs(disparity[y:y + h, x:x + w] - SHIFT) <= 0.25) > 0.99, frame


def test_parameters_are_validated_and_bad_input_is_rejected(ros):
    node = ros.start("disparity_node", params=SMALL, remaps=REMAPS)
    disparities = ros.collect(DisparityImage, "stereo/disparity")
    publisher = PairPublisher(ros)
    refused = ros.set_parameters("disparity_node", {"disparity_range": 40})
    assert not refused.successful and "disparity_range" in refused.reason and "step: 16" in refused.reason
    refused = ros.set_parameters("disparity_node", {"correlation_window_size": 4})
    assert not refused.successful and "correlation_window_size" in refused.reason
    refused = ros.set_parameters("disparity_node", {"P2": 50.0})
    assert not refused.successful and refused.reason == "P2 50 must be greater than P1 72"
    refused = ros.set_parameters("disparity_node", {"stereo_algorithm": 0})  # block matching with the 3 px SGBM window
    assert not refused.successful and ">= 5 for block matching" in refused.reason

    # Missing camera_info, unsupported encoding and a left/right size mismatch are logged.
    images = pair()
    assert publish_until(ros, node, publisher, images, infos=False,
                         done=lambda: "no /stereo/rectilinear/camera_info received yet" in node.output())
    mono16 = {cam: img.astype(np.uint16) for cam, img in images.items()}
    assert publish_until(ros, node, publisher, mono16, encoding="mono16",
                         done=lambda: "'mono16' cannot be converted" in node.output()), node.output()
    publisher.infos["fisheye"].p[0] = float("nan")
    assert publish_until(ros, node, publisher, images,
                         done=lambda: "right camera_info P [nan" in node.output()), node.output()
    publisher.infos = rectified_infos()
    publisher.infos["fisheye"].width = W // 2
    mixed = {"rectilinear": images["rectilinear"], "fisheye": images["fisheye"][:, :W // 2].copy()}
    assert publish_until(ros, node, publisher, mixed,
                         done=lambda: "right camera_info size 160x240 differs" in node.output()), node.output()
    assert len(disparities) == 0 and node.returncode is None

    # An accepted change rebuilds the matcher; later good pairs are matched with it.
    publisher.infos = rectified_infos()
    assert ros.set_parameters("disparity_node", {"disparity_range": 48, "subpixel": False}).successful
    assert publish_until(ros, node, publisher, images, lambda: len(disparities)), node.output()
    msg = disparities.messages[-1]
    assert (msg.max_disparity, msg.delta_d) == (47.0, 1.0)
    assert np.median(interior(image_to_array(msg.image))) == SHIFT


def _cpu_seconds(pid):
    with open(f"/proc/{pid}/stat") as stat:
        utime, stime = stat.read().rsplit(")", 1)[1].split()[11:13]
    return (int(utime) + int(stime)) / 100.0  # clock ticks (USER_HZ = 100 on Linux)


def test_no_matching_without_subscribers(ros):
    node = ros.start("disparity_node", params=SMALL, remaps=REMAPS)
    publisher = PairPublisher(ros)
    images = pair()
    # Lazy inputs: without a subscriber the node does not even subscribe (test_lazy_inputs.py).
    assert ros.wait_for(lambda: "inputs unsubscribed" in node.output(), 20, process=node), node.output()
    time.sleep(1.0)  # let start-up CPU settle

    def cpu_for_pairs(count):
        start = _cpu_seconds(node.popen.pid)
        for _ in range(count):
            publisher.publish(images)
            time.sleep(0.1)
        time.sleep(0.5)
        return _cpu_seconds(node.popen.pid) - start

    idle = cpu_for_pairs(10)
    disparities = ros.collect(DisparityImage, "stereo/disparity")
    assert publish_until(ros, node, publisher, images, lambda: len(disparities)), node.output()
    busy = cpu_for_pairs(10)
    # One match of this pair costs ~0.1-0.2 s of CPU; an idle node receives nothing.
    assert len(disparities) >= 5
    assert idle < 0.25 * busy, (idle, busy)
