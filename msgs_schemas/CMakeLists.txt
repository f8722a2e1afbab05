cmake_minimum_required(VERSION 3.16)
project(rlks_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)
find_package(builtin_interfaces REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/GaitFeatures.msg"
  "msg/ImpedanceCommand.msg"
  "msg/TunerStatus.msg"
  "msg/KneePhase.msg"
  "srv/QueryKnowledge.srv"
  "srv/GetKnowledgeInfo.srv"
  "srv/GetKnowledge.srv"
  DEPENDENCIES std_msgs builtin_interfaces
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
