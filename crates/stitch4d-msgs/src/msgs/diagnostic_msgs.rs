//! Owns the mirror of ROS package `diagnostic_msgs`: `DiagnosticArray`, `DiagnosticStatus`,
//! `KeyValue` (the `/diagnostics` types that rqt_robot_monitor and Foxglove show).

use super::ros_message;
use super::std_msgs::Header;

/// `diagnostic_msgs/msg/KeyValue` fields.
pub const KEY_VALUE_MSG: &str = "string key\nstring value\n";
/// `diagnostic_msgs/msg/DiagnosticStatus` fields.
pub const DIAGNOSTIC_STATUS_MSG: &str = "byte OK=0\nbyte WARN=1\nbyte ERROR=2\nbyte STALE=3\n\
byte level\nstring name\nstring message\nstring hardware_id\nKeyValue[] values\n";
/// `diagnostic_msgs/msg/DiagnosticArray` fields.
pub const DIAGNOSTIC_ARRAY_MSG: &str = "std_msgs/Header header\nDiagnosticStatus[] status\n";

ros_message! {
    /// One named value of a status.
    pub struct KeyValue = "diagnostic_msgs/msg/KeyValue" {
        pub key: String,
        pub value: String,
    }
}

ros_message! {
    /// The state of one component.
    pub struct DiagnosticStatus = "diagnostic_msgs/msg/DiagnosticStatus" {
        /// [`DiagnosticStatus::OK`], `WARN`, `ERROR` or `STALE`.
        pub level: u8,
        pub name: String,
        pub message: String,
        pub hardware_id: String,
        pub values: Vec<KeyValue>,
    }
}

impl DiagnosticStatus {
    pub const OK: u8 = 0;
    pub const WARN: u8 = 1;
    pub const ERROR: u8 = 2;
    pub const STALE: u8 = 3;
}

ros_message! {
    /// The `/diagnostics` message.
    pub struct DiagnosticArray = "diagnostic_msgs/msg/DiagnosticArray" {
        pub header: Header,
        pub status: Vec<DiagnosticStatus>,
    }
}
