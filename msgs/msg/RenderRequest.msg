# A request to render the shared 4D scene from any pose at any time
# (topic /stitch4d/render_request, reliable; answered on /stitch4d/render_result).

# Chosen by the client, echoed in the RenderResult so replies can be matched.
uint64 id
# Scene time to render, as a ROS time on the cameras' clock (the stamps of their images).
builtin_interfaces/Time scene_time
# Camera-to-world pose of the render camera in the world frame, body convention
# (x forward, y left, z up; REP-103), like the cameras' own poses.
geometry_msgs/Pose pose

uint8 PROJECTION_PINHOLE=0
uint8 PROJECTION_EQUIRECTANGULAR=1
# PROJECTION_PINHOLE (looking along body x) or PROJECTION_EQUIRECTANGULAR (width = 2 height).
uint8 projection
# Image size in pixels.
uint32 width
uint32 height
# Pinhole intrinsics in the ROS/OpenCV convention of sensor_msgs/CameraInfo K (pixel
# centres at integer coordinates: a centred principal point is cx = width/2 - 0.5).
# Ignored for equirectangular renders.
float64 fx
float64 fy
float64 cx
float64 cy
# Also return a depth image (32FC1 metres; see RenderResult.depth).
bool want_depth
# Give up when the render cannot start within this many milliseconds of arrival
# (0: the node's default deadline).
uint32 deadline_ms
# How the render comes back: "" or "rgb8" raw in RenderResult.image (sensor_msgs/Image);
# "jpeg" or "png" compressed in RenderResult.compressed_image (sensor_msgs/CompressedImage;
# image is then empty). Depth, when asked for, is always raw 32FC1.
string image_format
# JPEG quality 1-100 (0: the node's default, 90); must be 0 for other formats.
uint8 jpeg_quality
