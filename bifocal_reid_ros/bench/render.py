"""Render-time benchmark: full-resolution default rig, three people, 500 lux.

``python -m bifocal_reid_ros.bench.render`` prints the result.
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

# Near (both views), mid and far people, one partly hidden behind another.
_PEOPLE = ((3.0, 0.5, 1.75), (6.0, -1.5, 1.60), (12.0, 1.0, 1.90))


def bench_render(repeats: int = 5) -> dict:
    """Median / min wall time [ms] per rendered pair, plus the one-off per-rig setup time."""
    rig = default_rig()
    start = time.perf_counter()
    renderer = renderer_for(rig)
    setup_ms = 1000.0 * (time.perf_counter() - start)
    people = tuple(Person(f"p{i}", x, y, math.pi, h, procedural_appearance(np.random.default_rng(i)))
                   for i, (x, y, h) in enumerate(_PEOPLE))
    world = WorldState(people)
    rng = np.random.default_rng(0)
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        renderer.render(world, 500.0, rng)
        times.append(1000.0 * (time.perf_counter() - start))
    return {"median_ms": statistics.median(times), "min_ms": min(times), "repeats": repeats,
            "setup_ms": setup_ms, "size": (rig.rectilinear.width, rig.rectilinear.height), "people": len(people)}


if __name__ == "__main__":
    print(bench_render())
