# One held-out evaluation view of a scene bag (topic /eval/views): a pinhole camera pose
# and intrinsics with the ground-truth image rendered by the scene generator.
# Evaluation only; never used for training.

# stamp: scene time of the view; frame_id: "world".
std_msgs/Header header
# Protocol condition: "trajectory" (virtual viewpoints between cameras) or "seen" (input cameras at held-out frames).
string condition
# Frame index within the scene.
uint32 frame
# Viewpoint index along the trajectory (trajectory) or camera index (seen).
uint32 viewpoint
# Index of the camera-to-camera segment the viewpoint lies on.
uint32 segment
# Distance in metres from the start of the segment.
float64 offset_m
# Heading index of the view direction (one of the 120-view set directions).
uint32 heading
# Pinhole intrinsics of the view.
sensor_msgs/CameraInfo camera_info
# Body frame camera-to-world pose (x forward, y left, z up).
geometry_msgs/Pose pose
# Ground-truth rgb8 image of the view.
sensor_msgs/Image image
