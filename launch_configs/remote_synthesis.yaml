# The two cameras of two_cameras.yaml, with the bridge panoramas made by a view model
# that serves stitch4d/srv/SynthesizeView (msgs/srv/SynthesizeView.srv), e.g. a generative
# model on a GPU host; a bridge it does not deliver within synth_timeout_s is made by the
# depth warp here, with a warning. Every field not given takes the default documented in
# src/launch/mod.rs (`stitch4d launch --help`). tests/ros_suite.rs runs it against a
# Python peer (tests/py/dds_synth_server.py).
#
#   stitch4d launch launch_configs/remote_synthesis.yaml
#
# DDS stays on loopback: add this host's address to dds.interfaces to reach cameras on
# other hosts.
dds:
  domain_id: 0
  interfaces: ["127.0.0.1"]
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
  synthesizer: remote                # bridges from stitch4d/srv/SynthesizeView
  synth_service: /stitch4d/synthesize_view
  synth_timeout_s: 30
  camera_height_m: 2.5                # ground prior of the depth
  lower_bound_ms: 90                  # 10 fps cameras: a set is complete without waiting
recon:
  time_unit_s: 1.0
