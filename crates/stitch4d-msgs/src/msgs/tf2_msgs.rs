//! Owns the mirror of ROS package `tf2_msgs`: `TFMessage` (the `/tf` and `/tf_static` type).

use super::geometry_msgs::TransformStamped;
use super::ros_message;

/// `tf2_msgs/msg/TFMessage` fields.
pub const TF_MESSAGE_MSG: &str = "geometry_msgs/TransformStamped[] transforms\n";

ros_message! {
    /// A batch of transforms, each from `header.frame_id` to `child_frame_id`.
    pub struct TFMessage = "tf2_msgs/msg/TFMessage" {
        pub transforms: Vec<TransformStamped>,
    }
}
