# The answer to one RenderRequest (topic /stitch4d/render_result, reliable).

uint8 STATUS_OK=0
# The request is malformed (size, intrinsics, pose, projection); message says which field.
uint8 STATUS_INVALID_REQUEST=1
# No model yet: the reconstruction has not taken its first step.
uint8 STATUS_NO_MODEL=2
# scene_time lies outside the time range the model covers.
uint8 STATUS_TIME_OUT_OF_RANGE=3
# The request waited longer than its deadline.
uint8 STATUS_DEADLINE_EXCEEDED=4
# The request queue was full; try again later.
uint8 STATUS_BUSY=5

# The request's id.
uint64 id
# One of the STATUS_ constants.
uint8 status
# Empty on success; otherwise what was wrong.
string message
# stamp: the requested scene time; frame_id: "world".
std_msgs/Header header
# Optimisation step of the model snapshot that was rendered.
uint64 model_step
# Milliseconds from the request's arrival to the end of the render.
float64 latency_ms
# The render, rgb8 (empty unless status is STATUS_OK).
sensor_msgs/Image image
# Depth, 32FC1 in metres: pinhole renders z along the optical axis, equirectangular ones
# the distance along the ray; NaN where the accumulated opacity is below 0.5 (no surface).
# Empty unless requested and status is STATUS_OK.
sensor_msgs/Image depth
# Milliseconds the request waited, from its arrival to the start of its render (part of
# latency_ms; what a deadline refusal measured).
float64 waited_ms
# The render compressed as the request's image_format asked (format "jpeg" or "png",
# header as image's); empty for raw replies and unless status is STATUS_OK.
sensor_msgs/CompressedImage compressed_image
