"""camera_node end to end: real processes over real DDS, video and image-folder sources."""
import re

import cv2
import numpy as np
import pytest
from sensor_msgs.msg import CameraInfo, Image

from bifocal_reid_ros.rig.rig import save_rig
from bifocal_reid_ros.ros_io.image import image_to_array
from rigs import rig_for_size

TOPICS = ["fisheye/image_raw", "rectilinear/image_raw", "fisheye/camera_info", "rectilinear/camera_info"]


@pytest.fixture
def video(shared_data):
    return str(shared_data / "video" / "vtest.avi")


@pytest.fixture
def video_rig(tmp_path):
    path = tmp_path / "rig.yaml"
    save_rig(rig_for_size(768, 576), path)
    return path


def image_folder(tmp_path, count, size=(40, 30), corrupt_index=None):
    folder = tmp_path / "frames"
    folder.mkdir()
    frames = []
    rng = np.random.default_rng(3)
    for i in range(count):
        rgb = rng.integers(0, 256, (size[1], size[0], 3), dtype=np.uint8)
        path = folder / f"frame_{i:03d}.png"
        if i == corrupt_index:
            path.write_bytes(b"not a png")
        else:
            cv2.imwrite(str(path), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
            frames.append(rgb)
    return folder, frames


def collect_all(ros):
    return {t: ros.collect(Image if "image" in t else CameraInfo, t) for t in TOPICS}


def test_video_pairs_share_stamps_and_match_the_rig(ros, video, video_rig):
    got = collect_all(ros)
    node = ros.start("camera_node", params_file=video_rig,
                     params={"fisheye.source": video, "rectilinear.source": video, "rate_hz": 15.0})
    assert ros.wait_for(lambda: all(len(got[t]) >= 6 for t in TOPICS), 20, process=node), node.output()
    fish = {(m.header.stamp.sec, m.header.stamp.nanosec) for m in got["fisheye/image_raw"].messages}
    rect = {(m.header.stamp.sec, m.header.stamp.nanosec) for m in got["rectilinear/image_raw"].messages}
    assert len(fish & rect) >= 4, "pairs must carry identical stamps"
    rig = rig_for_size(768, 576)
    for cam in ("fisheye", "rectilinear"):
        image = got[f"{cam}/image_raw"].messages[0]
        assert (image.width, image.height, image.encoding) == (768, 576, "rgb8")
        assert image.header.frame_id == rig.camera(cam).frame_id
        info = got[f"{cam}/camera_info"].messages[0]
        assert (info.width, info.height) == (768, 576)
        np.testing.assert_allclose(np.reshape(info.k, (3, 3)), rig.camera(cam).K)
    assert got["fisheye/camera_info"].messages[0].distortion_model == "mei"
    assert got["fisheye/camera_info"].messages[0].d[4] == pytest.approx(rig.fisheye.xi)
    assert got["rectilinear/camera_info"].messages[0].distortion_model == "plumb_bob"
    # Discovery may miss the first pairs: the frame must be one of the clip's first frames, exactly.
    capture = cv2.VideoCapture(video)
    clip = [cv2.cvtColor(capture.read()[1], cv2.COLOR_BGR2RGB) for _ in range(300)]
    received = image_to_array(got["fisheye/image_raw"].messages[0])
    assert any(np.array_equal(received, frame) for frame in clip)


def test_image_folder_frames_arrive_in_order_then_the_node_ends(ros, tmp_path):
    folder, frames = image_folder(tmp_path, 24)
    rig_path = tmp_path / "rig.yaml"
    save_rig(rig_for_size(40, 30), rig_path)
    got = collect_all(ros)
    # -p overrides win over the params file.
    node = ros.start("camera_node", params_file=rig_path, params={
        "fisheye.source": str(folder), "rectilinear.source": str(folder / "*.png"),
        "loop": False, "rate_hz": 4.0, "rig.rectilinear.frame_id": "front_optical"})
    assert ros.wait_for(lambda: node.returncode is not None, 20), node.output()
    assert node.returncode == 0, node.output()
    assert "end of stream" in node.output()
    received = [image_to_array(m) for m in got["fisheye/image_raw"].messages]
    # Discovery may miss the first frame; the rest arrive complete and in file order.
    assert len(received) >= 3
    offset = len(frames) - len(received)
    for i, image in enumerate(received):
        np.testing.assert_array_equal(image, frames[offset + i])
    assert got["rectilinear/image_raw"].messages[-1].header.frame_id == "front_optical"


def test_mono8_encoding_by_parameter(ros, tmp_path):
    folder, frames = image_folder(tmp_path, 2)
    rig_path = tmp_path / "rig.yaml"
    save_rig(rig_for_size(40, 30), rig_path)
    images = ros.collect(Image, "fisheye/image_raw")
    node = ros.start("camera_node", params_file=rig_path, params={
        "fisheye.source": str(folder), "rectilinear.source": str(folder), "encoding": "mono8"})
    assert ros.wait_for(lambda: len(images) >= 2, 15, process=node), node.output()
    msg = images.messages[-1]
    assert msg.encoding == "mono8" and image_to_array(msg).shape == (30, 40)


def test_unreadable_frame_is_retried_or_stops(ros, tmp_path):
    folder, _ = image_folder(tmp_path, 4, corrupt_index=1)
    rig_path = tmp_path / "rig.yaml"
    save_rig(rig_for_size(40, 30), rig_path)
    images = ros.collect(Image, "fisheye/image_raw")
    common = {"fisheye.source": str(folder), "rectilinear.source": str(folder), "rate_hz": 20.0}
    retry = ros.start("camera_node", params_file=rig_path, params=common)
    assert ros.wait_for(lambda: len(images) >= 8, 15, process=retry), retry.output()
    assert retry.returncode is None
    assert "frame_001.png" in retry.output() and "retry" in retry.output()
    retry.stop()
    stop = ros.start("camera_node", params_file=rig_path, params={**common, "on_read_error": "stop"})
    assert stop.wait(20) == 2
    assert "frame_001.png" in stop.output()


@pytest.mark.parametrize("params, expected", [
    ({"fisheye.source": "/nonexistent/clip.avi"}, "/nonexistent/clip.avi"),
    ({"fisheye.source": ""}, "fisheye.source"),
    ({"rate_hz": 0.0}, "rate_hz"),
    ({"encoding": "yuv422"}, "encoding"),
    ({"rig.fisheye.xi": -3.0}, "rig.fisheye.xi"),
])
def test_bad_start_up_input_exits_1_naming_it(ros, tmp_path, params, expected):
    folder, _ = image_folder(tmp_path, 2)
    rig_path = tmp_path / "rig.yaml"
    save_rig(rig_for_size(40, 30), rig_path)
    node = ros.start("camera_node", params_file=rig_path,
                     params={"fisheye.source": str(folder), "rectilinear.source": str(folder), **params})
    assert node.wait(20) == 1
    assert expected in node.output()


def test_size_different_from_calibration_is_refused(ros, tmp_path):
    folder, _ = image_folder(tmp_path, 2)
    node = ros.start("camera_node", params={"fisheye.source": str(folder), "rectilinear.source": str(folder)})
    assert node.wait(20) == 1
    assert "40x30" in node.output() and "1936x1216" in node.output()


@pytest.mark.parametrize("edit, key", [
    (lambda text: text.replace("        xi: 0.0\n", "", 1), "rig.rectilinear.xi"),
    (lambda text: text.replace("width: 40", "width: forty", 1), "rig.fisheye.width"),
])
def test_malformed_rig_file_names_the_key(ros, tmp_path, edit, key):
    folder, _ = image_folder(tmp_path, 2)
    rig_path = tmp_path / "rig.yaml"
    save_rig(rig_for_size(40, 30), rig_path)
    rig_path.write_text(edit(rig_path.read_text()))
    node = ros.start("camera_node", params_file=rig_path,
                     params={"fisheye.source": str(folder), "rectilinear.source": str(folder)})
    assert node.wait(20) == 1
    # The whole key as a word: its last part alone ("xi") would also match "exiting".
    assert re.search(rf"(?<![\w.]){re.escape(key)}(?![\w.])", node.output()), node.output()


def test_live_parameter_change_is_validated(ros, tmp_path):
    folder, _ = image_folder(tmp_path, 2)
    rig_path = tmp_path / "rig.yaml"
    save_rig(rig_for_size(40, 30), rig_path)
    infos = ros.collect(CameraInfo, "fisheye/camera_info")
    node = ros.start("camera_node", params_file=rig_path,
                     params={"fisheye.source": str(folder), "rectilinear.source": str(folder)})
    rejected = ros.set_parameters("camera_node", {"rate_hz": 500.0})
    assert not rejected.successful and "rate_hz" in rejected.reason
    rejected = ros.set_parameters("camera_node", {"rig.fisheye.fx": -1.0})
    assert not rejected.successful and "fx" in rejected.reason
    assert ros.set_parameters("camera_node", {"rig.fisheye.fx": 300.0}).successful
    assert ros.wait_for(lambda: infos.messages and infos.messages[-1].k[0] == 300.0, 10)
    assert node.returncode is None


def test_live_change_that_contradicts_the_frames_is_refused(ros, tmp_path):
    """A size the source does not deliver would make CameraInfo lie about the images: refused
    with the reason; the node keeps publishing consistent infos, and a same-size change goes out."""
    folder, _ = image_folder(tmp_path, 2)
    rig_path = tmp_path / "rig.yaml"
    save_rig(rig_for_size(40, 30), rig_path)
    infos = {cam: ros.collect(CameraInfo, f"{cam}/camera_info") for cam in ("fisheye", "rectilinear")}
    images = ros.collect(Image, "rectilinear/image_raw")
    node = ros.start("camera_node", params_file=rig_path,
                     params={"fisheye.source": str(folder), "rectilinear.source": str(folder)})
    refused = ros.set_parameters("camera_node", {"rig.rectilinear.width": 640})
    assert not refused.successful
    assert "rig.rectilinear.width x rig.rectilinear.height 640x30 contradicts the 40x30 frames" in refused.reason
    refused = ros.set_parameters("camera_node", {"rig.fisheye.width": 80, "rig.fisheye.height": 60})
    assert not refused.successful and "80x60" in refused.reason
    # A pose that puts the fisheye left of the rectilinear camera describes no stereo pair here.
    refused = ros.set_parameters("camera_node", {"rig.fisheye_in_rectilinear.translation": [-0.21, 0.0, 0.0]})
    assert not refused.successful and "right (+x)" in refused.reason
    count = len(images)
    assert ros.wait_for(lambda: len(images) >= count + 3, 10, process=node)
    assert {(m.width, m.height) for c in infos.values() for m in c.messages} == {(40, 30)}
    assert node.returncode is None
    # Intrinsics and the pose may change: same size, so published.
    assert ros.set_parameters("camera_node", {"rig.rectilinear.fx": 700.0, "rig.rectilinear.fy": 700.0,
                                              "rig.fisheye_in_rectilinear.translation": [0.3, 0.0, 0.0]}).successful
    assert ros.wait_for(lambda: infos["rectilinear"].messages[-1].k[0] == 700.0, 10)
    right_p = infos["fisheye"].messages[-1].p
    assert right_p[3] == pytest.approx(-right_p[0] * 0.3)  # the baseline travels in the fisheye's P
    assert infos["rectilinear"].messages[-1].p[3] == 0.0
