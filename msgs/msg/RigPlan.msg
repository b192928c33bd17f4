# The rig as the bridge node planned it from its first complete frame set: what the
# reconstruction node cuts its training views from, so that the two nodes agree on the
# bridges whatever their own settings. Topic /stitch4d/rig_plan, reliable and
# transient-local (latched: a node that joins later still gets it); published once per
# bridge node run. stamp: the first set's time; frame_id: world.
std_msgs/Header header
# Camera poses (camera-to-world), rig order.
geometry_msgs/Pose[] poses
# Size of every panorama of the rig (px).
uint32 erp_width
uint32 erp_height
# Camera height above the ground (m); 0 = unknown.
float64 camera_height_m
# The bridge poses (MVBM), plan order; the i-th entry of each array is bridge i (the
# index BridgeView.bridge names): its segment and position in it, its endpoint cameras
# (rig indices), its fraction along the segment (0 = camera_a) and its pose.
uint32[] bridge_segment
uint32[] bridge_index
uint32[] bridge_camera_a
uint32[] bridge_camera_b
float64[] bridge_fraction
geometry_msgs/Pose[] bridge_poses
