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
# Wall time from the newest frame set's capture (its replay time when a bag is replayed)
# to its arrival in the model, milliseconds: ingest, sync, depth and bridges in between.
float64 latency_ms
# Frame sets in the model, and camera frames or sets lost on the way (refused by ingest,
# not synchronised, not prepared, refused by the engine) since start.
uint64 frames_received
uint64 frames_dropped
# Render requests answered and refused since start.
uint64 renders_ok
uint64 renders_failed
