"""Bad input to every node over real DDS, table-driven: each kind of bad input is rejected
with a log line naming the problem (``<what> rejected: <reason>``), counted in the node's
/diagnostics status (WARN, value ``rejected <what>``), the node keeps running, and the same
good input afterwards gives the same output as before.

Cases a node does not reject yet are listed in GAPS: they are still sent (the node must
survive them and keep its output), and the test ends as xfail naming them.
"""
import math
from collections import Counter
from dataclasses import dataclass
from typing import Callable

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from sensor_msgs.msg import CameraInfo, Image
from std_msgs.msg import Header

from bifocal_reid_msgs.msg import IdentityArray, PersonDetectionArray, PersonHeightArray, ReIdResultArray
from bifocal_reid_msgs.srv import Enroll, Forget
from bifocal_reid_ros.ros_io.camera_info import camera_info_from_model
from bifocal_reid_ros.ros_io.detections import detection_array
from bifocal_reid_ros.ros_io.image import array_to_image, image_to_array
from bifocal_reid_ros.ros_io.qos import PUBLISHER
from bifocal_reid_ros.rig.rig import default_rig, save_rig
from bifocal_reid_ros.sim.render import renderer_for, scaled_rig
from bifocal_reid_ros.sim.textures import procedural_appearance
from bifocal_reid_ros.sim.world import Person, WorldState
from rigs import rig_for_size, write_rig
from stereo_msgs.msg import DisparityImage

import test_dewarp_node as dewarp_t
import test_disparity_node as disparity_t
import test_fusion_node as fusion_t
import test_height_node as height_t
import test_reid_node as reid_t
from test_camera_node import image_folder
from test_height_node import truth_scene  # noqa: F401  (module fixture)

W, H = 320, 240


@dataclass
class Case:
    name: str
    send: Callable[[int], None]  # publishes (or calls) the bad input; gets a fresh stamp second
    log: str                     # text of the reason the node must log
    key: str                     # diagnostics value "rejected <key>"


class Stamps:
    """Increasing stamp seconds shared by good and bad input (cases that need an old stamp
    use their own)."""

    def __init__(self, start=1):
        self.sec = start - 1

    def __call__(self):
        self.sec += 1
        return self.sec


def header(sec, frame_id="rectilinear_optical"):
    h = Header(frame_id=frame_id)
    h.stamp.sec = sec
    return h


def raw_image(width, height, encoding="rgb8", step=None, data_len=None, sec=0, frame_id="rectilinear_optical"):
    """An Image with arbitrary (possibly inconsistent) fields."""
    step = width * 3 if step is None else step
    size = step * height if data_len is None else data_len
    msg = Image(header=header(sec, frame_id), width=width, height=height, encoding=encoding, step=step)
    msg.data = bytes(size)
    return msg


def rejection_lines(output: str, key: str, text: str):
    return [line for line in output.splitlines() if f"{key} rejected:" in line and text in line]


def run_cases(ros, node, fqn, cases, gaps=()):
    """Send every case until its log line appears; check the diagnostics; return the gaps seen."""
    diagnostics = ros.collect(DiagnosticArray, "/diagnostics")
    missing = []
    for case in cases:
        timeout = 4.0 if case.name in gaps else 15.0

        def logged():
            return rejection_lines(node.output(), case.key, case.log)
        for _ in range(int(timeout / 0.2)):
            case.send()
            if ros.wait_for(logged, 0.2, process=node):
                break
        assert node.returncode is None, f"{fqn} died on {case.name}:\n{node.output()}"
        if not logged():
            assert case.name in gaps, f"{case.name}: no '{case.key} rejected: ...{case.log}' line:\n{node.output()}"
            missing.append(case.name)
    expected = Counter(c.key for c in cases if c.name not in missing)

    def warned():
        for msg in reversed(diagnostics.messages):
            for status in msg.status:
                if status.hardware_id == fqn and status.level == DiagnosticStatus.WARN \
                        and status.name.endswith("rejected input"):
                    counts = {v.key: int(v.value) for v in status.values}
                    if all(counts.get(f"rejected {k}", 0) >= n for k, n in expected.items()):
                        return True
        return False
    assert ros.wait_for(warned, 5, process=node), (expected, [s for m in diagnostics.messages for s in m.status
                                                              if s.hardware_id == fqn][-1:])
    return missing


def finish(missing, gaps):
    assert set(missing) <= set(gaps)
    if missing:
        pytest.xfail(f"not rejected yet (node change needed): {', '.join(missing)}")


# -- camera_node ----------------------------------------------------------------------------

def test_camera_node_unreadable_frames(ros, tmp_path):
    folder, _ = image_folder(tmp_path, 4, corrupt_index=2)
    rig_path = tmp_path / "rig.yaml"
    save_rig(rig_for_size(40, 30), rig_path)
    images = ros.collect(Image, "rectilinear/image_raw")
    node = ros.start("camera_node", params_file=rig_path, params={
        "fisheye.source": str(folder), "rectilinear.source": str(folder), "rate_hz": 20.0})
    cases = [Case("unreadable frame", lambda: None, "frame_002.png", "frame pair")]
    assert not run_cases(ros, node, "/camera_node", cases)
    n = len(images)
    assert ros.wait_for(lambda: len(images) >= n + 5, 10, process=node), node.output()
    assert node.returncode is None


# -- dewarp_node ----------------------------------------------------------------------------

def test_dewarp_node(ros, tmp_path):
    node = ros.start("dewarp_node", params_file=write_rig(tmp_path / "rig.yaml", W, H), params=dewarp_t.DEWARP)
    rig = rig_for_size(W, H)
    player = dewarp_t.RawPublisher(ros, rig)
    dewarped = ros.collect(Image, "fisheye/dewarped/image")
    good, stamps = dewarp_t.scene(), Stamps()
    assert ros.send_until(node, lambda: player.publish(stamps(), good), lambda: len(dewarped)), node.output()
    before = image_to_array(dewarped.messages[-1]).copy()
    fish_pub = player.pubs["fisheye"][0]

    def fisheye(msg):
        def send():
            sec = stamps()
            msg.header = header(sec, rig.fisheye.frame_id)
            fish_pub.publish(msg)
        return send
    wrong_info = camera_info_from_model(rig.fisheye)
    wrong_info.distortion_model = "fisheye"  # no model this project or ROS defines
    cases = [
        Case("wrong size", fisheye(raw_image(W // 2, H // 2)), "160x120 differs from fisheye/camera_info 320x240",
             "fisheye/image_raw"),
        Case("empty image", fisheye(raw_image(0, 0)), "size 0x0 differs", "fisheye/image_raw"),
        Case("wrong encoding", fisheye(raw_image(W, H, "nv21", step=W * 2)), "'nv21' is not supported",
             "fisheye/image_raw"),
        Case("step too small", fisheye(raw_image(W, H, step=W * 3 - 1)), "Image.step 959 is smaller",
             "fisheye/image_raw"),
        Case("data too short", fisheye(raw_image(W, H, data_len=100)), "Image.data has 100 bytes",
             "fisheye/image_raw"),
        Case("camera_info of no supported model", lambda: player.publish(stamps(), good, {"fisheye": wrong_info}),
             "'fisheye' is not supported", "fisheye/camera_info"),
        Case("out-of-order stamp", lambda: player.publish(1, good), "not after", "fisheye/image_raw"),
    ]
    gaps = ()
    missing = run_cases(ros, node, "/dewarp_node", cases, gaps)
    n = len(dewarped)
    sec = stamps.sec
    assert ros.send_until(node, lambda: player.publish(stamps(), good),
                          lambda: any(m.header.stamp.sec > sec for m in dewarped.messages[n:])), node.output()
    np.testing.assert_array_equal(image_to_array(dewarped.messages[-1]), before)
    finish(missing, gaps)


# -- disparity_node -------------------------------------------------------------------------

def test_disparity_node(ros):
    node = ros.start("disparity_node", params=disparity_t.SMALL, remaps=disparity_t.REMAPS)
    disparities = ros.collect(DisparityImage, "stereo/disparity")
    player = disparity_t.PairPublisher(ros)
    good = disparity_t.pair()
    assert ros.send_until(node, lambda: player.publish(good), lambda: len(disparities)), node.output()
    before = image_to_array(disparities.messages[-1].image).copy()
    left_pub, right_pub = player.pubs["rectilinear"][0], player.pubs["fisheye"][0]

    def with_infos(change):
        def send():
            player.infos = disparity_t.rectified_infos()
            change(player.infos)
            player.publish(good)
            player.infos = disparity_t.rectified_infos()
        return send

    def left_image(msg):
        def send():
            player.sec += 1
            h = header(player.sec, disparity_t.FRAME)
            for cam, (_, info_pub) in player.pubs.items():
                info = player.infos[cam]
                info.header = h
                info_pub.publish(info)
            msg.header = h
            left_pub.publish(msg)
            right_pub.publish(array_to_image(good["fisheye"], "mono8", h))
        return send

    def nan_p(infos):
        infos["fisheye"].p[0] = math.nan

    def half_width(infos):
        infos["fisheye"].width = W // 2

    def old_stamp():
        sec = player.sec
        player.sec = 0
        player.publish(good)
        player.sec = sec
    cases = [
        Case("wrong encoding", left_image(raw_image(W, H, "mono16", step=W * 2)), "'mono16' cannot be converted",
             "stereo pair"),
        Case("step too small", left_image(raw_image(W, H, "mono8", step=W - 1)), "Image.step 319 is smaller",
             "stereo pair"),
        Case("empty image", left_image(raw_image(0, 0, "mono8")), "0x0", "stereo pair"),
        Case("NaN in camera_info P", with_infos(nan_p), "right camera_info P [nan", "stereo pair"),
        Case("camera_info size differs", with_infos(half_width), "right camera_info size 160x240 differs",
             "stereo pair"),
        Case("out-of-order stamp", old_stamp, "not after", "stereo pair"),
    ]
    gaps = ()
    missing = run_cases(ros, node, "/disparity_node", cases, gaps)
    n = len(disparities)
    assert ros.send_until(node, lambda: player.publish(good), lambda: len(disparities) > n), node.output()
    np.testing.assert_array_equal(image_to_array(disparities.messages[-1].image), before)
    finish(missing, gaps)


# -- detector_node --------------------------------------------------------------------------

def rendered_person(distance=3.0, texture_seed=2):
    """A W x H cut of a quarter-scale rendered frame with one person HOG finds, and its true box."""
    rig = scaled_rig(default_rig(), 0.25)
    person = Person("a", distance, 0.0, 0.0, 1.75, procedural_appearance(np.random.default_rng(texture_seed)))
    frame = renderer_for(rig).render(WorldState((person,)), 500.0, np.random.default_rng(0))
    x0, y0 = (rig.rectilinear.width - W) // 2, (rig.rectilinear.height - H) // 2
    x, y, w, h = frame.people["rectilinear"][0].box
    return np.ascontiguousarray(frame.rectilinear[y0:y0 + H, x0:x0 + W]), (x - x0, y - y0, w, h)


def test_detector_node(ros, tmp_path):
    node = ros.start("detector_node", params_file=write_rig(tmp_path / "rig.yaml", W, H),
                     params={"backend": "hog", "views": ["rectilinear"], "hog.resize": 1.0, "tracker.min_hits": 1})
    detections = ros.collect(PersonDetectionArray, "rectilinear/detections")
    pub = ros.node.create_publisher(Image, "rectilinear/image_raw", PUBLISHER)
    info_pub = ros.node.create_publisher(CameraInfo, "rectilinear/camera_info", PUBLISHER)
    stamps = Stamps()
    good, (px, py, pw, ph) = rendered_person()

    def send_good():
        h = header(stamps())
        info_pub.publish(camera_info_from_model(rig_for_size(W, H).rectilinear, h))
        pub.publish(array_to_image(good, "rgb8", h))
    assert ros.send_until(node, send_good, lambda: len(detections) and detections.messages[-1].detections), \
        node.output()
    before = [(d.roi.x_offset, d.roi.y_offset, d.roi.width, d.roi.height) for d in detections.messages[-1].detections]
    # A box around the rendered person (HOG's window is wider than the person), so the
    # comparison below is of boxes found, not of two empty lists.
    assert any(x <= px + pw / 2 <= x + w and y <= py + ph / 2 <= y + h for x, y, w, h in before), (before, px, py)

    def image(msg, sec=None):
        def send():
            msg.header = header(stamps() if sec is None else sec)
            pub.publish(msg)
        return send
    cases = [
        Case("wrong size", image(raw_image(W // 2, H)), "size 160x240 differs", "rectilinear image"),
        Case("empty image", image(raw_image(0, 0)), "size 0x0 differs", "rectilinear image"),
        Case("wrong encoding", image(raw_image(W, H, "nv21", step=W * 2)), "'nv21' is not supported",
             "rectilinear image"),
        Case("step too small", image(raw_image(W, H, step=W * 3 - 4)), "Image.step 956 is smaller",
             "rectilinear image"),
        Case("data too short", image(raw_image(W, H, data_len=10)), "Image.data has 10 bytes", "rectilinear image"),
        Case("out-of-order stamp", image(array_to_image(good, "rgb8"), sec=1), "not after", "rectilinear image"),
    ]
    gaps = ()
    missing = run_cases(ros, node, "/detector_node", cases, gaps)
    n = len(detections)
    assert ros.send_until(node, send_good, lambda: len(detections) > n and detections.messages[-1].detections), \
        node.output()
    after = [(d.roi.x_offset, d.roi.y_offset, d.roi.width, d.roi.height) for d in detections.messages[-1].detections]
    # The same frame after the bad inputs: the same boxes, not just as many (HOG is deterministic).
    assert before and after == before, (before, after)
    finish(missing, gaps)


# -- reid_node ------------------------------------------------------------------------------

def test_reid_node_frames_and_services(ros, tmp_path):
    node, gallery, camera = reid_t.start(ros, tmp_path / "gallery.sqlite")
    assert gallery.enroll_images("alice", reid_t.enrolment_crops("alice", (1, 2))).success
    results = ros.collect(ReIdResultArray, "rectilinear/reid")
    box = (20, 30, 50, 160)
    image = reid_t.scene([("alice", box)], seed=3)
    good = [(3, box, 0.9)]
    assert camera.publish_until(node, image, good, lambda: any(m.results for m in results.messages)), node.output()
    before = [(m.person_id, m.distance) for m in results.messages[-1].results[0].ranking]

    def frame(image_msg, detections, sec=None):
        def send():
            with camera._lock:
                if sec is None:
                    camera.sec += 1
                h = header(camera.sec if sec is None else sec)
                image_msg.header = h
                camera.image_pub.publish(image_msg)
                camera.detections_pub.publish(detection_array(h, detections))
        return send

    def duplicate():
        with camera._lock:
            camera.sec += 1
            h = header(camera.sec)
            msg = array_to_image(image, "rgb8", h)
            camera.image_pub.publish(msg)
            camera.image_pub.publish(msg)
            camera.detections_pub.publish(detection_array(h, good))

    def call(srv, **fields):
        def send():
            gallery.call(srv, **fields)
        return send
    good_msg = array_to_image(image, "rgb8")
    many = [array_to_image(c, "rgb8") for c in reid_t.enrolment_crops("alice", range(9))]
    cases = [
        Case("wrong encoding", frame(raw_image(W, H, "nv21", step=W * 2), good), "'nv21' is not supported",
             "/rectilinear/image_raw"),
        Case("step too small", frame(raw_image(W, H, step=10), good), "Image.step 10 is smaller",
             "/rectilinear/image_raw"),
        Case("empty image", frame(raw_image(0, 0), good), "Image is empty", "/rectilinear/image_raw"),
        Case("detection outside the image", frame(good_msg, [(8, (400, 10, 40, 100), 0.9)]),
             "is outside the 320x240 image", "detection"),
        Case("empty detection box", frame(good_msg, [(7, (100, 50, 0, 80), 0.9)]), "is empty", "detection"),
        Case("out-of-order stamp", frame(good_msg, good, sec=1), "is not after the last paired frame",
             "/rectilinear/image_raw"),
        Case("duplicate stamp", duplicate, "duplicate stamp", "/rectilinear/image_raw"),
        Case("empty person id", call(Enroll, person_id=" ", images=many[:1]), "person_id must not be empty",
             "gallery/enroll"),
        Case("unknown track id", call(Enroll, person_id="carol", track_id=99, num_samples=2, timeout_s=1.0),
             "unknown track id 99", "gallery/enroll"),
        Case("huge image list", call(Enroll, person_id="carol", images=many), "9 images exceed max_enroll_images 8",
             "gallery/enroll"),
        Case("image too small", call(Enroll, person_id="carol", images=[array_to_image(
            np.zeros((10, 10, 3), np.uint8), "rgb8")]), "nothing stored", "gallery/enroll"),
        Case("forget unknown id", call(Forget, person_id="nobody"), "unknown person id 'nobody'", "gallery/forget"),
    ]
    assert not run_cases(ros, node, "/reid_node", cases)
    assert gallery.listing() == {"alice": 2}  # refused requests stored nothing
    n = len(results)
    sec = camera.sec
    assert camera.publish_until(node, image, good, lambda: any(m.header.stamp.sec > sec and m.results
                                                               for m in results.messages[n:])), node.output()
    after = [(m.person_id, m.distance) for m in results.messages[-1].results[0].ranking]
    assert [p for p, _ in after] == [p for p, _ in before]
    np.testing.assert_allclose([d for _, d in after], [d for _, d in before], rtol=1e-5)


# -- height_node ----------------------------------------------------------------------------

def test_height_node(ros, tmp_path, truth_scene):  # noqa: F811
    node = ros.start("height_node", params_file=write_rig(tmp_path / "rig.yaml", W, H),
                     params={"sigma_m_px": height_t.SIGMA_M, "filter_max_age_s": 1000.0})
    heights = ros.collect(PersonHeightArray, "persons/heights")
    play = height_t.Player(ros, truth_scene)
    stamps = Stamps()
    rig, info, ideal, mask, truth = truth_scene
    assert ros.send_until(node, lambda: play.publish(stamps()), lambda: any(m.heights for m in heights.messages)), \
        node.output()

    def send(**kwargs):
        return lambda: play.publish(stamps(), **kwargs)

    def disparity_msg(change):
        def send_it():
            sec = stamps()
            h = header(sec, rig.rectilinear.frame_id)
            play.camera_info.publish(height_t.camera_info_msg(info, h))
            msg = DisparityImage(header=h, f=float(info["p"][0]), t=rig.baseline_m, min_disparity=0.0,
                                 max_disparity=128.0, delta_d=1.0 / 16)
            msg.image = array_to_image(ideal, "32FC1", h)
            change(msg)
            play.disparity.publish(msg)
            play.detections.publish(detection_array(h, [(height_t.TRACK, truth.box, 0.9)]))
        return send_it

    def mono8(msg):
        msg.image = array_to_image(np.zeros((H, W), np.uint8), "mono8", msg.header)

    def wrong_f(msg):
        msg.f = msg.f * 2

    def small(msg):
        msg.image = array_to_image(np.zeros((H // 2, W // 2), np.float32), "32FC1", msg.header)
    cases = [
        Case("NaN disparity", send(disparity=np.full_like(ideal, np.nan)), "valid disparity pixels", "track 4"),
        Case("inf disparity", send(disparity=np.where(mask, np.inf, ideal)), "valid disparity pixels", "track 4"),
        Case("detection outside the image", send(boxes=[(height_t.TRACK, (300, 10, 40, 100), 0.9)]),
             "leaves the 320x240 image", "track 4"),
        Case("detection without track id", send(boxes=[(-1, truth.box, 0.9)]), "no track id", "detection"),
        Case("disparity not 32FC1", disparity_msg(mono8), "is not 32FC1", "stereo/disparity"),
        Case("disparity f contradicts camera_info", disparity_msg(wrong_f), "differs from the camera_info P fx",
             "stereo/disparity"),
        Case("disparity size contradicts camera_info", disparity_msg(small), "size 160x120 differs",
             "stereo/disparity"),
        Case("out-of-order stamp", lambda: play.publish(1), "is not after the last paired frame", "disparity"),
    ]
    assert not run_cases(ros, node, "/height_node", cases)
    n = len(heights)
    assert ros.send_until(node, lambda: play.publish(stamps()),
                          lambda: any(m.heights for m in heights.messages[n:])), node.output()
    p = next(m for m in heights.messages[n:] if m.heights).heights[0]
    assert p.track_id == height_t.TRACK and abs(p.height - truth.height_m) < 3 * p.sigma * math.sqrt(p.num_measurements)


# -- fusion_node ----------------------------------------------------------------------------

def test_fusion_node(ros, tmp_path):
    node, pubs = fusion_t.start_fusion(ros, tmp_path)
    identities = ros.collect(IdentityArray, "persons/identities")
    stamps = Stamps()
    fish_box, rect_box = (50, 20, 20, 40), (100, 50, 30, 100)  # long path: rectilinear alone picks bob

    def send_good():
        sec = stamps()
        pubs["fisheye/reid"].publish(fusion_t.reid_array("fisheye", sec, fusion_t.FISHEYE, fish_box))
        pubs["rectilinear/reid"].publish(fusion_t.reid_array("rectilinear", sec, fusion_t.RECTILINEAR, rect_box))

    def long_ids(start=0):
        return [i for m in identities.messages[start:] for i in m.identities if i.path == "long"]
    assert ros.send_until(node, send_good, long_ids), node.output()
    before = long_ids()[-1]

    def fisheye(make):
        return lambda: pubs["fisheye/reid"].publish(make(stamps()))

    def old_heights():
        pubs["persons/heights"].publish(fusion_t.heights_array(stamps(), 1.8, 0.05))
        pubs["persons/heights"].publish(fusion_t.heights_array(1, 1.8, 0.05))
    cases = [
        Case("result without track id",
             fisheye(lambda s: fusion_t.reid_array("fisheye", s, fusion_t.FISHEYE, fish_box, track=-1)),
             "result without track id", "fisheye/reid"),
        Case("NaN distance", fisheye(lambda s: fusion_t.reid_array("fisheye", s, [("alice", math.nan)], fish_box)),
             "must be finite", "track 3"),
        Case("wrong view name", lambda: pubs["rectilinear/reid"].publish(
            fusion_t.reid_array("fisheye", stamps(), fusion_t.RECTILINEAR, rect_box)), "expected 'rectilinear'",
             "rectilinear/reid"),
        Case("out-of-order stamp", lambda: pubs["fisheye/reid"].publish(
            fusion_t.reid_array("fisheye", 1, fusion_t.FISHEYE, fish_box)), "is older than the last", "fisheye/reid"),
        Case("out-of-order heights", old_heights, "is older than the last", "persons/heights"),
    ]
    assert not run_cases(ros, node, "/fusion_node", cases)
    n = len(identities)
    assert ros.send_until(node, send_good, lambda: long_ids(n)), node.output()
    after = long_ids(n)[-1]
    assert (after.person_id, after.path) == (before.person_id, before.path) == ("bob", "long")
