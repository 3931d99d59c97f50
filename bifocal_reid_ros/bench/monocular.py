"""Monocular appearance detector: time per 768x576 frame of real footage (vtest.avi).

The baseline is plain OpenCV HOG on the 2x up-sampled frame (people down to about 48 px, as
the appearance detector), measured on the same frames in the same run.

Three detectors, interleaved frame by frame so that a loaded machine slows all alike:
``hog_2x`` (``HogDetector`` with ``resize=2``: OpenCV's own pyramid, scale step 1.05),
``appearance_whole`` (``AppearanceDetector``, the whole frame: a single image, or a video's
first and every 25th frame) and ``appearance_perspective`` (the same narrowed by the
perspective ``SequenceDetector`` learnt from those frames: a video's other frames). Wall and
CPU time per frame, medians over every frame and repeat; the appearance detector runs its
levels in two threads.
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


def vtest_frames(video: Path, every: int = 100, count: int = 8) -> list[np.ndarray]:
    """RGB frames 0, ``every``, 2 ``every``, ... (``count`` of them) of ``video``."""
    capture = cv2.VideoCapture(str(video))
    frames, index = [], 0
    try:
        while len(frames) < count:
            ok, frame = capture.read()
            if not ok:
                break
            if index % every == 0:
                frames.append(cv2.cvtColor(frame, cv2.COLOR_BGR2RGB))
            index += 1
    finally:
        capture.release()
    if not frames:
        raise ValueError(f"{video}: no frames read")
    return frames


def bench_monocular(video: Path, repeats: int = 3) -> dict:
    """Median wall / CPU time [ms] per frame of each detector and the speed-ups over ``hog_2x``."""
    frames = vtest_frames(video)
    appearance = AppearanceDetector(threads=2)
    sequence = SequenceDetector(appearance)
    for frame in frames * 2:  # learn the perspective (not timed)
        sequence.detect(frame)
    if sequence.perspective is None:
        raise RuntimeError(f"{video}: no perspective fitted to the detections of {len(frames)} frames")
    perspective = sequence.perspective
    hog = HogDetector(HogSettings(resize=2.0))
    runs = {"hog_2x": hog.detect, "appearance_whole": appearance.detect,
            "appearance_perspective": lambda image: appearance.detect(image, perspective=perspective)}
    wall = {name: [] for name in runs}
    cpu = {name: [] for name in runs}
    found = {name: 0 for name in runs}
    load = os.getloadavg()[0]
    for repeat in range(repeats):
        for frame in frames:
            for name, run in runs.items():
                start, start_cpu = time.perf_counter(), time.process_time()
                people = run(frame)
                wall[name].append(1000.0 * (time.perf_counter() - start))
                cpu[name].append(1000.0 * (time.process_time() - start_cpu))
                if repeat == 0:
                    found[name] += len(people)
    out = {"date": datetime.date.today().isoformat(), "video": video.name,
           "size": [frames[0].shape[1], frames[0].shape[0]], "frames": len(frames),
           "repeats": repeats, "threads": 2, "load_avg_before": load, "load_avg_after": os.getloadavg()[0],
           "perspective": {"slope": perspective.slope, "offset_px": perspective.offset,
                           "tolerance": perspective.tolerance}}
    for name in runs:
        out[name] = {"wall_ms": statistics.median(wall[name]), "cpu_ms": statistics.median(cpu[name]),
                     "people_found": found[name]}
    for name in ("appearance_whole", "appearance_perspective"):
        out[name]["speedup_wall_over_hog_2x"] = out["hog_2x"]["wall_ms"] / out[name]["wall_ms"]
        out[name]["speedup_cpu_over_hog_2x"] = out["hog_2x"]["cpu_ms"] / out[name]["cpu_ms"]
    return out


if __name__ == "__main__":
    print(bench_monocular(Path(__file__).resolve().parents[3] / "shared" / "data" / "video" / "vtest.avi"))
