# State of the reconstruction node, published at 1 Hz or more (topic /stitch4d/status).
# The same figures go to /diagnostics as diagnostic_msgs/DiagnosticArray.

# stamp: wall time of the report; frame_id: "world".
std_msgs/Header header
# Optimisation steps taken since start (or since the checkpoint it resumed from).
uint64 step
# Gaussians in the shared set.
uint32 gaussians
# Mean training loss over the last steps.
float64 loss
# Frame sets in the sliding time window, and the window's bounds in scene time (ROS time).
uint32 frames_in_window
builtin_interfaces/Time window_start
builtin_interfaces/Time window_end
# Mean wall time of one optimisation step over the last steps, milliseconds.
float64 step_ms
# Age of the newest frame set in the model relative to the newest received, milliseconds
# (0 while frames come from a bag replay: every frame received is in the model).
float64 latency_ms
# Frame sets received and dropped (invalid or over the queue bound) since start (no drops
# while frames come from a bag replay).
uint64 frames_received
uint64 frames_dropped
# Render requests answered and refused since start.
uint64 renders_ok
uint64 renders_failed
