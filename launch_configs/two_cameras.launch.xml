<!-- The same suite as two_cameras.yaml for users with ROS 2 installed
     (`ros2 launch two_cameras.launch.xml`), with the stitch4d executables on PATH. The
     settings are ROS 2 parameters from two_cameras.params.yaml (every parameter is the
     node's command-line flag with _ for -); `ros2 param list /stitch4d/recon` shows them.
     Not tried here: these machines have no ROS 2 install (the same command lines are
     tested with `stitch4d param`, tests/ros_params.rs). DDS binds to loopback like the
     YAML config; change `interfaces` in the parameter file to reach other hosts. -->
<launch>
  <executable cmd="stitch4d-ingest --ros-args -p name:=cam0 --params-file $(dirname)/two_cameras.params.yaml" name="ingest_cam0" output="screen"/>
  <executable cmd="stitch4d-ingest --ros-args -p name:=cam1 --params-file $(dirname)/two_cameras.params.yaml" name="ingest_cam1" output="screen"/>
  <executable cmd="stitch4d-bridge --ros-args --params-file $(dirname)/two_cameras.params.yaml" name="bridge" output="screen"/>
  <executable cmd="stitch4d-recon --ros-args --params-file $(dirname)/two_cameras.params.yaml" name="recon" output="screen"/>
</launch>
