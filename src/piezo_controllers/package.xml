<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>piezo_controllers</name>
  <version>0.1.0</version>
  <description>Trajectory generator, inverse-Dahl feedforward, adaptive-dither PID and position PID for the piezo stage, with the piezo-lab batch engine.</description>
  <maintainer email="lab@example.org">Piezo stage suite maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>piezo_msgs_py</exec_depend>
  <exec_depend>piezo_stage_sim</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>trajectory_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <!-- compiles the feedforward's block of periods (piezo_controllers.feedforward) -->
  <exec_depend>python3-numba</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <!-- rosbags (piezo-lab analyze): PyPI only, rosdep's pip key -->
  <exec_depend>python3-rosbags-pip</exec_depend>
  <!-- mcap (piezo-lab bench reads bags raw) has no rosdep key: pip install mcap (README) -->
  <!-- the launch file: ros2 launch piezo_controllers lab.launch.py -->
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <!-- the launch file's stage:=emulator / stage:=hardware (gcs_emulator, gcs_bridge) -->
  <exec_depend>piezo_gcs</exec_depend>

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-hypothesis</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
