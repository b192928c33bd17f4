# One camera's validated panorama with its dynamic mask: what an ingest node publishes
# (topic /stitch4d/camera_frames) for the bridge node to synchronise.
# stamp: capture time; frame_id: the camera's name.
std_msgs/Header header
# Rig index of the camera (launch-config order).
uint32 camera
# Camera body pose, camera-to-world (x forward, y left, z up), in the rig's world frame.
geometry_msgs/Pose pose
# Equirectangular RGB, rgb8, width = 2 x height.
sensor_msgs/Image image
# Dynamic-object mask, mono8 (255 = dynamic), the image's size.
sensor_msgs/Image mask
# Wall clock of the ingest node's host (ns since the Unix epoch; 0 = unknown) when it
# received the camera's image and when it published this frame: where the suite's
# latency figures start (/stitch4d/status).
builtin_interfaces/Time received
builtin_interfaces/Time published
