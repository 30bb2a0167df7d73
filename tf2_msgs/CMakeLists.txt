cmake_minimum_required(VERSION 3.22)
project(tf2_msgs C CXX)

# The standard tf2_msgs interfaces (the /tf message), built from their public definitions
# because the ROS 2 Jazzy wheels on PyPI do not carry them; same pipeline as omni_msgs
# (cmake/RosWheels.cmake).  The type names and fields are upstream's, so the RIHS01 type
# hashes match and RViz, Foxglove and tf2 of a full ROS install read the topics.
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
find_package(geometry_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/TFMessage.msg"
  "msg/TF2Error.msg"
  "srv/FrameGraph.srv"
  DEPENDENCIES geometry_msgs
)

ros_wheels_fix_includes()

ament_export_dependencies(rosidl_default_runtime)
ament_package()
