# Describes one stitch4d scene bag: where the cameras are and how the streams are sampled.
# Published once on /scene/info (transient-local QoS) before any camera frame.

# Name of the urban area (e.g. "intersection", "residential", "arterial").
string area
# Seed of the procedural scene generator (0 for recorded bags).
uint64 seed
# Number of 360-degree cameras; cameras are named cam0 .. cam{num_cameras-1}.
uint32 num_cameras
# Camera names, in index order (frame ids of their images).
string[] camera_names
# Distance between neighbouring cameras in metres.
float64 spacing_m
# Height of the cameras above ground in metres.
float64 camera_height_m
# Frame rate of the synchronized streams in Hz.
float64 fps
# Number of frames per camera.
uint32 frames
# Equirectangular panorama width in pixels (2 x erp_height).
uint32 erp_width
# Equirectangular panorama height in pixels.
uint32 erp_height
# Camera body poses, camera-to-world (body x forward, y left, z up), in index order.
geometry_msgs/Pose[] camera_poses
