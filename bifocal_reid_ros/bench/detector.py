"""HOG detection time per frame at the reference resolution (1936x1216).

``python -m bifocal_reid_ros.bench.detector`` prints the result for the default settings
and for a coarser pyramid. The frame is rendered by the simulator (three people, default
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


if __name__ == "__main__":
    print(bench_detector())
    print(bench_detector(settings=HogSettings(resize=0.5, scale=1.1)))
