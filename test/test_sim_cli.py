"""bifocal_sim: scenario bags checked against the renderer and the camera model, replay,
the live camera_node on the scenario's rig, previews, bad input."""
import json
import shutil
import subprocess
from collections import defaultdict

import cv2
import numpy as np
from rclpy.qos import QoSProfile, ReliabilityPolicy
import pytest
from sensor_msgs.msg import CameraInfo

from bifocal_reid_msgs.msg import IdentityArray, PersonDetectionArray

from bifocal_reid_ros.bags.storage import deserialize, read_bag
from bifocal_reid_ros.rig.rig import CAMERAS, save_rig
from bifocal_reid_ros.sim.render import renderer_for, scaled_rig
from bifocal_reid_ros.sim.scenario import iter_frames, load_scenario, with_dataset
from ros_harness import NodeProcess

SCALE = 0.2
START_S = 1000.25
# Security mounting, two people in front of the rig in both views; 4 frames at 10 Hz.
SCENARIO = """
rig: {file: RIG, height_m: 4.0, pitch_deg: 30.0}
duration_s: 0.4
rate_hz: 10.0
lux: 400.0
seed: 7
people:
  - {id: near, texture: procedural, height_m: 1.70, waypoints: [[5.0, 1.5], [5.0, -1.5]], speed_mps: 1.4, mode: once}
  - {id: far, texture: procedural, height_m: 1.85, waypoints: [[9.0, -2.0], [9.0, 2.0]], speed_mps: 1.0, mode: once}
"""
TOPICS = [f"/{cam}/{name}" for cam in CAMERAS for name in ("image_raw", "camera_info", "groundtruth/detections")] \
    + ["/groundtruth/identities"]


def scenario_file(tmp_path, rig="default"):
    path = tmp_path / "scenario.yaml"
    path.write_text(SCENARIO.replace("RIG", rig))
    return path


def sim(*args, env=None):
    return subprocess.run([shutil.which("bifocal_sim"), *map(str, args)], capture_output=True, text=True,
                          timeout=120, env=env)


def bag_messages(bag):
    """topic -> [(bag timestamp, decoded message)] in time order."""
    out = defaultdict(list)
    for topic, msgtype, timestamp, raw in read_bag(bag):
        out[topic].append((timestamp, deserialize(raw, msgtype)))
    return out


def stamp_ns(msg):
    return msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec


def boxes(msg):
    return [(d.track_id, (d.roi.x_offset, d.roi.y_offset, d.roi.width, d.roi.height)) for d in msg.detections]


@pytest.fixture(scope="module")
def scenario_bag(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("sim_bag")
    path = scenario_file(tmp)
    result = sim("bag", path, "-o", tmp / "bag", "--scale", SCALE, "--start-time", START_S)
    assert result.returncode == 0, result.stderr
    return load_scenario(path), tmp / "bag", result


def test_bag_has_every_topic_once_per_frame(scenario_bag):
    scenario, bag, result = scenario_bag
    info = json.loads(subprocess.run([shutil.which("bifocal_bag"), "info", bag, "--format", "json"],
                                     capture_output=True, text=True, check=True).stdout)
    frames = len(scenario.times())
    assert frames == 4
    assert {t["name"]: t["count"] for t in info["topics"]} == {**{t: frames for t in TOPICS}, "/tf_static": 1}
    assert info["storage"] == "mcap"
    assert f"{frames} frames" in result.stdout


def test_bag_stamps_are_start_plus_scenario_time(scenario_bag):
    scenario, bag, _ = scenario_bag
    expected = [round(START_S * 1e9) + round(t * 1e9) for t in scenario.times()]
    messages = bag_messages(bag)
    for topic in TOPICS:
        assert [ts for ts, _ in messages[topic]] == expected, topic
        assert [stamp_ns(m) for _, m in messages[topic]] == expected, topic
    # The rig's tree once, at the start, with the scenario's mounting height.
    ((ts, tree),) = messages["/tf_static"]
    assert ts == expected[0]
    links = {(t.header.frame_id, t.child_frame_id): t.transform for t in tree.transforms}
    assert set(links) == {("base_link", "rectilinear_optical_frame"),
                          ("rectilinear_optical_frame", "fisheye_optical_frame")}
    mounting = links[("base_link", "rectilinear_optical_frame")].translation
    assert (mounting.x, mounting.y, mounting.z) == pytest.approx((0.0, 0.0, scenario.rig.mounting.height_m))


def test_bag_images_and_infos_are_the_scaled_rig_rendering(scenario_bag):
    scenario, bag, _ = scenario_bag
    rig = scaled_rig(scenario.rig, SCALE)
    messages = bag_messages(bag)
    rendered = [frame for _, frame in iter_frames(scenario, rig)]
    for cam in CAMERAS:
        camera = rig.camera(cam)
        for (_, image), frame in zip(messages[f"/{cam}/image_raw"], rendered, strict=True):
            assert (image.width, image.height, image.encoding) == (camera.width, camera.height, "rgb8")
            assert image.header.frame_id == camera.frame_id
            assert np.array_equal(image.data.reshape(image.height, image.width, 3), getattr(frame, cam))
        for _, info in messages[f"/{cam}/camera_info"]:
            assert (info.width, info.height) == (camera.width, camera.height)
            assert np.allclose(info.k, [camera.fx, 0, camera.cx, 0, camera.fy, camera.cy, 0, 0, 1])


def test_bag_ground_truth_equals_the_renderers_people(scenario_bag):
    scenario, bag, _ = scenario_bag
    rig = scaled_rig(scenario.rig, SCALE)
    messages = bag_messages(bag)
    for i, (_, frame) in enumerate(iter_frames(scenario, rig)):
        for cam in CAMERAS:
            _, detections = messages[f"/{cam}/groundtruth/detections"][i]
            truth = [(p.label, tuple(int(v) for v in p.box)) for p in frame.people[cam]]
            assert len(truth) == 2 and boxes(detections) == truth, (cam, i)
        _, identities = messages["/groundtruth/identities"][i]
        people = {p.label: p for p in frame.people["rectilinear"]}
        assert {m.track_id: m.person_id for m in identities.identities} == {k: p.id for k, p in people.items()}
        for m in identities.identities:
            assert m.height == pytest.approx(people[m.track_id].height_m)
            assert np.allclose([m.position.x, m.position.y, m.position.z], people[m.track_id].foot)


def test_mono8_sqlite3_bag_with_frame_limit(tmp_path):
    path = scenario_file(tmp_path)
    result = sim("bag", path, "-o", tmp_path / "bag", "--scale", SCALE, "--frames", 2, "--encoding", "mono8",
                 "--storage", "sqlite3")
    assert result.returncode == 0, result.stderr
    assert list((tmp_path / "bag").glob("*.db3"))
    scenario = load_scenario(path)
    images = bag_messages(tmp_path / "bag")["/fisheye/image_raw"]
    rendered = [frame.fisheye for _, frame in iter_frames(scenario, scaled_rig(scenario.rig, SCALE))][:2]
    assert len(images) == 2
    for (_, image), frame in zip(images, rendered):
        assert image.encoding == "mono8" and image.step == image.width
        assert np.array_equal(image.data.reshape(image.height, image.width), cv2.cvtColor(frame, cv2.COLOR_RGB2GRAY))


def test_dataset_dresses_the_procedural_people_as_with_dataset(tmp_path, shared_data):
    dataset = shared_data / "reid" / "pku_reid_62"
    path = scenario_file(tmp_path)
    result = sim("bag", path, "-o", tmp_path / "bag", "--scale", SCALE, "--frames", 1, "--dataset", dataset)
    assert result.returncode == 0, result.stderr
    scenario = with_dataset(load_scenario(path), dataset)
    _, frame = next(iter_frames(scenario, scaled_rig(scenario.rig, SCALE)))
    _, procedural = next(iter_frames(load_scenario(path), scaled_rig(scenario.rig, SCALE)))
    (_, image), = bag_messages(tmp_path / "bag")["/rectilinear/image_raw"]
    pixels = image.data.reshape(image.height, image.width, 3)
    assert np.array_equal(pixels, frame.rectilinear) and not np.array_equal(pixels, procedural.rectilinear)


def test_replayed_bag_reaches_a_subscriber(ros, scenario_bag):
    _, bag, _ = scenario_bag
    topic = "/rectilinear/groundtruth/detections"
    # Reliable and deep enough for the whole bag: a loaded machine must not drop what we compare.
    received = ros.collect(PersonDetectionArray, topic,
                           qos=QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
    player = NodeProcess([shutil.which("bifocal_bag"), "play", str(bag), "--topics", topic,
                          "--wait-for-subscribers"], ros.env, ros.tmp_path / "play.log")
    ros.processes.append(player)
    assert player.wait(timeout=30) == 0, player.output()
    assert ros.wait_for(lambda: len(received) == 4, 5), player.output()
    stored = [m for _, m in bag_messages(bag)[topic]]
    assert [(stamp_ns(m), boxes(m)) for m in received.messages] == [(stamp_ns(m), boxes(m)) for m in stored]


def test_live_runs_camera_node_with_the_scenarios_rig(ros, tmp_path):
    # A scaled rig file: camera_node stops at start-up unless its rig.* parameters match the
    # scenario's rig, so images arriving show that live passes the scenario's rig on.
    rig = scaled_rig(load_scenario(scenario_file(tmp_path)).rig, SCALE)
    save_rig(rig, tmp_path / "rig.yaml")
    path = scenario_file(tmp_path, "rig.yaml")
    infos = ros.collect(CameraInfo, "/robot/rectilinear/camera_info")
    identities = ros.collect(IdentityArray, "/robot/groundtruth/identities")
    live = NodeProcess([shutil.which("bifocal_sim"), "live", str(path), "--rate", "20",
                        "--ros-args", "-r", "__ns:=/robot"], ros.env, tmp_path / "live.log")
    ros.processes.append(live)
    assert ros.wait_for(lambda: len(infos) >= 3 and len(identities) >= 3, 30, process=live), live.output()
    camera = rig.rectilinear
    assert (infos.messages[0].width, infos.messages[0].height) == (camera.width, camera.height)
    assert all({i.person_id for i in m.identities} == {"near", "far"} for m in identities.messages)


def test_preview_draws_the_true_boxes_on_both_views(tmp_path):
    path = scenario_file(tmp_path)
    result = sim("preview", path, "--time", 0.2, "-o", tmp_path / "p.png", "--scale", SCALE)
    assert result.returncode == 0, result.stderr
    scenario = load_scenario(path)
    rig = scaled_rig(scenario.rig, SCALE)
    frame = renderer_for(rig).render(scenario.state_at(0.2), scenario.lux, np.random.default_rng(scenario.seed))
    preview = cv2.cvtColor(cv2.imread(str(tmp_path / "p.png")), cv2.COLOR_BGR2RGB)
    width = rig.fisheye.width
    assert preview.shape == (rig.fisheye.height, width + rig.rectilinear.width, 3)
    for offset, cam in ((0, "fisheye"), (width, "rectilinear")):
        view, raw = preview[:, offset:offset + rig.camera(cam).width], getattr(frame, cam)
        drawn = np.any(view != raw, axis=2)
        for p in frame.people[cam]:
            x, y, w, h = p.box
            assert drawn[y + h // 2, x] and drawn[y + h // 2, x + w - 1], (cam, p.id)  # box sides
        assert not drawn[-raw.shape[0] // 4:].any(), cam  # the bottom quarter holds no box here


@pytest.mark.parametrize("args, words", [
    (["bag", "{dir}/missing.yaml", "-o", "{dir}/out"], ["missing.yaml", "cannot read scenario"]),
    (["preview", "{dir}/bad.yaml", "--time", "0", "-o", "{dir}/p.png"], ["bad.yaml", "lux"]),
    (["bag", "{dir}/scenario.yaml", "-o", "{dir}"], ["cannot create bag"]),
    (["preview", "{dir}/scenario.yaml", "--time", "5", "-o", "{dir}/p.png"], ["after the scenario's end"]),
    (["bag", "{dir}/scenario.yaml", "-o", "{dir}/out", "--ros-args"], ["only with 'live'"]),
    (["bag", "{dir}/scenario.yaml", "-o", "{dir}/out", "--scale", "0"], ["--scale"]),
    (["bag", "{dir}/scenario.yaml", "-o", "{dir}/out", "--dataset", "{dir}/empty"], ["0 identities for 2 people"]),
])
def test_bad_input_is_one_error_line(tmp_path, args, words):
    scenario_file(tmp_path)
    (tmp_path / "empty").mkdir()
    (tmp_path / "bad.yaml").write_text(SCENARIO.replace("RIG", "default").replace("lux: 400.0", "lux: dark"))
    result = sim(*(a.format(dir=tmp_path) for a in args))
    assert result.returncode != 0
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), result.stderr
    assert all(w in lines[0] for w in words), lines[0]
    assert not (tmp_path / "out").exists()
