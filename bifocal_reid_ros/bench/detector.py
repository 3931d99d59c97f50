"""Benchmark of the people detectors' time per frame.

Detection time per frame at the reference resolution (1936x1216): plain HOG, and the stereo
backend (the rig's default) on consecutive full-resolution pairs of the cluttered street
(config/scenarios/clutter.yaml, PKU-Reid people when ../shared/data is there, else the
simulator's procedural people, which HOG does not take for people): the single-pair detector
(``StereoPersonDetector.detect``, the whole far search every pair) against the sequence
detector detector_node runs (``StereoSequenceDetector``, the far search spread over
``FAR_PHASES`` pairs), alternating in the same run; wall and CPU time. The sequence figure is
the mean over the frames (amortised) and its worst frame, beside the sequence detector with
its far search on the calling thread (the baseline of the far-search thread); the recall and
precision of each on the same frames (IoU 0.5, every person counted by perception/detection_eval.py) show what
the spreading costs.

``python -m bifocal_reid_ros.bench.detector`` prints the results.
"""
from __future__ import annotations

import math
import os
import statistics
import time
from pathlib import Path

import cv2
import numpy as np

from bifocal_reid_ros.perception.detection import HogDetector, HogSettings
from bifocal_reid_ros.perception.detection_eval import BandCounts, match_frame, truth_box
from bifocal_reid_ros.perception.stereo_detection import FAR_PHASES, StereoPersonDetector, StereoSequenceDetector
from bifocal_reid_ros.rig.rig import default_rig
from bifocal_reid_ros.sim.render import renderer_for
from bifocal_reid_ros.sim.scenario import load_scenario, with_dataset
from bifocal_reid_ros.sim.textures import procedural_appearance
from bifocal_reid_ros.sim.world import Person, WorldState

REPO = Path(__file__).resolve().parents[2]
CLUTTER = REPO / "config" / "scenarios" / "clutter.yaml"
PKU = REPO.parent / "shared" / "data" / "reid" / "pku_reid_62"
BANDS = ((2.0, 5.0), (5.0, 10.0), (10.0, 15.0), (15.0, 25.0))
_PEOPLE = ((3.0, 0.5, 1.75), (6.0, -1.5, 1.60), (12.0, 1.0, 1.90))


def bench_detector(repeats: int = 5, settings: HogSettings = HogSettings()) -> dict:
    """Median / min wall time [ms] of ``HogDetector.detect`` on one full-size rectilinear frame."""
    rig = default_rig()
    people = tuple(Person(f"p{i}", x, y, math.pi, h, procedural_appearance(np.random.default_rng(i)))
                   for i, (x, y, h) in enumerate(_PEOPLE))
    image = renderer_for(rig).render(WorldState(people), 500.0, np.random.default_rng(0)).rectilinear
    detector = HogDetector(settings)
    times, found = [], 0
    for _ in range(repeats):
        start = time.perf_counter()
        found = len(detector.detect(image))
        times.append(1000.0 * (time.perf_counter() - start))
    return {"median_ms": statistics.median(times), "min_ms": min(times), "repeats": repeats,
            "size": (image.shape[1], image.shape[0]), "resize": settings.resize, "scale": settings.scale,
            "win_stride": settings.win_stride, "detections": found}


def street_frames(count: int, dataset=None) -> tuple:
    """Render the first ``count`` consecutive frames of the cluttered street.

    Returns (scenario, stereo rig, frames): per frame the rectified grey pair, the raw
    rectilinear image in grey (the detector's first step) and the counted true boxes.
    """
    from bifocal_reid_ros.cli.detect_eval import RigSetup
    scenario = load_scenario(CLUTTER)
    if dataset is not None:
        scenario = with_dataset(scenario, dataset)
    setup = RigSetup(scenario.rig)
    renderer, rng = renderer_for(scenario.rig), np.random.default_rng(scenario.seed)
    cam = scenario.rig.rectilinear
    frames = []
    for t in scenario.times()[:count]:
        state = scenario.state_at(float(t))
        frame = renderer.render(state, scenario.lux, rng)
        pair = setup.rectify.apply(frame.rectilinear, frame.fisheye)
        left, right = (cv2.cvtColor(im, cv2.COLOR_RGB2GRAY) for im in pair)
        where = {q.id: float(np.hypot(q.x, q.y)) for q in state.people}
        truths = [truth_box(p.box, where[p.id], p.visible_fraction if p.fully_visible else 0.0, cam.width, cam.height)
                  for p in frame.people["rectilinear"]]
        frames.append((left, right, cv2.cvtColor(frame.rectilinear, cv2.COLOR_RGB2GRAY), truths))
    return scenario, setup.stereo_rig, frames


def _run(detect, frames, focal: float) -> tuple:
    """Return CPU and wall times [ms] per frame and the band counts of one pass over ``frames``."""
    cpu, wall = [], []
    counts = [BandCounts() for _ in BANDS]
    for left, right, rectilinear, truths in frames:
        start, start_cpu = time.perf_counter(), time.process_time()
        found = detect(left, right, rectilinear)["rectilinear"]
        wall.append(1000.0 * (time.perf_counter() - start))
        cpu.append(1000.0 * (time.process_time() - start_cpu))
        for acc, new in zip(counts, match_frame(found, truths, BANDS, focal)):
            acc.add(new)
    return np.array(cpu), np.array(wall), counts


def bench_stereo_detector(repeats: int = 3, frames: int = 40, phases: int = FAR_PHASES, dataset=None) -> dict:
    """Time the stereo detector per full-resolution pair: single pair against the sequence detector.

    ``repeats`` passes of each over ``frames`` consecutive frames, in rotating order (a fresh
    sequence detector per pass): the single-pair detector, the sequence detector (both with
    the far search in a thread beside the stereo stage, as detector_node runs them) and the
    sequence detector with the far search after the stereo stage on the calling thread
    (``sequence_serial``: the baseline of the thread). ``dataset`` PKU-layout folder
    (default: ../shared/data's when present). Per detector: the median over the passes of
    the median and mean CPU / wall time per frame [ms], of the worst frame's CPU and wall
    time, and rectilinear recall / precision per distance band (of the first pass).
    """
    if dataset is None and PKU.is_dir():
        dataset = PKU
    scenario, rig, frames_ = street_frames(frames, dataset)
    focal = scenario.rig.rectilinear.fy
    concurrent = StereoPersonDetector(rig, scenario.rig.mounting)
    serial = StereoPersonDetector(rig, scenario.rig.mounting, concurrent=False)
    detectors = {"single": lambda: concurrent.detect,
                 "sequence": lambda: StereoSequenceDetector(concurrent, phases).detect,
                 "sequence_serial": lambda: StereoSequenceDetector(serial, phases).detect}
    names = list(detectors)
    runs = {name: [] for name in names}
    for k in range(repeats):
        for name in names[k % len(names):] + names[:k % len(names)]:
            runs[name].append(_run(detectors[name](), frames_, focal))
    out = {"size": (scenario.rig.rectilinear.width, scenario.rig.rectilinear.height), "frames": len(frames_),
           "repeats": repeats, "phases": phases, "people": "PKU-Reid" if dataset is not None else "procedural",
           "load_average": os.getloadavg()}
    for name, passes in runs.items():
        out[name] = {"cpu_median_ms": statistics.median(float(np.median(c)) for c, _, _ in passes),
                     "cpu_mean_ms": statistics.median(float(np.mean(c)) for c, _, _ in passes),
                     "cpu_worst_ms": statistics.median(float(np.max(c)) for c, _, _ in passes),
                     "wall_median_ms": statistics.median(float(np.median(w)) for _, w, _ in passes),
                     "wall_mean_ms": statistics.median(float(np.mean(w)) for _, w, _ in passes),
                     "wall_worst_ms": statistics.median(float(np.max(w)) for _, w, _ in passes),
                     "recall_precision": {f"{lo:g}-{hi:g}": (c.summary()["recall"], c.summary()["precision"])
                                          for (lo, hi), c in zip(BANDS, passes[0][2])}}
    out["sequence_over_single_cpu"] = out["sequence"]["cpu_mean_ms"] / out["single"]["cpu_mean_ms"]
    out["sequence_over_serial_wall"] = out["sequence"]["wall_mean_ms"] / out["sequence_serial"]["wall_mean_ms"]
    return out


if __name__ == "__main__":
    print(bench_stereo_detector())
    print(bench_detector())
    print(bench_detector(settings=HogSettings(resize=0.5, scale=1.1)))
