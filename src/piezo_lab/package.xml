<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>piezo_lab</name>
  <version>0.1.0</version>
  <description>The piezo-lab tooling: the seed's experiments, the ros engine over the node graph, the report, bag analysis, plots, bench, fault injection, `up` and the Foxglove live view.</description>
  <maintainer email="lab@example.org">Piezo stage suite maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>piezo_msgs_py</exec_depend>
  <exec_depend>piezo_stage_sim</exec_depend>
  <exec_depend>piezo_controllers</exec_depend>
  <!-- the emulator stage: piezo-lab up with stage emulator, the bridge engine -->
  <exec_depend>piezo_gcs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>trajectory_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-rosbags-pip</exec_depend>
  <!-- the live view's foxglove-sdk and the bench's protocol client websockets have no
       rosdep key here: pip install foxglove-sdk websockets (docs/node-graph.md) -->

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
