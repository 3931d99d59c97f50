"""Shared pieces of the reliability commands.

Shared pieces of the reliability commands (no ROS import): an isolated environment for a
graph, the graph's processes, Fast DDS shared-memory clean-up, result files.
"""
import json
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

from bifocal_reid_ros.graph import GROUNDTRUTH_ABLATION, simulator_arguments

REPO = Path(__file__).resolve().parents[2]
RESULTS = REPO / "docs" / "results" / "reliability"
DEFAULT_GRAPH = REPO / "config" / "graph.yaml"
# The graph's launch arguments for the reliability runs: camera_node renders the robot walk; the
# true boxes (the ablation) keep these runs about the processes and DDS, as they were measured.
SIMULATED_WALK = simulator_arguments(REPO / "config" / "scenarios" / "robot_walk.yaml", GROUNDTRUTH_ABLATION)


def graph_env(domain_id: int, log_dir: Path, discovery: str = "LOCALHOST") -> dict:
    """Return the caller's environment on its own ROS domain, logs in ``log_dir``."""
    return dict(os.environ, ROS_DOMAIN_ID=str(domain_id), ROS_AUTOMATIC_DISCOVERY_RANGE=discovery,
                ROS_LOG_DIR=str(log_dir), PYTHONUNBUFFERED="1", RCUTILS_LOGGING_BUFFERED_STREAM="0")


def work_dir(prefix: str) -> Path:
    """Create and return a new temporary directory whose name starts with ``prefix``."""
    return Path(tempfile.mkdtemp(prefix=prefix))


def use_gallery(nodes, path: Path) -> None:
    """Point every node that opens the gallery (reid nodes; fusion_node for the heights) at ``path``."""
    for spec in nodes:
        if spec.executable in ("reid_node", "fusion_node"):
            spec.params["gallery"] = str(path)


def clean_shared_memory(env=None) -> None:
    """``fastdds shm clean``: removes segments whose owners are gone (SIGKILLed nodes)."""
    fastdds = shutil.which("fastdds", path=(env or os.environ).get("PATH"))
    if fastdds:
        subprocess.run([fastdds, "shm", "clean"], env=env, capture_output=True, timeout=60)


def write_results(name: str, data: dict, markdown: str, out_dir: Path = RESULTS) -> None:
    """Write ``<name>.json`` and ``<name>.md`` into ``out_dir``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / f"{name}.json").write_text(json.dumps(data, indent=2) + "\n")
    (out_dir / f"{name}.md").write_text(markdown)
    print(f"wrote {out_dir / name}.md and .json")
