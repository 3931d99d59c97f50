"""Heights and CPU of disparity_node's matcher settings on the graph's rectified pair.

config/graph.yaml runs disparity_node with cheaper settings than the node defaults (its
``disparity_range`` and matcher parameters). This renders frames of one person (2-12 m,
random heading and lateral offset, the simulator's true box), rectifies each pair as
dewarp_node does by default (the fisheye's scale, 968x608 at the reference rig), and measures
the person's height with each setting on the same frames, as height_node does (ground from
the mounting). Per setting: the height errors, the largest change against the node defaults
at the graph's ``disparity_range``, and the matcher's CPU per frame (ROI matching of the box;
the rectification, shared by all, is not counted). ``python -m
bifocal_reid_ros.bench.graph_matcher`` prints JSON.
"""
from __future__ import annotations

import json
import math
import time
from dataclasses import fields

import numpy as np

from bifocal_reid_ros.bench.graph import DISPARITY_PARAMS
from bifocal_reid_ros.experiments.height import estimator_for
from bifocal_reid_ros.experiments.identities import procedural_identities
from bifocal_reid_ros.experiments.scene import RECTILINEAR, TRUE_BOXES, Scene
from bifocal_reid_ros.perception.height import HeightError
from bifocal_reid_ros.rectify.stereo_rectify import StereoRectifier
from bifocal_reid_ros.stereo.geometry import StereoGeometry
from bifocal_reid_ros.stereo.sgm import SgmMatcher, SgmParameters

DISTANCES_M = (2.0, 3.0, 4.5, 6.0, 8.0, 10.0, 12.0)
MATCHER_KEYS = {f.name for f in fields(SgmParameters)}


def matcher_settings() -> dict[str, SgmParameters]:
    """Return the settings compared: node defaults at the graph's range, each graph change alone, the graph's."""
    graph = {k: v for k, v in DISPARITY_PARAMS.items() if k in MATCHER_KEYS}
    defaults = SgmParameters(disparity_range=graph["disparity_range"])
    settings = {"node_defaults": defaults}
    for key, value in graph.items():
        if key != "disparity_range" and getattr(defaults, key) != value:
            settings[f"only {key} {value}"] = defaults.replace(**{key: value})
    settings["graph"] = defaults.replace(**graph)
    return settings


def bench_graph_matcher(frames_per_distance: int = 4, seed: int = 5) -> dict:
    """Measure heights and matcher CPU per setting on the same rendered frames (module docstring)."""
    scene = Scene(boxes=TRUE_BOXES)
    pair = StereoRectifier(scene.rig)  # dewarp_node's default rectification
    left_camera = pair.left_camera
    geometry = StereoGeometry(left_camera.fx, left_camera.fy, left_camera.cx, left_camera.cy, pair.baseline_m,
                              pair.rotation_left)
    estimator = estimator_for(scene)
    settings = matcher_settings()
    matchers = {name: SgmMatcher(params) for name, params in settings.items()}
    identities = procedural_identities(6, seed)
    rng = np.random.default_rng(seed)
    errors = {name: [] for name in settings}
    cpu_s = {name: 0.0 for name in settings}
    for i, distance in enumerate(np.repeat(DISTANCES_M, frames_per_distance)):
        height = float(rng.normal(1.72, 0.08))
        person = identities[i % len(identities)]
        probe = scene.person(person.person_id, person.appearance, float(distance),
                             float(rng.uniform(-math.pi, math.pi)), height, float(rng.uniform(-0.8, 0.8)))
        frame = scene.render(probe, rng)
        box = frame.people[RECTILINEAR][0].box
        left, right = pair.apply(frame.rectilinear, frame.fisheye)
        rectified = estimator.rectified_box(box, geometry, left.shape[1], left.shape[0])
        for name, matcher in matchers.items():
            start = time.process_time()
            disparity = matcher.compute_boxes(left, right, [rectified])
            cpu_s[name] += time.process_time() - start
            try:
                errors[name].append(estimator.measure(disparity, geometry, box, matcher.params.min_disparity).height
                                    - height)
            except HeightError:
                errors[name].append(math.nan)
    reference = np.array(errors["node_defaults"])
    frames = len(reference)
    rows = {}
    for name, values in errors.items():
        e = np.array(values)
        rows[name] = {"mean_abs_error_mm": 1000.0 * float(np.nanmean(np.abs(e))),
                      "bias_mm": 1000.0 * float(np.nanmean(e)),
                      "max_change_vs_node_defaults_mm": 1000.0 * float(np.nanmax(np.abs(e - reference))),
                      "failed": int(np.isnan(e).sum()), "cpu_ms_per_frame": 1000.0 * cpu_s[name] / frames,
                      "cpu_ratio_vs_node_defaults": cpu_s[name] / cpu_s["node_defaults"]}
    return {"pair": [left_camera.width, left_camera.height], "frames": frames, "distances_m": list(DISTANCES_M),
            "graph_parameters": {k: v for k, v in DISPARITY_PARAMS.items() if k in MATCHER_KEYS}, "settings": rows}


if __name__ == "__main__":
    print(json.dumps(bench_graph_matcher(), indent=2))
