//! Owns the mirror of ROS package `std_msgs`: `Header`.

use super::builtin_interfaces::Time;
use super::ros_message;

/// `std_msgs/msg/Header` fields.
pub const HEADER_MSG: &str = "builtin_interfaces/Time stamp\nstring frame_id\n";

ros_message! {
    /// Standard metadata for higher-level stamped data types.
    pub struct Header = "std_msgs/msg/Header" {
        /// Time of the data (for cameras: acquisition time).
        pub stamp: Time,
        /// Coordinate frame the data is associated with (e.g. `cam0`).
        pub frame_id: String,
    }
}

impl Header {
    pub fn new(stamp_ns: u64, frame_id: impl Into<String>) -> Self {
        Self {
            stamp: Time::from_nanos(stamp_ns),
            frame_id: frame_id.into(),
        }
    }
}
