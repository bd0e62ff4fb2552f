<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>modrobot_ros</name>
  <version>0.1.0</version>
  <description>Plug-and-play modular robot arms on ROS 2 Jazzy: module discovery, automatic model synthesis (Giusti &amp; Althoff 2015) and control.</description>
  <maintainer email="modrobot@example.com">modrobot</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>trajectory_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>modrobot_msgs</exec_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
