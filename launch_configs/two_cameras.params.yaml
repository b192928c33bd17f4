# The settings of the two_cameras suite (two_cameras.yaml) as ROS 2 parameters, in the
# ROS 2 parameter-file format, for two_cameras.launch.xml and for starting nodes by hand:
#
#   stitch4d-recon --ros-args --params-file launch_configs/two_cameras.params.yaml
#   stitch4d-ingest --ros-args -p name:=cam0 --params-file launch_configs/two_cameras.params.yaml
#
# Every parameter is the node's command-line flag with _ for - and the key of its launch
# config (one settings type per node, src/settings.rs; `stitch4d recon --help` documents
# each one and its default); unknown names are refused at start. An ingest
# node's name comes from its `name` parameter, so give that one with -p (or --name).
# Running nodes list their parameters with `stitch4d param list /stitch4d/recon` or
# `ros2 param list`; they are read-only while a node runs.
/**:
  ros__parameters:
    interfaces: [127.0.0.1]         # DDS on loopback only; add this host's address to reach others
    domain_id: 0
/stitch4d/ingest_cam0:
  ros__parameters:
    index: 0
    image_topic: /cam0/image_raw    # sensor_msgs/msg/Image, rgb8
    pose_topic: /cam0/pose          # geometry_msgs/msg/PoseStamped, camera-to-world
/stitch4d/ingest_cam1:
  ros__parameters:
    index: 1
    image_topic: /cam1/image_raw
    pose_topic: /cam1/pose
/stitch4d/bridge:
  ros__parameters:
    cameras: [cam0, cam1]
    profile: mini                   # real cameras; ci is the test preset
    camera_height_m: 2.5            # ground prior of the depth (m)
    lower_bound_ms: 90.0            # 10 fps cameras: a set is complete without waiting
/stitch4d/recon:
  ros__parameters:
    cameras: 2
    profile: mini                   # real cameras; ci is the test preset
    time_unit_s: 1.0
