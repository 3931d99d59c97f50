"""Whole-graph benchmark: config/graph.yaml's nodes live on a simulated scene with 3 people.

``bench_graph(seconds, rate_hz, scale)`` writes a rig file (the default rig, both cameras
scaled by ``scale``; 1.0 = the reference 1936x1216 hardware), a scenario with three people
walking at 4-10 m, and a graph file, starts every node (camera_node rendering the scenario
at ``rate_hz``, dewarp, ROI disparity, ground-truth detector, reid per view with a gallery,
height, fusion) on a domain of its own, and measures for ``seconds``:

* frames per second of ``persons/identities`` (arrival rate at an observer),
* latency from the capture stamp (camera_node stamps with its clock, i.e. wall time) to the
  identity array's arrival, p50 / p95,
* per node: CPU % (utime + stime from /proc/<pid>/stat over the window) and max RSS
  (VmHWM from /proc/<pid>/status),
* the bottleneck: the node with the highest CPU share, and whether it saturates one core.

The graph's stereo settings are graph.yaml's (rectified at half resolution, 64 disparities,
ROI mode) scaled with the rig, so ``scale`` 1.0 is exactly the shipped configuration.
``graph_nodes`` / ``write_rig_files`` are shared with test/test_graph_replay.py.
"""
from __future__ import annotations

import dataclasses
import os
import shutil
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import yaml

from bifocal_reid_ros.graph import GraphRunner, NodeSpec, exit_reason
from bifocal_reid_ros.rig.rig import Mounting, default_rig, save_rig
from bifocal_reid_ros.sim.render import scaled_rig

# graph.yaml at the reference resolution: dewarped view 1280x960 (120 deg), rectified pair
# 968x608 with f = 426.6 px, 64 disparities.
DEWARP_SIZE = (1280, 960)
RECTIFY_SIZE = (968, 608)
RECTIFY_FOCAL_PX = 426.6
DISPARITY_RANGE = 64
ROBOT_MOUNTING = Mounting(1.2, 0.0)


def write_rig_files(folder: Path, scale: float, mounting: Mounting = ROBOT_MOUNTING) -> tuple[Path, Path]:
    """(rig file, view file) in ``folder``: the default rig scaled by ``scale`` with ``mounting``,
    and the dewarped view / rectified pair sizes scaled alike (dewarp.* is read by dewarp,
    detector and fusion; rectify.* by dewarp), so every node agrees on the images."""
    rig = dataclasses.replace(default_rig() if scale == 1.0 else scaled_rig(default_rig(), scale), mounting=mounting)
    rig_file = folder / "rig.yaml"
    save_rig(rig, rig_file)
    view = {"dewarp": {"width": round(DEWARP_SIZE[0] * scale), "height": round(DEWARP_SIZE[1] * scale)},
            "rectify": {"width": round(RECTIFY_SIZE[0] * scale), "height": round(RECTIFY_SIZE[1] * scale),
                        "focal_px": RECTIFY_FOCAL_PX * scale}}
    view_file = folder / "views.yaml"
    view_file.write_text(yaml.safe_dump({"/**": {"ros__parameters": view}}))
    return rig_file, view_file


def graph_nodes(rig_file: Path, view_file: Path, gallery: Path, camera: dict | None = None,
                owner_id: str = "owner", reid: dict | None = None) -> list[NodeSpec]:
    """The nodes of config/graph.yaml with the given rig and view files (every node gets both).
    ``camera``: camera_node parameters, or None for no camera (a bag feeds the graph)."""
    files = [rig_file, view_file]
    reid = dict(reid or {}, gallery=str(gallery))
    nodes = [NodeSpec("camera_node", dict(camera), files)] if camera is not None else []
    nodes += [
        NodeSpec("dewarp_node", {}, files),
        NodeSpec("disparity_node", {"roi_mode": True, "disparity_range": DISPARITY_RANGE}, files),
        NodeSpec("detector_node", {"backend": "groundtruth"}, files),
        NodeSpec("reid_node", dict(reid, view="fisheye"), files, "reid_fisheye"),
        NodeSpec("reid_node", dict(reid, view="rectilinear"), files, "reid_rectilinear"),
        NodeSpec("height_node", {}, files),
        NodeSpec("fusion_node", {"owner_id": owner_id}, files),
    ]
    return nodes


def write_graph_file(path: Path, nodes: list[NodeSpec]) -> Path:
    """The nodes as a graph file (load_graph format) next to their params files."""
    entries = []
    for spec in nodes:
        entry = {"executable": spec.executable, "params": spec.params,
                 "params_files": [os.path.relpath(f, path.parent) for f in spec.params_files]}
        if spec.name:
            entry["name"] = spec.name
        entries.append(entry)
    path.write_text(yaml.safe_dump({"nodes": entries}, sort_keys=False))
    return path
