# dropj_msgs as a ROS 2 package: `colcon build --packages-select dropj_msgs` in a ROS 2
# workspace generates the same types the dropj ROS 2 bridge puts on DDS
# (e.g. dropj_msgs::msg::dds_::CarAction_).
cmake_minimum_required(VERSION 3.8)
project(dropj_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)
find_package(sensor_msgs REQUIRED)

# Every .msg of the folder, so a new message joins without editing this file.
file(GLOB DROPJ_MSGS RELATIVE "${CMAKE_CURRENT_SOURCE_DIR}" "${CMAKE_CURRENT_SOURCE_DIR}/msg/*.msg")
list(SORT DROPJ_MSGS)
rosidl_generate_interfaces(${PROJECT_NAME}
  ${DROPJ_MSGS}
  DEPENDENCIES std_msgs sensor_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
