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
# Latency of the newest frame set in the model, ms: from the ingest node's receipt of its
# newest image (this host's wall clock, so replayed recordings measure as live ones) to
# the end of the first training step that used it.
float64 latency_ms
# Frame sets in the model, and camera frames or sets lost on the way (refused by ingest,
# not synchronised, not prepared, refused by the engine) since start.
uint64 frames_received
uint64 frames_dropped
# Render requests answered and refused since start.
uint64 renders_ok
uint64 renders_failed
# Latency of the frame sets, ms, p50 and p99 over the last 100 sets (20 s at 5 sets/s), each from the
# ingest node's receipt of the set's newest image to: ingest publishing it, the bridge
# node publishing the set, the end of the first training step that used it ("model"),
# and the first render answered from a snapshot that holds it ("render"; 0 until one).
float64 ingest_p50_ms
float64 ingest_p99_ms
float64 bridge_p50_ms
float64 bridge_p99_ms
float64 model_p50_ms
float64 model_p99_ms
float64 render_p50_ms
float64 render_p99_ms
# Frame sets skipped on purpose, by reason, since start: taken over by a newer set while
# the bridge node was busy (latest wins), pushed out of the bridge's warm-up buffer, not
# admitted by this node's admission policy (--admit-hz), and pushed out of this node's
# set queue by newer sets while training was busy (--set-queue).
uint64 skipped_bridge_busy
uint64 skipped_bridge_warmup
uint64 skipped_admission
uint64 skipped_recon_busy
# The static scene the newest set's depth came from (0: the set's own stereo) and its age (s).
uint64 static_scene
float64 static_age_s
# Frame sets that at least one training step has trained ("in the model"); the window's
# span is frames_in_window / window_start..window_end.
uint64 frames_trained
