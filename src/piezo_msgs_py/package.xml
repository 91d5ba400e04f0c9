<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>piezo_msgs_py</name>
  <version>0.1.0</version>
  <description>Topic contract (names, types, QoS, units), parameter helpers and the MCAP bag recorder for the piezo stage suite.</description>
  <maintainer email="lab@example.org">Piezo stage suite maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>trajectory_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <!-- rosbags (bag reading, the recorder's typestore): PyPI only, rosdep's pip key -->
  <exec_depend>python3-rosbags-pip</exec_depend>
  <!-- mcap (the bag writer and reader) has no rosdep key: pip install mcap (README) -->

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
