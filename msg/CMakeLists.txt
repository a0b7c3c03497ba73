cmake_minimum_required(VERSION 3.10)
project(heapflow_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/ProfileScan.msg"
  "msg/VibrationState.msg"
  "msg/FlowEstimate.msg"
  "msg/NdtFit.msg"
  "msg/VelocityProfile.msg"
  "msg/ShearBand.msg"
  DEPENDENCIES std_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
