# One synchronised, prepared frame set: what the bridge node publishes (topic
# /stitch4d/frame_sets) for the reconstruction node to train on.
# stamp: mean of the members' capture stamps; frame_id: world.
std_msgs/Header header
# Sequence number of the set since the bridge node started.
uint64 index
# The rig's camera poses (every camera, also ones absent from this set), rig order.
geometry_msgs/Pose[] rig_poses
# The cameras present (ascending rig index) with their panoramas and masks.
CameraFrame[] frames
# Range maps (metres, 32FC1, NaN = sky) and their confidences (32FC1), in frames order.
sensor_msgs/Image[] depth
sensor_msgs/Image[] depth_confidence
# Bridge panoramas of the set, in plan order (empty for methods without bridges).
BridgeView[] bridges
# Wall clock (ns since the Unix epoch) when the bridge node published the set.
builtin_interfaces/Time published
# The static scene (background depth and bridge warps, computed once per rig and
# refreshed) that the set's depth and bridges came from: its generation (0 = the set's
# own stereo and warp) and its age, the set's stamp minus the newest frame its
# backgrounds came from (s).
uint64 static_scene
float64 static_age_s
# Sets the bridge node skipped so far (cumulative): taken over by a newer set while it
# was busy (latest wins), and pushed out of its warm-up buffer before the first static
# scene was ready.
uint64 skipped_busy
uint64 skipped_warmup
