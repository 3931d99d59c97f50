"""The launch file, checked against launch_ros's parameter typing rule and the nodes' schemas.

launch and launch_ros cannot be installed here (ROS_ENV.md), so stand-in modules record the
actions the launch file builds; what launch_ros then does with a parameter value is applied
by ``evaluate`` below: a bare substitution is YAML-typed (``yaml.safe_load`` of its text,
launch_ros's evaluate_parameter_dict), a ``ParameterValue(..., value_type=T)`` keeps a string
a string and YAML-types the other types. Each resulting value must have the type the node
declares for that parameter.
"""
import importlib
import importlib.util
import sys
import types
from pathlib import Path

import pytest
import yaml

from bifocal_reid_ros.graph import read_graph

REPO = Path(__file__).resolve().parents[1]
LAUNCH_FILE = REPO / "launch" / "bifocal_reid.launch.py"
# rclpy's own parameters, declared by every node.
RCLPY_PARAMS = {"use_sim_time": bool}
# Texts a user may give for a string argument: each would be YAML-typed to something else.
STRING_SAMPLES = ("0", "1", "true", "1.5", "", "null", "/dev/video0", "aravis:Allied Vision-Mako-1")


class Recorded:
    """A stand-in launch entity: keeps its constructor arguments."""

    def __init__(self, *args, **kwargs):
        self.args, self.kwargs = args, kwargs


class LaunchConfiguration(Recorded):
    @property
    def name(self):
        return self.args[0]


class ParameterValue(Recorded):
    pass


@pytest.fixture
def launch_stand_ins(monkeypatch):
    modules = {
        "launch": {"LaunchDescription": Recorded},
        "launch.actions": {name: type(name, (Recorded,), {}) for name in
                           ("DeclareLaunchArgument", "GroupAction", "SetEnvironmentVariable")},
        "launch.substitutions": {"LaunchConfiguration": LaunchConfiguration},
        "launch_ros": {},
        "launch_ros.actions": {name: type(name, (Recorded,), {}) for name in ("Node", "PushRosNamespace")},
        "launch_ros.parameter_descriptions": {"ParameterValue": ParameterValue},
    }
    for name, attributes in modules.items():
        monkeypatch.setitem(sys.modules, name, types.SimpleNamespace(**attributes))


def describe(monkeypatch, **env):
    for variable in ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE"):
        monkeypatch.delenv(variable, raising=False)
    for variable, value in env.items():
        monkeypatch.setenv(variable, value)
    spec = importlib.util.spec_from_file_location("bifocal_reid_launch", LAUNCH_FILE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.generate_launch_description().args[0]


def of_type(actions, name):
    return [a for a in actions if type(a).__name__ == name]


def nodes_of(actions):
    (group,) = of_type(actions, "GroupAction")
    return [a for a in group.args[0] if type(a).__name__ == "Node"]


def evaluate(value, given: dict):
    """The value launch_ros hands to the node for ``value`` with the launch arguments ``given``."""
    if isinstance(value, ParameterValue):
        text = given[value.args[0].name]
        target = value.kwargs.get("value_type")
        if target is str:
            return text
        loaded = yaml.safe_load(text)
        return float(loaded) if target is float and type(loaded) is int else loaded
    if isinstance(value, LaunchConfiguration):
        loaded = yaml.safe_load(given[value.name])
        if loaded is None:
            raise TypeError(f"launch_ros refuses the empty value of {value.name}")
        return loaded
    return value


def declared_types(executable: str) -> dict:
    module = importlib.import_module(f"bifocal_reid_ros.nodes.{executable}")
    return {**RCLPY_PARAMS, **{p.name: type(p.default) for p in module.PARAMS}}


def type_errors(nodes, given: dict) -> list[str]:
    errors = []
    for node in nodes:
        declared = declared_types(node.kwargs["executable"])
        for key, value in node.kwargs["parameters"][-1].items():
            try:
                got = evaluate(value, given)
            except TypeError as err:
                errors.append(f"{node.kwargs['name']}.{key}: {err}")
                continue
            if key not in declared:
                errors.append(f"{node.kwargs['name']}.{key} is not a parameter of {node.kwargs['executable']}")
            elif type(got) is not declared[key]:
                errors.append(f"{node.kwargs['name']}.{key} = {got!r} is {type(got).__name__}, "
                              f"declared {declared[key].__name__}")
    return errors


def test_every_argument_value_reaches_the_nodes_with_the_declared_type(launch_stand_ins, monkeypatch):
    actions = describe(monkeypatch)
    defaults = {a.args[0]: a.kwargs["default_value"] for a in of_type(actions, "DeclareLaunchArgument")}
    nodes = nodes_of(actions)
    assert {n.kwargs["executable"] for n in nodes} >= {"camera_node", "dewarp_node", "disparity_node",
                                                       "detector_node", "reid_node", "height_node",
                                                       "fusion_node"}
    assert type_errors(nodes, defaults) == []
    graph = read_graph(REPO / "config" / "graph.yaml")
    for name, argument in graph.arguments.items():
        samples = STRING_SAMPLES if argument.type is str else (argument.default_text,)
        for text in samples:
            assert type_errors(nodes, {**defaults, name: text}) == [], f"{name}:={text!r}"


def test_the_rule_catches_an_untyped_substitution(launch_stand_ins, monkeypatch):
    """What the launch file did before: a bare LaunchConfiguration for a string parameter."""
    nodes = nodes_of(describe(monkeypatch))
    camera = next(n for n in nodes if n.kwargs["executable"] == "camera_node")
    camera.kwargs["parameters"][-1]["fisheye.source"] = LaunchConfiguration("fisheye_source")
    errors = type_errors([camera], {"fisheye_source": "0", "rectilinear_source": "1", "scenario": "",
                                    "use_sim_time": "false"})
    assert errors == ["camera_node.fisheye.source = 0 is int, declared str"]


def test_launch_arguments_and_process_options(launch_stand_ins, monkeypatch):
    actions = describe(monkeypatch)
    declared = {a.args[0]: a.kwargs["default_value"] for a in of_type(actions, "DeclareLaunchArgument")}
    assert {"scenario", "namespace", "use_sim_time", "respawn", "gallery", "rig"} <= set(declared)
    assert Path(declared["gallery"]).is_absolute(), "the gallery must not depend on where ros2 launch runs"
    assert declared["use_sim_time"] == "false" and declared["respawn"] == "true"
    (group,) = of_type(actions, "GroupAction")
    push = group.args[0][0]
    assert type(push).__name__ == "PushRosNamespace" and push.args[0].name == "namespace"
    for node in nodes_of(actions):
        assert node.kwargs["respawn"].name == "respawn" and node.kwargs["respawn_delay"] > 0
        assert node.kwargs["parameters"][-1]["use_sim_time"].args[0].name == "use_sim_time"
        assert node.kwargs["parameters"][0].name == "rig"


def test_the_fast_dds_profile_is_set_only_when_the_user_has_none(launch_stand_ins, monkeypatch):
    (profile,) = of_type(describe(monkeypatch), "SetEnvironmentVariable")
    assert profile.args[0] == "FASTRTPS_DEFAULT_PROFILES_FILE" and profile.args[1].endswith("fastdds_profile.xml")
    for variable in ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE"):
        assert of_type(describe(monkeypatch, **{variable: "/etc/mine.xml"}), "SetEnvironmentVariable") == []
