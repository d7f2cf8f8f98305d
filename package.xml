<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>aghf_planner</name>
  <version>0.1.0</version>
  <description>
    Motion planning for affine control systems with drift by the affine geometric heat flow
    (AGHF): free boundary components, free terminal time, a ROS 2 service and action. Builds and
    installs the interface package aghf_interfaces (the subfolder aghf_interfaces/) with it.
  </description>
  <maintainer email="aghf-planner@example.com">aghf_planner maintainers</maintainer>
  <license>BSD-3-Clause</license>

  <!-- Every key is a ROS package of Jazzy or a key of rosdistro's rosdep/python.yaml;
       test/test_package_xml.py compares this list with what the code imports. aghf_interfaces
       is not a dependency: this package builds it (see CMakeLists.txt). -->
  <buildtool_depend>ament_cmake</buildtool_depend>
  <buildtool_depend>ament_cmake_python</buildtool_depend>
  <!-- For aghf_interfaces (aghf_interfaces/package.xml has the same). -->
  <buildtool_depend>rosidl_default_generators</buildtool_depend>
  <depend>builtin_interfaces</depend>
  <depend>geometry_msgs</depend>
  <depend>nav_msgs</depend>
  <depend>std_msgs</depend>
  <exec_depend>rosidl_default_runtime</exec_depend>

  <!-- The node, the client, replay and the launch file. -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>action_msgs</exec_depend>
  <exec_depend>rosidl_runtime_py</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-sympy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <!-- MCAP recording and replay: a pip key; it installs the mcap library too (which has no
       key of its own). -->
  <exec_depend>mcap-ros2-support</exec_depend>
  <!-- The recorder writes every message but nav_msgs/Path with rosbags' typestore. -->
  <exec_depend>python3-rosbags-pip</exec_depend>

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-hypothesis</test_depend>

  <member_of_group>rosidl_interface_packages</member_of_group>

  <export>
    <build_type>ament_cmake</build_type>
  </export>
</package>
