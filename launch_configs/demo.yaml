# The live demo (the README's main job): the bundled intersection bag's two cameras are
# replayed into the node suite (two `stitch4d ingest`, `stitch4d bridge`, `stitch4d recon`,
# one process each), the reconstruction node trains online, and `stitch4d live-eval` asks
# it for renders at the bag's evaluation viewpoints over DDS at each checkpoint, scores
# them against the bag's ground truth, writes the anytime report (out/demo/live.md,
# live.json, anytime.png, sheets/) and ends the launch. Every field not given takes the
# default documented in src/launch/mod.rs (`stitch4d launch --help`).
#
#   stitch4d launch launch_configs/demo.yaml
#   stitch4d launch launch_configs/demo.yaml --viewer   # and open http://127.0.0.1:8080/
#
# `--viewer` (or a `viewer:` section, below) also starts the browser viewer
# (`stitch4d view`); the suite then stays up after the report until Ctrl-C.
# DDS stays on loopback (127.0.0.1): the demo sends nothing into your network. Run two
# demos on one host with different domain ids.
dds:
  domain_id: 0
  interfaces: ["127.0.0.1"]
profile: ci                             # the test preset: the demo in ~3 min on 2 cores; `mini` renders sharper (README, "profiles")
method: stitch4d
cameras:
  - name: cam0
    image_topic: /cam0/image_raw      # sensor_msgs/msg/Image, rgb8, as the bag recorded it
    pose_topic: /cam0/pose            # geometry_msgs/msg/PoseStamped, camera-to-world
  - name: cam1
    image_topic: /cam1/image_raw
    pose_topic: /cam1/pose
bridge:
  camera_height_m: 2.5                # ground prior of the depth
  lower_bound_ms: 90                  # 10 fps cameras: a set is complete without waiting
recon:
  time_unit_s: 1.0
demo:
  bag: bags/intersection_s1.mcap
  rate: 1.0
  delay_s: 3
  checkpoints_s: [20, 40, 80, 120, 160]
  out: out/demo
  lpips_weights: weights/lpips_alex_v0.1.safetensors  # shipped, BSD (weights/README.md)
# viewer:                             # the browser viewer, off unless given (or --viewer)
#   bind: 127.0.0.1:8080              # loopback: only this machine can open the page
#   max_clients: 4
