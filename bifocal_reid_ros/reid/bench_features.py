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


def bench_features(batch: int = 64, repeats: int = 5) -> dict:
    """Median wall-clock milliseconds per crop over ``repeats`` batches, per configuration."""
    if batch < 1 or repeats < 1:
        raise ValueError(f"batch and repeats must be >= 1, got batch={batch}, repeats={repeats}")
    rng = np.random.default_rng(0)
    images = rng.integers(0, 256, size=(batch, *GALLERY_SIZE, 3), dtype=np.uint8)
    results = {}
    for label, (name, settings) in CONFIGURATIONS.items():
        extractor = make_extractor(name, **settings)
        extractor(images[:1])  # warm-up: imports, allocator
        times = []
        for _ in range(repeats):
            start = time.perf_counter()
            extractor(images)
            times.append((time.perf_counter() - start) * 1e3 / batch)
        results[label] = float(np.median(times))
    return results


if __name__ == "__main__":
    for label, ms in bench_features().items():
        print(f"{label:10s} {ms:7.2f} ms per crop")
