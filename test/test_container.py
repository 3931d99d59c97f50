"""bifocal_container: the graph's nodes in one process, against the same nodes as processes.

The walk bag of test_graph_replay (half scale, 4 Hz, an enrolled owner and a stranger) is
played through the graph of config/graph.yaml with its default (image) detector twice, at the
same time on two domains: as one process per node and composed (``composed()``: every node in
one bifocal_container), each with a fresh gallery and the same enrolment, at a quarter of its
speed so that the detector sees most frames on a loaded machine (the session fixture
``image_detector_walks``; test_graph_image_detector checks the processes' run too). Every node
works on header stamps only, so with no frame dropped both graphs decide the same. Timing
enters only where a loaded machine drops a frame in one run (the detector works on the newest
set): that frame is then missing from its decisions, or fusion decides it on the one view whose
re-id arrived (it does not wait for a silent view), which can change that decision. So the test
requires each graph to decide at least half of the bag's frames and the same (person, path) for
at least 95 % of the (stamp, track) pairs both decided.
"""
import os
import shutil
import subprocess

import pytest
import yaml

from sensor_msgs.msg import Image

from bifocal_reid_ros.graph import CONTAINER, composed, exit_reason, load_graph
from bifocal_reid_ros.rig.rig import default_rig, save_rig
from bifocal_reid_ros.sim.render import scaled_rig
from ros_harness import NodeProcess
from test_graph_replay import stamp_ns

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
GRAPH = os.path.join(REPO, "config", "graph.yaml")


def container(*args, env=None, timeout=60):
    return subprocess.run([shutil.which("bifocal_container"), *map(str, args)], capture_output=True, text=True,
                          timeout=timeout, env=env)


def test_refuses_an_entry_that_is_no_node_class(tmp_path):
    graph = tmp_path / "graph.yaml"
    graph.write_text(yaml.safe_dump({"nodes": [{"executable": "dewarp_node"},
                                               {"executable": "bifocal_bag", "name": "player"}]}))
    result = container(graph, "--nodes", "player")
    assert result.returncode == 2
    assert "node player cannot run in bifocal_container" in result.stderr, result.stderr
    assert "dewarp_node" in result.stderr  # the composable executables are named


def test_refuses_an_unknown_node_name():
    result = container(GRAPH, "--nodes", "dewarp_node", "reid_nowhere")
    assert result.returncode == 2
    assert "no node(s) named ['reid_nowhere']" in result.stderr, result.stderr


def test_refuses_command_arguments_and_unknown_launch_arguments(tmp_path):
    graph = tmp_path / "graph.yaml"
    graph.write_text(yaml.safe_dump({"nodes": [{"executable": "dewarp_node", "arguments": ["--fast"]}]}))
    result = container(graph)
    assert result.returncode == 2
    assert "node dewarp_node cannot run in bifocal_container: arguments ['--fast']" in result.stderr, result.stderr
    result = container(GRAPH, "colour:=red")
    assert result.returncode == 2 and "unknown launch argument(s) ['colour']" in result.stderr, result.stderr


def test_a_node_that_cannot_start_is_named_and_the_container_exits_1(ros, tmp_path):
    graph = tmp_path / "graph.yaml"
    graph.write_text(yaml.safe_dump({"nodes": [
        {"executable": "height_node"},
        {"executable": "dewarp_node", "name": "wide_dewarp", "params": {"dewarp.width": 4}}]}))
    result = container(graph, env=ros.env)
    assert result.returncode == 1, result.stderr + result.stdout
    output = result.stderr + result.stdout
    assert "[wide_dewarp]" in output and "cannot start" in output and "dewarp.width" in output, output


def test_composed_keeps_other_entries_as_processes(tmp_path):
    graph = tmp_path / "graph.yaml"
    graph.write_text(yaml.safe_dump({"respawn": True, "nodes": [
        {"executable": "camera_node"},
        {"executable": "dewarp_node"},
        {"executable": "reid_node", "name": "reid_fisheye", "params": {"gallery": "g.db"}},
        {"executable": "bifocal_bag", "name": "player", "arguments": ["play", "bag"]}]}))
    nodes = load_graph(graph, {})
    specs = composed(nodes, graph, {})
    assert [s.label for s in specs] == [CONTAINER, "player"]
    box = specs[0]
    assert box.arguments == [str(graph.resolve()), "--nodes", "camera_node", "dewarp_node", "reid_fisheye"]
    assert box.respawn and not box.params and not box.remaps


CAMERA_SCENARIO = """
rig: {file: rig.yaml}
duration_s: 20.0
rate_hz: 5.0
lux: 500.0
seed: 3
people:
  - {id: walker, texture: procedural, height_m: 1.7, waypoints: [[5.0, 1.0], [5.0, -1.0]], speed_mps: 1.0,
     mode: back_and_forth}
"""


def test_camera_node_runs_in_the_container_and_feeds_its_neighbours(ros, tmp_path):
    save_rig(scaled_rig(default_rig(), 0.25), tmp_path / "rig.yaml")
    (tmp_path / "scenario.yaml").write_text(CAMERA_SCENARIO)
    graph = tmp_path / "graph.yaml"
    graph.write_text(yaml.safe_dump({"params_files": ["rig.yaml"], "nodes": [
        {"executable": "camera_node", "params": {"sim.scenario": str(tmp_path / "scenario.yaml"), "rate_hz": 5.0}},
        {"executable": "dewarp_node"}]}))
    dewarped = ros.collect(Image, "fisheye/dewarped/image")
    rectified = ros.collect(Image, "stereo/rectilinear/image_rect")
    box = NodeProcess([shutil.which("bifocal_container"), str(graph)], ros.env, tmp_path / "container.log")
    try:
        assert ros.wait_for(lambda: len(dewarped) >= 3 and len(rectified) >= 3, 60, process=box), box.output()
        assert set(ros.node.get_node_names()) >= {"camera_node", "dewarp_node"}
    finally:
        code = box.stop()
    assert code == 0, box.log_path.read_text()


@pytest.fixture(scope="module")
def decisions(image_detector_walks):
    """{mode: {(stamp, track id): (person id, path)}} of the walk, and the bag's stamps."""
    out = {"stamps": set(image_detector_walks["processes"].truth["walk"].stamps)}
    for mode, replay in image_detector_walks.items():
        out[mode] = {(stamp_ns(m.header), i.track_id): (i.person_id, i.path)
                     for m in replay.identities.messages for i in m.identities}
        out[mode + "_frames"] = {stamp_ns(m.header) for m in replay.identities.messages}
        out[mode + "_processes"] = dict(replay.runner.processes)
        out[mode + "_exit"] = replay.runner.stop()  # stopped already: the exit codes
    return out


def test_composed_graph_is_one_process_with_every_node(decisions):
    assert set(decisions["composed_processes"]) == {CONTAINER}
    assert len(decisions["processes_processes"]) == 7


# The composed graph shares one GIL: on a machine loaded far beyond its cores it loses frames
# the processes keep (at load 20 on 2 cores: 20 of 44 at half speed). Half of the frames, and
# of the decisions of the graph that decided fewer, must be common.
MIN_DECIDED = 0.5


def test_composed_graph_decides_as_the_processes_do(decisions):
    stamps = decisions["stamps"]
    for mode in ("processes", "composed"):
        got = decisions[mode + "_frames"] & stamps
        assert len(got) >= MIN_DECIDED * len(stamps), f"{mode}: {len(got)} of {len(stamps)} frames decided"
    common = decisions["processes"].keys() & decisions["composed"].keys()
    fewer = min(len(decisions["processes"]), len(decisions["composed"]))
    assert len(common) >= MIN_DECIDED * fewer, (len(common), len(decisions["processes"]), len(decisions["composed"]))
    differ = {k: (decisions["processes"][k], decisions["composed"][k]) for k in sorted(common)
              if decisions["processes"][k] != decisions["composed"][k]}
    print(f"{len(common)} decisions in both graphs, of {len(decisions['processes'])} / {len(decisions['composed'])}; "
          f"{len(differ)} differ")
    assert len(differ) <= 0.05 * len(common), differ
    assert any(person == "owner" for person, _ in decisions["composed"].values())


def test_every_process_ends_cleanly(decisions):
    for mode in ("processes", "composed"):
        codes = decisions[mode + "_exit"]
        assert all(code == 0 for code in codes.values()), {n: exit_reason(c) for n, c in codes.items()}
        for process in decisions[mode + "_processes"].values():
            assert process.poll() is not None
            with pytest.raises(ProcessLookupError):  # nothing is left in its process group
                os.killpg(process.pid, 0)
