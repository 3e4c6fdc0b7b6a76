<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<!-- dropj's own ROS 2 messages, the same .msg files the Rust structs of dropj-protocol are laid
     out by (protocol/tests/drift.rs keeps them equal). Build in a ROS 2 workspace:
       link this folder into src/ of the workspace, then colcon build (packages-select dropj_msgs)
     and every ROS 2 node gets the types the dropj ROS 2 bridge puts on DDS. -->
<package format="3">
  <name>dropj_msgs</name>
  <version>0.1.0</version>
  <description>Messages of dropj (learning safe driving from human preferences and justifications via world models): car actions and telemetry, episode events, simulator, world-model, recorder, feedback and reward-model messages.</description>
  <maintainer email="dropj@example.invalid">dropj</maintainer>
  <license>MIT OR Apache-2.0</license>

  <buildtool_depend>ament_cmake</buildtool_depend>
  <buildtool_depend>rosidl_default_generators</buildtool_depend>

  <depend>std_msgs</depend>
  <depend>sensor_msgs</depend>

  <exec_depend>rosidl_default_runtime</exec_depend>

  <member_of_group>rosidl_interface_packages</member_of_group>

  <export>
    <build_type>ament_cmake</build_type>
  </export>
</package>
