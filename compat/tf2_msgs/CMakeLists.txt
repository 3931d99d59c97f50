# tf2_msgs/TFMessage for environments without tf2_msgs (the ROS 2 PyPI wheels have none).
# The definition is upstream's, so the wire type and its RIHS01 type hash are tf2's own;
# tools/build.sh builds this package only where no tf2_msgs is installed.
cmake_minimum_required(VERSION 3.8)
project(tf2_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(geometry_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/TFMessage.msg"
  DEPENDENCIES geometry_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
