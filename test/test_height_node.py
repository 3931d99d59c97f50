"""height_node over DDS: synthetic DisparityImage (simulator depth, d = f B / Z plus noise of
known sigma) and detections in; the published height matches the truth within eq. (4)."""
import dataclasses
import math

import numpy as np
import pytest
from sensor_msgs.msg import CameraInfo
from std_msgs.msg import Header
from stereo_msgs.msg import DisparityImage

from bifocal_reid_msgs.msg import PersonHeightArray
from bifocal_reid_ros.rectify.stereo_rectify import StereoRectifier
from bifocal_reid_ros.ros_io.camera_info import camera_info_from_model, camera_info_msg
from bifocal_reid_ros.ros_io.detections import detection_array
from bifocal_reid_ros.ros_io.image import array_to_image
from bifocal_reid_ros.ros_io.qos import PUBLISHER
from bifocal_reid_ros.sim.render import render_pair
from bifocal_reid_ros.sim.textures import procedural_appearance
from bifocal_reid_ros.sim.world import Person, WorldState
from bifocal_reid_msgs.msg import PersonDetectionArray
from rigs import rig_for_size

W, H = 320, 240
SIGMA_M = 0.5
TRACK = 4


@pytest.fixture(scope="module")
def truth_scene():
    rig = rig_for_size(W, H)  # f = 853 px: a 1.75 m person at 10 m is ~150 px tall
    person = Person("a", 10.0, 0.2, 0.0, 1.75, procedural_appearance(np.random.default_rng(1)))
    frame = render_pair(rig, WorldState((person,)), 500.0, np.random.default_rng(0))
    truth = frame.people["rectilinear"][0]
    info = StereoRectifier(rig, focal_px=rig.rectilinear.central_fx).camera_info("left")  # = the rectilinear view
    assert np.allclose(np.reshape(info["r"], (3, 3)), np.eye(3))  # rectified left = rectilinear view
    f = info["p"][0]
    depth = frame.depth["rectilinear"]
    ideal = np.where(np.isfinite(depth), f * rig.baseline_m / depth, -1.0).astype(np.float32)
    return rig, info, ideal, frame.labels["rectilinear"] == truth.label, truth


class Player:
    """Plays disparity_node and detector_node: one stamp per frame."""

    def __init__(self, ros, scene):
        self.ros, (self.rig, self.info, self.ideal, self.mask, self.truth) = ros, scene
        self.disparity = ros.node.create_publisher(DisparityImage, "stereo/disparity", PUBLISHER)
        self.detections = ros.node.create_publisher(PersonDetectionArray, "rectilinear/detections", PUBLISHER)
        self.camera_info = ros.node.create_publisher(CameraInfo, "stereo/rectilinear/camera_info", PUBLISHER)
        self.raw_info = ros.node.create_publisher(CameraInfo, "rectilinear/camera_info", PUBLISHER)
        self.rng = np.random.default_rng(2)

    def publish(self, sec, disparity=None, boxes=None, raw_camera=None):
        header = Header(frame_id=self.rig.rectilinear.frame_id)
        header.stamp.sec = sec
        if disparity is None:
            disparity = self.ideal + np.float32(self.rng.normal(0.0, SIGMA_M)) * self.mask
        self.raw_info.publish(camera_info_from_model(raw_camera or self.rig.rectilinear, header))
        self.camera_info.publish(camera_info_msg(self.info, header))
        msg = DisparityImage(header=header, f=float(self.info["p"][0]), t=self.rig.baseline_m, min_disparity=0.0,
                             max_disparity=128.0, delta_d=1.0 / 16)
        msg.image = array_to_image(disparity.astype(np.float32), "32FC1", header)
        self.disparity.publish(msg)
        self.detections.publish(detection_array(header, boxes or [(TRACK, self.truth.box, 0.9)]))


def run_until(ros, node, play, done, start=1, timeout=20, **kwargs):
    for sec in range(start, start + 10 * timeout):
        play.publish(sec, **kwargs)
        if ros.wait_for(done, 0.1, process=node):
            return sec
    return None


@pytest.fixture
def height_node(ros):
    # No rig file: the raw rectilinear camera comes from rectilinear/camera_info, the mounting
    # keeps its default (1.2 m, level), as the truth scene: exact, so no mounting uncertainty; and the
    # rigid cylinder's top is its stature (no crown over it).
    node = ros.start("height_node", params={"sigma_m_px": SIGMA_M, "filter_max_age_s": 1000.0,
                                            "crown_over_stature_m": 0.0, "mounting_height_sigma_m": 0.0,
                                            "mounting_pitch_sigma_deg": 0.0})
    return node


def eq4_sigma(depth, head_row, fx, cy, baseline):
    sigma_z = depth ** 2 / (fx * baseline) * SIGMA_M                                         # (1)
    return math.hypot((head_row - cy) / fx * sigma_z, depth / fx * 1.0)                       # (3), (4) pitch 0


def test_published_height_matches_truth_within_eq4(ros, height_node, truth_scene):
    heights = ros.collect(PersonHeightArray, "persons/heights")
    play = Player(ros, truth_scene)
    assert run_until(ros, height_node, play, lambda: any(len(m.heights) and m.heights[0].num_measurements >= 6
                                                         for m in heights.messages)), height_node.output()
    rig, info, _, _, truth = truth_scene
    first = next(m for m in heights.messages if m.heights)
    p = first.heights[0]
    assert p.track_id == TRACK and p.num_measurements == 1
    assert first.header.stamp.sec >= 1 and first.header.frame_id == rig.rectilinear.frame_id
    sigma = eq4_sigma(p.distance, truth.box[1] - 0.5, info["p"][0], info["p"][6], rig.baseline_m)
    assert p.sigma == pytest.approx(sigma, rel=1e-4)
    assert abs(p.height - truth.height_m) < 3 * sigma
    assert p.foot.y > p.head.y and p.head.z == pytest.approx(p.distance, rel=1e-5)
    # The foot's covariance travels along: eq. (1) squared in depth.
    sigma_z = p.distance ** 2 / (info["p"][0] * rig.baseline_m) * SIGMA_M
    assert len(p.foot_covariance) == 9 and p.foot_covariance[8] == pytest.approx(sigma_z ** 2, rel=1e-3)
    later = next(m.heights[0] for m in heights.messages if m.heights and m.heights[0].num_measurements >= 6)
    # Inverse-variance weights: sigma / sqrt(n), up to the per-frame depth spread (sigma_Z / Z ~ 3 % at 10 m).
    assert later.sigma == pytest.approx(p.sigma / math.sqrt(later.num_measurements), rel=0.15)
    assert abs(later.height - truth.height_m) < 3 * sigma


def test_bad_input_is_rejected_with_reasons_and_the_node_keeps_running(ros, height_node, truth_scene):
    heights = ros.collect(PersonHeightArray, "persons/heights")
    play = Player(ros, truth_scene)
    ideal = truth_scene[2]
    nan = np.full_like(ideal, np.nan)
    out = height_node.output
    sec = run_until(ros, height_node, play, lambda: "valid disparity pixels in the torso band" in out(), disparity=nan)
    assert sec, out()
    inf = np.where(truth_scene[3], np.inf, ideal)
    sec = run_until(ros, height_node, play, lambda: out().count("valid disparity pixels") >= 2, start=sec + 1,
                    disparity=inf)
    assert sec, out()
    sec = run_until(ros, height_node, play, lambda: "leaves the 320x240 image" in out() and "no track id" in out(),
                    start=sec + 1, boxes=[(TRACK, (300, 10, 40, 100), 0.9), (-1, truth_scene[4].box, 0.9)])
    assert sec, out()
    assert not any(m.heights for m in heights.messages)
    play.publish(1)  # older than what was paired already
    assert ros.wait_for(lambda: "is not after the last paired frame" in out(), 5), out()
    assert run_until(ros, height_node, play, lambda: any(m.heights for m in heights.messages), start=sec + 1), out()
    assert height_node.returncode is None


def test_the_raw_camera_follows_rectilinear_camera_info(ros, height_node, truth_scene):
    """No parameter: a calibration change in rectilinear/camera_info reaches the height measurement."""
    heights = ros.collect(PersonHeightArray, "persons/heights")
    play = Player(ros, truth_scene)
    out = height_node.output
    sec = run_until(ros, height_node, play, lambda: any(m.heights for m in heights.messages))
    assert sec, out()
    rig = truth_scene[0]
    # The raw camera now says its images are 120 px wide: the true box (x > 150) leaves them.
    narrow = dataclasses.replace(rig.rectilinear, width=120)
    sec = run_until(ros, height_node, play, lambda: "leaves the 120x240 image" in out(), start=sec + 1,
                    raw_camera=narrow)
    assert sec, out()
    assert "rectilinear/camera_info: calibration 120x240" in out()
    # An unusable CameraInfo is rejected with its reason; the next good one is followed again.
    bad = camera_info_from_model(rig.rectilinear, Header(frame_id=rig.rectilinear.frame_id))
    bad.distortion_model = "kannala_brandt"
    play.raw_info.publish(bad)
    assert ros.wait_for(lambda: "'kannala_brandt' is not supported" in out(), 5), out()
    count = len([m for m in heights.messages if m.heights])
    assert run_until(ros, height_node, play, lambda: len([m for m in heights.messages if m.heights]) > count,
                     start=sec + 1), out()
    assert height_node.returncode is None
