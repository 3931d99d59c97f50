"""The demo's graph set-up: no node is given the exact calibration under realistic conditions."""
from pathlib import Path

import pytest

from bifocal_reid_ros.capture.pair_source import simulated_scenario
from bifocal_reid_ros.demo import demo_nodes
from bifocal_reid_ros.rig.rig import load_rig

CONFIG = Path(__file__).resolve().parents[1] / "config"


@pytest.mark.parametrize("name", ["robot_walk_realistic.yaml", "robot_walk.yaml"])
def test_every_node_reads_the_rig_the_estimating_side_knows(tmp_path, name):
    path = CONFIG / "scenarios" / name
    scenario = simulated_scenario(path, None)
    nodes = demo_nodes(CONFIG / "graph.yaml", path, scenario, "stereo", tmp_path)
    assert {s.executable for s in nodes} >= {"camera_node", "detector_node", "height_node", "fusion_node"}
    for spec in nodes:
        rig_files = [f for f in spec.params_files if Path(f).name == "rig.yaml"]
        assert len(rig_files) == 1, (spec.label, spec.params_files)
        rig = load_rig(rig_files[0])
        expected = scenario.estimated_rig or scenario.rig
        assert (rig.mounting.height_m, rig.mounting.pitch_deg) == pytest.approx(
            (expected.mounting.height_m, expected.mounting.pitch_deg)), spec.label
        assert rig.rectilinear.fx == pytest.approx(expected.rectilinear.fx), spec.label
    if scenario.estimated_rig is not None:  # the calibration error reaches the mounting too
        assert abs(rig.mounting.pitch_deg - scenario.rig.mounting.pitch_deg) > 0.01
        assert abs(rig.mounting.pitch_deg - load_rig(CONFIG / "rig.yaml").mounting.pitch_deg) > 0.01
