"""Per-input diagnostics and approximate pairing.

Unit tests of the flow rules (ROS-free apart from the level constants), then nodes over real
DDS: a node without input is WARN (then ERROR) and never OK, an input that stops turns WARN
within ``diagnostics.input_timeout_s`` plus one diagnostics period, two views 1 ms apart are
fused with ``approximate_sync`` and counted as unpaired (WARN) without it, camera_node reports
its frame rate and failed reads.
"""
import time

import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import CameraInfo, Image
from std_msgs.msg import Header

from bifocal_reid_msgs.msg import IdentityArray, PersonDetectionArray
from bifocal_reid_ros.ros_io.camera_info import raw_camera_infos
from bifocal_reid_ros.ros_io.detections import detection_array
from bifocal_reid_ros.ros_io.diagnostics import DIAGNOSTICS_PARAMS, Flow, flow_level
from bifocal_reid_ros.ros_io.image import array_to_image
from bifocal_reid_ros.ros_io.qos import PUBLISHER
from bifocal_reid_ros.rig.rig import save_rig
from rigs import rig_for_size, write_rig

import test_dewarp_node as dewarp_t
import test_fusion_node as fusion_t
from test_camera_node import image_folder

OK, WARN, ERROR = DiagnosticStatus.OK, DiagnosticStatus.WARN, DiagnosticStatus.ERROR
DEFAULTS = {p.name: p.default for p in DIAGNOSTICS_PARAMS}  # timeout 2 s, error 10 s, 1 Hz
PERIOD_S = 1.0  # RejectionLog's diagnostics period


# -- flow rules --------------------------------------------------------------------------

def sampled(flow, t):
    flow.sample(t)
    return flow


def test_nothing_received_since_start_is_a_warning_then_an_error():
    flow = sampled(Flow(), 100.0)
    assert flow_level(flow, 100.0, DEFAULTS, ERROR, 1.0)[0] == WARN
    assert flow_level(sampled(flow, 111.0), 111.0, DEFAULTS, ERROR, 1.0) == \
        (ERROR, "nothing received since start (11.0 s): the node cannot work without it")
    assert flow_level(flow, 111.0, DEFAULTS, WARN, 1.0)[0] == WARN   # degraded, not stopped
    assert flow_level(flow, 111.0, DEFAULTS, OK, 1.0)[0] == OK       # optional


def test_flowing_input_is_ok_silent_warns_slow_warns():
    flow = sampled(Flow(), 0.0)
    for i in range(50):  # 10 Hz for 5 s
        flow.arrived(0.05 + i * 0.1, stamp_s=0.02 + i * 0.1)
        if i % 10 == 9:
            flow.sample((i + 1) * 0.1)
    assert flow_level(flow, 5.0, DEFAULTS, ERROR, 1.0) == (OK, "10.00 Hz, last 0.05 s ago")
    assert flow.delay == pytest.approx(0.03)
    assert flow_level(flow, 5.0, DEFAULTS, ERROR, 20.0) == (WARN, "10.00 Hz, below the expected 20 Hz")
    assert flow_level(flow, 4.95 + 2.5, DEFAULTS, ERROR, 1.0) == (WARN, "silent for 2.5 s")
    assert flow_level(flow, 4.95 + 10.5, DEFAULTS, ERROR, 1.0)[0] == ERROR


def test_clock_jumping_back_restarts_the_window_without_a_false_alarm():
    flow = sampled(Flow(), 50.0)
    flow.arrived(50.5)
    flow.sample(51.0)
    flow.sample(1.0)  # a bag loop without restamping: the sim clock went back
    assert flow.rate() is None
    assert flow_level(flow, 1.0, DEFAULTS, ERROR, 1.0)[0] == OK
    assert flow_level(flow, 3.5, DEFAULTS, ERROR, 1.0) == (WARN, "silent for 2.5 s")


# -- nodes over DDS ----------------------------------------------------------------------

def statuses(diagnostics, fqn, suffix=""):
    """(arrival time, status) of ``fqn``'s statuses whose name ends with ``suffix``."""
    return [(t, s) for msg, t in zip(list(diagnostics.messages), list(diagnostics.times)) for s in msg.status
            if s.hardware_id == fqn and s.name.endswith(suffix)]


def worst(msg, fqn):
    return max((s.level for s in msg.status if s.hardware_id == fqn), default=None)


def idle(msg):
    """Whether ``msg`` is from before the node saw its output's subscriber (discovery takes a moment)."""
    return any(s.message == "idle: no subscribers" for s in msg.status)


def test_node_without_input_is_warn_never_ok_then_error(ros, tmp_path):
    diagnostics = ros.collect(DiagnosticArray, "/diagnostics")
    ros.collect(Image, "fisheye/dewarped/image")  # a subscriber: the node is not idle
    node = ros.start("dewarp_node", params_file=write_rig(tmp_path / "rig.yaml", 160, 120),
                     params={"dewarp.width": 64, "dewarp.height": 48, "diagnostics.error_timeout_s": 3.0})
    assert ros.wait_for(lambda: statuses(diagnostics, "/dewarp_node", "/fisheye/image_raw"), 20, process=node), \
        node.output()
    first = next(m for m in diagnostics.messages if worst(m, "/dewarp_node") is not None and not idle(m))
    assert worst(first, "/dewarp_node") == WARN
    inputs = [s for s in first.status if s.name.endswith(("image_raw", "camera_info"))]
    assert len(inputs) == 4 and all(s.level == WARN and "nothing received since start" in s.message
                                    for s in inputs), inputs
    # The rejection status has nothing to count but does not claim the input is fine.
    assert [s.message for s in first.status if s.name.endswith("rejected input")] == ["nothing rejected"]

    def errors():
        return [s for _, s in statuses(diagnostics, "/dewarp_node", "/rectilinear/camera_info")
                if s.level == ERROR]
    assert ros.wait_for(errors, 10, process=node)
    assert "cannot work without it" in errors()[-1].message
    assert all(worst(m, "/dewarp_node") != OK for m in diagnostics.messages
               if worst(m, "/dewarp_node") is not None and not idle(m))


def publish_views(pubs, sec, nanosec=(0, 0), views=("fisheye", "rectilinear")):
    box = {"fisheye": (50, 20, 40, 100), "rectilinear": (100, 50, 30, 100)}
    ranking = {"fisheye": fusion_t.FISHEYE, "rectilinear": fusion_t.RECTILINEAR}
    for view, ns in zip(("fisheye", "rectilinear"), nanosec):
        if view in views:
            msg = fusion_t.reid_array(view, sec, ranking[view], box[view])
            msg.header.stamp.nanosec = ns
            pubs[f"{view}/reid"].publish(msg)


def test_input_that_stops_turns_warn_within_the_timeout(ros, tmp_path):
    timeout = 1.0
    ros.collect(IdentityArray, "persons/identities")  # a subscriber: the node is not idle
    node, pubs = fusion_t.start_fusion(ros, tmp_path, params={"diagnostics.input_timeout_s": timeout})
    diagnostics = ros.collect(DiagnosticArray, "/diagnostics")

    def level_of(topic):
        found = statuses(diagnostics, "/fusion_node", topic)
        return found[-1][1].level if found else None
    sec = 0
    deadline = time.monotonic() + 30
    while not (level_of("/fisheye/reid") == OK and level_of("/rectilinear/reid") == OK):
        sec += 1
        publish_views(pubs, sec)
        time.sleep(0.1)
        assert time.monotonic() < deadline and node.returncode is None, (statuses(diagnostics, "/fusion_node")[-4:],
                                                                         node.output())
    # Heights are optional at fusion_node: silent, yet OK.
    heights = statuses(diagnostics, "/fusion_node", "/persons/heights")[-1][1]
    assert heights.level == OK and heights.message.startswith("optional: nothing received")
    stopped = time.monotonic()
    n = len(diagnostics)
    while time.monotonic() - stopped < timeout + PERIOD_S + 3.0:
        sec += 1
        publish_views(pubs, sec, views=("rectilinear",))
        time.sleep(0.1)
        if any(s.level == WARN for t, s in statuses(diagnostics, "/fusion_node", "/fisheye/reid") if t > stopped):
            break
    warned = [(t, s) for t, s in statuses(diagnostics, "/fusion_node", "/fisheye/reid") if t > stopped
              and s.level == WARN]
    assert warned, statuses(diagnostics, "/fusion_node", "/fisheye/reid")[-3:]
    assert warned[0][0] - stopped <= timeout + PERIOD_S + 2.0  # 2 s slack for transport and a busy machine
    # The window's rate may fall below the expected rate before the silence passes the timeout:
    # either is the WARN of a stopped input.
    assert "silent for" in warned[0][1].message or "below the expected" in warned[0][1].message, warned[0][1]
    later = [s for m in diagnostics.messages[n:] for s in m.status if s.name.endswith("/rectilinear/reid")]
    assert later and all(s.level == OK for s in later)


def test_rates_and_ages_follow_the_sim_clock(ros, tmp_path):
    """With use_sim_time, rates are per second of /clock: 10 arrays per wall second while the
    clock runs 5x faster are 2 Hz."""
    ros.collect(IdentityArray, "persons/identities")  # a subscriber: the node is not idle
    node, pubs = fusion_t.start_fusion(ros, tmp_path, params={"use_sim_time": True})
    clock_pub = ros.node.create_publisher(Clock, "/clock", 10)
    diagnostics = ros.collect(DiagnosticArray, "/diagnostics")
    sim = 1000.0
    sec = 0

    def rates():
        return [float({v.key: v.value for v in s.values}["rate [Hz]"])
                for _, s in statuses(diagnostics, "/fusion_node", "/rectilinear/reid")
                if {v.key: v.value for v in s.values}["rate [Hz]"] != "n/a"]
    deadline = time.monotonic() + 30
    while len(rates()) < 8:
        assert time.monotonic() < deadline and node.returncode is None, node.output()
        sim += 0.5
        clock = Clock()
        clock.clock.sec, clock.clock.nanosec = int(sim), int(sim % 1 * 1e9)
        clock_pub.publish(clock)
        sec += 1
        publish_views(pubs, sec)
        time.sleep(0.1)
    assert rates()[-1] == pytest.approx(2.0, abs=0.5), rates()
    assert diagnostics.messages[-1].header.stamp.sec >= 1000  # published at the node's (sim) time


@pytest.mark.parametrize("approximate", [True, False])
def test_views_1_ms_apart_pair_only_in_approximate_mode(ros, tmp_path, approximate):
    identities = ros.collect(IdentityArray, "persons/identities")  # before the start: not idle at the first array
    node, pubs = fusion_t.start_fusion(ros, tmp_path, params={"approximate_sync": approximate})
    diagnostics = ros.collect(DiagnosticArray, "/diagnostics")
    offset_ns = 1_000_000  # the rectilinear array 1 ms after the fisheye one

    def pairing():
        return [s for _, s in statuses(diagnostics, "/fusion_node", ": pairing")]
    deadline = time.monotonic() + 6.0  # 10 Hz: the node's window holds > 30 messages per view
    sec = 0
    while time.monotonic() < deadline and node.returncode is None:
        sec += 1
        publish_views(pubs, sec, nanosec=(0, offset_ns))
        time.sleep(0.1)
    assert node.returncode is None, node.output()
    if approximate:
        assert len(identities) >= 3, node.output()
        ids = identities.messages[-1]
        # The output stamp is the primary (rectilinear) input's.
        assert ids.header.stamp.nanosec == offset_ns
        assert ids.identities and ids.identities[0].path == "overlap"
        judged = [s for s in pairing() if "sets paired of" in s.message]
        assert judged and all(s.level == OK for s in judged), pairing()[-1:]
        assert {v.key: v.value for v in judged[-1].values}["unpaired fisheye"] == "0"
    else:
        # No pair: every frame is decided on the one view whose array arrived (fusion_node hears of
        # the dropped sets), never on the overlap path, which needs both.
        assert not any(i.path == "overlap" for m in identities.messages for i in m.identities)
        warned = [s for s in pairing() if s.level == WARN]
        assert warned, pairing()[-2:]
        values = {v.key: v.value for v in warned[-1].values}
        assert int(values["unpaired fisheye"]) > 0 and int(values["sets paired"]) == 0
        # A sample taken between the two arrays of one second sees the previous second's partner.
        assert any("differ by 1.000 ms" in s.message for s in warned), warned[-1].message
        assert "exact stamps" in warned[-1].message


def test_dewarp_rectified_pair_of_independent_cameras_takes_the_rectilinear_stamp(ros, tmp_path):
    node = ros.start("dewarp_node", params_file=write_rig(tmp_path / "rig.yaml", dewarp_t.W, dewarp_t.H),
                     params={**dewarp_t.DEWARP, "approximate_sync": True})
    player = dewarp_t.RawPublisher(ros, rig_for_size(dewarp_t.W, dewarp_t.H))
    out = {t: ros.collect(Image, t) for t in ("stereo/rectilinear/image_rect", "stereo/fisheye/image_rect",
                                              "fisheye/dewarped/image")}
    images = dewarp_t.scene()
    sec = 0

    def play():
        nonlocal sec
        sec += 1
        for cam, offset_ms in (("rectilinear", 0), ("fisheye", 7)):  # the fisheye driver stamps 7 ms later
            header = Header(frame_id=player.rig.camera(cam).frame_id)
            header.stamp.sec, header.stamp.nanosec = sec, offset_ms * 1_000_000
            image_pub, info_pub = player.pubs[cam]
            info = raw_camera_infos(player.rig)[cam]
            info.header = header
            info_pub.publish(info)
            image_pub.publish(array_to_image(images[cam], "rgb8", header))
    assert ros.send_until(node, play, lambda: all(len(c) >= 2 for c in out.values())), node.output()
    left, right = (out[f"stereo/{cam}/image_rect"].messages[-1] for cam in ("rectilinear", "fisheye"))
    assert left.header.stamp == right.header.stamp and left.header.stamp.nanosec == 0
    assert right.header.frame_id == player.rig.fisheye.frame_id
    assert out["fisheye/dewarped/image"].messages[-1].header.stamp.nanosec == 7_000_000  # its own image's stamp


def test_lazy_detector_reports_idle_not_a_pairing_failure(ros, tmp_path):
    rig = rig_for_size(320, 240)
    node = ros.start("detector_node", params_file=write_rig(tmp_path / "rig.yaml", 320, 240),
                     params={"backend": "external", "fisheye.view": "raw"})
    diagnostics = ros.collect(DiagnosticArray, "/diagnostics")
    pubs = {v: ros.node.create_publisher(PersonDetectionArray, f"{v}/external/detections", PUBLISHER)
            for v in ("fisheye", "rectilinear")}
    info_pubs = {v: ros.node.create_publisher(CameraInfo, f"{v}/camera_info", PUBLISHER)
                 for v in ("fisheye", "rectilinear")}
    sec = 0

    def play():
        nonlocal sec
        sec += 1
        for view, pub in pubs.items():
            header = Header(frame_id=rig.camera(view).frame_id)
            header.stamp.sec = sec
            info = raw_camera_infos(rig)[view]
            info.header = header
            info_pubs[view].publish(info)
            pub.publish(detection_array(header, [(1, (100, 50, 30, 100), 1.0)]))

    def pairing():
        return [s for _, s in statuses(diagnostics, "/detector_node", ": pairing")]
    assert ros.send_until(node, play, lambda: len(pairing()) >= 6), node.output()
    inputs = [s for _, s in statuses(diagnostics, "/detector_node", "/external/detections")]
    assert inputs[-1].level == OK  # inputs flow although nobody reads the output
    assert pairing()[-1].level == OK and pairing()[-1].message == "idle: no subscribers"
    # With a subscriber the same input is paired.
    detections = ros.collect(PersonDetectionArray, "rectilinear/detections")
    assert ros.send_until(node, play, lambda: len(detections) >= 3), node.output()


def camera_frames(ros, tmp_path, corrupt_index=None):
    """camera_node at 20 Hz on a looped image folder; its frames statuses once the rate is known."""
    rig_path = tmp_path / "rig.yaml"
    save_rig(rig_for_size(40, 30), rig_path)
    folder, _ = image_folder(tmp_path, 6, corrupt_index=corrupt_index)
    diagnostics = ros.collect(DiagnosticArray, "/diagnostics")
    node = ros.start("camera_node", params_file=rig_path, params={
        "fisheye.source": str(folder), "rectilinear.source": str(folder), "rate_hz": 20.0})

    def rate_known():
        return [s for _, s in statuses(diagnostics, "/camera_node", ": frames")
                if {v.key: v.value for v in s.values}["rate [Hz]"] != "n/a"]
    assert ros.wait_for(lambda: len(rate_known()) >= 3, 20, process=node), node.output()
    return rate_known()


def test_camera_node_reports_its_frame_rate(ros, tmp_path):
    frames = camera_frames(ros, tmp_path)
    rates = sorted(float({v.key: v.value for v in s.values}["rate [Hz]"]) for s in frames)
    # Most reports at the target within FrequencyStatus' 10 % (a busy machine may slow one window).
    assert 20.0 * 0.9 <= rates[len(rates) // 2] <= 20.0 * 1.1, rates
    values = {v.key: v.value for v in frames[-1].values}
    assert values["target rate [Hz]"] == "20" and values["failed reads"] == "0"
    assert sum(s.level == OK for s in frames) > len(frames) / 2, [(s.level, s.message) for s in frames]


def test_camera_node_reports_failed_reads(ros, tmp_path):
    frames = camera_frames(ros, tmp_path, corrupt_index=3)
    values = {v.key: v.value for v in frames[-1].values}
    # At least one read in six fails and its tick is lost: at most 5 pairs per 6 ticks.
    assert 5.0 <= float(values["rate [Hz]"]) <= 20.0 * 5 / 6 * 1.1, values
    assert int(values["failed reads"]) >= 1 and int(values["missed frames (window)"]) >= 1
    assert frames[-1].level == WARN and "failed reads" in frames[-1].message, frames[-1]
