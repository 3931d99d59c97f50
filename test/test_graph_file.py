"""Graph files: what load_graph accepts and refuses, and the command line each node gets."""
import shutil
import stat
import time
from pathlib import Path

import pytest

from bifocal_reid_ros.graph import GraphError, GraphRunner, NodeSpec, load_graph, simulator_arguments


def write(folder: Path, text: str) -> Path:
    (folder / "rig.yaml").write_text("/**:\n  ros__parameters: {}\n")
    path = folder / "graph.yaml"
    path.write_text(text)
    return path


def test_nodes_params_remaps_arguments_and_config_folder(tmp_path):
    path = write(tmp_path, """
namespace: robot1
params_files: [rig.yaml]
nodes:
  - executable: reid_node
    name: reid_long
    params: {view: rectilinear, gallery: $CONFIG/g.db, top_k: 3}
    remaps: {rectilinear/reid: reid/long}
  - executable: bifocal_bag
    name: bag_player
    arguments: [play, $CONFIG/walk, --loop, --rate, 0.5]
""")
    reid, player = load_graph(path)
    assert reid.label == "reid_long" and reid.params == {"view": "rectilinear", "gallery": f"{tmp_path}/g.db",
                                                         "top_k": 3}
    assert reid.params_files == [tmp_path / "rig.yaml"] and reid.namespace == "robot1"
    assert player.arguments == ["play", f"{tmp_path}/walk", "--loop", "--rate", "0.5"]
    argv = player.argv()
    assert argv[1:7] == ["play", f"{tmp_path}/walk", "--loop", "--rate", "0.5", "--ros-args"]
    assert ["-r", "__node:=bag_player"] == argv[7:9] and ["-r", "__ns:=/robot1"] == argv[9:11]
    argv = reid.argv()
    assert argv[1] == "--ros-args" and "rectilinear/reid:=reid/long" in argv and "top_k:=3" in argv


@pytest.mark.parametrize("text, reason", [
    ("nodes: []", "non-empty 'nodes'"),
    ("nodes: [{name: x}]", "needs an 'executable'"),
    ("nodes: [{executable: a, colour: red}]", "unknown key(s) ['colour']"),
    ("nodes: [{executable: a, arguments: play}]", "arguments must be a list"),
    ("nodes: [{executable: a}, {executable: a}]", "names must be unique"),
    ("nodes: [{executable: a, params_files: [missing.yaml]}]", "missing.yaml does not exist"),
    ("flavour: 1\nnodes: [{executable: a}]", "unknown key(s) ['flavour']"),
])
def test_bad_graph_files_are_refused_with_the_reason(tmp_path, text, reason):
    with pytest.raises(GraphError, match=reason.replace("[", r"\[").replace("(", r"\(").replace(")", r"\)")):
        load_graph(write(tmp_path, text))


def test_unknown_executable_names_the_missing_command():
    if shutil.which("no_such_node_exe"):
        pytest.skip("an executable of that name exists here")
    with pytest.raises(FileNotFoundError, match="no_such_node_exe"):
        NodeSpec("no_such_node_exe").argv()


ARGUMENTS = """
launch_arguments:
  source: {default: "0", description: a string that looks like a number}
  rate: {default: 2.0}
  sim_time: {default: false}
  respawn: {default: true}
  rig: {default: $CONFIG/rig.yaml}
params_files: [$(var rig)]
params: {use_sim_time: $(var sim_time)}
respawn: $(var respawn)
respawn_delay_s: 0.5
nodes:
  - executable: camera_node
    params: {fisheye.source: $(var source), rate_hz: $(var rate)}
  - executable: fusion_node
    respawn: false
"""


def test_launch_arguments_are_typed_by_their_defaults(tmp_path):
    path = write(tmp_path, ARGUMENTS)
    camera, fusion = load_graph(path)
    assert camera.params == {"use_sim_time": False, "fisheye.source": "0", "rate_hz": 2.0}
    assert camera.params_files == [tmp_path / "rig.yaml"]
    assert (camera.respawn, camera.respawn_delay_s) == (True, 0.5) and fusion.respawn is False
    camera, fusion = load_graph(path, {"source": "1", "rate": "5", "sim_time": "True", "respawn": "false"})
    assert camera.params == {"use_sim_time": True, "fisheye.source": "1", "rate_hz": 5.0}
    assert camera.respawn is False


@pytest.mark.parametrize("given, reason", [
    ({"colour": "red"}, "unknown launch argument(s) ['colour']"),
    ({"rate": "fast"}, "rate must be float, got 'fast'"),
    ({"sim_time": "yes"}, "sim_time must be true or false"),
    ({"rig": "/nonexistent/rig.yaml"}, "launch argument rig: /nonexistent/rig.yaml does not exist"),
])
def test_bad_launch_argument_values_are_refused(tmp_path, given, reason):
    with pytest.raises(GraphError, match=reason.replace("[", r"\[").replace("(", r"\(").replace(")", r"\)")):
        load_graph(write(tmp_path, ARGUMENTS), given)


@pytest.mark.parametrize("text, reason", [
    ("nodes: [{executable: a, params: {x: $(var nope)}}]", "$(var nope) is not a declared launch argument"),
    ("launch_arguments: {a: {default: x}}\nnodes: [{executable: a, params: {x: pre$(var a)}}]",
     "must be the whole value"),
    ("launch_arguments: {a: {value: x}}\nnodes: [{executable: a}]", "needs 'default'"),
    ("nodes: [{executable: a, respawn: sometimes}]", "respawn must be one of ['bool']"),
    ("nodes: [{executable: a, respawn_delay_s: -1}]", "respawn_delay_s must be a number of seconds >= 0"),
])
def test_bad_launch_argument_declarations_are_refused(tmp_path, text, reason):
    with pytest.raises(GraphError, match=reason.replace("[", r"\[").replace("(", r"\(").replace(")", r"\)")
                       .replace("$", r"\$")):
        load_graph(write(tmp_path, text))


def test_shipped_graph_defaults_to_the_cameras_with_an_absolute_per_user_gallery(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_DATA_HOME", str(tmp_path / "share"))
    nodes = {s.label: s for s in load_graph(Path(__file__).resolve().parents[1] / "config" / "graph.yaml")}
    folder = tmp_path / "share" / "bifocal_reid_ros"
    assert nodes["reid_fisheye"].params["gallery"] == str(folder / "gallery.db")
    assert folder.is_dir() and stat.S_IMODE(folder.stat().st_mode) == 0o700  # made for a fresh account
    assert nodes["camera_node"].params["sim.scenario"] == "" and nodes["detector_node"].params["backend"] == "stereo"
    assert nodes["detector_node"].remaps["fisheye/external/detections"] == "fisheye/external/detections"
    galleries = {nodes[n].params["gallery"] for n in ("reid_fisheye", "reid_rectilinear")}
    assert len(galleries) == 1 and Path(galleries.pop()).is_absolute()
    assert all(s.respawn for s in nodes.values())


def test_supervise_restarts_respawning_nodes_and_reports_the_others(tmp_path):
    respawning = NodeSpec("true", name="respawns", respawn=True, respawn_delay_s=0.3)
    final = NodeSpec("false", name="final")
    runner = GraphRunner([respawning, final], tmp_path)
    runner.start()
    try:
        dead, deadline = {}, time.monotonic() + 10.0
        while runner.respawns["respawns"] < 2 and time.monotonic() < deadline:
            dead.update(runner.supervise())
            time.sleep(0.05)
        assert runner.respawns["respawns"] >= 2
        assert dead == {"final": 1} and runner.respawns["final"] == 0
    finally:
        runner.stop()


def test_strings_that_read_as_other_types_reach_a_node_as_strings(ros):
    """``-p fisheye.source:=0`` would give camera_node an integer: the graph quotes it."""
    from rcl_interfaces.srv import GetParameters
    process = ros.start("fusion_node", {"owner_id": "0", "gallery": str(ros.tmp_path / "gallery.db")})
    client = ros.node.create_client(GetParameters, "/fusion_node/get_parameters")
    assert client.wait_for_service(timeout_sec=20), process.output()
    future = client.call_async(GetParameters.Request(names=["owner_id"]))
    assert ros.wait_for(future.done, 10)
    (value,) = future.result().values
    assert value.string_value == "0", process.output()


def test_bifocal_graph_lists_and_checks_launch_arguments(tmp_path, capsys):
    from bifocal_reid_ros.cli.graph import main
    path = write(tmp_path, ARGUMENTS)
    assert main([str(path), "--show-arguments"]) == 0
    assert "source:='0'  (str)" in capsys.readouterr().out
    assert main([str(path), "rate:=fast"]) == 2
    assert "rate must be float" in capsys.readouterr().err


def test_shipped_graph_runs_the_height_gate_on_the_reid_gallery_and_the_stereo_detector_on_the_simulator():
    graph = Path(__file__).resolve().parents[1] / "config" / "graph.yaml"
    scenario = graph.parent / "scenarios" / "x.yaml"
    nodes = {spec.label: spec for spec in load_graph(graph, simulator_arguments(scenario))}
    galleries = {nodes[name].params["gallery"] for name in ("reid_fisheye", "reid_rectilinear", "fusion_node")}
    assert len(galleries) == 1  # fusion_node reads its heights from the file the reid nodes enrol into
    assert nodes["detector_node"].params["backend"] == "stereo"
    assert not any("groundtruth" in target for target in nodes["detector_node"].remaps.values())
    assert nodes["camera_node"].params["sim.scenario"].endswith("x.yaml")
    # Ground truth only as the named ablation: the simulator's true boxes as external input.
    ablation = {spec.label: spec for spec in load_graph(graph, simulator_arguments(scenario, "groundtruth"))}
    detector = ablation["detector_node"]
    assert detector.params["backend"] == "external"
    assert detector.remaps == {f"{v}/external/detections": f"{v}/groundtruth/detections"
                               for v in ("fisheye", "rectilinear")}
