"""Whole-graph benchmark from a replayed bag: config/graph.yaml's nodes on 3 people, no rendering.

``bench_graph`` renders (once) a bag of a scenario with three people walking at 4-10 m on the
default rig scaled by ``scale`` (1.0 = the reference 1936x1216 hardware, rgb8), then, for each
run, each detector and each mode, starts the graph of config/graph.yaml without camera_node
(dewarp, ROI disparity, detector (the default backend, ``stereo``; ``groundtruth``: the
ablation with the simulator's true boxes through ``backend: external``), reid per view with a
gallery, height with the gate on, fusion) on a domain of its own, enrols the people, and climbs
a rate ladder: for each input rate in increasing order it replays the bag with ``bifocal_bag
play --loop --restamp --rate`` (each rate's play restamped past the previous one) so the pairs
arrive at that rate. Modes: ``processes`` (one process per node, as bifocal_graph) and
``composed`` (the same nodes in one bifocal_container, as bifocal_graph --composed); further
detectors (``beside``) are measured in the same run, alternating. Measured per rate over
``seconds`` after a warm-up:

* identities/s: distinct stamps of ``persons/identities`` arriving at an observer,
* latency from a frame's publication (its ``rectilinear/camera_info``, published with the
  image, arriving at the observer) to its identities' arrival, p50 / p95,
* dropped share: input pairs (camera_info stamps) without identities within 1 s,
* per process: CPU % (utime + stime, reliability/procstats.py, over the window), the graph's
  CPU per input pair, and resident memory at the end (VmRSS); the bag player is reported apart
  (it is the cameras),
* where frames are lost inside the nodes: per second, the counters of every pairing and
  newest-wins status on ``/diagnostics`` (messages received and unpaired per input, sets paired,
  sets submitted, processed and dropped as stale),
* what rclpy's serialisation and copies cost per frame on the image hops (bench/transport.py
  ``hop_costs`` with the running graph's subscriber counts).

A rate is sustainable when the player delivered it (``DELIVERED_SHARE``) and the graph drops at
most ``SUSTAINED_DROP`` of the pairs; the
highest sustainable rate of each mode is reported with its identities/s, latencies, CPU and
memory, medians over the runs, and the ratios composed / processes. ``graph_nodes`` /
``write_rig_files`` are shared with test/test_graph_replay.py.
"""
from __future__ import annotations

import dataclasses
import os
import shutil
import subprocess
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import yaml

from bifocal_reid_ros.bench.transport import GRAPH_IMAGE_HOPS, hop_costs
from bifocal_reid_ros.bench.domains import acquire_domain_id
from bifocal_reid_ros.graph import (GROUNDTRUTH_ABLATION, GraphRunner, NodeSpec, composed, exit_reason, graph_remaps,
                                    load_graph, read_graph)
from bifocal_reid_ros.reliability.procstats import cpu_s, rss_kib
from bifocal_reid_ros.ros_io.image import encodings_from
from bifocal_reid_ros.rectify.stereo_rectify import default_rectified_size, native_focal_px
from bifocal_reid_ros.rig.rig import Mounting, default_rig, load_rig, save_rig
from bifocal_reid_ros.sim.render import scaled_rig

# graph.yaml at the reference resolution: dewarped view 1280x960 (120 deg), the rectified
# pair at dewarp_node's default (the fisheye's scale, 968x608).
DEWARP_SIZE = (1280, 960)
ROBOT_MOUNTING = Mounting(1.2, 0.0)
GRAPH_FILE = Path(__file__).resolve().parents[2] / "config" / "graph.yaml"
# The graph's topics: its remaps of the generic names (disparity_node, reid_node).
REMAPS = graph_remaps(GRAPH_FILE)
# disparity_node as the graph runs it: ROI mode and its matcher settings.
DISPARITY_PARAMS = next(spec.params for spec in load_graph(GRAPH_FILE) if spec.label == "disparity_node")


def write_rig_files(folder: Path, scale: float, mounting: Mounting = ROBOT_MOUNTING) -> tuple[Path, Path]:
    """Write the rig and view files of a scaled rig.

    (rig file, view file) in ``folder``: the default rig scaled by ``scale`` with ``mounting``,
    and the dewarped view size scaled alike (dewarp_node's dewarp.*; the nodes downstream read
    the view from its CameraInfo). The rectified pair follows the rig by default.
    """
    rig = dataclasses.replace(default_rig() if scale == 1.0 else scaled_rig(default_rig(), scale), mounting=mounting)
    rig_file = folder / "rig.yaml"
    save_rig(rig, rig_file)
    view = {"dewarp": {"width": round(DEWARP_SIZE[0] * scale), "height": round(DEWARP_SIZE[1] * scale)}}
    view_file = folder / "views.yaml"
    view_file.write_text(yaml.safe_dump({"/**": {"ros__parameters": view}}))
    return rig_file, view_file


# The simulator's true boxes as detector_node's external input.
GROUNDTRUTH_DETECTIONS = {f"{v}/external/detections": f"{v}/groundtruth/detections" for v in ("fisheye", "rectilinear")}


def default_detector() -> str:
    """Return detector_node's backend in config/graph.yaml (its ``detector`` launch argument's default)."""
    from ament_index_python.packages import get_package_share_directory

    graph = Path(get_package_share_directory("bifocal_reid_ros")) / "config" / "graph.yaml"
    return read_graph(graph).arguments["detector"].default


def graph_nodes(rig_file: Path, view_file: Path, gallery: Path, camera: dict | None = None,
                owner_id: str = "owner", reid: dict | None = None, detector: str = "stereo",
                detector_params: dict | None = None) -> list[NodeSpec]:
    """Return the nodes of config/graph.yaml with the given rig and view files (every node gets both).

    ``camera``: camera_node parameters, or None for no camera (a bag feeds the graph);
    ``detector``: detector_node's backend, or ``groundtruth`` for the ablation with the true boxes;
    ``detector_params``: further detector_node parameters.
    """
    files = [rig_file, view_file]
    reid = dict(reid or {}, gallery=str(gallery))
    nodes = [NodeSpec("camera_node", dict(camera), files)] if camera is not None else []
    truth = detector == GROUNDTRUTH_ABLATION  # the external backend on the bag's true boxes
    detector_spec = NodeSpec("detector_node", {**(detector_params or {}), "backend": "external" if truth else detector},
                             files, remaps=dict(GROUNDTRUTH_DETECTIONS) if truth else {})
    nodes += [
        NodeSpec("dewarp_node", {}, files),
        NodeSpec("disparity_node", dict(DISPARITY_PARAMS), files,
                 remaps=REMAPS["disparity_node"]),
        detector_spec,
        NodeSpec("reid_node", dict(reid, view="fisheye"), files, "reid_fisheye", REMAPS["reid_fisheye"]),
        NodeSpec("reid_node", dict(reid, view="rectilinear"), files, "reid_rectilinear", REMAPS["reid_rectilinear"]),
        NodeSpec("height_node", {}, files),
        NodeSpec("fusion_node", {"owner_id": owner_id, "gallery": str(gallery)}, files),
    ]
    return nodes


def write_graph_file(path: Path, nodes: list[NodeSpec]) -> Path:
    """Write the nodes as a graph file (load_graph format) next to their params files."""
    entries = []
    for spec in nodes:
        entry = {"executable": spec.executable, "params": spec.params,
                 "params_files": [os.path.relpath(f, path.parent) for f in spec.params_files]}
        if spec.name:
            entry["name"] = spec.name
        if spec.remaps:
            entry["remaps"] = spec.remaps
        entries.append(entry)
    path.write_text(yaml.safe_dump({"nodes": entries}, sort_keys=False))
    return path


# Three people at 4-10 m in front of a robot-height rig, all in both views' field of view.
BENCH_SCENARIO = """# bench_graph: three people walking at 4-10 m (written by bifocal_reid_ros/bench/graph.py)
rig: {{file: rig.yaml}}
duration_s: 600.0
rate_hz: {rate}
lux: 500.0
seed: 11
people:
  - {{id: owner, texture: procedural, height_m: 1.75, waypoints: [[4.0, 0.5], [9.0, 0.5]], speed_mps: 1.0,
     mode: back_and_forth}}
  - {{id: p1, texture: procedural, height_m: 1.65, waypoints: [[6.0, -2.2], [6.0, 1.8]], speed_mps: 0.8,
     mode: back_and_forth}}
  - {{id: p2, texture: procedural, height_m: 1.85, waypoints: [[10.0, 2.5], [7.5, -2.5]], speed_mps: 0.9,
     mode: back_and_forth}}
"""
GALLERY_VISITORS = 20
MODES = ("processes", "composed")
# The cameras' topics in the bag, and its true boxes for the ground-truth ablation (the player
# waits for a subscriber on every topic it plays; groundtruth/identities is the test's).
PLAYED = [f"/{cam}/{topic}" for cam in ("fisheye", "rectilinear") for topic in ("image_raw", "camera_info")] + \
    ["/tf_static"]
PLAYED_GROUNDTRUTH = [f"/{cam}/groundtruth/detections" for cam in ("fisheye", "rectilinear")]
SUSTAINED_DROP = 0.02   # a rate is sustained when at most this share of the pairs has no identities
DELIVERED_SHARE = 0.9   # ... and the player delivered at least this share of the rate asked for
LATE_S = 1.0            # identities later than this after their frame count as dropped
TARGETS = {"identities_hz": 10.0, "latency_p50_ms": 100.0, "latency_p95_ms": 200.0}


def render_bag(folder: Path, rate_hz: float, seconds: float, encoding: str = "rgb8") -> tuple[Path, Path]:
    """(bag, scenario): the 3-person scenario on ``folder``'s rig.yaml rendered for ``seconds``."""
    scenario = folder / "three_people.yaml"
    scenario.write_text(BENCH_SCENARIO.format(rate=float(rate_hz)))
    bag = folder / "three_people_bag"
    subprocess.run([shutil.which("bifocal_sim"), "bag", str(scenario), "-o", str(bag), "--encoding", encoding,
                    "--frames", str(round(seconds * rate_hz))], check=True, capture_output=True, text=True)
    return bag, scenario


def _group_pids(pgid: int) -> list[int]:
    """Return the processes of the process group ``pgid`` (a node and anything it started)."""
    pids = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                fields = Path(f"/proc/{entry}/stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[2]) == pgid:  # fields after the name: state ppid pgrp ...
                pids.append(int(entry))
    return pids


def _total(function, pids) -> float:
    total = 0.0
    for pid in pids:
        try:
            total += function(pid)
        except (OSError, ValueError):  # ended meanwhile
            pass
    return total


class _Observer:
    """Observer that records the arrivals of the graph's small outputs and input pairs.

    Arrival times and stamps of the graph's small outputs and of the input pairs (their
    camera_info), on its own context; no image is subscribed, so it adds little load.
    """

    TOPICS = {"persons/identities": "IdentityArray", "persons/heights": "PersonHeightArray",
              "fisheye/reid": "ReIdResultArray", "rectilinear/reid": "ReIdResultArray",
              "rectilinear/detections": "PersonDetectionArray", "rectilinear/camera_info": None}

    def __init__(self, domain_id: int):
        from diagnostic_msgs.msg import DiagnosticArray
        from sensor_msgs.msg import CameraInfo

        import bifocal_reid_msgs.msg as msgs
        from bifocal_reid_ros.ros_io.background import BackgroundNode
        from bifocal_reid_ros.ros_io.qos import SENSOR_SUBSCRIBER

        self._background = BackgroundNode("bench_graph_observer", domain_id)
        self.node = self._background.node
        self.lock = threading.Lock()
        self.arrivals = {topic: [] for topic in self.TOPICS}  # (arrival wall time, stamp [ns])
        for topic, type_name in self.TOPICS.items():
            msg_type = CameraInfo if type_name is None else getattr(msgs, type_name)
            self.node.create_subscription(msg_type, topic, lambda m, t=topic: self._on(t, m), SENSOR_SUBSCRIBER)
        self.counters: dict[str, dict[str, float]] = {}  # the newest counts per diagnostics status
        self.node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diagnostics, 50)

    def _on_diagnostics(self, msg):
        with self.lock:
            for status in msg.status:
                if status.name.endswith(COUNTED_STATUSES):
                    self.counters[status.name] = {kv.key: float(kv.value) for kv in status.values
                                                  if kv.key.startswith(COUNTED_VALUES)}

    def counts(self) -> dict:
        """Return a copy of the newest counters per counted status."""
        with self.lock:
            return {name: dict(values) for name, values in self.counters.items()}

    def _on(self, topic, msg):
        now = time.time()
        stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        with self.lock:
            self.arrivals[topic].append((now, stamp))

    def window(self, topic, start, end):
        with self.lock:
            return [(a, s) for a, s in self.arrivals[topic] if start <= a < end]

    def call(self, srv_type, service, request, timeout=60.0):
        client = self.node.create_client(srv_type, service)
        if not client.wait_for_service(timeout_sec=timeout):
            raise RuntimeError(f"{service} not available")
        future = client.call_async(request)
        deadline = time.monotonic() + timeout
        while not future.done() and time.monotonic() < deadline:
            time.sleep(0.05)
        if not future.done():
            raise RuntimeError(f"{service}: no answer in {timeout} s")
        return future.result()

    def close(self):
        self._background.close()


def _enroll(observer: _Observer, scenario_path: Path) -> int:
    """Enrol the scenario's people and procedural visitors into the shared gallery.

    The scenario's people (their textures and true heights: fusion's height gate is on)
    plus procedural visitors without a height, into the shared gallery.
    """
    from bifocal_reid_msgs.srv import Enroll

    from bifocal_reid_ros.ros_io.image import array_to_image
    from bifocal_reid_ros.sim.scenario import load_scenario
    from bifocal_reid_ros.sim.textures import procedural_appearance

    scenario = load_scenario(scenario_path)
    people = {p.id: (a.images, p.height_m) for p, a in zip(scenario.people, scenario.appearances)}
    people.update({f"visitor{k}": (procedural_appearance(np.random.default_rng(1000 + k)).images, 0.0)
                   for k in range(GALLERY_VISITORS)})
    for person, (images, height) in people.items():
        request = Enroll.Request(person_id=person, track_id=-1, height=float(height),
                                 height_sigma=0.02 if height else 0.0,
                                 images=[array_to_image(np.ascontiguousarray(i), "rgb8") for i in images])
        result = observer.call(Enroll, "reid_rectilinear/gallery/enroll", request)
        if not result.success:
            raise RuntimeError(f"enrol {person}: {result.message}")
    return len(people)


def _player(bag: Path, rate_hz: float, bag_rate_hz: float, topics: list[str], stamp_offset_s: float) -> NodeSpec:
    offset = ["--stamp-offset", f"{stamp_offset_s:g}"] if stamp_offset_s else []
    return NodeSpec("bifocal_bag", name="bag_player", arguments=[
        "play", str(bag), "--loop", "--restamp", *offset, "--rate", f"{rate_hz / bag_rate_hz:g}",
        "--wait-for-subscribers", "--topics", *topics])


# Where frames are lost inside the nodes: the counters of their pairing and newest-wins statuses
# on /diagnostics (ros_io/diagnostics.py, ros_io/newest.py), as rates over the window.
COUNTED_STATUSES = (": pairing", ": stereo sets")
COUNTED_VALUES = ("received ", "unpaired ", "sets paired", "submitted", "processed", "dropped as stale")


def _count_rates(before: dict, after: dict, seconds: float) -> dict:
    """Return {node status: {counter: per second}} over the window between two counter snapshots."""
    return {name: {key: round((value - before[name].get(key, 0.0)) / seconds, 2) for key, value in values.items()}
            for name, values in sorted(after.items()) if name in before}


# Each rate's play is restamped this far past the previous one: the running graph needs increasing stamps.
LADDER_STAMP_STEP_S = 100000.0


def _player_topics(detector: str) -> list[str]:
    return PLAYED + (PLAYED_GROUNDTRUTH if detector == GROUNDTRUTH_ABLATION else [])


def measure_ladder(mode: str, nodes: list[NodeSpec], graph_file: Path, bag: Path, scenario: Path, rates,
                   bag_rate_hz: float, work: Path, seconds: float, warmup_s: float, echo: bool = False,
                   played: list[str] = PLAYED) -> dict:
    """Measure one graph (``mode``) fed by the bag's ``played`` topics at each of ``rates`` pairs/s in turn.

    The graph is started and its gallery enrolled once; the player is restarted at each rate,
    in increasing order, and every rate is measured over ``seconds`` after ``warmup_s``
    (module docstring). Returns {rate: measurement}.
    """
    domain_id, lock = acquire_domain_id()
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain_id), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               ROS_LOG_DIR=str(work / "ros_log"), RCUTILS_LOGGING_BUFFERED_STREAM="0")
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"  # the observer in this process too
    (work / "gallery.db").unlink(missing_ok=True)
    logs = work / f"logs_{mode}"
    runner = GraphRunner(composed(nodes, graph_file) if mode == "composed" else nodes, logs, env=env, echo=echo)
    observer = None
    results = {}
    try:
        runner.start()
        observer = _Observer(domain_id)
        _enroll(observer, scenario)
        for step, rate_hz in enumerate(sorted(rates)):
            player = GraphRunner([_player(bag, rate_hz, bag_rate_hz, played, step * LADDER_STAMP_STEP_S)],
                                 logs / f"{rate_hz:g}_hz", env=env, echo=echo)
            try:
                player.start()
                results[rate_hz] = _measure_rate(mode, runner, player, observer, seconds, warmup_s,
                                                 first=not results)
            finally:
                player.stop()
    finally:
        if observer is not None:
            observer.close()
        runner.stop()
        lock.close()
    return results


def _measure_rate(mode: str, runner: GraphRunner, player: GraphRunner, observer: _Observer, seconds: float,
                  warmup_s: float, first: bool) -> dict:
    """Measure the running graph over ``seconds`` after the warm-up (the player already started)."""
    if first:
        # A graph too slow to pair any frame with its detections produces no identities at all:
        # after the wait it is measured as it is (0 identities/s, its stage rates show where).
        deadline = time.monotonic() + 120.0
        while not observer.arrivals["persons/identities"] and time.monotonic() < deadline:
            if runner.poll() or player.poll():
                break
            time.sleep(0.2)
    dead = {**runner.poll(), **player.poll()}
    if dead:
        raise RuntimeError(f"{mode} graph: died before its first identities: " + "; ".join(
            f"{n} {exit_reason(c)}" for n, c in dead.items()))
    time.sleep(warmup_s)
    image_subscribers = {t: observer.node.count_subscribers(t) for t in GRAPH_IMAGE_HOPS}
    groups = {name: _group_pids(p.pid) for name, p in {**runner.processes, **player.processes}.items()}
    cpu0 = {name: _total(cpu_s, pids) for name, pids in groups.items()}
    counts0 = observer.counts()
    start_wall, start_mono = time.time(), time.monotonic()
    time.sleep(seconds)
    elapsed = time.monotonic() - start_mono
    counts = _count_rates(counts0, observer.counts(), elapsed)
    end_wall = start_wall + elapsed
    cpu = {name: 100.0 * (_total(cpu_s, pids) - cpu0[name]) / elapsed for name, pids in groups.items()}
    rss = {name: _total(rss_kib, pids) / 1024.0 for name, pids in groups.items()}
    time.sleep(LATE_S)  # identities of the window's last frames
    dead = {**runner.poll(), **player.poll()}
    if dead:
        raise RuntimeError(f"{mode} graph: died during the measurement: {dead}")
    windows = {t: observer.window(t, start_wall, end_wall + LATE_S) for t in observer.TOPICS}
    inputs = {s: a for a, s in windows["rectilinear/camera_info"] if a < end_wall - LATE_S}
    done = {}
    for a, s in windows["persons/identities"]:
        done.setdefault(s, a)  # the first identities of a stamp
    latency = np.array([done[s] - a for s, a in inputs.items() if s in done and done[s] - a <= LATE_S]) * 1000.0
    in_window = [s for a, s in windows["persons/identities"] if a < end_wall]
    player_name = next(iter(player.processes))
    graph_cpu = {n: c for n, c in cpu.items() if n != player_name}
    return {
        "identities_hz": len(set(in_window)) / elapsed,
        "input_hz": len(inputs) / (elapsed - LATE_S),
        "dropped_share": 1.0 - latency.size / len(inputs) if inputs else 1.0,
        "latency_p50_ms": float(np.percentile(latency, 50)) if latency.size else None,
        "latency_p95_ms": float(np.percentile(latency, 95)) if latency.size else None,
        "stage_hz": {t: len({s for a, s in w if a < end_wall}) / elapsed for t, w in windows.items()},
        "cpu_percent": graph_cpu, "rss_mb": {n: r for n, r in rss.items() if n != player_name},
        "graph_cpu_percent": sum(graph_cpu.values()),
        "graph_rss_mb": sum(r for n, r in rss.items() if n != player_name),
        "graph_cpu_ms_per_input_pair": 10.0 * sum(graph_cpu.values()) / (len(inputs) / (elapsed - LATE_S))
        if inputs else None,
        "player_cpu_percent": cpu[player_name], "image_subscribers": image_subscribers,
        "node_counts_hz": counts,
    }


def _median(values):
    values = [v for v in values if v is not None]
    return round(float(np.median(values)), 3) if values else None


def _median_of(runs: list[dict]) -> dict:
    """Per key the median over the runs (nested dicts key by key)."""
    out = {}
    for key, value in runs[0].items():
        if isinstance(value, dict):
            out[key] = _median_of([r.get(key) or {} for r in runs])
        else:
            out[key] = _median([r.get(key) for r in runs])
    return out


def _summary(measured: dict, modes, rates) -> dict:
    """Medians per mode and rate, the highest sustained rate per mode and the composed / processes ratios."""
    out = {"modes": {mode: {f"{rate:g}_hz": _median_of(measured[mode][rate]) for rate in rates} for mode in modes}}
    sustained = {}
    for mode in modes:
        # A rate counts only when the player delivered it: a starved player tests a lower rate.
        ok = [rate for rate in rates if out["modes"][mode][f"{rate:g}_hz"]["dropped_share"] <= SUSTAINED_DROP
              and out["modes"][mode][f"{rate:g}_hz"]["input_hz"] >= DELIVERED_SHARE * rate]
        sustained[mode] = max(ok) if ok else 0.0  # 0: none of the rates tried
    out["highest_sustained_input_hz"] = sustained
    out["at_highest_sustained"] = {
        mode: {key: out["modes"][mode][f"{sustained[mode]:g}_hz"][key]
               for key in ("identities_hz", "latency_p50_ms", "latency_p95_ms", "graph_cpu_percent",
                           "graph_cpu_ms_per_input_pair", "graph_rss_mb")} if sustained[mode] else None
        for mode in modes}
    if set(MODES) <= set(modes):
        out["composed_over_processes"] = {
            f"{rate:g}_hz": {key: _ratio(out["modes"]["composed"][f"{rate:g}_hz"][key],
                                         out["modes"]["processes"][f"{rate:g}_hz"][key])
                             for key in ("identities_hz", "latency_p50_ms", "latency_p95_ms", "graph_cpu_percent",
                                         "graph_cpu_ms_per_input_pair", "graph_rss_mb")} for rate in rates}
    return out


def _detector_name(detector: str) -> str:
    return "external backend on the bag's true boxes (ablation)" if detector == GROUNDTRUTH_ABLATION \
        else f"{detector} backend"


def bench_graph(seconds: float = 10.0, rates=(5.0, 8.0, 10.0, 12.0), runs: int = 1, modes=MODES, scale: float = 1.0,
                bag_rate_hz: float = 10.0, bag_seconds: float = 6.0, warmup_s: float = 4.0,
                echo: bool = False, detector: str | None = None, beside=(),
                detector_params: dict | None = None, encoding: str = "rgb8") -> dict:
    """Measure the graph from a replayed bag on a rate ladder, each mode ``runs`` times (module docstring).

    ``detector``: detector_node's backend, None for config/graph.yaml's default (``groundtruth``:
    the ablation on the bag's true boxes); ``beside``: further backends measured in the same
    run, alternating with it (reported under ``beside``, the same keys); ``detector_params``:
    further detector_node parameters for all of them.
    """
    detectors = [detector or default_detector(), *beside]
    work = Path(tempfile.mkdtemp(prefix="bifocal_bench_graph_"))
    load = [os.getloadavg()[0]]  # the machine is shared: its load says how far to trust the numbers
    try:
        rig_file, view_file = write_rig_files(work, scale)
        rig = load_rig(rig_file)
        rectified = default_rectified_size(rig, native_focal_px(rig))
        bag, scenario = render_bag(work, bag_rate_hz, bag_seconds, encoding)
        graphs = {}
        for name in detectors:
            nodes = graph_nodes(rig_file, view_file, work / "gallery.db", detector=name,
                                detector_params=detector_params)
            graphs[name] = nodes, write_graph_file(work / f"graph_{name}.yaml", nodes)
        measured = {name: {mode: {rate: [] for rate in rates} for mode in modes} for name in detectors}
        for _ in range(runs):  # detectors and modes alternate within a run: all see the same machine load
            for name in detectors:
                for mode in modes:
                    ladder = measure_ladder(mode, *graphs[name], bag, scenario, rates, bag_rate_hz, work, seconds,
                                            warmup_s, echo, _player_topics(name))
                    for rate, result in ladder.items():
                        measured[name][mode][rate].append(result)
                    load.append(os.getloadavg()[0])
    finally:
        shutil.rmtree(work, ignore_errors=True)
    common = {
        "scale": scale, "image": f"{round(1936 * scale)}x{round(1216 * scale)} {encoding}", "people": 3,
        "gallery_people": 3 + GALLERY_VISITORS,
        "disparity": f"ROI mode, rectified {rectified[0]}x{rectified[1]}, " + ", ".join(
            f"{k} {v}" for k, v in DISPARITY_PARAMS.items() if k not in ("roi_mode", "use_sim_time")),
        "bag": f"{bag_seconds:g} s at {bag_rate_hz:g} Hz, looped with restamped stamps", "runs": runs,
        "seconds": seconds, "rates_hz": sorted(rates),
        "ladder": "per mode the graph is started once and the player restarted at each rate, in increasing order",
        "load_avg_1min": {"min": round(min(load), 2), "max": round(max(load), 2)},
        **({"detector_params": detector_params} if detector_params else {}),
    }
    result = {**common, "detector": _detector_name(detectors[0]), **_summary(measured[detectors[0]], modes, rates)}
    if beside:
        result["beside"] = {name: {"detector": _detector_name(name), **_summary(measured[name], modes, rates)}
                            for name in beside}
    # What serialisation and copies cost per frame on the image hops, with the subscriber
    # counts of the running graph (the same in both modes).
    result["image_hops"] = hop_costs(measured[detectors[0]][modes[0]][rates[0]][0]["image_subscribers"])
    result["targets"] = TARGETS
    return result


def _ratio(a, b):
    return round(a / b, 3) if a is not None and b else None


def _detector_param(text: str) -> tuple[str, object]:
    import argparse
    name, sep, value = text.partition("=")
    if not sep or not name:
        raise argparse.ArgumentTypeError(f"{text!r} is not NAME=VALUE")
    return name, yaml.safe_load(value)


def main(argv=None) -> int:
    """Run the graph benchmark and print its result as JSON; return 0."""
    import argparse
    import json
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=10.0, help="measurement window per rate [s]")
    parser.add_argument("--rate", type=float, nargs="+", default=[5.0, 8.0, 10.0, 12.0],
                        help="input pair rates of the ladder [Hz]")
    parser.add_argument("--runs", type=int, default=1, help="runs (medians are reported)")
    parser.add_argument("--modes", nargs="+", choices=MODES, default=list(MODES))
    parser.add_argument("--scale", type=float, default=1.0, help="rig scale (1.0 = 1936x1216)")
    parser.add_argument("--echo", action="store_true", help="forward the nodes' output")
    parser.add_argument("--detector", choices=("stereo", "appearance", GROUNDTRUTH_ABLATION),
                        help="detector_node backend (default: config/graph.yaml's), or groundtruth: the "
                        "ablation with the bag's true boxes")
    parser.add_argument("--beside", nargs="*", default=[], choices=("stereo", "appearance", GROUNDTRUTH_ABLATION),
                        help="backends measured in the same run, alternating with --detector")
    parser.add_argument("--detector-param", action="append", default=[], metavar="NAME=VALUE",
                        type=_detector_param, help="a detector_node parameter (VALUE as YAML, e.g. "
                        "stereo.far_thread=false); repeatable")
    parser.add_argument("--encoding", default="rgb8", choices=encodings_from("rgb8"),
                        help="the bag's image encoding (bayer_rggb8: as a colour GigE camera delivers)")
    args = parser.parse_args(argv)
    print(json.dumps(bench_graph(args.seconds, args.rate, args.runs, args.modes, args.scale, echo=args.echo,
                                 detector=args.detector, beside=args.beside,
                                 detector_params=dict(args.detector_param), encoding=args.encoding),
                     indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
