"""detector_node over DDS: another detector's boxes tracked (the simulator's ground truth wired in
by a remap), dewarped boxes, bad external boxes, HOG on video, the stereo backend on a rendered set."""
import dataclasses
import math

import cv2
import numpy as np
import pytest
from std_msgs.msg import Header
from sensor_msgs.msg import CameraInfo, Image

from bifocal_reid_msgs.msg import PersonDetectionArray

from bifocal_reid_ros.bench.graph import GROUNDTRUTH_DETECTIONS
from bifocal_reid_ros.perception.detection import iou_matrix
from bifocal_reid_ros.rectify.dewarp import PerspectiveDewarper
from bifocal_reid_ros.rectify.stereo_rectify import StereoRectifier
from bifocal_reid_ros.rig.rig import Mounting, default_rig, save_rig
from bifocal_reid_ros.ros_io.camera_info import camera_info_from_model, camera_info_msg, raw_camera_infos
from bifocal_reid_ros.ros_io.detections import detection_array, detections_from_array
from bifocal_reid_ros.ros_io.image import array_to_image
from bifocal_reid_ros.ros_io.qos import PUBLISHER
from bifocal_reid_ros.sim.render import renderer_for, scaled_rig
from bifocal_reid_ros.sim.textures import procedural_appearance
from bifocal_reid_ros.sim.world import Person, WorldState
from rigs import rig_for_size
from ros_harness import RectilinearFeed

SECURITY = Mounting(4.0, 30.0)
# Two people crossing in front of a security rig at different distances (the nearer one's
# head stays below the farther one's feet: no occlusion, so every truth box is a whole person).
SCENARIO = """
rig: {file: rig.yaml}
duration_s: 20.0
rate_hz: 10.0
lux: 500.0
seed: 4
people:
  - {id: near, texture: procedural, height_m: 1.70, waypoints: [[5.0, 2.5], [5.0, -2.5]], speed_mps: 1.4,
     mode: back_and_forth}
  - {id: far, texture: procedural, height_m: 1.85, waypoints: [[9.0, -3.0], [9.0, 3.0]], speed_mps: 1.4,
     mode: back_and_forth}
"""


def small_rig():
    return scaled_rig(dataclasses.replace(default_rig(), mounting=SECURITY), 0.25)


def by_stamp(collector):
    return {(m.header.stamp.sec, m.header.stamp.nanosec): m for m in collector.messages}


def test_groundtruth_tracks_keep_one_id_per_person_over_frames_and_across_views(ros, tmp_path):
    save_rig(small_rig(), tmp_path / "rig.yaml")
    (tmp_path / "scenario.yaml").write_text(SCENARIO)
    camera = ros.start("camera_node", params_file=tmp_path / "rig.yaml",
                       params={"sim.scenario": str(tmp_path / "scenario.yaml"), "rate_hz": 10.0})
    # The ground truth is an external detector: its topics remapped onto the external input.
    detector = ros.start("detector_node", params_file=tmp_path / "rig.yaml", remaps=GROUNDTRUTH_DETECTIONS,
                         params={"backend": "external", "fisheye.view": "raw", "tracker.min_hits": 2})
    views = ("fisheye", "rectilinear")
    truth = {v: ros.collect(PersonDetectionArray, f"{v}/groundtruth/detections") for v in views}
    out = {v: ros.collect(PersonDetectionArray, f"{v}/detections") for v in views}

    def common_stamps():  # stamps the observer got truth and tracks of, in both views
        stamps = [set(by_stamp(c)) for c in (*truth.values(), *out.values())]
        return set.intersection(*stamps)

    assert ros.wait_for(lambda: len(common_stamps()) >= 20, 40, process=detector), \
        detector.output() + camera.output()
    truth_at, out_at = {v: by_stamp(truth[v]) for v in views}, {v: by_stamp(out[v]) for v in views}
    id_of_label = {}
    for stamp in sorted(common_stamps())[1:]:  # from the second frame on, tracks are confirmed
        for v in views:
            label_of_box = {box: label for label, box, _ in detections_from_array(truth_at[v][stamp])}
            tracks = detections_from_array(out_at[v][stamp])
            assert len(tracks) == len(label_of_box) == 2, (v, stamp)
            for track_id, box, score in tracks:
                assert box in label_of_box and score == 1.0  # boxes pass through unchanged
                assert id_of_label.setdefault(label_of_box[box], track_id) == track_id, (v, stamp)
    assert len(id_of_label) == 2 and len(set(id_of_label.values())) == 2
    assert all(m.header.frame_id == small_rig().camera(v).frame_id for v in views for m in out[v].messages)


def test_external_raw_boxes_are_tracked_and_mapped_into_the_dewarped_view(ros, tmp_path):
    """The cameras are the CameraInfos': the raw pair (pose in R and P) and the dewarped view's;
    a new dewarped CameraInfo moves the boxes without a parameter change."""
    rig = small_rig()
    save_rig(rig, tmp_path / "rig.yaml")  # the mounting; the cameras come from the infos
    detector = ros.start("detector_node", params_file=tmp_path / "rig.yaml",
                         params={"backend": "external", "tracker.min_hits": 1})
    person = Person("p", 5.0, -1.0, math.pi, 1.75, procedural_appearance(np.random.default_rng(0)))
    frame = renderer_for(rig).render(WorldState((person,)), 500.0, np.random.default_rng(0))
    views = ("fisheye", "rectilinear")
    pubs = {v: ros.node.create_publisher(PersonDetectionArray, f"{v}/external/detections", PUBLISHER) for v in views}
    info_pubs = {topic: ros.node.create_publisher(CameraInfo, topic, PUBLISHER) for topic in
                 ("fisheye/camera_info", "rectilinear/camera_info", "fisheye/dewarped/camera_info")}
    out = {v: ros.collect(PersonDetectionArray, f"{v}/detections") for v in views}
    camera = PerspectiveDewarper(rig.fisheye, 320, 240, hfov_deg=110.0).camera
    sec = 0

    def publish_until(done, dewarped_camera):
        nonlocal sec
        infos = {f"{cam}/camera_info": info for cam, info in raw_camera_infos(rig).items()}
        infos["fisheye/dewarped/camera_info"] = camera_info_from_model(dewarped_camera)
        for sec in range(sec + 1, sec + 200):
            for topic, info in infos.items():
                info.header = Header(frame_id=rig.fisheye.frame_id)
                info.header.stamp.sec = sec
                info_pubs[topic].publish(info)
            for v in views:
                header = Header(frame_id=rig.camera(v).frame_id)
                header.stamp.sec = sec
                pubs[v].publish(detection_array(header, ((7, p.box, 1.0) for p in frame.people[v])))
            if ros.wait_for(done, 0.1, process=detector):
                return True
        return False
    assert publish_until(lambda: all(len(c) and c.messages[-1].detections for c in out.values()), camera), \
        detector.output()
    (fish_id, (x, y, w, h), _), = detections_from_array(out["fisheye"].messages[-1])
    (rect_id, rect_box, _), = detections_from_array(out["rectilinear"].messages[-1])
    x, y, w, h = (float(v) for v in (x, y, w, h))
    assert fish_id == rect_id != 7  # ids are the tracker's, shared by the two views
    assert rect_box == frame.people["rectilinear"][0].box
    # The true head and foot points imaged by dewarp_node's pinhole lie inside the box.
    (hu, hv), (fu, fv) = (camera.project(rig.rotation.T @ (point - rig.translation))
                          for point in (frame.people["fisheye"][0].head, frame.people["fisheye"][0].foot))
    assert x - 1 <= min(hu, fu) and max(hu, fu) <= x + w + 1 and y - 2 <= hv and fv <= y + h + 2
    assert h <= 1.3 * (fv - hv) + 4  # tight around the person, as in the dewarped image
    assert out["fisheye"].messages[-1].header.stamp == out["rectilinear"].messages[-1].header.stamp
    # A dewarped view of half the size at the same opening angle: every box coordinate halves.
    half = PerspectiveDewarper(rig.fisheye, 160, 120, hfov_deg=110.0).camera

    def halved():
        boxes = [b for _, b, _ in detections_from_array(out["fisheye"].messages[-1])]
        return len(boxes) == 1 and abs(boxes[0][2] - w / 2) <= 1.5 and abs(boxes[0][0] - x / 2) <= 1.5
    assert publish_until(halved, half), detector.output()
    assert "fisheye/dewarped/camera_info: calibration 160x120" in detector.output()


@pytest.mark.parametrize("backend", ["hog", "appearance"])
def test_image_backends_find_people_in_video_frames_and_reject_a_wrong_size(ros, tmp_path, shared_data, backend):
    capture = cv2.VideoCapture(str(shared_data / "video" / "vtest.avi"))
    ok, frame = capture.read()
    capture.release()
    assert ok
    save_rig(rig_for_size(frame.shape[1], frame.shape[0]), tmp_path / "rig.yaml")
    detector = ros.start("detector_node", params_file=tmp_path / "rig.yaml",
                         params={"backend": backend, "views": ["rectilinear"], "hog.resize": 1.0,
                                 "tracker.min_hits": 1})
    feed = RectilinearFeed(ros, rig_for_size(frame.shape[1], frame.shape[0]))
    out = ros.collect(PersonDetectionArray, "rectilinear/detections")

    def publish_until(image, done):
        return feed.until(detector, image, done)

    assert publish_until(frame[:100, :100].copy(),
                         lambda: "differs from the rectilinear camera" in detector.output()), detector.output()
    assert len(out) == 0
    assert publish_until(frame, lambda: len(out) and out.messages[-1].detections), detector.output()
    msg = out.messages[-1]
    assert msg.header.frame_id == "rectilinear_optical" and msg.header.stamp.sec >= 1
    # vtest.avi's first frame shows three walking people: HOG finds some, and not dozens; the
    # appearance backend finds the three (checked by eye), a little slack either side.
    assert (1 <= len(msg.detections) <= 15) if backend == "hog" else (2 <= len(msg.detections) <= 5)
    assert all(d.track_id >= 1 and 0.5 <= d.score <= 1.0 for d in msg.detections)
    assert detector.returncode is None


def test_external_boxes_from_the_dewarped_view_pass_through_and_bad_boxes_are_refused(ros, tmp_path):
    rig = small_rig()
    save_rig(rig, tmp_path / "rig.yaml")
    detector = ros.start("detector_node", params_file=tmp_path / "rig.yaml",
                         params={"backend": "external", "views": ["fisheye"], "external.fisheye_image": "dewarped",
                                 "tracker.min_hits": 1})
    pub = ros.node.create_publisher(PersonDetectionArray, "fisheye/external/detections", PUBLISHER)
    info_pub = ros.node.create_publisher(CameraInfo, "fisheye/dewarped/camera_info", PUBLISHER)
    info = camera_info_from_model(PerspectiveDewarper(rig.fisheye, 320, 240, hfov_deg=110.0).camera)
    out = ros.collect(PersonDetectionArray, "fisheye/detections")
    good = (100, 40, 40, 120)
    bad = [(-1, (0, 0, 0, 50), 0.9), (-1, (400, 10, 30, 90), 0.9), (-1, (10, 10, 30, 90), math.nan)]
    for sec in range(1, 200):
        header = Header(frame_id=rig.fisheye.frame_id)
        header.stamp.sec = sec
        info.header = header
        info_pub.publish(info)
        pub.publish(detection_array(header, [(-1, good, 0.7), *bad]))
        if ros.wait_for(lambda: len(out) and out.messages[-1].detections, 0.1, process=detector):
            break
    (track_id, box, score), = detections_from_array(out.messages[-1])
    assert box == good and score == pytest.approx(0.7) and track_id >= 1  # untracked input gets a track id
    assert out.messages[-1].header.stamp.sec >= 1
    for reason in ("box (0, 0, 0, 50) is empty", "box (400, 10, 30, 90) is outside the 320x240 image",
                   "score nan is not in 0..1"):
        assert ros.wait_for(lambda: reason in detector.output(), 10), (reason, detector.output())
    assert "fisheye/external/detections rejected" in detector.output() and detector.returncode is None


def test_dewarped_external_boxes_need_the_dewarped_fisheye_view(ros, tmp_path):
    save_rig(small_rig(), tmp_path / "rig.yaml")
    detector = ros.start("detector_node", params_file=tmp_path / "rig.yaml",
                         params={"backend": "external", "fisheye.view": "raw", "external.fisheye_image": "dewarped"})
    assert detector.wait(30) != 0
    assert "external.fisheye_image = dewarped needs fisheye.view = dewarped" in detector.output()


def test_stereo_backend_detects_a_rendered_person_in_both_views_and_refuses_a_wrong_rectified_size(ros, tmp_path):
    rig = scaled_rig(dataclasses.replace(default_rig(), mounting=SECURITY), 0.5)
    save_rig(rig, tmp_path / "rig.yaml")
    detector = ros.start("detector_node", params_file=tmp_path / "rig.yaml",
                         params={"backend": "stereo", "stereo.scale": 1.0, "tracker.min_hits": 1})
    person = Person("p", 6.0, 0.5, math.pi, 1.75, procedural_appearance(np.random.default_rng(3)))
    frame = renderer_for(rig).render(WorldState((person,)), 500.0, np.random.default_rng(0))
    rect = StereoRectifier(rig)
    dewarp = PerspectiveDewarper(rig.fisheye, 640, 480, hfov_deg=120)
    left, right = rect.apply(frame.rectilinear, frame.fisheye)
    infos = {**{f"{c}/camera_info": m for c, m in raw_camera_infos(rig).items()},
             "fisheye/dewarped/camera_info": camera_info_from_model(dewarp.camera),
             "stereo/rectilinear/camera_info": camera_info_msg(rect.camera_info("left")),
             "stereo/fisheye/camera_info": camera_info_msg(rect.camera_info("right"))}
    # No fisheye/dewarped/image: the dewarped boxes come from the stereo candidates, the frame's
    # header and camera from fisheye/dewarped/camera_info.
    images = {"rectilinear/image_raw": (frame.rectilinear, "rgb8"),
              "stereo/rectilinear/image_rect": (left, "rgb8" if left.ndim == 3 else "mono8"),
              "stereo/fisheye/image_rect": (right, "rgb8" if right.ndim == 3 else "mono8")}
    pubs = {t: ros.node.create_publisher(CameraInfo if t.endswith("camera_info") else Image, t, PUBLISHER)
            for t in [*infos, *images]}
    out = {v: ros.collect(PersonDetectionArray, f"{v}/detections") for v in ("fisheye", "rectilinear")}

    def publish_until(done, bad_rectified=False):
        for sec in range(1, 40):
            header = Header()
            header.stamp.sec = sec
            for topic, info in infos.items():
                info.header = header
                pubs[topic].publish(info)
            for topic, (image, encoding) in images.items():
                if bad_rectified and topic == "stereo/fisheye/image_rect":
                    image = image[:100, :100].copy()
                pubs[topic].publish(array_to_image(image, encoding, header))
            if ros.wait_for(done, 1.0, process=detector):
                return True
        return False

    assert publish_until(lambda: "differs from its camera_info" in detector.output(), bad_rectified=True), \
        detector.output()
    assert publish_until(lambda: len(out["rectilinear"]) and out["rectilinear"].messages[-1].detections
                         and len(out["fisheye"])), detector.output()
    boxes = [b for _, b, _ in detections_from_array(out["rectilinear"].messages[-1])]
    assert iou_matrix(boxes, [frame.people["rectilinear"][0].box]).max() >= 0.5
    assert out["fisheye"].messages[-1].detections
    assert detector.returncode is None
