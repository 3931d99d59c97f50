"""Benchmark of the people detectors' time per frame.

Detection time per frame at the reference resolution (1936x1216): plain HOG, and the stereo
backend (the rig's default) per full-resolution pair, split into its stereo part (coarse
disparity, candidates, verification) and the far-people HOG search; wall and CPU time.

``python -m bifocal_reid_ros.bench.detector`` prints the results for the default settings
and for a coarser HOG pyramid. The frame is rendered by the simulator (three people, default
rig) so the benchmark needs no data; HOG's cost depends on the image size and settings, not
on the content (its SVM does not take the simulated people, textured cylinders, for people).
"""
from __future__ import annotations

import math
import statistics
import time

import numpy as np

from bifocal_reid_ros.rig.rig import default_rig
from bifocal_reid_ros.sim.render import renderer_for
from bifocal_reid_ros.sim.textures import procedural_appearance
from bifocal_reid_ros.sim.world import Person, WorldState
from bifocal_reid_ros.perception.detection import HogDetector, HogSettings
from bifocal_reid_ros.perception.stereo_detection import StereoPersonDetector, StereoRig
from bifocal_reid_ros.rectify.dewarp import DEFAULT_HFOV_DEG, DEFAULT_SIZE, dewarped_camera
from bifocal_reid_ros.rectify.stereo_rectify import StereoRectifier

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


def bench_stereo_detector(repeats: int = 5) -> dict:
    """Time the stereo detector on one full-resolution pair.

    Median wall / CPU time [ms] of ``StereoPersonDetector.detect`` on one full-resolution pair
    (the rectified pair at dewarp_node's default scale), and of its parts.
    """
    rig = default_rig()
    people = tuple(Person(f"p{i}", x, y, math.pi, h, procedural_appearance(np.random.default_rng(i)))
                   for i, (x, y, h) in enumerate(_PEOPLE))
    frame = renderer_for(rig).render(WorldState(people), 500.0, np.random.default_rng(0))
    rect = StereoRectifier(rig)
    left, right = (np.ascontiguousarray(im.mean(axis=2).astype(np.uint8)) for im in rect.apply(frame.rectilinear,
                                                                                               frame.fisheye))
    fisheye = dewarped_camera(rig.fisheye, *DEFAULT_SIZE, hfov_deg=DEFAULT_HFOV_DEG)
    detector = StereoPersonDetector(StereoRig(rect.left_camera, rect.baseline_m, rect.rotation_left, rig.rectilinear,
                                              fisheye, rig.rotation, rig.translation), rig.mounting)
    parts = {"pair": lambda: detector.detect(left, right, frame.rectilinear),
             "stereo": lambda: [detector.boxes(c) for c in detector.candidates(detector.disparity(left, right))],
             "far": lambda: detector.far_detections(frame.rectilinear)}
    out = {"size": (frame.rectilinear.shape[1], frame.rectilinear.shape[0]), "repeats": repeats}
    for name, run in parts.items():
        run()
        wall, cpu = [], []
        for _ in range(repeats):
            start, start_cpu = time.perf_counter(), time.process_time()
            run()
            wall.append(1000.0 * (time.perf_counter() - start))
            cpu.append(1000.0 * (time.process_time() - start_cpu))
        out[name] = {"median_ms": statistics.median(wall), "cpu_ms": statistics.median(cpu)}
    out["found"] = {v: len(d) for v, d in detector.detect(left, right, frame.rectilinear).items()}
    return out


if __name__ == "__main__":
    print(bench_stereo_detector())
    print(bench_detector())
    print(bench_detector(settings=HogSettings(resize=0.5, scale=1.1)))
