<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>tdec_policy</name>
  <version>0.1.0</version>
  <description>MADPG-TDec, MAQ-TDec and the TDec paper's baselines as a ROS-free library with the tdec CLI, plus the ROS 2 agent, trainer and recorder nodes.</description>
  <maintainer email="tdec@example.com">tdec developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>lifecycle_msgs</exec_depend>
  <exec_depend>tdec_msgs</exec_depend>
  <exec_depend>tdec_sim</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-torch</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <exec_depend>python3-gymnasium-pip</exec_depend>
  <exec_depend>python3-tensorboard-pip</exec_depend>
  <exec_depend>mcap-ros2-support</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <!-- pettingzoo (through tdec_sim) has no rosdep key: pip install it (see the README). -->

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-rosbags-pip</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
