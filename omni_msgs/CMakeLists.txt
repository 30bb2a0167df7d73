cmake_minimum_required(VERSION 3.22)
project(omni_msgs C CXX)

# Built against the ROS 2 Jazzy wheels from PyPI, not /opt/ros: see cmake/RosWheels.cmake.
if(NOT CMAKE_C_STANDARD)
  set(CMAKE_C_STANDARD 99)
endif()
if(NOT CMAKE_CXX_STANDARD)
  set(CMAKE_CXX_STANDARD 17)
endif()
include("${CMAKE_CURRENT_SOURCE_DIR}/../cmake/RosWheels.cmake")
ros_wheels_setup()

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)
find_package(geometry_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/FullState.msg"
  "msg/RotorCommand.msg"
  "msg/RotorState.msg"
  "msg/RateLoopStatus.msg"
  "msg/FlightComputerStatus.msg"
  "srv/InjectFault.srv"
  DEPENDENCIES std_msgs geometry_msgs
)

ros_wheels_fix_includes()

ament_export_dependencies(rosidl_default_runtime)
ament_package()
