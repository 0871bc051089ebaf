<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>covis_ros2</name>
  <version>0.1.0</version>
  <description>ROS 2 bridge of covisd: peers' relative poses (REP 103, capture-time stamps, covariance) as PoseWithCovarianceStamped and TF, the bird's-eye view as OccupancyGrid, the link's state on /diagnostics.</description>
  <maintainer email="covis@example.org">covis</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>tf2_ros</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <!-- The optional camera encoder also needs onnxruntime (pip: onnxruntime or onnxruntime-gpu). -->

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
