cmake_minimum_required(VERSION 3.8)
project(tdec_msgs)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/Action.msg"
  "msg/ActorWeights.msg"
  "msg/EpisodeStats.msg"
  "msg/Observation.msg"
  "msg/RewardVector.msg"
  "msg/SimulationResult.msg"
  "msg/Tensor.msg"
  "msg/TrainingStats.msg"
  "msg/WorldStatus.msg"
  "srv/ResetSimulation.srv"
  "srv/StepSimulation.srv"
  DEPENDENCIES std_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
