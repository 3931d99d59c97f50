"""GenICam capture through Aravis against simulated cameras: a real GigE Vision camera
(``arv-fake-gv-camera-0.8`` on 127.0.0.1, its own process) and Aravis's in-process fake
camera (``Fake_1``) as the second: two GigE fakes cannot share 127.0.0.1 (both bind UDP
port 3956 there, and the control packets of one reach the other).

The clock-offset estimator and the pair matcher are tested without Aravis.
"""
import os
import shutil
import signal
import subprocess
import time

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from sensor_msgs.msg import CameraInfo, Image

from bifocal_reid_ros.capture.aravis import AravisCamera, AravisError, CameraSettings, aravis_available, list_devices
from bifocal_reid_ros.capture.pairing import ClockOffset, PairMatcher
from bifocal_reid_ros.ros_io.image import decoded, image_to_array
from rigs import write_rig

FAKE_GV = "arv-fake-gv-camera-0.8"
SERIAL = "BRT1"
GV_ID = f"Aravis-Fake-{SERIAL}"

needs_aravis = pytest.mark.skipif(
    bool(aravis_available()) or shutil.which(FAKE_GV) is None,
    reason=f"Aravis is not installed ({aravis_available() or FAKE_GV + ' missing'}); make setup installs it")


# --- without Aravis --------------------------------------------------------------------------
def test_clock_offset_follows_drift_ignores_late_frames_and_resets_on_a_jump():
    rng = np.random.default_rng(1)
    offset = ClockOffset(window=50)
    true_offset, drift = 5_000_000_000, 20e-6  # device clock 20 ppm slow
    errors = []
    for i in range(2000):
        device = i * 100_000_000  # 10 Hz
        transfer = 1_000_000 + int(rng.exponential(3e6)) + (200_000_000 if i % 97 == 0 else 0)
        host = device + true_offset + int(device * drift) + transfer
        stamp = offset.update(device, host)
        errors.append(stamp - (device + true_offset + int(device * drift)))
    errors = np.array(errors[100:])
    # The estimate keeps the minimum transfer delay (1 ms) plus little more, never the late frames.
    assert 1_000_000 <= np.median(errors) < 1_500_000 and errors.max() < 3_000_000
    assert offset.resets == 0
    stamp = offset.update(0, 10_000_000_000)  # camera restarted: its clock starts again
    assert offset.resets == 1 and stamp == 10_000_000_000


def test_a_latched_device_clock_removes_the_transfer_delay_until_the_clock_jumps():
    offset = ClockOffset(window=20)
    true_offset = 7_000_000_000
    for i in range(50):
        offset.update(i * 100_000_000, i * 100_000_000 + true_offset + 4_000_000)  # 4 ms transfer
    assert offset.offset_ns == true_offset + 4_000_000
    # Latched at device time 5.0 s between host times 200 us apart.
    offset.latch(5_000_000_000, 5_000_000_000 + true_offset - 100_000, 5_000_000_000 + true_offset + 100_000)
    assert offset.update(5_100_000_000, 5_100_000_000 + true_offset + 4_000_000) == 5_100_000_000 + true_offset
    offset.update(0, 3_000_000_000)  # the camera restarted: the latch no longer holds
    assert offset.latched_ns is None and offset.offset_ns == 3_000_000_000


def test_pair_matcher_pairs_within_the_slop_and_counts_what_it_drops():
    matcher = PairMatcher(("a", "b"), slop_ns=2)
    assert matcher.add("a", 100, "a100") is None
    assert matcher.add("b", 101, "b101") == (100, {"b": "b101", "a": "a100"})
    assert matcher.add("a", 200, "a200") is None     # its partner never comes
    assert matcher.add("a", 300, "a300") is None
    assert matcher.add("b", 299, "b299") == (299, {"b": "b299", "a": "a300"})
    assert matcher.dropped == {"a": 1, "b": 0} and matcher.pairs == 2


# --- Aravis ----------------------------------------------------------------------------------
class FakeGigECamera:
    """arv-fake-gv-camera-0.8 in its own process group, killed at the end."""

    def __init__(self):
        self.process = None

    def start(self):
        self.process = subprocess.Popen([FAKE_GV, "-i", "127.0.0.1", "-s", SERIAL], stdout=subprocess.DEVNULL,
                                        stderr=subprocess.DEVNULL, start_new_session=True)
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:
            if any(d.id == GV_ID for d in list_devices()):
                return
            time.sleep(0.2)
        raise RuntimeError(f"{FAKE_GV} did not appear")

    def kill(self):
        if self.process is not None and self.process.poll() is None:
            os.killpg(self.process.pid, signal.SIGKILL)
            self.process.wait(5)


# Tests name fake_gv before ros, so that their nodes stop while the camera still answers (a node
# whose camera has gone ends promptly too: test_sigint_ends_the_node_promptly_after_its_camera_is_gone).
@pytest.fixture
def fake_gv():
    camera = FakeGigECamera()
    camera.start()
    try:
        yield camera
    finally:
        camera.kill()


@needs_aravis
def test_discovery_lists_both_fakes(fake_gv):
    devices = {d.id: d for d in list_devices(fake=True)}
    assert devices[GV_ID].protocol == "GigEVision" and devices[GV_ID].address == "127.0.0.1"
    assert devices[GV_ID].serial == SERIAL
    assert "Fake_1" in devices


@needs_aravis
@pytest.mark.parametrize("device", [GV_ID, "Fake_1"])
def test_settings_are_applied_and_read_back(fake_gv, device):
    camera = AravisCamera(device)
    try:
        camera.apply(CameraSettings(width=320, height=240, offset_x=16, offset_y=8, pixel_format="BayerGR8",
                                    frame_rate=12.5, exposure_us=5000.0, gain_db=2.0))
        got = camera.readback()
        assert (got["width"], got["height"], got["offset_x"], got["offset_y"]) == (320, 240, 16, 8)
        assert got["pixel_format"] == "BayerGR8" and camera.encoding == "bayer_grbg8"
        assert got["frame_rate"] == pytest.approx(12.5, rel=1e-3)
        assert got["exposure_us"] == pytest.approx(5000.0) and got["gain_db"] == pytest.approx(2.0)
        assert got["trigger_mode"] == "Off"
        camera.start()
        frame = next(f for f in iter(lambda: camera.read(1.0), 0) if f is not None)
        assert frame.pixels.shape == (240, 320) and frame.encoding == "bayer_grbg8"
    finally:
        camera.close()


@needs_aravis
@pytest.mark.parametrize("settings, limit", [
    (CameraSettings(width=4000), "width 4000 is outside the camera's [1, 2048]"),
    (CameraSettings(width=2000, offset_x=100), "exceeds the camera's sensor (2048 px)"),
    (CameraSettings(pixel_format="YUV422"), "offers BayerBG8, BayerGB8, BayerGR8, BayerRG8, Mono8, RGB8"),
    (CameraSettings(exposure_us=5.0), "exposure_us 5.0 is outside the camera's [10.0, 10000000.0] us"),
    (CameraSettings(gain_db=20.0), "gain_db 20.0 is outside the camera's [0.0, 10.0] dB"),
    (CameraSettings(frame_rate=5000.0), "[0.1, 1000.0] Hz"),
    (CameraSettings(exposure_auto=True), "no automatic exposure"),
    (CameraSettings(trigger="hardware", trigger_line="Line7"), "(Line0, Software)"),
    (CameraSettings(trigger="hardware", trigger_activation="FallingEdge"), "(RisingEdge)"),
    (CameraSettings(packet_size=100), "packet_size 100 is outside the camera's [220, 16404] bytes"),
    (CameraSettings(ptp=True), "no IEEE 1588 control (PtpEnable / GevIEEE1588)"),
])
def test_bad_settings_are_refused_with_the_cameras_limits(fake_gv, settings, limit):
    camera = AravisCamera(GV_ID)
    try:
        assert limit in camera.check(settings)
        with pytest.raises(AravisError, match="outside|exceeds|offers|no automatic|Line0|RisingEdge|1588"):
            camera.apply(settings)
    finally:
        camera.close()


@needs_aravis
def test_hardware_and_software_trigger_are_configured(fake_gv):
    camera = AravisCamera(GV_ID)
    try:
        camera.apply(CameraSettings(trigger="hardware", trigger_line="Line0", trigger_activation="RisingEdge"))
        assert (camera.readback()["trigger_mode"], camera.readback()["trigger_source"]) == ("On", "Line0")
        camera.apply(CameraSettings(trigger="software"))
        assert (camera.readback()["trigger_mode"], camera.readback()["trigger_source"]) == ("On", "Software")
        camera.apply(CameraSettings(trigger="free_run"))
        assert camera.readback()["trigger_mode"] == "Off"
    finally:
        camera.close()


@needs_aravis
def test_the_follower_takes_the_leaders_exposure_and_gain(fake_gv):
    from bifocal_reid_ros.capture.pair_source import AravisPair
    leader = CameraSettings(width=64, height=48, exposure_us=2500.0, gain_db=3.0, trigger="software")
    follower = CameraSettings(width=64, height=48, exposure_us=10000.0, gain_db=0.0, trigger="software")
    pair = AravisPair({"fisheye": GV_ID, "rectilinear": "Fake_1"}, {"fisheye": leader, "rectilinear": follower},
                      0.005, True, 10.0, exposure_leader="fisheye", follow_period_s=0.2)
    try:
        def follower_now():
            return pair.cameras["rectilinear"].exposure_gain()
        deadline = time.monotonic() + 5
        while follower_now() != (2500.0, 3.0) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert follower_now() == (2500.0, 3.0)
        import dataclasses
        pair.update("fisheye", dataclasses.replace(leader, exposure_us=4000.0))
        deadline = time.monotonic() + 5
        while follower_now() != (4000.0, 3.0) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert follower_now() == (4000.0, 3.0)
        assert pair.cameras["fisheye"].exposure_gain() == (4000.0, 3.0)
    finally:
        pair.close()


@needs_aravis
def test_wrong_device_id_names_the_devices_aravis_sees(fake_gv):
    with pytest.raises(AravisError) as err:
        AravisCamera("Aravis-Fake-NOPE")
    assert "Aravis-Fake-NOPE" in str(err.value) and GV_ID in str(err.value)


# --- camera_node -----------------------------------------------------------------------------
SIZE = (320, 240)


def start_node(ros, tmp_path, params=None, fisheye=GV_ID, rectilinear="Fake_1"):
    rig = write_rig(tmp_path / "rig.yaml", *SIZE)
    return ros.start("camera_node", params_file=rig, params={
        "fisheye.source": f"aravis:{fisheye}", "rectilinear.source": f"aravis:{rectilinear}",
        "rate_hz": 10.0, **(params or {})})


def stamps(collector):
    return [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m in collector.messages]


@needs_aravis
def test_pairs_carry_one_exposure_stamp_at_the_set_rate(fake_gv, ros, tmp_path):
    fish, rect = ros.collect(Image, "fisheye/image_raw"), ros.collect(Image, "rectilinear/image_raw")
    # Both fakes expose on the wall clock's grid of their period, so free-running fakes are in step.
    node = start_node(ros, tmp_path, {"fisheye.pixel_format": "Mono8", "rectilinear.pixel_format": "Mono8",
                                      "fisheye.trigger": "free_run", "rectilinear.trigger": "free_run"})
    assert ros.wait_for(lambda: len(fish) >= 25 and len(rect) >= 25, 30, process=node), node.output()
    arrival = time.time_ns()
    common = sorted(set(stamps(fish)) & set(stamps(rect)))
    assert len(common) >= 20, "both images of a pair carry one stamp"
    periods = np.diff(common[-20:]) / 1e9
    assert np.median(periods) == pytest.approx(0.1, abs=0.005)
    # Both fakes time-stamp with the wall clock: the stamp is the exposure time, not the read time.
    assert 0 < arrival - common[-1] < 1.0e9
    image = fish.messages[-1]
    assert (image.width, image.height, image.encoding) == (*SIZE, "mono8")


@needs_aravis
def test_bayer_is_published_as_bayer_and_debayers_to_the_fakes_test_pattern(fake_gv, ros, tmp_path):
    fish, rect = ros.collect(Image, "fisheye/image_raw"), ros.collect(Image, "rectilinear/image_raw")
    node = start_node(ros, tmp_path, {"fisheye.pixel_format": "BayerRG8", "rectilinear.pixel_format": "RGB8"},
                      fisheye="Fake_1", rectilinear=GV_ID)
    assert ros.wait_for(lambda: len(fish) >= 3 and len(rect) >= 3, 30, process=node), node.output()
    bayer, rgb = fish.messages[-1], rect.messages[-1]
    assert bayer.encoding == "bayer_rggb8" and rgb.encoding == "rgb8"
    colour, encoding = decoded(image_to_array(bayer), bayer.encoding)
    # The fake paints a jet colour ramp over x + y + frame id; its RGB8 frames are the pattern.
    # Aravis 0.8's fake writes blue at (0, 0) of a "BayerRG8" frame (a BGGR mosaic: see
    # arvfakecamera.c), so the debayered frame is the pattern with red and blue exchanged;
    # the layouts themselves are checked against hand-made mosaics in test_image_conversion.
    pattern = image_to_array(rgb)[..., ::-1].astype(int)
    errors = [np.median(np.abs(colour[8:-8, 8:200].astype(int) - pattern[8:-8, 8 + s:200 + s])) for s in range(0, 100)]
    assert encoding == "rgb8" and min(errors) <= 2, f"best median error {min(errors)}"


@needs_aravis
def test_software_trigger_by_default_exposes_both_together(fake_gv, ros, tmp_path):
    fish, rect = ros.collect(Image, "fisheye/image_raw"), ros.collect(Image, "rectilinear/image_raw")
    node = start_node(ros, tmp_path, {"rate_hz": 4.0, "fisheye.frame_rate": 20.0, "rectilinear.frame_rate": 20.0})
    assert ros.wait_for(lambda: len(fish) >= 10 and len(rect) >= 10, 30, process=node), node.output()
    common = sorted(set(stamps(fish)) & set(stamps(rect)))
    assert len(common) >= 8
    # Free running at 20 Hz would give 0.05 s: the frames come from the 4 Hz triggers.
    assert np.median(np.diff(common[-8:])) / 1e9 == pytest.approx(0.25, abs=0.045)


def camera_levels(diagnostics, cam):
    return [ord(s.level) for m in diagnostics.messages for s in m.status if s.name.endswith(f"{cam} camera")]


@needs_aravis
def test_a_camera_that_disappears_is_an_error_the_other_streams_and_it_reconnects(fake_gv, ros, tmp_path):
    fish, rect = ros.collect(Image, "fisheye/image_raw"), ros.collect(Image, "rectilinear/image_raw")
    diagnostics = ros.collect(DiagnosticArray, "/diagnostics")
    node = start_node(ros, tmp_path, {"require_both": False})
    assert ros.wait_for(lambda: len(fish) >= 5, 30, process=node), node.output()
    fake_gv.kill()
    # Losing a GigE camera is noticed by its heartbeat and stream timeouts: seconds, more on a busy machine.
    assert ros.wait_for(lambda: 2 in camera_levels(diagnostics, "fisheye"), 30, process=node), node.output()
    seen = len(rect)
    assert ros.wait_for(lambda: len(rect) >= seen + 10, 10, process=node), "the other camera keeps streaming"
    lost_at = len(fish)
    fake_gv.start()
    assert ros.wait_for(lambda: len(fish) >= lost_at + 5, 20, process=node), node.output()
    assert ros.wait_for(lambda: camera_levels(diagnostics, "fisheye")[-1] == 0, 5)
    assert node.returncode is None


@needs_aravis
def test_sigint_ends_the_node_promptly_after_its_camera_is_gone(fake_gv, ros, tmp_path):
    diagnostics = ros.collect(DiagnosticArray, "/diagnostics")
    node = start_node(ros, tmp_path, {"require_both": False})
    assert ros.wait_for(lambda: 0 in camera_levels(diagnostics, "fisheye"), 30, process=node), node.output()
    fake_gv.kill()
    assert ros.wait_for(lambda: 2 in camera_levels(diagnostics, "fisheye"), 30, process=node), node.output()
    time.sleep(2.0)  # into the reconnect attempts
    node.signal(signal.SIGINT)
    start = time.monotonic()
    code = node.wait(20)
    # ros2 launch escalates to SIGTERM 5 s after SIGINT: a clean end must come well before.
    assert time.monotonic() - start < 3.0 and code == 0, (time.monotonic() - start, code, node.output())
    assert "Traceback" not in node.output(), node.output()


@needs_aravis
def test_live_settings_are_checked_against_the_camera(fake_gv, ros, tmp_path):
    fish = ros.collect(Image, "fisheye/image_raw")
    node = start_node(ros, tmp_path)
    assert ros.wait_for(lambda: len(fish) >= 2, 30, process=node), node.output()
    refused = ros.set_parameters("camera_node", {"fisheye.exposure_us": 5.0})
    assert not refused.successful and "[10.0, 10000000.0]" in refused.reason
    refused = ros.set_parameters("camera_node", {"fisheye.width": 640})
    assert not refused.successful and "640x240 frames would contradict rig.fisheye" in refused.reason
    assert ros.set_parameters("camera_node", {"fisheye.pixel_format": "BayerBG8"}).successful
    assert ros.wait_for(lambda: fish.messages[-1].encoding == "bayer_bggr8", 10), node.output()


@needs_aravis
@pytest.mark.parametrize("params, expected", [
    ({"fisheye.source": "aravis:Aravis-Fake-NOPE"}, GV_ID),
    ({"fisheye.gain_db": 20.0}, "[0.0, 10.0] dB"),
    ({"rectilinear.source": "/dev/video0"}, "both cameras must be aravis:"),
    ({"fisheye.width": 640}, "640x240"),
])
def test_bad_start_up_settings_exit_1_naming_them(fake_gv, ros, tmp_path, params, expected):
    node = start_node(ros, tmp_path, params)
    assert node.wait(30) == 1
    assert expected in node.output()


# --- camera_info_url, set_camera_info, UVC settings (no camera needed) -----------------------
def folder_source(tmp_path):
    import cv2
    folder = tmp_path / "frames"
    folder.mkdir()
    for i in range(2):
        cv2.imwrite(str(folder / f"{i}.png"), np.full((SIZE[1], SIZE[0], 3), 60 * i, np.uint8))
    return str(folder)


def test_camera_info_url_is_read_and_set_camera_info_stores_it(ros, tmp_path):
    from sensor_msgs.srv import SetCameraInfo

    from bifocal_reid_ros.rig.camera_info import read_camera_info, write_camera_info
    from bifocal_reid_ros.rig.rig import load_rig
    rig_path = write_rig(tmp_path / "rig.yaml", *SIZE)
    url_file = tmp_path / "calib" / "rectilinear.yaml"
    url_file.parent.mkdir()
    start = load_rig(rig_path).rectilinear
    import dataclasses
    write_camera_info(dataclasses.replace(start, fx=400.0, fy=401.0), url_file, "rectilinear")
    infos = ros.collect(CameraInfo, "rectilinear/camera_info")
    source = folder_source(tmp_path)
    node = ros.start("camera_node", params_file=rig_path, params={
        "fisheye.source": source, "rectilinear.source": source,
        "rectilinear.camera_info_url": f"file://{url_file}"})
    assert ros.wait_for(lambda: len(infos) >= 1, 20, process=node), node.output()
    assert infos.messages[-1].k[0] == 400.0 and infos.messages[-1].k[4] == 401.0
    client = ros.node.create_client(SetCameraInfo, "rectilinear/set_camera_info")
    assert client.wait_for_service(timeout_sec=10)
    new = CameraInfo(**{k: getattr(infos.messages[-1], k) for k in ("width", "height", "distortion_model",
                                                                    "d", "r", "p")})
    new.k = [420.0, 0.0, 150.0, 0.0, 421.0, 110.0, 0.0, 0.0, 1.0]
    future = client.call_async(SetCameraInfo.Request(camera_info=new))
    assert ros.wait_for(future.done, 10)
    assert future.result().success, future.result().status_message
    stored = read_camera_info(url_file)
    assert (stored.fx, stored.fy, stored.cx, stored.cy) == (420.0, 421.0, 150.0, 110.0)
    assert ros.wait_for(lambda: infos.messages[-1].k[0] == 420.0, 10)
    bad = CameraInfo(width=10, height=10, distortion_model="plumb_bob", d=[0.0] * 5, k=new.k)
    future = client.call_async(SetCameraInfo.Request(camera_info=bad))
    assert ros.wait_for(future.done, 10)
    assert not future.result().success and "10x10 differs" in future.result().status_message
    assert read_camera_info(url_file).fx == 420.0, "a refused calibration is not written"


def test_uvc_size_request_names_what_the_device_delivered(ros, tmp_path, shared_data):
    # No V4L2 device here: a video file takes the same path and, like a device that cannot
    # comply, delivers its own size.
    video = str(shared_data / "video" / "vtest.avi")
    rig_path = write_rig(tmp_path / "rig.yaml", 640, 480)
    node = ros.start("camera_node", params_file=rig_path, params={
        "fisheye.source": video, "rectilinear.source": video, "fisheye.fourcc": "MJPG",
        "fisheye.frame_rate": 15.0})
    assert node.wait(20) == 1
    assert "delivers 768x576 frames (requested 640x480, 15 Hz, MJPG) but rig.fisheye" in node.output()


def test_bayer_frames_reach_the_rectified_pair_as_colour(ros, tmp_path):
    # A consumer that needs colour debayers through ros_io/image.py: dewarp_node's rectified
    # pair (rectify.encoding "same") is the remap of the debayered frames.
    from std_msgs.msg import Header

    from bifocal_reid_ros.rectify.stereo_rectify import StereoRectifier
    from bifocal_reid_ros.ros_io.camera_info import raw_camera_infos
    from bifocal_reid_ros.ros_io.image import array_to_image
    from bifocal_reid_ros.ros_io.qos import PUBLISHER
    from rigs import rig_for_size
    rig = rig_for_size(*SIZE)
    node = ros.start("dewarp_node", params_file=write_rig(tmp_path / "rig.yaml", *SIZE),
                     params={"rectify.encoding": "same"})
    out = {side: ros.collect(Image, f"stereo/{side}/image_rect") for side in ("rectilinear", "fisheye")}
    rng = np.random.default_rng(5)
    mosaics = {cam: rng.integers(0, 256, (SIZE[1], SIZE[0]), dtype=np.uint8) for cam in ("fisheye", "rectilinear")}
    pubs = {cam: (ros.node.create_publisher(Image, f"{cam}/image_raw", PUBLISHER),
                  ros.node.create_publisher(CameraInfo, f"{cam}/camera_info", PUBLISHER)) for cam in mosaics}
    for sec in range(1, 200):
        for cam, (image_pub, info_pub) in pubs.items():
            header = Header(frame_id=rig.camera(cam).frame_id)
            header.stamp.sec = sec
            info = raw_camera_infos(rig)[cam]  # the calibrated pair's R and P carry the stereo pose
            info.header = header
            info_pub.publish(info)
            image_pub.publish(array_to_image(mosaics[cam], "bayer_gbrg8", header))
        if ros.wait_for(lambda: all(len(c) for c in out.values()), 0.1, process=node):
            break
    assert all(len(c) for c in out.values()), node.output()
    colour = {cam: decoded(mosaic, "bayer_gbrg8")[0] for cam, mosaic in mosaics.items()}
    left, right = StereoRectifier(rig).apply(colour["rectilinear"], colour["fisheye"])
    assert out["rectilinear"].messages[-1].encoding == "rgb8"
    np.testing.assert_array_equal(image_to_array(out["rectilinear"].messages[-1]), left)
    np.testing.assert_array_equal(image_to_array(out["fisheye"].messages[-1]), right)
