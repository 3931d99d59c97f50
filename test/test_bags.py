"""bifocal_bag record/play/info over real DDS between real processes; bag files via rosbags."""
import array
import json
import shutil
import signal
import subprocess
from pathlib import Path

import numpy as np
import pytest
import yaml
from ament_index_python.packages import get_package_share_directory
from bifocal_reid_msgs.msg import PersonDetection, PersonDetectionArray
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from rosbags.rosbag2 import Reader
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import CameraInfo, Image

from bifocal_reid_ros.bags.storage import deserialize, read_bag, typestore, write_bag
from bifocal_reid_ros.ros_io.image import image_to_array
from ros_harness import NodeProcess
from rigs import rig_for_size, write_rig
from test_camera_node import image_folder

RELIABLE = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST)
DETECTIONS = "bifocal_reid_msgs/msg/PersonDetectionArray"


def bag_cli(ros, *args, name="bifocal_bag"):
    """Start ``bifocal_bag ARGS`` in the test's domain; the harness ends it at teardown."""
    path = shutil.which("bifocal_bag", path=ros.env["PATH"])
    assert path, "bifocal_bag not on PATH (run through tools/with_env.sh)"
    process = NodeProcess([path, *map(str, args)], ros.env, ros.tmp_path / f"{name}-{len(ros.processes)}.log")
    ros.processes.append(process)
    return process


def run_cli(ros, *args):
    path = shutil.which("bifocal_bag", path=ros.env["PATH"])
    return subprocess.run([path, *map(str, args)], env=ros.env, capture_output=True, text=True, timeout=60)


def plain(msg):
    """Field values of an rclpy or a rosbags message as nested dicts/lists (rclpy's field names)."""
    if hasattr(msg, "get_fields_and_field_types"):
        return {name: plain(getattr(msg, name)) for name in msg.get_fields_and_field_types()}
    if isinstance(msg, (np.ndarray, array.array)):
        return np.asarray(msg).tolist()
    if isinstance(msg, (list, tuple)):
        return [plain(m) for m in msg]
    return msg


def same_fields(rclpy_msg, bag_msg, path="msg"):
    """Compare by rclpy's field names, recursing into rosbags' dataclasses."""
    if hasattr(rclpy_msg, "get_fields_and_field_types"):
        for name in rclpy_msg.get_fields_and_field_types():
            same_fields(getattr(rclpy_msg, name), getattr(bag_msg, name), f"{path}.{name}")
    elif isinstance(rclpy_msg, (list, tuple)) and rclpy_msg and hasattr(rclpy_msg[0], "get_fields_and_field_types"):
        assert len(rclpy_msg) == len(bag_msg), path
        for i, (a, b) in enumerate(zip(rclpy_msg, bag_msg)):
            same_fields(a, b, f"{path}[{i}]")
    else:
        assert plain(rclpy_msg) == plain(bag_msg), path


def detections(i):
    msg = PersonDetectionArray()
    msg.header.stamp.sec, msg.header.frame_id = i, "front_optical"
    msg.detections = [PersonDetection(track_id=i, score=0.25 * (i % 4))]
    msg.detections[0].roi.x_offset, msg.detections[0].roi.width = 3 * i, 7
    return msg


def rosbags_detections(i):
    store = typestore().types
    h = store["std_msgs/msg/Header"](stamp=store["builtin_interfaces/msg/Time"](sec=i, nanosec=0), frame_id="f")
    roi = store["sensor_msgs/msg/RegionOfInterest"](x_offset=i, y_offset=0, height=10, width=5, do_rectify=False)
    return store[DETECTIONS](header=h, detections=[store["bifocal_reid_msgs/msg/PersonDetection"](
        track_id=i, roi=roi, score=0.5)])


def gaps_ms(times):
    return np.diff(np.asarray(times, dtype=float)) * 1e3


def assert_timing(arrivals_s, stamps_ns, rate):
    expected = gaps_ms(np.asarray(stamps_ns) / 1e9) / rate
    got = gaps_ms(arrivals_s)
    assert len(got) == len(expected)
    assert np.all(np.abs(got - expected) <= 30 + 0.2 * expected), (got.round(1), expected.round(1))


def test_record_then_play_round_trip(ros, tmp_path):
    folder, frames = image_folder(tmp_path, 6)
    rig = write_rig(tmp_path / "rig.yaml", 40, 30)
    camera = ros.start("camera_node", params_file=rig, params={
        "fisheye.source": str(folder), "rectilinear.source": str(folder), "rate_hz": 10.0})
    publisher = ros.node.create_publisher(PersonDetectionArray, "/test/detections", RELIABLE)
    published = []

    def publish():
        published.append(detections(len(published)))
        publisher.publish(published[-1])
    timer = ros.node.create_timer(0.1, publish)
    out = tmp_path / "bag"
    topics = ["fisheye/image_raw", "/fisheye/camera_info", "rectilinear/image_raw", "/test/detections"]
    recorder = bag_cli(ros, "record", out, "--topics", *topics)
    assert ros.wait_for(lambda: recorder.output().count("recording /") == 4, 20, process=recorder), \
        recorder.output()
    ros.wait_for(lambda: False, 2.0)
    recorder.signal(signal.SIGINT)
    assert recorder.wait(10) == 0, recorder.output()
    ros.node.destroy_timer(timer)
    camera.stop()

    # The bag is standard rosbag2: rosbags' own reader opens it and the custom type's hash
    # is the one rosidl generated for bifocal_reid_msgs.
    meta = yaml.safe_load((out / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["storage_identifier"] == "mcap" and meta["relative_file_paths"] == ["bag.mcap"]
    rosidl = json.loads((Path(get_package_share_directory("bifocal_reid_msgs"))
                         / "msg" / "PersonDetectionArray.json").read_text())
    with Reader(out) as reader:
        assert reader.topics["/test/detections"].msgtype == DETECTIONS
        hashes = {c.topic: c.digest for c in reader.connections}
    assert hashes["/test/detections"] == rosidl["type_hashes"][0]["hash_string"]

    recorded = {}
    for topic, msgtype, stamp, raw in read_bag(out):
        recorded.setdefault(topic, []).append((stamp, deserialize(raw, msgtype)))
    assert sorted(recorded) == sorted("/" + t.lstrip("/") for t in topics)
    assert all(len(v) >= 10 for v in recorded.values()), {k: len(v) for k, v in recorded.items()}
    # Bag time is the receive time: just after the capture stamp, never before it.
    for stamp, msg in recorded["/fisheye/image_raw"]:
        capture = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
        assert 0 <= stamp - capture < 0.5e9
        pixels = msg.data.reshape(30, 40, 3)
        assert any(np.array_equal(pixels, f) for f in frames)
    np.testing.assert_allclose(np.reshape(recorded["/fisheye/camera_info"][0][1].k, (3, 3)),
                               rig_for_size(40, 30).fisheye.K)
    by_track = {m.detections[0].track_id: m for m in published}
    for _, msg in recorded["/test/detections"]:
        same_fields(by_track[msg.detections[0].track_id], msg)

    got = {"/fisheye/image_raw": ros.collect(Image, "/fisheye/image_raw", RELIABLE),
           "/fisheye/camera_info": ros.collect(CameraInfo, "/fisheye/camera_info", RELIABLE),
           "/rectilinear/image_raw": ros.collect(Image, "/rectilinear/image_raw", RELIABLE),
           "/test/detections": ros.collect(PersonDetectionArray, "/replayed/detections", RELIABLE)}
    player = bag_cli(ros, "play", out, "--wait-for-subscribers", "--remap", "/test/detections:=/replayed/detections")
    assert player.wait(30) == 0, player.output()
    for topic, collector in got.items():
        assert len(collector) == len(recorded[topic]), (topic, len(collector), player.output())
        for received, (_, stored) in zip(collector.messages, recorded[topic]):
            same_fields(received, stored)
    assert_timing(got["/fisheye/image_raw"].times, [s for s, _ in recorded["/fisheye/image_raw"]], 1.0)
    np.testing.assert_array_equal(image_to_array(got["/rectilinear/image_raw"].messages[-1]),
                                  recorded["/rectilinear/image_raw"][-1][1].data.reshape(30, 40, 3))


def test_sqlite3_recording_stops_at_max_messages(ros, tmp_path):
    publisher = ros.node.create_publisher(PersonDetectionArray, "/test/detections", RELIABLE)
    sent = iter(range(10**6))
    ros.node.create_timer(0.05, lambda: publisher.publish(detections(next(sent))))
    out = tmp_path / "db"
    recorder = bag_cli(ros, "record", out, "--topics", "/test/detections", "--storage", "sqlite3",
                       "--max-messages", 7)
    assert recorder.wait(30) == 0, recorder.output()
    assert sorted(p.name for p in out.iterdir()) == ["db.db3", "metadata.yaml"]
    with Reader(out) as reader:
        assert reader.message_count == 7
    tracks = [deserialize(raw, t).detections[0].track_id for _, t, _, raw in read_bag(out)]
    assert tracks == list(range(tracks[0], tracks[0] + 7))  # consecutive: nothing lost or reordered
    info = json.loads(run_cli(ros, "info", out, "--format", "json").stdout)
    assert info["storage"] == "sqlite3" and info["topics"][0]["count"] == 7


def test_duration_limit_and_sigterm_close_the_bag(ros, tmp_path):
    publisher = ros.node.create_publisher(PersonDetectionArray, "/test/detections", RELIABLE)
    ros.node.create_timer(0.05, lambda: publisher.publish(detections(0)))
    limited = bag_cli(ros, "record", tmp_path / "d", "--topics", "/test/detections", "--duration", 1.0)
    terminated = bag_cli(ros, "record", tmp_path / "t", "--all")
    assert limited.wait(30) == 0, limited.output()
    assert ros.wait_for(lambda: "recording /test/detections" in terminated.output(), 10), terminated.output()
    ros.wait_for(lambda: False, 0.3)
    terminated.signal(signal.SIGTERM)
    assert terminated.wait(10) == 0, terminated.output()
    info = json.loads(run_cli(ros, "info", tmp_path / "d", "--format", "json").stdout)
    assert 1.0 <= info["duration_s"] < 1.3 and 15 <= info["message_count"] <= 27
    with Reader(tmp_path / "t") as reader:
        assert reader.topics["/test/detections"].msgcount >= 1


def synthetic_bag(path, gaps_s, storage="mcap", start_s=1000.0):
    stamps = np.round((start_s + np.concatenate([[0.0], np.cumsum(gaps_s)])) * 1e9).astype(np.int64)
    write_bag(path, [("/syn/detections", DETECTIONS, int(s), rosbags_detections(i))
                     for i, s in enumerate(stamps)], storage=storage)
    return stamps


def test_rate_two_halves_the_gaps_and_clock_follows_the_bag(ros, tmp_path):
    gaps = [0.2, 0.4, 0.1, 0.3, 0.2, 0.5, 0.2]
    stamps = synthetic_bag(tmp_path / "syn", gaps)
    got = ros.collect(PersonDetectionArray, "/syn/detections", RELIABLE)
    clock = ros.collect(Clock, "/clock", RELIABLE)
    player = bag_cli(ros, "play", tmp_path / "syn", "--rate", 2, "--clock", 50, "--wait-for-subscribers")
    assert player.wait(30) == 0, player.output()
    assert [m.detections[0].track_id for m in got.messages] == list(range(len(stamps)))
    assert_timing(got.times, stamps, 2.0)
    clock_ns = np.array([m.clock.sec * 10**9 + m.clock.nanosec for m in clock.messages])
    assert clock_ns[0] == stamps[0] and np.all(np.diff(clock_ns) > 0) and clock_ns[-1] <= stamps[-1]
    # Bag time advances twice as fast as wall time.
    slope = np.polyfit(np.asarray(clock.times) - clock.times[0], (clock_ns - clock_ns[0]) / 1e9, 1)[0]
    assert slope == pytest.approx(2.0, rel=0.05)
    # When a message arrives, /clock (interpolated between ticks) shows its bag time; the
    # two topics arrive independently, so allow delivery jitter (x rate).
    at_arrival = np.interp(got.times, clock.times, clock_ns.astype(float))
    assert np.all(np.abs(at_arrival - stamps) <= 2 * 0.05 * 1e9), (at_arrival - stamps) / 1e6


@pytest.mark.parametrize("restamp,offset", [(True, 0), (False, 0), (True, 100)])
def test_loop_restamp_continues_the_header_stamps_pass_after_pass(ros, tmp_path, restamp, offset):
    gaps = [0.05] * 7  # header stamps 0..7 s (one per message), played 8 messages per pass
    synthetic_bag(tmp_path / "syn", gaps)
    got = ros.collect(PersonDetectionArray, "/syn/detections", RELIABLE)
    player = bag_cli(ros, "play", tmp_path / "syn", "--loop", *(["--restamp"] if restamp else []),
                     *(["--stamp-offset", offset] if offset else []), "--wait-for-subscribers")
    assert ros.wait_for(lambda: len(got) >= 20, 30), player.output()
    player.signal(signal.SIGINT)
    assert player.wait(10) == 0, player.output()
    tracks = [m.detections[0].track_id for m in got.messages]
    stamps = [m.header.stamp.sec for m in got.messages]
    assert tracks[:20] == [i % 8 for i in range(20)]
    # Restamped: each pass starts one step (1 s) after the last stamp of the one before, all
    # moved by the offset (a play continuing after an earlier one).
    assert stamps[:20] == ([offset + i for i in range(20)] if restamp else tracks[:20])


def test_cut_off_mcap_plays_what_is_readable(ros, tmp_path):
    store = typestore().types
    image = store["sensor_msgs/msg/Image"]
    count, size = 30, 300 * 1000
    write_bag(tmp_path / "full", [
        ("/img", "sensor_msgs/msg/Image", 10**9 + i * 20_000_000,
         image(header=rosbags_detections(i).header, height=1000, width=100, encoding="rgb8", is_bigendian=0,
               step=300, data=np.full(size, i, np.uint8)))
        for i in range(count)])
    cut = tmp_path / "cut"
    cut.mkdir()
    shutil.copy(tmp_path / "full" / "metadata.yaml", cut)
    data = (tmp_path / "full" / "full.mcap").read_bytes()
    (cut / "full.mcap").write_bytes(data[:int(len(data) * 0.6)])

    info = run_cli(ros, "info", cut, "--format", "json")
    assert info.returncode == 0 and "full.mcap" in info.stderr and "damaged" in info.stderr
    readable = json.loads(info.stdout)["message_count"]
    # Records are equal in size and in file order: 60 % of the file holds 60 % of them, less the cut one.
    assert int(count * 0.6) - 2 <= readable <= int(count * 0.6)

    got = ros.collect(Image, "/img", RELIABLE)
    player = bag_cli(ros, "play", cut, "--rate", 5, "--wait-for-subscribers")
    assert player.wait(30) == 0, player.output()
    assert "full.mcap" in player.output() and f"{readable} messages" in player.output()
    assert [int(image_to_array(m)[0, 0, 0]) for m in got.messages] == list(range(readable))

    (cut / "full.mcap").write_bytes(data[:200])
    for command in ("info", "play"):
        result = run_cli(ros, command, cut)
        assert result.returncode == 1 and result.stderr.startswith("error: ") and "full.mcap" in result.stderr
        assert "Traceback" not in result.stderr


def test_damaged_sqlite3_and_bad_input_are_one_line_errors(ros, tmp_path):
    synthetic_bag(tmp_path / "db", [0.1] * 4, storage="sqlite3")
    info = json.loads(run_cli(ros, "info", tmp_path / "db", "--format", "json").stdout)
    assert info["topics"] == [{"name": "/syn/detections", "type": DETECTIONS, "count": 5,
                               "type_hash": typestore().hash_rihs01(DETECTIONS)}]
    db = tmp_path / "db" / "db.db3"
    db.write_bytes(db.read_bytes()[:1500])
    cases = [(("info", tmp_path / "db"), "db.db3"),
             (("play", tmp_path / "db"), "db.db3"),
             (("info", tmp_path / "missing"), "missing"),
             (("record", tmp_path / "db", "--topics", "/x"), "db"),
             (("play", tmp_path / "nope", "--topics", "/x"), "nope")]
    for args, named in cases:
        result = run_cli(ros, *args)
        assert result.returncode == 1, (args, result.stderr)
        lines = result.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("error: ") and named in lines[0], (args, result.stderr)
    synthetic_bag(tmp_path / "ok", [0.1])
    result = run_cli(ros, "play", tmp_path / "ok", "--topics", "/absent")
    assert result.returncode == 1 and "/absent" in result.stderr and "/syn/detections" in result.stderr
