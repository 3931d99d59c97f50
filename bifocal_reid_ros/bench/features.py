"""Timing of the feature extractors on batches of synthetic 128x48 crops."""

import time

import numpy as np

from bifocal_reid_ros.reid.features import GALLERY_SIZE, make_extractor
from bifocal_reid_ros.reid.gog import COLOUR_SPACES

# Extractors timed: LOMO, GOG fusion of the 4 colour spaces, and GOG per colour space.
CONFIGURATIONS = {
    "lomo": ("lomo", {}),
    "gog": ("gog", {}),
    **{f"gog_{space}": ("gog", {"colour_spaces": [space]}) for space in COLOUR_SPACES},
}


_CLOCKS = {"wall": time.perf_counter, "cpu": time.process_time}


def bench_features(batch: int = 64, repeats: int = 5, clock: str = "wall") -> dict:
    """Median milliseconds per crop over ``repeats`` batches, per configuration.

    ``clock`` "wall" times elapsed time; "cpu" the process CPU time, which on a shared
    machine is closer to what the extractor would take alone.
    """
    if batch < 1 or repeats < 1:
        raise ValueError(f"batch and repeats must be >= 1, got batch={batch}, repeats={repeats}")
    if clock not in _CLOCKS:
        raise ValueError(f"clock must be one of {sorted(_CLOCKS)}, got {clock!r}")
    now = _CLOCKS[clock]
    rng = np.random.default_rng(0)
    images = rng.integers(0, 256, size=(batch, *GALLERY_SIZE, 3), dtype=np.uint8)
    results = {}
    for label, (name, settings) in CONFIGURATIONS.items():
        extractor = make_extractor(name, **settings)
        extractor(images[:1])  # warm-up: imports, allocator
        times = []
        for _ in range(repeats):
            start = now()
            extractor(images)
            times.append((now() - start) * 1e3 / batch)
        results[label] = float(np.median(times))
    return results


if __name__ == "__main__":
    wall, cpu = bench_features(), bench_features(clock="cpu")
    for label in wall:
        print(f"{label:10s} {wall[label]:7.2f} ms wall {cpu[label]:7.2f} ms cpu per crop")
