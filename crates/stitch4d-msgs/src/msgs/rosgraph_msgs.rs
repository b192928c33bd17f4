//! Owns the mirror of ROS package `rosgraph_msgs`: `Clock` (the `/clock` topic of
//! simulated time, published by `stitch4d replay --clock` as `ros2 bag play --clock` does).

use super::builtin_interfaces::Time;
use super::ros_message;

/// `rosgraph_msgs/msg/Clock` fields.
pub const CLOCK_MSG: &str = "builtin_interfaces/Time clock\n";

ros_message! {
    /// The current simulated time.
    pub struct Clock = "rosgraph_msgs/msg/Clock" {
        pub clock: Time,
    }
}
