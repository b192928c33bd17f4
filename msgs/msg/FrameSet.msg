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
