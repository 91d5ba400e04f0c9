<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>piezo_gcs</name>
  <version>0.1.0</version>
  <description>A digital piezo controller speaking PI's GCS 2.0 over TCP: client, emulator
    (around the piezo_stage_sim model) and the gcs_bridge stage node.</description>
  <maintainer email="lab@example.org">Piezo stage suite maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>piezo_msgs_py</exec_depend>
  <!-- the emulator's plant, DAC, sensor and servo; the bridge's guard and parameters -->
  <exec_depend>piezo_stage_sim</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
