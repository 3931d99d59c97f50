"""The whole bifocal re-id graph for full ROS 2 installs (ros2 launch bifocal_reid_ros bifocal_reid.launch.py).

camera_node serves the rig calibration from ``rig`` (default config/rig.yaml) in CameraInfo,
where the other nodes take it from (they read only the mounting from the file); the Fast DDS
profile for large images is set for all of them. ``scenario:=<yaml>`` feeds the graph
from the simulator instead of cameras; ``namespace:=<ns>`` pushes every topic under it.
"""
import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument, GroupAction, SetEnvironmentVariable
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node, PushRosNamespace


def generate_launch_description():
    share = get_package_share_directory("bifocal_reid_ros")
    rig = LaunchConfiguration("rig")
    gallery = LaunchConfiguration("gallery")
    def node(executable, name=None, params=()):
        return Node(package="bifocal_reid_ros", executable=executable, name=name or executable,
                    output="screen", parameters=[rig, *params])

    views = ("fisheye", "rectilinear")
    return LaunchDescription([
        DeclareLaunchArgument("rig", default_value=os.path.join(share, "config", "rig.yaml")),
        DeclareLaunchArgument("scenario", default_value="", description="simulator scenario; empty = cameras"),
        DeclareLaunchArgument("fisheye_source", default_value="0"),
        DeclareLaunchArgument("rectilinear_source", default_value="1"),
        DeclareLaunchArgument("gallery", default_value="gallery.db"),
        DeclareLaunchArgument("owner_id", default_value="owner"),
        DeclareLaunchArgument("namespace", default_value=""),
        SetEnvironmentVariable("FASTRTPS_DEFAULT_PROFILES_FILE",
                               os.path.join(share, "config", "fastdds_profile.xml")),
        GroupAction([
            PushRosNamespace(LaunchConfiguration("namespace")),
            node("camera_node", params=[{"sim.scenario": LaunchConfiguration("scenario"),
                                         "fisheye.source": LaunchConfiguration("fisheye_source"),
                                         "rectilinear.source": LaunchConfiguration("rectilinear_source")}]),
            node("dewarp_node"),
            node("disparity_node", params=[{"roi_mode": True}]),
            node("detector_node"),
            *[node("reid_node", name=f"reid_{view}", params=[{"view": view, "gallery": gallery}])
              for view in views],
            node("height_node"),
            node("fusion_node", params=[{"owner_id": LaunchConfiguration("owner_id")}]),
        ]),
    ])
