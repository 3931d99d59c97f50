"""Benchmark of gallery matching: one probe against 10 000 and ``n`` stored samples.

``python -m bifocal_reid_ros.bench.gallery [n]`` prints, per dimension and gallery size,
the median time of a whole ``Gallery.match`` call with a warm cache, the part of it spent in
the distance function alone, and the one-off cost of filling the cache. One probe is a
matrix-vector product, which gains nothing from BLAS threads and loses much when they compete
for busy cores: ``OPENBLAS_NUM_THREADS=1`` gives steadier numbers on a shared machine.
"""
from __future__ import annotations

import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from bifocal_reid_ros.reid.gallery import Gallery
from bifocal_reid_ros.reid.xqda import squared_euclidean

_TOP_K = 10


def _times_ms(fn, repeats: int) -> list[float]:
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append((time.perf_counter() - start) * 1e3)
    return times


def bench_match(n: int = 100_000, dims=(64, 128), repeats: int = 7, samples_per_person: int = 10,
                distance_fn=squared_euclidean, seed: int = 0) -> dict:
    """Median ms per single-probe match for 10 000 (or fewer) and ``n`` samples per dim.

    Returns ``{"dim128_n10000": {"samples", "persons", "match_ms", "match_ms_min",
    "distance_ms", "cache_build_ms"}, ...}``; ``match_ms`` includes ``distance_ms``; the
    minimum beside the median shows how much a busy machine disturbed the run.
    """
    if n < 1 or repeats < 1 or samples_per_person < 1:
        raise ValueError(f"n, repeats and samples_per_person must be >= 1, got {n}, {repeats}, "
                         f"{samples_per_person}")
    rng = np.random.default_rng(seed)
    results = {}
    for dim in dims:
        for size in sorted({min(10_000, n), n}):
            with tempfile.TemporaryDirectory() as tmp, \
                    Gallery.open(Path(tmp) / "bench.db", "bench", dim) as gallery:
                stored = rng.random((size, dim), dtype=np.float32)
                for first in range(0, size, samples_per_person):
                    gallery.enroll(f"p{first:07d}", stored[first:first + samples_per_person])
                probe = rng.random(dim, dtype=np.float32)
                start = time.perf_counter()
                gallery.match(probe, distance_fn, _TOP_K)
                cache_build_ms = (time.perf_counter() - start) * 1e3
                match_ms = _times_ms(lambda: gallery.match(probe, distance_fn, _TOP_K), repeats)
                distance_ms = _times_ms(lambda: distance_fn(probe[None], stored), repeats)
            results[f"dim{dim}_n{size}"] = {
                "samples": size, "persons": -(-size // samples_per_person),
                "match_ms": round(statistics.median(match_ms), 3),
                "match_ms_min": round(min(match_ms), 3),
                "distance_ms": round(statistics.median(distance_ms), 3),
                "cache_build_ms": round(cache_build_ms, 1)}
    return results


def main(argv=None) -> None:
    """Print the gallery match benchmark for the number of samples given (default 100 000) as JSON."""
    argv = sys.argv[1:] if argv is None else argv
    n = int(argv[0]) if argv else 100_000
    print(json.dumps(bench_match(n=n), indent=2))


if __name__ == "__main__":
    main()
