"""The whole bifocal re-id graph for full ROS 2 installs (ros2 launch bifocal_reid_ros bifocal_reid.launch.py).

The graph is config/graph.yaml, the same file bifocal_graph runs: its launch arguments become
DeclareLaunchArguments (``ros2 launch ... --show-args`` lists them: scenario:=, namespace:=,
use_sim_time:=, respawn:=, gallery:=, ...) and its nodes launch_ros Nodes. Every parameter set
from an argument is typed by the argument's default (ParameterValue with value_type), because
launch_ros would otherwise YAML-type the text and ``fisheye_source:=0`` would reach camera_node
as an integer. The project's Fast DDS profile (large images over shared memory) is set only
when the user has chosen no profile of their own.
"""
import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, GroupAction, SetEnvironmentVariable
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node, PushRosNamespace
from launch_ros.parameter_descriptions import ParameterValue

from bifocal_reid_ros.graph import ArgRef, read_graph

PROFILE_VARIABLES = ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE")


def generate_launch_description():
    """Return the launch description of config/graph.yaml, its arguments as launch arguments."""
    share = get_package_share_directory("bifocal_reid_ros")
    graph = read_graph(os.path.join(share, "config", "graph.yaml"))

    def parameter(value):
        if isinstance(value, ArgRef):
            return ParameterValue(LaunchConfiguration(value.name), value_type=graph.arguments[value.name].type)
        return value

    def substitution(value):
        return LaunchConfiguration(value.name) if isinstance(value, ArgRef) else value

    actions = [DeclareLaunchArgument(arg.name, default_value=arg.default_text, description=arg.description)
               for arg in graph.arguments.values()]
    if not any(os.environ.get(variable) for variable in PROFILE_VARIABLES):
        actions.append(SetEnvironmentVariable(PROFILE_VARIABLES[0],
                                              os.path.join(share, "config", "fastdds_profile.xml")))
    nodes = [Node(package="bifocal_reid_ros", executable=spec.executable, name=spec.label, output="screen",
                  arguments=spec.arguments,
                  remappings=[(source, substitution(target)) for source, target in spec.remaps.items()],
                  parameters=[*(substitution(f) for f in spec.params_files),
                              {key: parameter(value) for key, value in spec.params.items()}],
                  respawn=substitution(spec.respawn), respawn_delay=spec.respawn_delay_s)
             for spec in graph.nodes]
    actions.append(GroupAction([PushRosNamespace(substitution(graph.namespace)), *nodes]))
    return LaunchDescription(actions)
