<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>tdec_sim</name>
  <version>0.1.0</version>
  <description>pymunk multi-robot worlds of the TDec paper (treasure hunt, cooperative navigation, moving targets) with per-task reward decomposition, and the ROS 2 world node that serves them.</description>
  <maintainer email="tdec@example.com">tdec developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>lifecycle_msgs</exec_depend>
  <!-- optional at run time: without it the world publishes no /tf (PyPI has no tf2_msgs) -->
  <exec_depend>tf2_msgs</exec_depend>
  <exec_depend>tdec_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-gymnasium-pip</exec_depend>
  <!-- pymunk and pettingzoo have no rosdep key: `pip install pymunk==7.4.0 pettingzoo==1.27.0` (see the README). -->

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
