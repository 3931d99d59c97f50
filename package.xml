<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>bifocal_reid_ros</name>
  <version>0.1.0</version>
  <description>Person re-identification with a bifocal (fisheye + rectilinear) stereo rig: near, overlap and long paths, SGM stereo height, score fusion.</description>
  <maintainer email="maintainers@bifocal-reid.invalid">bifocal_reid_ros maintainers</maintainer>
  <license>Apache-2.0</license>

  <!-- Every runtime import of the package, its nodes, tools and launch file. -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>bifocal_reid_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>stereo_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>tf2_msgs</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <!-- GObject introspection for Aravis (GenICam cameras); Aravis itself is Debian's gir1.2-aravis-0.8 -->
  <exec_depend>python3-gi</exec_depend>
  <!-- Not declared, installed with pip (requirements.lock) because no rosdep key fits:
       OpenCV with the contrib modules (cv2.omnidir for the Mei fisheye, cv2.ximgproc):
       opencv-contrib-python-headless; Debian's python3-opencv is a build without them.
       rosbags (and its apsw) for bags: on PyPI only.
       onnxruntime (CPU) for the ONNX detector and re-id backends, imported only when a model is
       loaded: on PyPI only. -->

  <test_depend>python3-pytest</test_depend>
  <!-- scikit-image ships the Middlebury Motorcycle pair for the stereo benchmark (pip) -->

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
