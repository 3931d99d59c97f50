"""bifocal_detect_eval: people detectors on simulator scenarios against the true boxes.

Renders every ``--every``-th frame of each scenario at full resolution, builds what the graph
would give the detector (dewarped fisheye view and rectified overlap pair, the dewarp_node
defaults) and runs each backend: precision, recall and AP at IoU 0.5 per distance band and per
view (rectilinear: raw image; fisheye: the dewarped near-path view, whose true boxes are the
person's rendered pixels mapped into it), and the detector's time per frame (both views).
Counting rules: perception/detection_eval.py. Writes ``evaluation.md``, ``evaluation.json`` and
``recall.png`` into ``--out``. ``--calibrate`` prints the HOG window -> person box calibration
measured on the matched detections (needs people HOG recognises: ``--dataset``). Backend
``onnx`` runs the YOLO-family ONNX file ``--onnx-model`` on both views (default settings of
perception/onnx_detection.py). Backend ``stereo_sequence`` is the stereo detector as detector_node
runs it, on consecutive frames (``StereoSequenceDetector``: the far search spread over
``FAR_PHASES`` frames, the previous frame's far people re-verified): evaluate it with
``--every 1``, since on every N-th frame its memory of the last frame is N frames old.
"""
from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import cv2
import numpy as np

from bifocal_reid_ros.cli.parser import ArgumentParser, positive_int
from bifocal_reid_ros.perception.appearance import AppearanceDetector, AppearanceSettings, window_for
from bifocal_reid_ros.perception.detection import HogDetector, groundtruth_detections, iou_matrix
from bifocal_reid_ros.perception.detection_eval import BandCounts, match_frame, truth_box
from bifocal_reid_ros.perception.onnx_detection import OnnxDetectionModel, OnnxPersonDetector
from bifocal_reid_ros.perception.stereo_detection import StereoPersonDetector, StereoRig, StereoSequenceDetector
from bifocal_reid_ros.rectify.dewarp import DEFAULT_HFOV_DEG, DEFAULT_SIZE, PerspectiveDewarper
from bifocal_reid_ros.rectify.remap import Remap
from bifocal_reid_ros.rectify.stereo_rectify import StereoRectifier
from bifocal_reid_ros.sim.render import NO_PERSON, renderer_for
from bifocal_reid_ros.sim.scenario import ScenarioError, load_scenario, with_dataset

BANDS = {"rectilinear": [(2.0, 5.0), (5.0, 10.0), (10.0, 15.0), (15.0, 25.0)],
         "fisheye": [(1.0, 3.0), (3.0, 6.0), (6.0, 10.0)]}
BACKENDS = ("stereo", "stereo_sequence", "appearance", "hog", "onnx", "groundtruth")


class RigSetup:
    """The views the graph gives the detector, for one rig: dewarper, rectifier, label remap."""

    def __init__(self, rig):
        self.rig = rig
        self.dewarp = PerspectiveDewarper(rig.fisheye, *DEFAULT_SIZE, hfov_deg=DEFAULT_HFOV_DEG)
        self.rectify = StereoRectifier(rig)
        self._labels = Remap(rig.fisheye, self.dewarp.camera)
        self.stereo_rig = StereoRig(self.rectify.left_camera, self.rectify.baseline_m, self.rectify.rotation_left,
                                    rig.rectilinear, self.dewarp.camera, rig.rotation, rig.translation)

    def dewarped_truth(self, frame, state) -> list:
        """Return the true boxes in the dewarped view: the rendered person pixels mapped into it."""
        labels = cv2.remap(frame.labels["fisheye"], self._labels.map1, self._labels.map2, cv2.INTER_NEAREST,
                           borderMode=cv2.BORDER_CONSTANT, borderValue=NO_PERSON)
        cam = self.dewarp.camera
        out = []
        for truth in frame.people["fisheye"]:
            mask = labels == truth.label
            if not mask.any():
                continue
            rows, cols = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
            box = (int(cols[0]), int(rows[0]), int(cols[-1] - cols[0] + 1), int(rows[-1] - rows[0] + 1))
            out.append(truth_box(box, _distance(state, truth.id), truth.visible_fraction if truth.fully_visible
                                 else 0.0, cam.width, cam.height))
        return out


def _distance(state, person_id: str) -> float:
    p = next(p for p in state.people if p.id == person_id)
    return float(np.hypot(p.x, p.y))


def make_backend(name: str, setup: RigSetup, onnx_model=None):
    """Return a callable (frame, images) -> {view: detections} for one backend (onnx: the file ``onnx_model``)."""
    if name in ("stereo", "stereo_sequence"):
        detector = StereoPersonDetector(setup.stereo_rig, setup.rig.mounting)
        if name == "stereo_sequence":
            detector = StereoSequenceDetector(detector)
        return lambda f, im: detector.detect(im["left"], im["right"], f.rectilinear)
    if name == "appearance":
        detector = AppearanceDetector(AppearanceSettings())
        return lambda f, im: {"rectilinear": detector.detect(f.rectilinear), "fisheye": detector.detect(im["dewarped"])}
    if name in ("hog", "onnx"):
        detector = HogDetector() if name == "hog" else OnnxPersonDetector(OnnxDetectionModel(onnx_model or ""))
        return lambda f, im: {"rectilinear": detector.detect(f.rectilinear), "fisheye": detector.detect(im["dewarped"])}
    if name == "groundtruth":  # sanity check of the evaluation itself
        return lambda f, im: {"rectilinear": groundtruth_detections([p.box for p in f.people["rectilinear"]]),
                              "fisheye": groundtruth_detections([t.box for t in im["dewarped truth"]])}
    raise ValueError(f"backend: expected one of {', '.join(BACKENDS)}, got {name!r}")


def evaluate(scenarios, backends, every: int, dataset=None, calibrate: bool = False, progress=None,
             onnx_model=None) -> dict:
    """{backend: {"views": {view: [band summaries]}, "ms_per_frame": median}} (+ calibration)."""
    counts = {b: {v: [BandCounts() for _ in BANDS[v]] for v in BANDS} for b in backends}
    times = {b: [] for b in backends}
    cpu = {b: [] for b in backends}
    windows = []
    for path in scenarios:
        scenario = load_scenario(path)
        if dataset is not None:
            scenario = with_dataset(scenario, dataset)
        setup = RigSetup(scenario.rig)
        runners = {b: make_backend(b, setup, onnx_model) for b in backends}
        renderer = renderer_for(scenario.rig)
        rng = np.random.default_rng(scenario.seed)
        ts = scenario.times()[::every]
        for k, t in enumerate(ts):
            state = scenario.state_at(float(t))
            frame = renderer.render(state, scenario.lux, rng)
            left, right = setup.rectify.apply(frame.rectilinear, frame.fisheye)
            images = {"left": cv2.cvtColor(left, cv2.COLOR_RGB2GRAY), "right": cv2.cvtColor(right, cv2.COLOR_RGB2GRAY),
                      "dewarped": setup.dewarp.apply(frame.fisheye)}
            rect_cam = scenario.rig.rectilinear
            truths = {"rectilinear": [truth_box(p.box, _distance(state, p.id), p.visible_fraction
                                                if p.fully_visible else 0.0, rect_cam.width, rect_cam.height)
                                      for p in frame.people["rectilinear"]],
                      "fisheye": setup.dewarped_truth(frame, state)}
            images["dewarped truth"] = truths["fisheye"]
            focal = {"rectilinear": rect_cam.fy, "fisheye": setup.dewarp.camera.fy}
            for b, run in runners.items():
                start, start_cpu = time.perf_counter(), time.process_time()
                found = run(frame, images)
                times[b].append(time.perf_counter() - start)
                cpu[b].append(time.process_time() - start_cpu)
                for view in BANDS:
                    for acc, new in zip(counts[b][view], match_frame(found.get(view, []), truths[view], BANDS[view],
                                                                     focal[view])):
                        acc.add(new)
                if calibrate and b == "appearance":
                    windows += _calibration_samples(found["rectilinear"], truths["rectilinear"])
            if progress:
                progress(k + 1, len(ts), Path(path).stem)
    out = {b: {"views": {v: [dict(band=list(BANDS[v][i]), **c.summary()) for i, c in enumerate(counts[b][v])]
                         for v in BANDS},
               "ms_per_frame": 1e3 * float(np.median(times[b])) if times[b] else None,
               "cpu_ms_per_frame": 1e3 * float(np.median(cpu[b])) if cpu[b] else None} for b in backends}
    if calibrate:
        out["calibration"] = {"samples": len(windows),
                              "median": np.median(windows, axis=0).round(3).tolist() if windows else None}
    return out


def _calibration_samples(detections, truths) -> list:
    """Return each true box relative to its matched raw HOG window: (dx / w, dy / h, w ratio, h ratio)."""
    counted = [t for t in truths if t.counted]
    if not detections or not counted:
        return []
    overlap = iou_matrix([d.box for d in detections], [t.box for t in counted])
    out = []
    for j, t in enumerate(counted):
        i = int(np.argmax(overlap[:, j]))
        if overlap[i, j] >= 0.5:
            wx, wy, ww, wh = window_for(detections[i].box)
            x, y, w, h = t.box
            out.append(((x - wx) / ww, (y - wy) / wh, w / ww, h / wh))
    return out


def _fmt(v, pct=True) -> str:
    return "–" if v is None else f"{100 * v:.0f} %" if pct else f"{v:.0f}"


def markdown(results: dict, scenarios, every: int, dataset) -> str:
    """Return the detection evaluation ``results`` as a markdown report."""
    lines = ["# People detection on the simulator", "",
             f"Scenarios: {', '.join(Path(s).name for s in scenarios)}; every {every}th frame at full resolution; "
             f"textures: {'PKU-Reid (' + str(Path(dataset).name) + ')' if dataset else 'procedural'}. "
             "IoU 0.5; counted people: ≥ 70 % visible, whole in the view, ≥ 24 px tall "
             "(perception/detection_eval.py). Time: median per frame, both views, wall clock and CPU (all threads) "
             "on this machine (2 cores shared with other work: wall time is inflated by the load).", ""]
    for b, r in results.items():
        if b == "calibration":
            continue
        lines += [f"## {b}  ({r['ms_per_frame']:.0f} ms per frame, {r['cpu_ms_per_frame']:.0f} ms CPU)", "",
                  "| view | band [m] | people | detections | recall | precision | AP |",
                  "|---|---|---|---|---|---|---|"]
        for v, bands in r["views"].items():
            for s in bands:
                lines.append(f"| {v} | {s['band'][0]:g}–{s['band'][1]:g} | {s['truths']} | {s['detections']} | "
                             f"{_fmt(s['recall'])} | {_fmt(s['precision'])} | {_fmt(s['ap'])} |")
        lines.append("")
    if "calibration" in results:
        lines += [f"HOG box calibration (true box / window: x, y offsets, w, h ratios): "
                  f"{results['calibration']['median']} over {results['calibration']['samples']} people", ""]
    return "\n".join(lines)


def plot(results: dict, path: Path) -> None:
    """Plot recall and precision per distance band and backend, one panel per view, into ``path``."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for ax, view in zip(axes, BANDS):
        labels = [f"{lo:g}–{hi:g}" for lo, hi in BANDS[view]]
        x = np.arange(len(labels))
        names = [b for b in results if b not in ("calibration", "groundtruth")]
        width = 0.8 / max(1, 2 * len(names))
        for k, b in enumerate(names):
            s = results[b]["views"][view]
            rec = [np.nan if e["recall"] is None else e["recall"] for e in s]
            pre = [np.nan if e["precision"] is None else e["precision"] for e in s]
            ax.bar(x + (2 * k) * width - 0.4 + width / 2, rec, width, label=f"{b} recall")
            ax.bar(x + (2 * k + 1) * width - 0.4 + width / 2, pre, width, label=f"{b} precision", alpha=0.6)
        ax.axhline(0.9, color="k", lw=0.8, ls="--")
        ax.set_xticks(x, labels)
        ax.set_ylim(0, 1.05)
        ax.set_xlabel("distance [m]")
        ax.set_title(f"{view} view" + (" (dewarped)" if view == "fisheye" else ""))
    axes[0].legend(fontsize=7, loc="lower left")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def build_parser() -> ArgumentParser:
    """Return the argument parser of bifocal_detect_eval."""
    p = ArgumentParser(prog="bifocal_detect_eval", description=__doc__)
    p.add_argument("scenarios", nargs="*", type=Path,
                   help="scenario files (default: the package's config/scenarios/clutter.yaml)")
    p.add_argument("--backend", action="append", choices=BACKENDS,
                   help="backend to evaluate (repeatable; default stereo and appearance)")
    p.add_argument("--every", type=positive_int, default=5, help="evaluate every N-th frame (default 5)")
    p.add_argument("--dataset", type=Path, help="PKU-layout folder: people wear its textures")
    p.add_argument("--onnx-model", help="ONNX detector file for --backend onnx")
    p.add_argument("--calibrate", action="store_true", help="also measure the HOG box calibration")
    p.add_argument("--out", type=Path, default=Path("docs/results/detection"), help="output folder")
    return p


def main(argv=None) -> int:
    """Run the bifocal_detect_eval command; return its exit code (0 on success)."""
    args = build_parser().parse_args(argv)
    if not args.scenarios:
        from ament_index_python.packages import get_package_share_directory
        share = Path(get_package_share_directory("bifocal_reid_ros"))
        args.scenarios = [share / "config" / "scenarios" / "clutter.yaml"]
    scenarios = args.scenarios
    backends = args.backend or ["stereo", "appearance"]
    if args.calibrate and "appearance" not in backends:
        backends.append("appearance")
    try:
        results = evaluate(scenarios, backends, args.every, args.dataset, args.calibrate,
                           progress=lambda d, n, s: print(f"{s}: frame {d}/{n}", file=sys.stderr, end="\r"),
                           onnx_model=args.onnx_model)
    except (ScenarioError, ValueError, FileNotFoundError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 1
    args.out.mkdir(parents=True, exist_ok=True)
    text = markdown(results, scenarios, args.every, args.dataset)
    (args.out / "evaluation.md").write_text(text + "\n")
    (args.out / "evaluation.json").write_text(json.dumps(
        {"scenarios": [str(Path(s).name) for s in scenarios], "every": args.every,
         "dataset": None if args.dataset is None else Path(args.dataset).name, "results": results}, indent=1) + "\n")
    plot(results, args.out / "recall.png")
    print(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
