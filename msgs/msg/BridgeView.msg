# One synthesized bridge panorama (MVBM) between two neighbouring cameras.
# stamp: the frame set's time; frame_id: world.
std_msgs/Header header
# Index in the rig's bridge plan, the segment's endpoint cameras (rig indices), and the
# position along the segment (0 = camera_a, 1 = camera_b).
uint32 bridge
uint32 camera_a
uint32 camera_b
float64 fraction
# Pose of the virtual 360° camera, camera-to-world.
geometry_msgs/Pose pose
# Equirectangular RGB, rgb8.
sensor_msgs/Image image
# Per-pixel confidence in [0, 1], 32FC1: high where both endpoints agree.
sensor_msgs/Image confidence
