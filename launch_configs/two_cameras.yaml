# Two 360° cameras 10 m apart on a street, as the bundled bags record them (and as
# tests/ros_suite.rs publishes them). Every field not given takes the default documented in
# src/launch/mod.rs (`stitch4d launch --help`).
#
#   stitch4d launch launch_configs/two_cameras.yaml
#
# DDS stays on loopback: add this host's address to dds.interfaces to reach cameras on
# other hosts.
dds:
  domain_id: 0
  interfaces: ["127.0.0.1"]
frames: dds                           # node frames over DDS; iceoryx2: shared memory (one host)
profile: mini                           # real cameras: 64-px views, 9 bridges (README, "profiles"); `ci` is the test preset
method: stitch4d
cameras:
  - name: cam0
    image_topic: /cam0/image_raw      # sensor_msgs/msg/Image, rgb8
    pose_topic: /cam0/pose            # geometry_msgs/msg/PoseStamped, camera-to-world
  - name: cam1
    image_topic: /cam1/image_raw
    pose_topic: /cam1/pose
bridge:
  camera_height_m: 2.5                # ground prior of the depth
  lower_bound_ms: 90                  # 10 fps cameras: a set is complete without waiting
recon:
  time_unit_s: 1.0
