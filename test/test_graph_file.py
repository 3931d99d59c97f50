"""Graph files: what load_graph accepts and refuses, and the command line each node gets."""
import shutil
from pathlib import Path

import pytest

from bifocal_reid_ros.graph import GraphError, NodeSpec, load_graph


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


def test_shipped_graph_runs_the_height_gate_on_the_reid_gallery_and_ground_truth_as_external_input():
    nodes = {spec.label: spec for spec in load_graph(Path(__file__).resolve().parents[1] / "config" / "graph.yaml")}
    galleries = {nodes[name].params["gallery"] for name in ("reid_fisheye", "reid_rectilinear", "fusion_node")}
    assert len(galleries) == 1  # fusion_node reads its heights from the file the reid nodes enrol into
    detector = nodes["detector_node"]
    assert detector.params["backend"] == "external"
    assert detector.remaps == {f"{v}/external/detections": f"{v}/groundtruth/detections"
                               for v in ("fisheye", "rectilinear")}
