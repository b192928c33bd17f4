# One endpoint frame of a bridge synthesis request (stitch4d/srv/SynthesizeView): a real
# camera's panorama at the bridge's time, with its depth.
# Camera body pose, camera-to-world (x forward, y left, z up), in the rig's world frame.
geometry_msgs/Pose pose
# Equirectangular RGB, rgb8, width = 2 x height.
sensor_msgs/Image image
# Range (metres, 32FC1, NaN = sky), the image's size.
sensor_msgs/Image range
# Dynamic-object mask, mono8 (255 = dynamic); empty (0 x 0) when there is none.
sensor_msgs/Image dynamic_mask
# Depth confidence in [0, 1], 32FC1; empty (0 x 0) when there is none.
sensor_msgs/Image depth_confidence
