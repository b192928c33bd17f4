<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<!-- The stitch4d interface package, so ROS 2 users can `colcon build` msgs/ and talk to the
     nodes with `ros2 topic pub` / `ros2 service call`. Not built here (no ROS install on
     the development machines); the Rust mirrors in src/msgs/stitch4d.rs are tested. -->
<package format="3">
  <name>stitch4d</name>
  <version>0.1.0</version>
  <description>Message and service definitions of the stitch4d node suite.</description>
  <maintainer email="stitch4d@example.invalid">stitch4d developers</maintainer>
  <license>Apache-2.0</license>
  <buildtool_depend>ament_cmake</buildtool_depend>
  <buildtool_depend>rosidl_default_generators</buildtool_depend>
  <depend>builtin_interfaces</depend>
  <depend>std_msgs</depend>
  <depend>geometry_msgs</depend>
  <depend>sensor_msgs</depend>
  <exec_depend>rosidl_default_runtime</exec_depend>
  <member_of_group>rosidl_interface_packages</member_of_group>
  <export>
    <build_type>ament_cmake</build_type>
  </export>
</package>
