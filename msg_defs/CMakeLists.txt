cmake_minimum_required(VERSION 3.8)
project(bifocal_reid_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)
find_package(sensor_msgs REQUIRED)
find_package(geometry_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/PersonDetection.msg"
  "msg/PersonDetectionArray.msg"
  "msg/GalleryMatch.msg"
  "msg/ReIdResult.msg"
  "msg/ReIdResultArray.msg"
  "msg/PersonHeight.msg"
  "msg/PersonHeightArray.msg"
  "msg/Identity.msg"
  "msg/IdentityArray.msg"
  "srv/Enroll.srv"
  "srv/Forget.srv"
  "srv/ListGallery.srv"
  DEPENDENCIES std_msgs sensor_msgs geometry_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
