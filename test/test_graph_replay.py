"""End-to-end replays of the whole graph: scenario bags played through every node.

Two scenario bags are rendered with ``bifocal_sim bag`` on the default rig scaled by 0.5
(968x608 per camera, robot mounting 1.2 m, level): a walk (the enrolled owner walks in from
11 m to 1.4 m and then sideways, so it passes the long, overlap and near ranges, while an
unenrolled stranger walks at 4-8 m) and a crossing (two people in near-identical clothing
cross in front of the rig, like config/scenarios/similar_clothing_cross.yaml). The graph of
config/graph.yaml (without camera_node: the bags replace it) runs on the same rig file and
on graph.yaml's dewarp / rectification sizes scaled by 0.5 (rectified pair 484x304,
f = 213.3 px), started from a graph file with GraphRunner on the test's own domain.

Timing: the bags are played with their original timing, without /clock and with the nodes
on their wall clocks. Every node works on header stamps only (stamp pairing, tracker time
steps, height-filter and view ages are differences of stamps; none compares a stamp with
its clock), so simulated time would change nothing the graph computes; the stamps are
scenario time from a fixed start, which also shows that nothing needs stamps near now().

Expected values come from the ground truth in the bag: the true boxes (track id = person
label) map the detector's track ids to people by IoU, the path expected for a person follows
from its true boxes with fusion's own rule (perception/fusion.py ``choose_path``), heights
are the scenario's.
"""
import math
import shutil
import signal
import subprocess
import time
from collections import Counter, defaultdict
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager

import numpy as np
import pytest
import yaml
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from sensor_msgs.msg import CameraInfo

from bifocal_reid_msgs.msg import IdentityArray, PersonDetectionArray, PersonHeightArray
from bifocal_reid_msgs.srv import Enroll, ListGallery

from bifocal_reid_ros.bags.storage import deserialize, read_bag
from bifocal_reid_ros.bench.graph import default_detector, graph_nodes, write_graph_file, write_rig_files
from bifocal_reid_ros.capture.pair_source import simulated_scenario
from bifocal_reid_ros.bench.domains import acquire_domain_id
from bifocal_reid_ros.graph import GROUNDTRUTH_ABLATION, GraphRunner, composed, exit_reason, load_graph
from bifocal_reid_ros.perception.detection import detections_in_view, groundtruth_detections, iou_matrix
from bifocal_reid_ros.perception.fusion import FusionSettings, ViewObservation, choose_path
from bifocal_reid_ros.perception.height import TORSO_HALF_DEPTH_M
from bifocal_reid_ros.reid.matcher import Matcher
from bifocal_reid_ros.rectify.dewarp import dewarped_camera
from bifocal_reid_ros.rig.precision import depth_sigma, height_sigma, lateral_sigma
from bifocal_reid_ros.rig.rig import load_rig, save_rig
from bifocal_reid_ros.ros_io.image import array_to_image
from bifocal_reid_ros.demo import train_model
from bifocal_reid_ros.sim.world import PERSON_RADIUS_M
from bifocal_reid_ros.sim.textures import dataset_identities, gallery_images, procedural_appearance
from ros_harness import NodeProcess, RosTest

SCALE = 0.5
WALK_START_S = 1000.0
CROSS_START_S = 1100.0       # after the walk: stamps must keep increasing through the graph
OWNER, STRANGER = "owner", "stranger"
VISITORS = 10                # procedural gallery people besides the owner
MIN_IOU = 0.5                # a track is a person when their boxes overlap this much
# height_node defaults: the values the published sigma is computed with
SIGMA_M_PX, SIGMA_ROW_PX = 0.5, 1.0
PLAYED = [f"/{cam}/{topic}" for cam in ("fisheye", "rectilinear")
          for topic in ("image_raw", "camera_info", "groundtruth/detections")] + ["/tf_static"]
# An image detector reads no true boxes: the player would wait for their subscribers forever.
PLAYED_IMAGES = [t for t in PLAYED if "groundtruth" not in t]
MIN_CROP_PX = 32             # reid_node's min_crop_height_px default: smaller boxes get no re-id

WALK = """
rig: {file: rig.yaml}
duration_s: 11.0
rate_hz: 4.0
lux: 500.0
seed: 5
people:
  - {id: owner, texture: procedural, height_m: 1.75, waypoints: [[11.0, 0.3], [1.4, 0.3], [1.4, -1.0]],
     speed_mps: 1.0, mode: once}
  - {id: stranger, texture: procedural, height_m: 1.62, waypoints: [[8.0, -2.6], [4.0, -2.6]],
     speed_mps: 0.4, mode: once}
"""
# similar_clothing_cross.yaml's people and paths (1.60 m / 1.90 m, look-alike clothes, crossing
# at ~7 m, 1.2 m/s), for 6 s: they meet in the middle at ~3.6 s.
CROSS = """
rig: {file: rig.yaml}
duration_s: 6.0
rate_hz: 4.0
lux: 500.0
seed: 3
people:
  - {id: short, texture: procedural, clothing: {shirt: [40, 60, 140], trousers: [90, 90, 95]}, height_m: 1.60,
     waypoints: [[5.0, 3.0], [9.0, -3.0]], speed_mps: 1.2, mode: once}
  - {id: tall, texture: procedural, clothing: {shirt: [44, 62, 134], trousers: [86, 92, 96]}, height_m: 1.90,
     waypoints: [[9.0, 3.0], [5.0, -3.0]], speed_mps: 1.2, mode: once}
"""


def with_textures(scenario_text: str, textures: dict, calibration_error: bool = False) -> str:
    """The scenario with the given people wearing the named data-set identities (and with the
    realism's calibration error: the bag advertises an estimated rig)."""
    if not textures and not calibration_error:
        return scenario_text
    doc = yaml.safe_load(scenario_text)
    for person in doc["people"]:
        person["texture"] = (textures or {}).get(person["id"], person["texture"])
    if calibration_error:
        doc["realism"] = {"calibration": True}
    return yaml.safe_dump(doc, sort_keys=False)


def stamp_ns(header) -> int:
    return header.stamp.sec * 1_000_000_000 + header.stamp.nanosec


def boxes_of(msg) -> dict:
    return {d.track_id: (d.roi.x_offset, d.roi.y_offset, d.roi.width, d.roi.height) for d in msg.detections}


class Truth:
    """Ground truth of a scenario bag per stamp: true boxes per view (the fisheye's mapped into
    the dewarped view as detector_node maps them), person ids and heights."""

    def __init__(self, bag, rig, dewarped):
        self.rect, self.fish, self.names, self.heights, self.feet = {}, {}, {}, {}, {}
        for topic, msgtype, _, raw in read_bag(bag, ["/rectilinear/groundtruth/detections",
                                                     "/fisheye/groundtruth/detections", "/groundtruth/identities"]):
            msg = deserialize(raw, msgtype)
            key = stamp_ns(msg.header)
            if topic.startswith("/rectilinear"):
                self.rect[key] = boxes_of(msg)
            elif topic.startswith("/fisheye"):
                raw_boxes = boxes_of(msg)
                labels = list(raw_boxes)
                mapped = {}
                for label in labels:
                    out = detections_in_view(groundtruth_detections([raw_boxes[label]]), rig.fisheye, dewarped)
                    if out:  # detection_array truncates to int as here
                        mapped[label] = tuple(int(v) for v in out[0].box)
                self.fish[key] = mapped
            else:
                for i in msg.identities:
                    self.names[i.track_id] = i.person_id
                    self.heights[i.person_id] = i.height
                    self.feet[key, i.person_id] = (i.position.x, i.position.y, i.position.z)
        self.stamps = sorted(self.rect)

    def person(self, view_boxes: dict, box) -> str | None:
        """The true person whose box in that view overlaps ``box`` by at least MIN_IOU."""
        if not view_boxes:
            return None
        labels = list(view_boxes)
        iou = iou_matrix([box], [view_boxes[k] for k in labels])[0]
        best = int(np.argmax(iou))
        return self.names[labels[best]] if iou[best] >= MIN_IOU else None


def model_bias_bounds(height: float, camera_height: float, depth: float) -> tuple[float, float]:
    """(low, high) bounds [m] of the estimator's bias on the ideal simulator's person at ``depth``.

    The estimator puts the body axis TORSO_HALF_DEPTH_M behind the torso front, the rigid person's
    axis is PERSON_RADIUS_M behind it: the ray to the top of its head meets that plane nearer and
    lower, by (height - camera height) (R - T) / depth. The round top's highest grazing ray passes
    above the pole, by R (1 / cos(elevation) - 1) at the axis. Largest at the nearest depth so far,
    both bound the filter's average too.
    """
    r, rise = PERSON_RADIUS_M, height - PERSON_RADIUS_M - camera_height
    elevation = math.atan2(rise, depth) + math.asin(min(1.0, r / math.hypot(depth, rise)))
    return (height - camera_height) * (r - TORSO_HALF_DEPTH_M) / depth, r * (1 / math.cos(elevation) - 1)


def clipped(box, size):
    x, y, w, h = box
    x0, y0, x1, y1 = max(x, 0), max(y, 0), min(x + w, size[0]), min(y + h, size[1])
    return (x0, y0, x1 - x0, y1 - y0) if x1 > x0 and y1 > y0 else None


def observation(box, size):
    """What reid_node would report for a true box: clipped box, its height; None below MIN_CROP_PX."""
    if box is None:
        return None
    c = clipped(box, size)
    return None if c is None or c[3] < MIN_CROP_PX else ViewObservation(c, float(c[3]), ())


def rule_margin(box, size, settings) -> float:
    """Distance [px] of a box from flipping usable/unusable (edge or height threshold)."""
    if box is None:
        return math.inf
    x, y, w, h = box
    b = settings.border_px
    edges = [x - b, y - b, size[0] - b - (x + w), size[1] - b - (y + h)]
    inside = min(edges)
    height = h - settings.min_height_fraction * settings.gallery_height_px
    return min(abs(inside), abs(height))


# Rendered bags by what determines them (scenario, start time, data set; the rig is the same
# SCALE everywhere): several modules replay the same walk, and rendering takes seconds of CPU.
RENDERED_BAGS = {}


def rendered_bag(folder, name, start, dataset, env):
    """Render the scenario ``folder/name.yaml`` into the bag ``folder/name``, or reuse an identical
    bag rendered before in this session; return the bag's path."""
    key = ((folder / f"{name}.yaml").read_text(), start, str(dataset))
    if key not in RENDERED_BAGS:
        dataset_args = ["--dataset", str(dataset)] if dataset else []
        result = subprocess.run([shutil.which("bifocal_sim"), "bag", str(folder / f"{name}.yaml"), "-o",
                                 str(folder / name), "--start-time", str(start), *dataset_args],
                                capture_output=True, text=True, timeout=120, env=env)
        assert result.returncode == 0, result.stderr
        RENDERED_BAGS[key] = folder / name
    return RENDERED_BAGS[key]


class Replay:
    """The running graph, the observer's collections and the bags' ground truth.

    ``one_process``: the graph's nodes composed into one bifocal_container (``composed()``)
    instead of a process per node.
    """

    def __init__(self, ros: RosTest, folder, dataset=None, bags=("walk", "cross"), textures=None,
                 detector=GROUNDTRUTH_ABLATION, calibration_error=False, one_process=False):
        self.ros, self.folder, self.dataset, self.detector = ros, folder, dataset, detector
        rig_file, view_file = write_rig_files(folder, SCALE)
        self.rig = load_rig(rig_file)
        self.dewarped = dewarped_camera(self.rig.fisheye, width=round(1280 * SCALE), height=round(960 * SCALE),
                                        hfov_deg=120.0)
        self.settings = FusionSettings((self.dewarped.width, self.dewarped.height),
                                       (self.rig.rectilinear.width, self.rig.rectilinear.height))
        self.bags = {}
        scenarios = {"walk": (WALK, WALK_START_S), "cross": (CROSS, CROSS_START_S)}
        for name in bags:
            text, start = scenarios[name]
            (folder / f"{name}.yaml").write_text(with_textures(text, textures or {}, calibration_error))
            self.bags[name] = rendered_bag(folder, name, start, dataset, ros.env)
        # as bifocal_sim renders it: named textures kept, procedural people given data-set identities
        self.walk = simulated_scenario(folder / "walk.yaml", dataset)
        reid = {}
        if dataset:  # PKU people: camera-02 images rendered, camera-01 images enrolled
            rendered = {p.texture for p in self.walk.people}
            self.distractors = [i for i in dataset_identities(dataset) if i not in rendered][:VISITORS]
            self.model = train_model(dataset, rendered | set(self.distractors), folder)
            reid["model"] = str(self.model)
        if calibration_error:  # every node reads the rig the bag advertises, as a robot's rig file holds it
            rig_file = folder / "estimated_rig.yaml"
            save_rig(self.walk.estimated_rig, rig_file)
        # By default the true boxes (the named ablation): tracking, paths and heights are judged against them.
        nodes = graph_nodes(rig_file, view_file, folder / "gallery.db", reid=reid, detector=detector)
        for spec in nodes:
            # The bags play at 4 Hz; on a loaded 2-core machine a busy reid node takes about one
            # frame a second of the crossing: judged against half that, not the default 1 Hz.
            spec.params["diagnostics.min_rate_hz"] = 0.5
            if spec.executable == "fusion_node":
                # Each frame decided alone: over a track (evidence_window_s) a frame's decision
                # depends on which earlier frames the loaded graph got through, which differs
                # between runs and between the processes and the composed graph; these tests
                # judge and compare single frames (the track's median: test_fusion.py, the demo).
                spec.params["evidence_window_s"] = 0.0
            if spec.executable == "height_node":
                # The rendered rig is the nodes' exactly and its people are rigid cylinders: no
                # mounting uncertainty, and their top is the stature (the sigma check below is eq. 4).
                spec.params.update(crown_over_stature_m=0.0, mounting_height_sigma_m=0.0,
                                   mounting_pitch_sigma_deg=0.0)
        graph = write_graph_file(folder / "graph.yaml", nodes)
        specs = load_graph(graph)
        self.node_names = {s.label for s in specs}
        self.runner = GraphRunner(composed(specs, graph) if one_process else specs, folder / "logs", env=ros.env)
        self.truth = {name: Truth(bag, self.rig, self.dewarped) for name, bag in self.bags.items()}
        self.identities = ros.collect(IdentityArray, "persons/identities")
        self.heights = ros.collect(PersonHeightArray, "persons/heights")
        self.detections = {v: ros.collect(PersonDetectionArray, f"{v}/detections") for v in ("fisheye", "rectilinear")}
        self.rect_info = ros.collect(CameraInfo, "stereo/rectilinear/camera_info")
        self.diagnostics = ros.collect(DiagnosticArray, "/diagnostics")
        self.played = {}  # bag name -> (start, end) of its play, time.monotonic

    def start(self):
        self.runner.start()
        assert self.ros.wait_for(lambda: self.node_names <= set(self.ros.node.get_node_names()) or self.runner.poll(),
                                 60), \
            self._logs()
        assert not self.runner.poll(), self._logs()

    def _logs(self) -> str:
        return "\n".join(f"--- {n} ({exit_reason(c) if c is not None else 'running'})\n{self.runner.log_tail(n)}"
                         for n, c in ((n, p.poll()) for n, p in self.runner.processes.items()))

    def call(self, srv_type, service, request, timeout=60.0):
        client = self.ros.node.create_client(srv_type, service)
        assert client.wait_for_service(timeout_sec=timeout), f"{service} not available\n{self._logs()}"
        future = client.call_async(request)
        assert self.ros.wait_for(future.done, timeout), f"{service}: no answer"
        return future.result()

    def gallery(self) -> dict:
        """person id -> enrolment images: the owner (camera-01 images of its identity, or its
        procedural texture, the image the renderer wraps on it) and the visitors; the stranger
        is not enrolled."""
        owner = [p.id for p in self.walk.people].index(OWNER)
        if self.dataset:
            gallery = {OWNER: gallery_images(self.dataset, self.walk.people[owner].texture)}
            gallery.update({person: gallery_images(self.dataset, person) for person in self.distractors})
        else:
            gallery = {OWNER: self.walk.appearances[owner].images}
            gallery.update({f"visitor{k}": procedural_appearance(np.random.default_rng(1000 + k)).images
                            for k in range(VISITORS)})
        return gallery

    def enroll(self):
        gallery = self.gallery()
        for person, images in gallery.items():
            request = Enroll.Request(person_id=person, track_id=-1, images=[
                array_to_image(np.ascontiguousarray(img), "rgb8") for img in images])
            result = self.call(Enroll, "reid_rectilinear/gallery/enroll", request)
            assert result.success, result.message
        for node in ("reid_fisheye", "reid_rectilinear"):  # both views share the gallery file
            listed = self.call(ListGallery, f"{node}/gallery/list", ListGallery.Request())
            assert set(listed.person_ids) == set(gallery), (node, listed.person_ids)

    def play(self, name, settle_s=3.0, rate=1.0):
        # groundtruth/identities has no subscriber in the graph: the test reads it from the bag
        played = PLAYED if self.detector == GROUNDTRUTH_ABLATION else PLAYED_IMAGES
        player = NodeProcess([shutil.which("bifocal_bag"), "play", str(self.bags[name]), "--wait-for-subscribers",
                              "--rate", f"{rate:g}", "--topics", *played], self.ros.env,
                             self.folder / f"play_{name}.log")
        self.ros.processes.append(player)
        start = time.monotonic()
        try:
            code = player.wait(timeout=60 / rate)
        except subprocess.TimeoutExpired:
            code = None
        self.played[name] = (start, time.monotonic())
        assert code == 0, f"bag play: {code}\n{player.output()}"
        last = self.truth[name].stamps[-1]
        self.ros.wait_for(lambda: any(stamp_ns(m.header) == last for m in self.identities.messages), settle_s)
        time.sleep(0.5)
        assert not self.runner.poll(), self._logs()

    # --- per-stamp views of what arrived -------------------------------------------------
    def in_bag(self, name, msgs):
        stamps = set(self.truth[name].stamps)
        return {stamp_ns(m.header): m for m in msgs if stamp_ns(m.header) in stamps}

    def track_people(self, name):
        """(stamp, view) -> {track id: true person} from the received detections."""
        truth = self.truth[name]
        out = {}
        for view, store in (("rectilinear", truth.rect), ("fisheye", truth.fish)):
            for key, msg in self.in_bag(name, self.detections[view].messages).items():
                out[key, view] = {t: truth.person(store.get(key, {}), box) for t, box in boxes_of(msg).items()}
        return out

    def who(self, people, key, track_id):
        """True person of a track at a stamp: by its rectilinear box, else by its fisheye box."""
        for view in ("rectilinear", "fisheye"):
            person = people.get((key, view), {}).get(track_id)
            if person:
                return person
        return None

    def expected_path(self, name, key, person):
        truth = self.truth[name]
        label = next(k for k, v in truth.names.items() if v == person)
        fish = truth.fish.get(key, {}).get(label)
        rect = truth.rect.get(key, {}).get(label)
        obs_f = observation(fish, self.settings.fisheye_size)
        obs_r = observation(rect, self.settings.rectilinear_size)
        margin = min(rule_margin(fish, self.settings.fisheye_size, self.settings),
                     rule_margin(rect, self.settings.rectilinear_size, self.settings))
        if obs_f is None and obs_r is None:
            return None, margin
        return choose_path(obs_f, obs_r, self.settings), margin


@contextmanager
def replay_session(folder, **replay_args):
    """Yield a Replay(``replay_args``) in ``folder`` on a ROS domain of its own, not started.

    On exit its graph, the processes and the observer end and the domain is released.
    """
    folder.mkdir(parents=True, exist_ok=True)
    domain_id, lock = acquire_domain_id()
    ros = RosTest(domain_id, folder)
    replay = None
    try:
        replay = Replay(ros, folder, **replay_args)
        yield replay
    finally:
        if replay is not None:
            replay.runner.stop()
        ros.close()
        lock.close()


# The walk's 4 Hz at 1 Hz through the image detector: it sees most frames on a loaded machine
# (it works on the newest set and drops the stale ones).
IMAGE_DETECTOR_RATE = 0.25


def play_image_detector_walks(folder) -> dict:
    """Play the walk through config/graph.yaml's default (image) detector graph twice at once, on
    two domains, at IMAGE_DETECTOR_RATE: a process per node, and composed into one process,
    each with a fresh gallery and the same enrolment; return {"processes": Replay, "composed":
    Replay} once both graphs have stopped (conftest runs this once for test_graph_image_detector
    and test_container)."""
    with replay_session(folder / "processes", bags=("walk",), detector=default_detector()) as processes, \
            replay_session(folder / "composed", bags=("walk",), detector=default_detector(),
                           one_process=True) as one_process:
        replays = {"processes": processes, "composed": one_process}
        with ThreadPoolExecutor(len(replays)) as pool:
            for done in [pool.submit(_start_enroll_and_play_the_walk, r) for r in replays.values()]:
                done.result()
    return replays


def _start_enroll_and_play_the_walk(replay):
    replay.start()
    replay.enroll()
    replay.play("walk", settle_s=20.0, rate=IMAGE_DETECTOR_RATE)


@pytest.fixture(scope="module")
def replay(tmp_path_factory):
    with replay_session(tmp_path_factory.mktemp("graph_replay")) as r:
        r.start()
        r.enroll()
        r.play("walk")
        r.play("cross")
        yield r


def walk_rows(replay):
    """(stamp, track id, true person, identity) of every identity of the walk."""
    people = replay.track_people("walk")
    rows = []
    for key, msg in sorted(replay.in_bag("walk", replay.identities.messages).items()):
        for identity in msg.identities:
            rows.append((key, identity.track_id, replay.who(people, key, identity.track_id), identity))
    return rows


def walk_heights(replay):
    """(true person, height message entry) of every height of the walk whose track is a known person."""
    people = replay.track_people("walk")
    for key, msg in sorted(replay.in_bag("walk", replay.heights.messages).items()):
        for h in msg.heights:
            person = replay.who(people, key, h.track_id)
            if person is not None:
                yield person, h


def test_every_stage_delivers_most_frames(replay):
    # Sanity for the assertions below: the graph keeps up with the 4 Hz replay.
    frames = len(replay.truth["walk"].stamps)
    got = len(replay.in_bag("walk", replay.identities.messages))
    assert got >= 0.8 * frames, f"{got} of {frames} walk frames reached persons/identities"


def test_diagnostics_are_ok_while_the_bags_play(replay):
    """No false alarm: from one diagnostics period (plus slack) after the first identities of a
    bag to the end of its play, every input and pairing status of every node is OK (rejection
    statuses aside: they report bad input, not its flow). Nobody is in view at times, so
    height_node's disparity (roi_mode) comes and goes."""
    expected = {f"/{s.label}" for s in replay.runner.nodes}
    for name, (start, end) in replay.played.items():
        first = min(t for t in replay.identities.times if t >= start)
        window = [s for msg, t in zip(list(replay.diagnostics.messages), list(replay.diagnostics.times))
                  if first + 2.0 <= t <= end for s in msg.status]
        assert {s.hardware_id for s in window} >= expected, (name, {s.hardware_id for s in window})
        assert any(s.name.endswith(": pairing") for s in window)
        not_ok = [(s.name, s.message) for s in window
                  if not s.name.endswith(": rejected input") and s.level != DiagnosticStatus.OK]
        assert not not_ok, (name, not_ok[:10])


def owner_and_stranger_decisions(replay):
    owner, stranger = Counter(), Counter()
    for key, _, person, identity in walk_rows(replay):
        path, _ = replay.expected_path("walk", key, person) if person else (None, 0)
        if person == OWNER and path is not None:  # fully visible in a usable view
            owner[identity.person_id or "unknown"] += 1
        elif person == STRANGER:
            stranger[identity.person_id or "unknown"] += 1
    return owner, stranger


def assert_owner_identified(owner, stranger):
    # "Most frames": at least 3 in 4 of the frames where the owner is whole in a usable view;
    # the stranger (unenrolled) must never be taken for the owner.
    total = sum(owner.values())
    assert total >= 20, owner
    assert owner[OWNER] >= 0.75 * total, f"owner decided as {dict(owner)}"
    assert sum(stranger.values()) >= 10, stranger
    assert stranger[OWNER] == 0, f"stranger decided as {dict(stranger)}"


def test_owner_is_identified_and_the_stranger_is_not(replay):
    assert_owner_identified(*owner_and_stranger_decisions(replay))


def test_paths_follow_the_true_boxes(replay):
    seen, wrong = Counter(), []
    for key, track_id, person, identity in walk_rows(replay):
        if person is None:
            continue
        expected, margin = replay.expected_path("walk", key, person)
        if expected is None or margin < 1.0:  # within a pixel of the rule: rounding decides
            continue
        seen[person, expected] += 1
        if identity.path != expected:
            wrong.append((key, person, identity.path, expected, margin))
    # the owner's walk passes all three ranges
    assert {p for (who, p) in seen if who == OWNER} == {"near", "overlap", "long"}, seen
    assert not wrong, wrong


def test_heights_within_three_sigma_and_sigma_from_eq4(replay):
    info = replay.rect_info.messages[-1]
    p = np.asarray(info.p).reshape(3, 4)
    fx, fy = p[0, 0], p[1, 1]
    rotation = np.asarray(info.r).reshape(3, 3)
    baseline = replay.rig.baseline_m
    truth = replay.truth["walk"].heights
    history = defaultdict(list)  # track -> [(n, sigma, single-measurement sigma by eq. 4)]
    checked = Counter()
    for person, h in walk_heights(replay):
        # eq. (1), (3), (4) for this measurement (level rig: beta = 0, rectified frame)
        head = rotation @ np.array([h.head.x, h.head.y, h.head.z])
        z = head[2]
        sigma_z = depth_sigma(z, fx, baseline, SIGMA_M_PX)
        sigma_y = lateral_sigma(head[1] / z * fy, z, fy, sigma_z, SIGMA_ROW_PX)
        single = float(height_sigma(0.0, sigma_z, sigma_y))
        history[h.track_id].append((h.num_measurements, h.sigma, single))
        low, high = model_bias_bounds(truth[person], replay.rig.mounting.height_m, z)
        assert -low - 3 * h.sigma <= h.height - truth[person] <= high + 3 * h.sigma, \
            (person, h.track_id, h.num_measurements, h.height, h.sigma, truth[person], z, low, high)
        checked[person] += 1
    assert checked[OWNER] >= 10 and checked[STRANGER] >= 10, checked
    # Inverse-variance filter: 1/sigma_n^2 - 1/sigma_(n-1)^2 is the new measurement's 1/sigma^2,
    # which must be eq. (4) at that measurement's depth and head row.
    pairs = 0
    for rows in history.values():
        for (n0, s0, _), (n1, s1, single) in zip(rows, rows[1:]):
            if n1 == n0 + 1:
                increment = 1 / s1 ** 2 - 1 / s0 ** 2
                assert increment > 0
                assert 1 / math.sqrt(increment) == pytest.approx(single, rel=0.05), (n1, s0, s1, single)
                pairs += 1
    assert pairs >= 10


def test_positions_are_in_the_base_frame_near_the_truth_on_every_path(replay):
    # The level rig at 1.2 m: a rectilinear optical point (x, y, z) is base (z, -x, 1.2 - y).
    errors = defaultdict(list)
    for key, _, person, identity in walk_rows(replay):
        foot = replay.truth["walk"].feet.get((key, person))
        if foot is None or not math.isfinite(identity.position.x):
            continue
        truth = np.array([foot[2], -foot[0], 1.2 - foot[1]])
        got = np.array([identity.position.x, identity.position.y, identity.position.z])
        errors[identity.path].append(np.linalg.norm(got[:2] - truth[:2]) / np.linalg.norm(truth[:2]))
    assert {m.header.frame_id for m in replay.identities.messages} == {"base_link"}
    for path, rel in errors.items():
        print(f"{path}: {len(rel)} positions, relative ground error median {np.median(rel):.3f}, max {max(rel):.3f}")
    assert len(errors["near"]) >= 3 and len(errors["overlap"]) >= 10, {p: len(e) for p, e in errors.items()}
    # Stereo (overlap, long) within 10 % of the distance. Near: the ground-truth backend's fisheye
    # boxes are the raw boxes' corners mapped into the dewarped view, taller and wider than the
    # person there, and fusion_node's person_radius_m (0.15 m) is not the simulator's 0.25 m: 20 %.
    assert np.median(errors["overlap"]) < 0.1 and np.median(errors["long"]) < 0.1, errors
    assert np.median(errors["near"]) < 0.2, errors["near"]


def test_crossing_keeps_each_persons_track_id(replay):
    people = replay.track_people("cross")
    persons_of_track = defaultdict(set)
    tracks_of_person = defaultdict(set)
    for (key, view), tracks in people.items():
        for track_id, person in tracks.items():
            if person is not None:
                persons_of_track[track_id].add(person)
                tracks_of_person[person].add(track_id)
    assert set(tracks_of_person) == {"short", "tall"}, tracks_of_person
    assert all(len(p) == 1 for p in persons_of_track.values()), f"a track id changed person: {dict(persons_of_track)}"
    assert all(len(t) == 1 for t in tracks_of_person.values()), f"a person changed track id: {dict(tracks_of_person)}"


def test_runner_reports_a_killed_node(replay):
    # Last in this module: the graph is not used after it.
    process = replay.runner.processes["height_node"]
    process.send_signal(signal.SIGKILL)
    assert replay.ros.wait_for(lambda: "height_node" in replay.runner.poll(), 10)
    dead = replay.runner.poll()
    assert set(dead) == {"height_node"}, dead
    assert exit_reason(dead["height_node"]) == "killed by SIGKILL"


# Named PKU identities for the walk. Seed 5 alone would dress the owner as 084, whose frontal
# camera-02 image the trained LOMO+XQDA ranks behind 009 on the data set itself (no rendering,
# any scale), so the replay could only repeat that miss; 053 is the identity the demo's owner
# wears. The precondition in the test checks the choice with the test's own model and gallery.
PKU_TEXTURES = {OWNER: "053", STRANGER: "022"}


def dataset_rank1(replay, person: str) -> str:
    """Whom the replay's model ranks first for ``person``'s frontal camera-02 image against the
    replay's gallery images: re-id on the data set, without the renderer or the graph."""
    matcher = Matcher.load(str(replay.model))
    appearance = replay.walk.appearances[[p.id for p in replay.walk.people].index(person)]
    probe = matcher.describe([appearance.texture(0.0)])  # heading 0: walking toward the camera
    distances = {p: float(matcher.distance(probe, matcher.describe(list(images))).min())
                 for p, images in replay.gallery().items()}
    return min(distances, key=distances.get)


def test_pku_textured_owner_is_identified(tmp_path, shared_data):
    """The walk with PKU-Reid people (camera-02 images rendered, camera-01 enrolled, LOMO+XQDA
    trained on the identities neither rendered nor enrolled): the graph at half scale keeps
    the identification the re-id makes on the data set."""
    dataset = shared_data / "reid" / "pku_reid_62"
    if not dataset.is_dir():
        pytest.skip(f"needs {dataset}")
    with replay_session(tmp_path, dataset=dataset, bags=("walk",), textures=PKU_TEXTURES) as r:
        assert dataset_rank1(r, OWNER) == OWNER, "the model misses the owner on the data set itself"
        r.start()
        r.enroll()
        r.play("walk")
        assert_owner_identified(*owner_and_stranger_decisions(r))


def test_graph_on_an_estimated_rig_file_identifies_and_measures_heights(tmp_path):
    """The walk rendered with calibration error (sim/realism.py: the bag advertises the estimated
    rig in CameraInfo and TF) and every node given the estimated rig file, its mounting included:
    reid_node and disparity_node still pair their inputs, the owner is identified and the heights
    are within the filter's 3 sigma and the ideal person's model bias plus what the drawn mounting
    error moves a head at that depth."""
    with replay_session(tmp_path, bags=("walk",), calibration_error=True) as r:
        errors = r.walk.calibration_errors
        assert abs(errors["pitch_deg"]) > 0.05, errors  # the mounting is not the rendered one
        r.start()
        r.enroll()
        r.play("walk")
        assert_owner_identified(*owner_and_stranger_decisions(r))
        truth = r.truth["walk"].heights
        checked = Counter()
        for person, h in walk_heights(r):
            depth = float(np.hypot(h.head.x, h.head.z))
            low, high = model_bias_bounds(truth[person], r.rig.mounting.height_m, depth)
            mounting = depth * math.radians(abs(errors["pitch_deg"])) + abs(errors["height_mm"]) / 1e3
            assert -low - 3 * h.sigma - mounting <= h.height - truth[person] <= high + 3 * h.sigma + mounting, \
                (person, h.height, h.sigma, truth[person], depth, low, high, mounting)
            checked[person] += 1
        assert checked[OWNER] >= 10 and checked[STRANGER] >= 10, checked
