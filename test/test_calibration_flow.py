"""A calibration change in the raw CameraInfos reaches every downstream node without a
parameter change: dewarp_node -> disparity_node -> height_node over DDS.

The test plays the camera: simulator frames of one person with their raw CameraInfos and
the true box as detection. Then the rig changes (another rectilinear focal length and
baseline, as after a recalibration) and the frames are rendered with the new rig; only the
CameraInfos say so. The rectified CameraInfos, the DisparityImage and the measured height
must follow: a node keeping the old calibration maps the box and converts disparity with the
wrong numbers (6 cm off in height, 1.6 m in depth here).
"""
import dataclasses

import numpy as np
import pytest
from sensor_msgs.msg import CameraInfo, Image
from std_msgs.msg import Header
from stereo_msgs.msg import DisparityImage

from bifocal_reid_msgs.msg import PersonDetectionArray, PersonHeightArray
from bifocal_reid_ros.ros_io.camera_info import raw_camera_infos
from bifocal_reid_ros.ros_io.detections import detection_array
from bifocal_reid_ros.ros_io.image import array_to_image
from bifocal_reid_ros.ros_io.qos import PUBLISHER
from bifocal_reid_ros.sim.render import render_pair
from bifocal_reid_ros.sim.textures import procedural_appearance
from bifocal_reid_ros.sim.world import Person, WorldState
from rigs import rig_for_size
from ros_harness import GRAPH_REMAPS

W, H = 320, 240
FOCAL = 853.2423208191126  # rectify.focal_px: the rectified pair keeps its focal length, a parameter
HEIGHT_M = 1.75


def scene(rig, track):
    person = Person("a", 10.0, 0.2, 0.0, HEIGHT_M, procedural_appearance(np.random.default_rng(1)))
    frame = render_pair(rig, WorldState((person,)), 500.0, np.random.default_rng(0))
    return frame, [(track, frame.people["rectilinear"][0].box, 0.9)]


def test_a_recalibration_in_camera_info_reaches_dewarp_disparity_and_height(ros):
    nodes = [ros.start("dewarp_node", params={"rectify.focal_px": FOCAL}),
             ros.start("disparity_node", params={"disparity_range": 48}, remaps=GRAPH_REMAPS["disparity_node"]),
             ros.start("height_node", params={"filter_max_age_s": 1000.0})]
    images = {cam: ros.node.create_publisher(Image, f"{cam}/image_raw", PUBLISHER)
              for cam in ("fisheye", "rectilinear")}
    infos = {cam: ros.node.create_publisher(CameraInfo, f"{cam}/camera_info", PUBLISHER) for cam in images}
    detections = ros.node.create_publisher(PersonDetectionArray, "rectilinear/detections", PUBLISHER)
    right_info = ros.collect(CameraInfo, "stereo/fisheye/camera_info")
    disparity = ros.collect(DisparityImage, "stereo/disparity")
    heights = ros.collect(PersonHeightArray, "persons/heights")
    sec = 0

    def play(rig, track, done):
        nonlocal sec
        frame, boxes = scene(rig, track)
        raw = raw_camera_infos(rig)
        for sec in range(sec + 1, sec + 300):
            for cam in images:
                header = Header(frame_id=rig.camera(cam).frame_id)
                header.stamp.sec = sec
                raw[cam].header = header
                infos[cam].publish(raw[cam])
                images[cam].publish(array_to_image(getattr(frame, cam), "rgb8", header))
            detections.publish(detection_array(Header(stamp=header.stamp, frame_id=header.frame_id), boxes))
            if ros.wait_for(done, 0.2) or any(n.returncode is not None for n in nodes):
                return done()
        return False

    def measured(track):
        return [h for m in heights.messages for h in m.heights if h.track_id == track]

    before = rig_for_size(W, H)
    assert play(before, 1, lambda: len(measured(1)) >= 3), "".join(n.output() for n in nodes)
    assert disparity.messages[-1].t == pytest.approx(0.21) and disparity.messages[-1].f == pytest.approx(FOCAL)
    first = measured(1)[-1]
    # 3 sigma of the filtered track height is ~3 cm here; the old raw camera gives 1.69 m after the change.
    assert abs(first.height - HEIGHT_M) < 0.03 and abs(first.distance - 10.0) < 0.6

    # Recalibrated: a rectilinear lens 10 % shorter, the fisheye 4 cm farther away.
    after = dataclasses.replace(before, rectilinear=dataclasses.replace(before.rectilinear, fx=0.9 * FOCAL,
                                                                        fy=0.9 * FOCAL),
                                translation=np.array([0.25, 0.0, 0.0]))
    assert play(after, 2, lambda: len(measured(2)) >= 3), "".join(n.output() for n in nodes)
    assert right_info.messages[-1].p[3] == pytest.approx(-FOCAL * 0.25)  # the new baseline travelled
    assert disparity.messages[-1].t == pytest.approx(0.25)
    second = measured(2)[-1]
    assert abs(second.height - HEIGHT_M) < 0.03 and abs(second.distance - 10.0) < 0.6  # old baseline: 8.4 m
    assert all(node.returncode is None for node in nodes)
