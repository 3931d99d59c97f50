"""Whole-graph benchmark: config/graph.yaml's nodes live on a simulated scene with 3 people.

``bench_graph(seconds, rate_hz, scale)`` writes a rig file (the default rig, both cameras
scaled by ``scale``; 1.0 = the reference 1936x1216 hardware), a scenario with three people
walking at 4-10 m, and a graph file, starts every node (camera_node rendering the scenario
at ``rate_hz``, dewarp, ROI disparity, ground-truth detector, reid per view with a gallery,
height, fusion) on a domain of its own, and measures for ``seconds``:

* frames per second of ``persons/identities`` (arrival rate at an observer),
* latency from the capture stamp (camera_node stamps with its clock, i.e. wall time) to the
  identity array's arrival, p50 / p95,
* per node: CPU % (utime + stime from /proc/<pid>/stat over the window) and max RSS
  (VmHWM from /proc/<pid>/status),
* the bottleneck: the node with the highest CPU share, and whether it saturates one core.

The graph's stereo settings are graph.yaml's (rectified at half resolution, 64 disparities,
ROI mode) scaled with the rig, so ``scale`` 1.0 is exactly the shipped configuration.
``graph_nodes`` / ``write_rig_files`` are shared with test/test_graph_replay.py.
"""
from __future__ import annotations

import dataclasses
import os
import shutil
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import yaml

from bifocal_reid_ros.graph import GraphRunner, NodeSpec, acquire_domain_id, exit_reason
from bifocal_reid_ros.rectify.stereo_rectify import default_rectified_size, native_focal_px
from bifocal_reid_ros.rig.rig import Mounting, default_rig, load_rig, save_rig
from bifocal_reid_ros.sim.render import scaled_rig

# graph.yaml at the reference resolution: dewarped view 1280x960 (120 deg), the rectified
# pair at dewarp_node's default (the fisheye's scale, 968x608), 64 disparities.
DEWARP_SIZE = (1280, 960)
DISPARITY_RANGE = 64
ROBOT_MOUNTING = Mounting(1.2, 0.0)


def write_rig_files(folder: Path, scale: float, mounting: Mounting = ROBOT_MOUNTING) -> tuple[Path, Path]:
    """(rig file, view file) in ``folder``: the default rig scaled by ``scale`` with ``mounting``,
    and the dewarped view size scaled alike (dewarp_node's dewarp.*; the nodes downstream read
    the view from its CameraInfo). The rectified pair follows the rig by default."""
    rig = dataclasses.replace(default_rig() if scale == 1.0 else scaled_rig(default_rig(), scale), mounting=mounting)
    rig_file = folder / "rig.yaml"
    save_rig(rig, rig_file)
    view = {"dewarp": {"width": round(DEWARP_SIZE[0] * scale), "height": round(DEWARP_SIZE[1] * scale)}}
    view_file = folder / "views.yaml"
    view_file.write_text(yaml.safe_dump({"/**": {"ros__parameters": view}}))
    return rig_file, view_file


# The simulator's true boxes as detector_node's external input.
GROUNDTRUTH_DETECTIONS = {f"{v}/external/detections": f"{v}/groundtruth/detections" for v in ("fisheye", "rectilinear")}


def graph_nodes(rig_file: Path, view_file: Path, gallery: Path, camera: dict | None = None,
                owner_id: str = "owner", reid: dict | None = None) -> list[NodeSpec]:
    """The nodes of config/graph.yaml with the given rig and view files (every node gets both).
    ``camera``: camera_node parameters, or None for no camera (a bag feeds the graph)."""
    files = [rig_file, view_file]
    reid = dict(reid or {}, gallery=str(gallery))
    nodes = [NodeSpec("camera_node", dict(camera), files)] if camera is not None else []
    nodes += [
        NodeSpec("dewarp_node", {}, files),
        NodeSpec("disparity_node", {"roi_mode": True, "disparity_range": DISPARITY_RANGE}, files),
        NodeSpec("detector_node", {"backend": "external"}, files, remaps=GROUNDTRUTH_DETECTIONS),
        NodeSpec("reid_node", dict(reid, view="fisheye"), files, "reid_fisheye"),
        NodeSpec("reid_node", dict(reid, view="rectilinear"), files, "reid_rectilinear"),
        NodeSpec("height_node", {}, files),
        NodeSpec("fusion_node", {"owner_id": owner_id, "gallery": str(gallery)}, files),
    ]
    return nodes


def write_graph_file(path: Path, nodes: list[NodeSpec]) -> Path:
    """The nodes as a graph file (load_graph format) next to their params files."""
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
def _group_pids(pgid: int) -> list[int]:
    """Processes of the process group ``pgid`` (a node and anything it started)."""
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


def _cpu_ticks(pids) -> int:
    total = 0
    for pid in pids:
        try:
            fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        total += int(fields[11]) + int(fields[12])  # utime, stime
    return total


def _max_rss_mb(pids) -> float:
    best = 0
    for pid in pids:
        try:
            for line in Path(f"/proc/{pid}/status").read_text().splitlines():
                if line.startswith("VmHWM:"):
                    best = max(best, int(line.split()[1]))
        except OSError:
            continue
    return best / 1024.0


class _Observer:
    """Arrival times and capture stamps of the graph's outputs, on its own context."""

    TOPICS = {"persons/identities": "IdentityArray", "persons/heights": "PersonHeightArray",
              "fisheye/reid": "ReIdResultArray", "rectilinear/reid": "ReIdResultArray",
              "rectilinear/detections": "PersonDetectionArray", "rectilinear/camera_info": None,
              "stereo/disparity": "DisparityImage"}

    def __init__(self, domain_id: int):
        from sensor_msgs.msg import CameraInfo
        from stereo_msgs.msg import DisparityImage

        import bifocal_reid_msgs.msg as msgs
        from bifocal_reid_ros.ros_io.background import BackgroundNode
        from bifocal_reid_ros.ros_io.qos import SENSOR_SUBSCRIBER

        self._background = BackgroundNode("bench_graph_observer", domain_id)
        self.node = self._background.node
        self.lock = threading.Lock()
        self.arrivals = {topic: [] for topic in self.TOPICS}  # (arrival wall time, stamp [s])
        for topic, type_name in self.TOPICS.items():
            msg_type = CameraInfo if type_name is None else \
                DisparityImage if type_name == "DisparityImage" else getattr(msgs, type_name)
            self.node.create_subscription(msg_type, topic, lambda m, t=topic: self._on(t, m), SENSOR_SUBSCRIBER)

    def _on(self, topic, msg):
        now = time.time()
        stamp = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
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
    """The scenario's people (their textures) plus procedural visitors, into the shared gallery."""
    from bifocal_reid_msgs.srv import Enroll

    from bifocal_reid_ros.ros_io.image import array_to_image
    from bifocal_reid_ros.sim.scenario import load_scenario
    from bifocal_reid_ros.sim.textures import procedural_appearance

    scenario = load_scenario(scenario_path)
    people = {p.id: a.images for p, a in zip(scenario.people, scenario.appearances)}
    people.update({f"visitor{k}": procedural_appearance(np.random.default_rng(1000 + k)).images
                   for k in range(GALLERY_VISITORS)})
    for person, images in people.items():
        request = Enroll.Request(person_id=person, track_id=-1,
                                 images=[array_to_image(np.ascontiguousarray(i), "rgb8") for i in images])
        result = observer.call(Enroll, "reid_rectilinear/gallery/enroll", request)
        if not result.success:
            raise RuntimeError(f"enrol {person}: {result.message}")
    return len(people)


def _rate(arrivals, seconds) -> float:
    return len(arrivals) / seconds


def bench_graph(seconds: float = 60.0, rate_hz: float = 5.0, scale: float = 1.0, warmup_s: float = 8.0,
                echo: bool = False) -> dict:
    """Run the whole graph live on the 3-person scenario and measure it (module docstring)."""
    work = Path(tempfile.mkdtemp(prefix="bifocal_bench_graph_"))
    domain_id, lock = acquire_domain_id()
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain_id), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               ROS_LOG_DIR=str(work / "ros_log"), RCUTILS_LOGGING_BUFFERED_STREAM="0")
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"  # the observer in this process too
    rig_file, view_file = write_rig_files(work, scale)
    rig = load_rig(rig_file)
    rectified = default_rectified_size(rig, native_focal_px(rig))
    scenario = work / "three_people.yaml"
    scenario.write_text(BENCH_SCENARIO.format(rate=float(rate_hz)))
    nodes = graph_nodes(rig_file, view_file, work / "gallery.db",
                        camera={"sim.scenario": str(scenario), "rate_hz": float(rate_hz)})
    write_graph_file(work / "graph.yaml", nodes)
    runner = GraphRunner(nodes, work / "logs", env=env, echo=echo)
    observer = None
    try:
        runner.start()
        observer = _Observer(domain_id)
        gallery = _enroll(observer, scenario)
        deadline = time.monotonic() + 120.0
        while not observer.arrivals["persons/identities"] and time.monotonic() < deadline:
            if runner.poll():
                break
            time.sleep(0.2)
        dead = runner.poll()
        if dead or not observer.arrivals["persons/identities"]:
            raise RuntimeError("graph produced no identities: " + "; ".join(
                f"{n} {exit_reason(c)}: {runner.log_tail(n, 5)}" for n, c in dead.items()))
        time.sleep(warmup_s)
        groups = {name: _group_pids(p.pid) for name, p in runner.processes.items()}
        tick = os.sysconf("SC_CLK_TCK")
        cpu0 = {name: _cpu_ticks(pids) for name, pids in groups.items()}
        start_wall, start_mono = time.time(), time.monotonic()
        time.sleep(seconds)
        elapsed = time.monotonic() - start_mono
        end_wall = start_wall + elapsed
        cpu = {name: 100.0 * (_cpu_ticks(pids) - cpu0[name]) / tick / elapsed for name, pids in groups.items()}
        rss = {name: _max_rss_mb(pids) for name, pids in groups.items()}
        dead = runner.poll()
        windows = {t: observer.window(t, start_wall, end_wall) for t in observer.TOPICS}
    finally:
        if observer is not None:
            observer.close()
        runner.stop()
        lock.close()
        shutil.rmtree(work, ignore_errors=True)
    latency = np.array([a - s for a, s in windows["persons/identities"]]) * 1000.0
    per_node = {name: {"cpu_percent": round(cpu[name], 1), "max_rss_mb": round(rss[name], 1)} for name in cpu}
    bottleneck = max(cpu, key=cpu.get)
    fps = _rate(windows["persons/identities"], elapsed)
    result = {
        "scale": scale, "image": f"{round(1936 * scale)}x{round(1216 * scale)}", "people": 3,
        "gallery_people": gallery, "rate_hz_requested": rate_hz, "seconds": round(elapsed, 1),
        "disparity": f"ROI mode, rectified {rectified[0]}x{rectified[1]}, {DISPARITY_RANGE} disparities",
        "identities_fps": round(fps, 2),
        "stage_fps": {t: round(_rate(w, elapsed), 2) for t, w in windows.items()},
        "stage_latency_p50_ms": {t: round(float(np.median([1000.0 * (a - s) for a, s in w])), 1) if w else None
                                 for t, w in windows.items()},
        "latency_ms": {"p50": round(float(np.percentile(latency, 50)), 1) if latency.size else None,
                       "p95": round(float(np.percentile(latency, 95)), 1) if latency.size else None,
                       "samples": int(latency.size)},
        "nodes": per_node,
        "bottleneck": {"node": bottleneck, "cpu_percent": round(cpu[bottleneck], 1),
                       "total_cpu_percent": round(sum(cpu.values()), 1), "cores": os.cpu_count()},
        "nodes_died": {n: exit_reason(c) for n, c in dead.items()},
        "targets": {"fps": 5.0, "latency_p50_ms": 300.0},
    }
    result["meets_targets"] = bool(fps >= 0.95 * 5.0 and latency.size and np.percentile(latency, 50) <= 300.0)
    return result


def main(argv=None) -> int:
    import argparse
    import json
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=60.0, help="measurement window [s]")
    parser.add_argument("--rate", type=float, nargs="+", default=[5.0], help="camera pair rate(s) to try [Hz]")
    parser.add_argument("--scale", type=float, default=1.0, help="rig scale (1.0 = 1936x1216)")
    parser.add_argument("--echo", action="store_true", help="forward the nodes' output")
    args = parser.parse_args(argv)
    results = [bench_graph(args.seconds, rate, args.scale, echo=args.echo) for rate in args.rate]
    print(json.dumps(results if len(results) > 1 else results[0], indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
