"""Monocular appearance detector: time per 768x576 frame of real footage (vtest.avi).

The baseline is plain OpenCV HOG on the 2x up-sampled frame (people down to about 48 px, as
the appearance detector), measured in the same run, interleaved with the others so that a
loaded machine slows all alike.

On eight frames 100 apart: ``hog_2x`` (``HogDetector`` with ``resize=2``: OpenCV's own pyramid,
scale step 1.05), ``appearance_whole`` (``AppearanceDetector`` on the whole frame: a single
image, or a video's first frames until the perspective fits) and ``appearance_perspective``
(every level narrowed by a perspective learnt beforehand, on every frame). On a clip of
consecutive frames: ``appearance_sequence``, the ``SequenceDetector`` a video gets (learns
the perspective, then spreads the search over frames and re-finds the previous frame's
people): the frames before the fit (``startup_frames``) and, after it, the per-frame median,
mean (the amortised cost) and worst frame. Wall and CPU time (all threads) per frame; the
appearance detector runs its levels in two threads.
"""
from __future__ import annotations

import datetime
import os
import statistics
import time
from pathlib import Path

import cv2
import numpy as np

from bifocal_reid_ros.perception.appearance import AppearanceDetector, SequenceDetector
from bifocal_reid_ros.perception.detection import HogDetector, HogSettings


def vtest_frames(video: Path, every: int = 100, count: int = 8, first: int = 0) -> list[np.ndarray]:
    """RGB frames ``first``, ``first + every``, ... (``count`` of them) of ``video``."""
    capture = cv2.VideoCapture(str(video))
    frames, index = [], 0
    try:
        while len(frames) < count:
            ok, frame = capture.read()
            if not ok:
                break
            if index >= first and (index - first) % every == 0:
                frames.append(cv2.cvtColor(frame, cv2.COLOR_BGR2RGB))
            index += 1
    finally:
        capture.release()
    if not frames:
        raise ValueError(f"{video}: no frames read")
    return frames


def _timed(run, frame, wall: list, cpu: list):
    start, start_cpu = time.perf_counter(), time.process_time()
    found = run(frame)
    wall.append(1000.0 * (time.perf_counter() - start))
    cpu.append(1000.0 * (time.process_time() - start_cpu))
    return found


def bench_monocular(video: Path, repeats: int = 3, clip: int = 100) -> dict:
    """Wall / CPU time [ms] per frame of each detector and the speed-ups over ``hog_2x`` (see the module doc)."""
    frames = vtest_frames(video)
    clip_frames = vtest_frames(video, every=1, count=clip)
    appearance = AppearanceDetector(threads=2)
    learner = SequenceDetector(appearance)
    for frame in frames * 2:  # learn the perspective (not timed)
        learner.detect(frame)
    if learner.perspective is None:
        raise RuntimeError(f"{video}: no perspective fitted to the detections of {len(frames)} frames")
    perspective = learner.perspective
    hog = HogDetector(HogSettings(resize=2.0))
    runs = {"hog_2x": hog.detect, "appearance_whole": appearance.detect,
            "appearance_perspective": lambda image: appearance.detect(image, perspective=perspective)}
    wall = {name: [] for name in runs}
    cpu = {name: [] for name in runs}
    found = {name: 0 for name in runs}
    sequence_runs = []
    load = os.getloadavg()[0]
    for repeat in range(repeats):
        for frame in frames:
            for name, run in runs.items():
                people = _timed(run, frame, wall[name], cpu[name])
                if repeat == 0:
                    found[name] += len(people)
        sequence = SequenceDetector(appearance)
        seq_wall, seq_cpu, fitted = [], [], []
        for index, frame in enumerate(clip_frames):
            fitted.append(sequence.perspective is not None)
            _timed(sequence.detect, frame, seq_wall, seq_cpu)
            if index % 10 == 0:  # the baseline under the same load
                _timed(hog.detect, frame, wall["hog_2x"], cpu["hog_2x"])
        sequence_runs.append((np.array(seq_wall), np.array(seq_cpu), np.array(fitted)))
    out = {"date": datetime.date.today().isoformat(), "video": video.name,
           "size": [frames[0].shape[1], frames[0].shape[0]], "frames": len(frames), "clip_frames": clip,
           "repeats": repeats, "threads": 2, "load_avg_before": load, "load_avg_after": os.getloadavg()[0],
           "perspective": {"slope": perspective.slope, "offset_px": perspective.offset,
                           "tolerance": perspective.tolerance}}
    for name in runs:
        out[name] = {"wall_ms": statistics.median(wall[name]), "cpu_ms": statistics.median(cpu[name]),
                     "people_found": found[name]}
    # Per run: statistics over the frames after the fit; reported: their medians over the runs.
    sequence_out = {"startup_frames": int(statistics.median(int((~f).sum()) for _, _, f in sequence_runs))}
    for clock, column in (("wall", 0), ("cpu", 1)):
        for stat, fn in (("median", np.median), ("mean", np.mean), ("max", np.max)):
            sequence_out[f"{clock}_ms_{stat}"] = float(statistics.median(float(fn(run[column][run[2]]))
                                                                         for run in sequence_runs))
        sequence_out[f"{clock}_ms_startup_max"] = float(statistics.median(
            float(run[column][~run[2]].max()) for run in sequence_runs))
    out["appearance_sequence"] = sequence_out
    for name in ("appearance_whole", "appearance_perspective"):
        out[name]["speedup_wall_over_hog_2x"] = out["hog_2x"]["wall_ms"] / out[name]["wall_ms"]
        out[name]["speedup_cpu_over_hog_2x"] = out["hog_2x"]["cpu_ms"] / out[name]["cpu_ms"]
    for clock in ("wall", "cpu"):
        for stat in ("mean", "max"):
            sequence_out[f"speedup_{clock}_{stat}_over_hog_2x"] = \
                out["hog_2x"][f"{clock}_ms"] / sequence_out[f"{clock}_ms_{stat}"]
    return out


if __name__ == "__main__":
    print(bench_monocular(Path(__file__).resolve().parents[3] / "shared" / "data" / "video" / "vtest.avi"))
