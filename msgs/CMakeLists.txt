# Builds the stitch4d interface package in a ROS 2 workspace (colcon build); see package.xml.
cmake_minimum_required(VERSION 3.8)
project(stitch4d)
find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(builtin_interfaces REQUIRED)
find_package(std_msgs REQUIRED)
find_package(geometry_msgs REQUIRED)
find_package(sensor_msgs REQUIRED)
rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/SceneInfo.msg"
  "msg/EvalView.msg"
  "msg/RenderRequest.msg"
  "msg/RenderResult.msg"
  "msg/ReconStatus.msg"
  "msg/CameraFrame.msg"
  "msg/BridgeView.msg"
  "msg/FrameSet.msg"
  "msg/RigPlan.msg"
  "msg/SynthesisSource.msg"
  "srv/Render.srv"
  "srv/SynthesizeView.srv"
  DEPENDENCIES builtin_interfaces std_msgs geometry_msgs sensor_msgs
)
ament_package()
