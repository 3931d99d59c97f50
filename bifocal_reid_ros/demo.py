"""`make demo`: the whole graph on its embedded defaults, fed by the rig simulator.

Runs config/graph.yaml (camera_node rendering a person walking 2 m -> 25 m -> 2 m in front
of a robot-height rig -> dewarp -> disparity (ROI) -> detector (stereo backend; ``--detector groundtruth`` for
the ablation with the simulator's true boxes) -> reid
per view -> height -> fusion) under realistic conditions (config/scenarios/robot_walk_realistic.yaml:
calibration error, advertised by camera_node in CameraInfo and TF, an articulated walking
owner with hair and shoe soles, a stature drawn from the population, sensor noise; ``--ideal``
is the ablation with the ideal simulator, robot_walk.yaml). Every node is given the scenario's
estimated rig as its rig file (``rig`` launch argument), as a robot's calibration file would
hold it: the mounting the detector, height and fusion nodes read carries the error too.
With ../shared/data present the people wear PKU-Reid
identities and the gallery holds 20 of them (camera-01 images) besides the owner;
otherwise people are procedural and the owner is enrolled from its live track. The height
gate is on: fusion_node reads the gallery's heights. The owner's height is the stereo
measurement of its live track (stored by the live-track enrolment; with PKU images the
owner's samples stay the camera-01 images and the measured height is given through Enroll),
never the simulator's true height; the other gallery people have no height, as a robot
would not know theirs. Prints one line per second, then the summary: the share of the frames
showing the owner (ground truth) on which the graph names it, the gallery and track heights
against the owner's true stature (bias and spread), and a per-track table (true id, decided id,
paths, height vs truth); writes them, plots and a bag of the run's low-rate topics into --out.
"""
import argparse
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter, defaultdict
from pathlib import Path

import numpy as np
from ament_index_python.packages import get_package_share_directory
from bifocal_reid_msgs.msg import IdentityArray, PersonDetectionArray, PersonHeightArray
from bifocal_reid_msgs.srv import Enroll

from bifocal_reid_ros.capture.pair_source import simulated_scenario
from bifocal_reid_ros.graph import GROUNDTRUTH_ABLATION, GraphRunner, exit_reason, load_graph, simulator_arguments
from bifocal_reid_ros.perception.detection import iou_matrix
from bifocal_reid_ros.reliability.common import use_gallery
from bifocal_reid_ros.rig.rig import save_rig
from bifocal_reid_ros.ros_io.background import BackgroundNode
from bifocal_reid_ros.ros_io.detections import detections_from_array
from bifocal_reid_ros.ros_io.image import array_to_image
from bifocal_reid_ros.ros_io.qos import SENSOR_SUBSCRIBER
from bifocal_reid_ros.ros_io.sync import stamp_key
from bifocal_reid_ros.sim.textures import dataset_identities, gallery_images, procedural_appearance

REPO = Path(__file__).resolve().parents[1]
PKU = REPO.parent / "shared" / "data" / "reid" / "pku_reid_62"
OWNER = "owner"
DISTRACTORS = 20  # gallery people besides the owner
DISTANCE_BANDS_M = ((0.0, 10.0), (10.0, 30.0))  # track heights reported per band of distance ahead
RECORDED = ["persons/identities", "persons/heights", "groundtruth/identities", "rectilinear/detections",
            "fisheye/detections", "rectilinear/groundtruth/detections"]


class Observer:
    """Follows identities and ground truth; maps track ids to true people by box overlap."""

    def __init__(self):
        self._background = BackgroundNode("demo_observer")
        self.node = self._background.node
        self.lock = threading.Lock()
        self.frames = 0
        self.tracks = defaultdict(lambda: {"truth": Counter(), "decided": Counter(), "paths": [], "heights": []})
        self.truth_heights = {}
        self._truth_boxes, self._detections, self.latest = {}, {}, None
        self.seen_tracks, self.names = set(), {}
        self.measured = {}  # track id -> latest filtered (height, sigma, measurements) from height_node
        # Per frame stamp, from the start of the measurement (after enrolment): the owner in the
        # ground truth, frames with a decision, frames naming the owner, frames rejecting by height.
        self.counting = False
        self.owner_visible, self.decided, self.owner_named, self.height_rejected = set(), set(), set(), set()
        self.gallery_height = None  # (height, sigma) the owner was enrolled with
        sub = self.node.create_subscription
        sub(PersonHeightArray, "persons/heights", self._on_heights, SENSOR_SUBSCRIBER)
        sub(IdentityArray, "persons/identities", self._on_identities, SENSOR_SUBSCRIBER)
        sub(IdentityArray, "groundtruth/identities", self._on_truth, SENSOR_SUBSCRIBER)
        sub(PersonDetectionArray, "rectilinear/groundtruth/detections",
            lambda m: self._on_boxes(m, self._truth_boxes), SENSOR_SUBSCRIBER)
        sub(PersonDetectionArray, "rectilinear/detections", lambda m: self._on_boxes(m, self._detections),
            SENSOR_SUBSCRIBER)

    def _on_truth(self, msg):
        with self.lock:
            for i in msg.identities:
                self.names[i.track_id] = i.person_id
                self.truth_heights[i.person_id] = i.height
                if self.counting and i.person_id == OWNER:
                    self.owner_visible.add(stamp_key(msg.header))

    def start_counting(self):
        """Count the owner's frames from now on (the gallery is complete)."""
        with self.lock:
            self.counting = True

    def _on_heights(self, msg):
        with self.lock:
            for h in msg.heights:
                self.measured[h.track_id] = (h.height, h.sigma, h.num_measurements)

    def measured_height(self, track_id: int, timeout_s: float, min_measurements: int = 5):
        """Return the track's filtered stereo height once it combines ``min_measurements``, else None."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            with self.lock:
                found = self.measured.get(track_id)
            if found and found[2] >= min_measurements:
                return found
            time.sleep(0.2)
        return None

    def _on_boxes(self, msg, store):
        with self.lock:
            if store is self._detections:
                self.seen_tracks.update(d.track_id for d in msg.detections)
            store[stamp_key(msg.header)] = detections_from_array(msg)
            for old in sorted(store)[:-20]:
                del store[old]
            key = stamp_key(msg.header)
            if key in self._truth_boxes and key in self._detections:
                self._match(self._truth_boxes.pop(key), self._detections.pop(key))

    def _match(self, truth, detections):
        if not truth or not detections:
            return
        iou = iou_matrix([d[1] for d in detections], [t[1] for t in truth])
        for row, (track_id, _, _) in enumerate(detections):
            best = int(np.argmax(iou[row]))
            if iou[row, best] > 0.5:
                self.tracks[track_id]["truth"][self.names.get(truth[best][0], "?")] += 1

    def first_track(self, timeout_s: float) -> int:
        """Return the first track id the detector publishes (the scenario starts with the owner alone)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            with self.lock:
                if self.seen_tracks:
                    return min(self.seen_tracks)
            time.sleep(0.2)
        return -1

    def _on_identities(self, msg):
        with self.lock:
            self.frames += 1
            self.latest = msg
            key = stamp_key(msg.header)
            if self.counting:
                self.decided.add(key)
            for i in msg.identities:
                track = self.tracks[i.track_id]
                track["decided"][i.person_id or "unknown"] += 1
                if not track["paths"] or track["paths"][-1] != i.path:
                    track["paths"].append(i.path)
                if self.counting and i.person_id == OWNER:
                    self.owner_named.add(key)
                if self.counting and i.num_rejected_by_height:
                    self.height_rejected.add(key)  # only the owner has a gallery height
                if np.isfinite(i.height) and self.counting:
                    # Positions are in the base frame (x forward, on the ground): distance = x.
                    track["heights"].append((time.monotonic(), i.position.x, i.height, i.height_sigma))

    def enroll(self, service: str, person_id: str, images=None, track_id: int = -1, timeout_s: float = 60.0,
               height=(0.0, 0.0)):
        """Enrol ``person_id`` through ``service`` from ``images`` or a live track; return the outcome as text.

        The text says "ok" or "failed" with the service's message, or why no answer came.
        """
        client = self.node.create_client(Enroll, service)
        if not client.wait_for_service(timeout_sec=timeout_s):
            return f"{service} not available"
        request = Enroll.Request(person_id=person_id, track_id=track_id, num_samples=5, timeout_s=timeout_s,
                                 images=[array_to_image(np.ascontiguousarray(img), "rgb8") for img in images or []],
                                 height=float(height[0]), height_sigma=float(height[1]))
        future = client.call_async(request)
        deadline = time.monotonic() + timeout_s + 15
        while not future.done() and time.monotonic() < deadline:
            time.sleep(0.1)
        if not future.done():
            return "timed out"
        result = future.result()
        stored = f"; gallery height {result.height:.3f} ± {result.height_sigma:.3f} m" \
            if np.isfinite(result.height) else "; no height in the gallery"
        if result.success and person_id == OWNER and np.isfinite(result.height):
            with self.lock:
                self.gallery_height = (result.height, result.height_sigma)
        return f"{'ok' if result.success else 'failed'}: {result.message}{stored}"

    def line(self) -> str:
        """Return a one-line summary of the latest identities."""
        with self.lock:
            if self.latest is None:
                return "waiting for persons/identities ..."
            people = ", ".join(
                f"track {i.track_id}: {i.person_id or 'unknown'} ({i.path}, conf {i.confidence:.2f}"
                + (f", h {i.height:.2f}±{i.height_sigma:.2f} m at x {i.position.x:.1f} m" if np.isfinite(i.height)
                   else "") + ")" for i in self.latest.identities) or "nobody"
            return f"identities #{self.frames}: {people}"

    def summary(self) -> str:
        """Return the owner-identified share and the owner's height errors against its true stature (markdown)."""
        with self.lock:
            visible, decided = self.owner_visible, self.owner_visible & self.decided
            named = self.owner_named & self.owner_visible
            lines = [f"* owner named on {_share(len(named), len(decided))} of the {len(decided)} frames showing it "
                     "that the graph decided (identities published for the frame); "
                     f"{_share(len(named), len(visible))} of all {len(visible)} frames showing it (the others "
                     "were not detected or not processed in time); the height gate rejected the owner on "
                     f"{len(self.height_rejected & visible)} of them"]
            true_h = self.truth_heights.get(OWNER)
            if true_h is None:
                return "\n".join(lines + ["* no ground truth of the owner received"])
            lines.append(f"* owner's true stature {true_h:.3f} m")
            if self.gallery_height:
                h, sigma = self.gallery_height
                lines.append(f"* gallery height (live track at enrolment) {h:.3f} ± {sigma:.3f} m: error "
                             f"{100 * (h - true_h):+.1f} cm")
            rows = [row for t in self.tracks.values() if t["truth"].most_common(1)
                    and t["truth"].most_common(1)[0][0] == OWNER for row in t["heights"]]
            for low, high in DISTANCE_BANDS_M:
                errors = np.array([h - true_h for _, x, h, _ in rows if low <= x < high])
                if errors.size:
                    lines.append(f"* track heights (height_node's filter, every decided frame) at {low:g}–{high:g} m "
                                 f"ahead: bias {100 * errors.mean():+.1f} cm, spread (σ) "
                                 f"{100 * errors.std():.1f} cm, {errors.size} frames")
        return "\n".join(lines)

    def table(self) -> str:
        """Return the markdown table of every track: true id, decisions, paths, height and true height."""
        rows = ["| track | true id | decided (share of frames) | paths over time | last height ± sigma | true height |",
                "|---|---|---|---|---|---|"]
        with self.lock:
            for track_id, t in sorted(self.tracks.items()):
                truth = t["truth"].most_common(1)[0][0] if t["truth"] else "?"
                total = sum(t["decided"].values()) or 1
                decided = ", ".join(f"{p} {100 * n / total:.0f} %" for p, n in t["decided"].most_common(3))
                height = f"{t['heights'][-1][2]:.3f} ± {t['heights'][-1][3]:.3f} m" if t["heights"] else "-"
                true_h = self.truth_heights.get(truth)
                rows.append(f"| {track_id} | {truth} | {decided} | {' -> '.join(t['paths'])} | {height} | "
                            f"{'-' if true_h is None else f'{true_h:.2f} m'} |")
        return "\n".join(rows)

    def plot(self, path: Path):
        """Plot each track's stereo height against distance, with the true heights dashed, into ``path``."""
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        fig, ax = plt.subplots(figsize=(7, 4))
        with self.lock:
            for track_id, t in sorted(self.tracks.items()):
                if not t["heights"]:
                    continue
                z, h, s = (np.array([row[k] for row in t["heights"]]) for k in (1, 2, 3))
                ax.errorbar(z, h, yerr=s, fmt=".", alpha=0.6, label=f"track {track_id} (filtered, ±1σ)")
            for name, true_h in self.truth_heights.items():
                ax.axhline(true_h, linestyle="--", color="k", linewidth=0.8)
        ax.set_xlabel("distance ahead x [m]")
        ax.set_ylabel("height [m]")
        ax.set_title("demo: stereo height of each track vs truth (dashed)")
        ax.legend(fontsize=7)
        fig.tight_layout()
        fig.savefig(path, dpi=110)
        plt.close(fig)

    def close(self):
        """Stop the observer's background node."""
        self._background.close()


def _share(part: int, whole: int) -> str:
    return f"{100 * part / whole:.1f} %" if whole else "–"


def train_model(dataset: Path, exclude: set, work: Path) -> Path:
    """LOMO+XQDA trained on the PKU identities that are neither rendered nor in the gallery."""
    subset = work / "train_ids"
    subset.mkdir()
    for person in dataset_identities(dataset):
        if person not in exclude:
            (subset / person).symlink_to(dataset / person, target_is_directory=True)
    model = work / "lomo_xqda.npz"
    subprocess.run([shutil.which("bifocal_train"), str(subset), "--feature", "lomo", "-o", str(model)],
                   check=True, capture_output=True)
    return model


def demo_nodes(graph: Path, scenario_path: Path, scenario, detector: str, work: Path) -> list:
    """Return the graph's nodes on the simulator, every one given the scenario's calibration as its rig file.

    The rig file (written into ``work``) is the rig the estimating side knows: with the
    scenario's calibration error the estimated one, otherwise the rendered one.
    """
    rig_file = work / "rig.yaml"
    save_rig(scenario.advertised_rig, rig_file)
    return load_graph(graph, {**simulator_arguments(scenario_path, detector), "rig": str(rig_file)})


def main(argv=None) -> int:
    """Run the demo: the graph on the simulated walk, enrolment, a report; return the exit code (1 if a node died)."""
    share = Path(get_package_share_directory("bifocal_reid_ros"))
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--graph", type=Path, default=share / "config" / "graph.yaml")
    scenarios = share / "config" / "scenarios"
    which = parser.add_mutually_exclusive_group()
    which.add_argument("--scenario", type=Path, default=scenarios / "robot_walk_realistic.yaml",
                       help="what camera_node renders (the graph's scenario launch argument; default: the walk "
                            "under realistic conditions)")
    which.add_argument("--ideal", action="store_const", dest="scenario", const=scenarios / "robot_walk.yaml",
                       help="ablation: the ideal simulator (robot_walk.yaml: exact calibration, rigid cylinders, "
                            "the listed stature, ideal sensor)")
    parser.add_argument("--seconds", type=float, default=150.0, help="how long to run after enrolment")
    parser.add_argument("--out", type=Path, default=Path("demo_output"))
    parser.add_argument("--procedural", action="store_true", help="procedural people even if PKU data exists")
    parser.add_argument("--detector", choices=("stereo", "appearance", GROUNDTRUTH_ABLATION), default="stereo",
                        help="detector_node backend that finds people in the images (default stereo), or "
                             f"{GROUNDTRUTH_ABLATION}: the ablation with the simulator's true boxes as detections")
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp(prefix="bifocal_demo_"))
    dataset = PKU if PKU.is_dir() and not args.procedural else None
    scenario = simulated_scenario(args.scenario, dataset)
    nodes = demo_nodes(args.graph, args.scenario, scenario, args.detector, work)
    camera = next(s for s in nodes if s.executable == "camera_node")
    print(f"demo: {args.scenario.name}; calibration errors {scenario.calibration_errors}; owner's build "
          f"{scenario.builds[0] if scenario.builds else 'rigid cylinder'}", flush=True)
    gallery_people = {}
    if dataset:
        camera.params["sim.dataset"] = str(dataset)
        rendered = {p.texture for p in scenario.people}
        owner_identity = next(p.texture for p in scenario.people if p.id == OWNER)
        others = [i for i in dataset_identities(dataset) if i not in rendered][:DISTRACTORS]
        gallery_people = {OWNER: gallery_images(dataset, owner_identity),
                          **{person: gallery_images(dataset, person) for person in others}}
        model = train_model(dataset, rendered | set(others), work)
        print(f"demo: owner wears PKU identity {owner_identity}; LOMO+XQDA trained on the identities "
              "neither rendered nor enrolled", flush=True)
    else:
        # Procedural look-alikes of other people make the gallery more than one person.
        gallery_people = {f"visitor{k}": list(procedural_appearance(np.random.default_rng(1000 + k)).images)
                          for k in range(DISTRACTORS)}
        model = None
    use_gallery(nodes, work / "gallery.db")
    for spec in nodes:
        if spec.executable == "reid_node" and model:
            spec.params["model"] = str(model)
    runner = GraphRunner(nodes, work / "logs")
    print(f"demo: {args.graph.name} with {'PKU textures' if dataset else 'procedural people'}; logs in "
          f"{work / 'logs'}", flush=True)
    runner.start()
    shutil.rmtree(args.out / "demo_bag", ignore_errors=True)
    recorder = subprocess.Popen([shutil.which("bifocal_bag"), "record", str(args.out / "demo_bag"), "--topics",
                                 *RECORDED], stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT,
                                start_new_session=True)
    observer = Observer()
    code = 0
    try:
        service = "reid_rectilinear/gallery/enroll"
        for person, images in gallery_people.items():
            result = observer.enroll(service, person, images)
            if person == OWNER or not result.startswith("ok"):
                print(f"demo: enrol {person}: {result}", flush=True)
        print(f"demo: gallery of {len(gallery_people)} people enrolled from images", flush=True)
        track_id = observer.first_track(timeout_s=120.0)
        if not dataset:
            print(f"demo: enrolling the owner from its live track {track_id}:",
                  observer.enroll(service, OWNER, track_id=track_id, timeout_s=90.0), flush=True)
        else:
            measured = observer.measured_height(track_id, timeout_s=60.0)
            print(f"demo: owner's height measured on its live track {track_id}: " + (
                observer.enroll(service, OWNER, height=measured[:2]) if measured else "none within 60 s"),
                flush=True)
        observer.start_counting()
        end = time.monotonic() + args.seconds
        while time.monotonic() < end:
            time.sleep(1.0)
            dead = runner.poll()
            if dead:
                for name, rc in dead.items():
                    print(f"demo: node {name} {exit_reason(rc)}:\n{runner.log_tail(name)}", file=sys.stderr)
                code = 1
                break
            print(observer.line(), flush=True)
    except KeyboardInterrupt:
        pass
    finally:
        recorder.send_signal(signal.SIGINT)
        recorder.wait(timeout=20)
        runner.stop()
        report = f"{observer.summary()}\n\n{observer.table()}\n"
        print("\n" + report)
        (args.out / "tracks.md").write_text(f"Scenario {args.scenario.name}, detector {args.detector}, "
                                            f"{'PKU textures' if dataset else 'procedural people'}, "
                                            f"{args.seconds:g} s after enrolment.\n\n{report}")
        observer.plot(args.out / "heights.png")
        observer.close()
        print(f"\ndemo: wrote {args.out / 'tracks.md'}, {args.out / 'heights.png'}, {args.out / 'demo_bag'}")
    return code


if __name__ == "__main__":
    sys.exit(main())
