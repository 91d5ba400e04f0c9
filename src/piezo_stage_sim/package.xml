<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>piezo_stage_sim</name>
  <version>0.1.0</version>
  <description>Two-axis Dahl-hysteresis piezo stage model and its simulator node.</description>
  <maintainer email="lab@example.org">Piezo stage suite maintainers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>piezo_msgs_py</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <!-- compiles the plant's RK4 loop (piezo_stage_sim.dahl) -->
  <exec_depend>python3-numba</exec_depend>
  <!-- identify (differential_evolution, least_squares); the plant tests' solve_ivp -->
  <exec_depend>python3-scipy</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
