"""`make bench`: every benchmark, each against its baseline measured in the same run.

Writes docs/results/benchmarks.json and docs/results/benchmarks.md (machine, date, numbers,
targets). ``--only NAME ...`` runs a subset; sections that need ../shared/data are skipped
with a note when it is absent.
"""
import argparse
import datetime
import json
import os
import platform
import subprocess
import sys
import time
import traceback
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
RESULTS = REPO / "docs" / "results"
SHARED_DATA = REPO.parent / "shared" / "data"


def _transport():
    from bifocal_reid_ros.bench.transport import run
    return run(runs=3, seconds=8.0)


def _dewarp():
    from bifocal_reid_ros.bench.dewarp import bench_dewarp_node
    return bench_dewarp_node(repeats=15)


def _sgm():
    from bifocal_reid_ros.bench.sgm import bench_sgm
    from bifocal_reid_ros.stereo.synthetic import depth_noise_check
    return {"matcher": bench_sgm(repeats=3),
            "depth_noise": [depth_noise_check(z) for z in (2.0, 5.0, 10.0, 20.0)]}


def _disparity_node():
    from bifocal_reid_ros.bench.disparity_node import bench_node_overhead
    return bench_node_overhead(repeats=5)


def _stereo_accuracy():
    out = {}
    datasets = ["motorcycle"] + (["tsukuba"] if (SHARED_DATA / "stereo").is_dir() else [])
    for name in datasets:
        result = subprocess.run([sys.executable, "-m", "bifocal_reid_ros.cli.stereo_eval", "--dataset", name,
                                 "--data-dir", str(SHARED_DATA), "--baseline-opencv", "--format", "json"],
                                capture_output=True, text=True, check=True)
        out[name] = json.loads(result.stdout)
    return out


def _features():
    from bifocal_reid_ros.bench.features import bench_features
    return {"wall_ms_per_crop": bench_features(batch=64, repeats=5),
            "cpu_ms_per_crop": bench_features(batch=64, repeats=5, clock="cpu")}


def _gallery():
    from bifocal_reid_ros.bench.gallery import bench_match
    return bench_match(n=100_000, dims=(64, 128), repeats=7)


def _render():
    from bifocal_reid_ros.bench.render import bench_render
    return bench_render(repeats=5)


def _reid_node():
    """Per-frame path of reid_node: plain LOMO, and LOMO+XQDA trained on PKU when it is there."""
    import tempfile

    from bifocal_reid_ros.bench.reid_node import bench_reid_node
    out = {"lomo_euclidean": bench_reid_node()}
    pku = SHARED_DATA / "reid" / "pku_reid_62"
    if pku.is_dir():
        with tempfile.TemporaryDirectory() as tmp:
            model = Path(tmp) / "lomo_xqda.npz"
            subprocess.run([sys.executable, "-m", "bifocal_reid_ros.cli.train", str(pku), "--feature", "lomo",
                            "-o", str(model)], check=True, capture_output=True)
            out["lomo_xqda"] = bench_reid_node(model=str(model))
    return out


def _detector():
    from bifocal_reid_ros.bench.detector import bench_detector, bench_stereo_detector
    return {**bench_detector(repeats=5), "stereo": bench_stereo_detector()}


def _monocular_detector():
    from bifocal_reid_ros.bench.monocular import bench_monocular
    video = SHARED_DATA / "video" / "vtest.avi"
    if not video.is_file():
        return {"skipped": f"needs {video} (the shared data folder)"}
    return bench_monocular(video, repeats=3)


def _bags():
    from bifocal_reid_ros.bench.bags import bench_bag
    return bench_bag(pairs=60)


def _aravis():
    from bifocal_reid_ros.bench.aravis import bench_aravis
    return bench_aravis(rates=(10.0, 20.0, 30.0), seconds=10.0)


def _graph():
    """Measure the whole graph with the default detector, the ground-truth ablation beside it in the same run.

    Three starts (medians): what one start of the graph delivers varies by a few identities/s.
    """
    from bifocal_reid_ros.bench.graph import bench_graph
    from bifocal_reid_ros.graph import GROUNDTRUTH_ABLATION
    return bench_graph(seconds=10.0, rates=(5.0, 8.0, 10.0, 12.0), runs=3, beside=(GROUNDTRUTH_ABLATION,))


def _graph_groundtruth():
    """Measure the whole graph on the simulator's true boxes (the ablation of detection) up to 15 Hz."""
    from bifocal_reid_ros.bench.graph import bench_graph
    from bifocal_reid_ros.graph import GROUNDTRUTH_ABLATION
    return bench_graph(seconds=10.0, rates=(8.0, 10.0, 12.0, 15.0), runs=1, detector=GROUNDTRUTH_ABLATION)


SECTIONS = {
    "transport": _transport, "dewarp": _dewarp, "sgm": _sgm, "disparity_node": _disparity_node,
    "stereo_accuracy": _stereo_accuracy, "features": _features, "gallery": _gallery, "render": _render,
    "reid_node": _reid_node, "detector": _detector, "bags": _bags, "graph": _graph,
    "graph_groundtruth": _graph_groundtruth, "aravis": _aravis, "monocular_detector": _monocular_detector,
}


def machine() -> dict:
    """Return the machine's description: CPU, cores, Python, date and load average."""
    cpu = next((line.split(":", 1)[1].strip() for line in open("/proc/cpuinfo") if line.startswith("model name")),
               platform.processor())
    return {"cpu": cpu, "cores": os.cpu_count(), "python": platform.python_version(),
            "date": datetime.date.today().isoformat(), "load_avg_at_start": os.getloadavg()[0]}


def main(argv=None) -> int:
    """Run the benchmark sections and write their results; return 1 if a section failed, else 0."""
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--only", nargs="+", choices=sorted(SECTIONS), help="run these sections only")
    args = parser.parse_args(argv)
    RESULTS.mkdir(parents=True, exist_ok=True)
    path = RESULTS / "benchmarks.json"
    results = json.loads(path.read_text()) if path.exists() and args.only else {}
    results["machine"] = machine()
    failed = []
    for name in args.only or SECTIONS:
        start = time.monotonic()
        print(f"bench: {name} ...", flush=True)
        try:
            results[name] = SECTIONS[name]()
        except Exception:  # one broken section must not hide the others' numbers
            failed.append(name)
            results[name] = {"error": traceback.format_exc(limit=3)}
        print(f"bench: {name} done in {time.monotonic() - start:.0f} s", flush=True)
    path.write_text(json.dumps(results, indent=2, default=float) + "\n")
    from bifocal_reid_ros.bench.report import write_markdown
    write_markdown(results, RESULTS / "benchmarks.md")
    print(f"bench: wrote {path.relative_to(REPO)} and benchmarks.md")
    if failed:
        print(f"bench: failed sections: {', '.join(failed)}", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
