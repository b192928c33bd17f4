# Two 360° cameras as their drivers publish them, with standard types only (no
# /scene/info): "front" streams raw sensor_msgs/Image with its pose on a PoseStamped
# topic; "back" streams PNG/JPEG CompressedImage and its pose is a /tf_static frame
# (world -> back_mast -> back_cam). tests/recording.rs records such a bag
# (tests/py/interop.py record) and imports it.
#
#   stitch4d bag import REC_DIR --rig launch_configs/recorded_street.yaml -o street.mcap
#   stitch4d train REC_DIR --rig launch_configs/recorded_street.yaml --out out/
#   stitch4d launch launch_configs/recorded_street.yaml    (then: stitch4d replay REC_DIR, on the
#                                                          same DDS domain: --domain-id as dds.domain_id)
#
# DDS stays on loopback: add this host's address to dds.interfaces to reach cameras on
# other hosts.
dds:
  domain_id: 0
  interfaces: ["127.0.0.1"]
profile: mini                           # real cameras: 64-px views, 9 bridges (README, "profiles"); `ci` is the test preset
method: stitch4d
world_frame: world
cameras:
  - name: front
    image_topic: /front/image_raw         # sensor_msgs/msg/Image (rgb8, bgr8, mono8, …)
    pose_topic: /front/pose               # geometry_msgs/msg/PoseStamped, camera-to-world
  - name: back
    image_topic: /back/image_raw/compressed
    compressed: true                      # sensor_msgs/msg/CompressedImage (png, jpeg)
    tf_frame: back_cam                    # its pose: the /tf_static chain world -> back_cam
bridge:
  camera_height_m: 2.5                    # ground prior of the depth
  max_interval_ms: 50                     # a set's stamps may spread this much (10 fps)
  lower_bound_ms: 90                      # 10 fps: a set is complete without waiting
recon:
  time_unit_s: 1.0
