//! Owns rosbag2 MCAP storage: writing ([`BagWriter`]) and streaming reading ([`BagReader`])
//! of bags, `bag info` ([`info()`]), and the topic layout of stitch4d scene bags
//! ([`scene_bag`], with ground truth kept apart in [`ground_truth`]). Does not own message
//! layouts (`msgs`).
//!
//! Bags follow the rosbag2_storage_mcap plugin's layout: header profile `ros2`;
//! one schema per type, name `pkg/msg/Type`, encoding `ros2msg`, data the definition text of
//! [`RosMessage::definition`](crate::msgs::RosMessage::definition); one channel per topic with
//! message encoding `cdr` and metadata `offered_qos_profiles`; message data is the CDR payload
//! including its 4-byte encapsulation header; `log_time = publish_time =` the message stamp in
//! ns; zstd chunks with message indexes, chunk indexes and statistics in the summary.
//!
//! QoS metadata: written as the YAML list rosbag2 Humble/Iron write (metadata version ≤ 8),
//! with rmw *integer* enums (history keep_last = 1, reliability reliable = 1 / best_effort = 2,
//! durability transient_local = 1 / volatile = 2, liveliness automatic = 1) and "infinite"
//! durations as `sec: 9223372036, nsec: 854775807`. Humble can only read integers; Jazzy's
//! reader accepts both integers and its own strings, so integers serve both.
//!
//! Reading is streaming (see [`reader`]): memory holds one chunk, compressed and
//! decompressed, whatever the bag's length; messages are views into the decompressed chunk.
//! Measured with 16 KiB chunks: peak 19.0 KB for a 10-frame bag and 19.1 KB for an
//! 80-frame bag (`tests/bag_scene.rs`, `reader_memory_is_bounded_by_one_chunk`).
//!
//! Topic layout of scene bags: [`scene_bag`] (table of every topic and type there).

pub mod check;
pub mod ground_truth;
pub mod info;
pub(crate) mod mcap_io;
pub mod reader;
pub mod rosbag2;
pub mod scene_bag;
pub mod writer;

pub use check::{check, CheckReport};
pub use info::{info, BagInfo, TopicInfo};
pub use reader::{BagReader, Payload, RawMessage};
pub use writer::{BagWriter, WriterOptions};

use crate::geometry::GeometryError;
use crate::msgs::{DecodeError, ImageDecodeError};
use std::path::Path;

/// Errors of bag I/O. Message-level variants name the topic and the message's 0-based index
/// within that topic.
#[derive(Debug, thiserror::Error)]
pub enum BagError {
    /// Occurs when a file cannot be opened, read, written or renamed.
    #[error("{path}: {source}")]
    Io {
        path: String,
        source: std::io::Error,
    },
    /// Occurs when a file does not start with the MCAP magic.
    #[error("{path} is not an MCAP file: {reason}")]
    NotMcap { path: String, reason: String },
    /// Occurs when a chunk or record is damaged (bad CRC, undecodable compression, bad
    /// record inside a chunk).
    #[error("{path}: corrupt record at byte offset {offset}: {reason}")]
    Corrupt {
        path: String,
        offset: u64,
        reason: String,
    },
    /// Occurs when the mcap writer fails.
    #[error("writing {path}: {source}")]
    Write {
        path: String,
        source: mcap::McapError,
    },
    /// Occurs when writing to a topic that was not added.
    #[error("topic {0} was not added to the bag")]
    UnknownTopic(String),
    /// Occurs when a topic is used with a type other than its own.
    #[error("topic {topic}: type is {found}, not {expected}")]
    TypeMismatch {
        topic: String,
        expected: String,
        found: String,
    },
    /// Occurs when a message is decoded whose schema is missing or of a type stitch4d does
    /// not know.
    #[error("topic {topic} message {index}: unknown schema {schema:?} (encoding {encoding:?})")]
    UnknownSchema {
        topic: String,
        index: u64,
        schema: String,
        encoding: String,
    },
    /// Occurs when a message's CDR bytes do not decode.
    #[error("topic {topic} message {index}: {source}")]
    Decode {
        topic: String,
        index: u64,
        source: DecodeError,
    },
    /// Occurs when an image message has an unusable encoding or sizes.
    #[error("topic {topic} message {index}: {source}")]
    Image {
        topic: String,
        index: u64,
        source: ImageDecodeError,
    },
    /// Occurs when a pose is NaN or its quaternion is not unit length.
    #[error("topic {topic} message {index}: bad pose: {source}")]
    Pose {
        topic: String,
        index: u64,
        source: GeometryError,
    },
    /// Occurs when a bag does not follow the scene-bag layout.
    #[error("{0}")]
    Layout(String),
}

/// Whether a bag path names a rosbag2 directory to write (anything not ending in `.mcap`)
/// rather than a bare MCAP file.
pub fn writes_directory(path: &Path) -> bool {
    path.extension().is_none_or(|e| e != "mcap")
}

/// ROS 2 reliability policy.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Reliability {
    Reliable,
    BestEffort,
}

/// ROS 2 durability policy.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Durability {
    Volatile,
    /// Late joiners get the last `depth` messages (used for `/scene/info`, `/tf_static`).
    TransientLocal,
}

/// The offered QoS recorded for a topic (history is always keep-last).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Qos {
    pub reliability: Reliability,
    pub durability: Durability,
    pub depth: u32,
}

impl Qos {
    /// rclcpp's default: reliable, volatile, keep last 10.
    pub const DEFAULT: Qos = Qos {
        reliability: Reliability::Reliable,
        durability: Durability::Volatile,
        depth: 10,
    };
    /// Latched topics: reliable, transient-local, keep last 1.
    pub const LATCHED: Qos = Qos {
        reliability: Reliability::Reliable,
        durability: Durability::TransientLocal,
        depth: 1,
    };

    /// The `offered_qos_profiles` YAML (a one-element list; integer enums, see module docs).
    pub fn to_yaml(&self) -> String {
        let rel = match self.reliability {
            Reliability::Reliable => 1,
            Reliability::BestEffort => 2,
        };
        let dur = match self.durability {
            Durability::TransientLocal => 1,
            Durability::Volatile => 2,
        };
        let inf = "\n    sec: 9223372036\n    nsec: 854775807";
        format!(
            "- history: 1\n  depth: {}\n  reliability: {rel}\n  durability: {dur}\n  \
             deadline:{inf}\n  lifespan:{inf}\n  liveliness: 1\n  liveliness_lease_duration:{inf}\n  \
             avoid_ros_namespace_conventions: false",
            self.depth
        )
    }
}

impl Qos {
    /// The first profile of an `offered_qos_profiles` YAML as rosbag2 writes it (rmw
    /// integers up to Iron, strings from Jazzy on). `None` when the text is empty or names
    /// no reliability (rosbags and mcap_ros2 writers leave it empty); history depth 0
    /// (rosbag2's "unknown") becomes 10.
    pub fn from_yaml(text: &str) -> Option<Qos> {
        let v: serde_yaml::Value = serde_yaml::from_str(text).ok()?;
        let p = v.as_sequence()?.first()?;
        let enum_of = |key: &str| -> Option<String> {
            match &p[key] {
                serde_yaml::Value::Number(n) => n.as_u64().map(|n| n.to_string()),
                serde_yaml::Value::String(s) => Some(s.to_lowercase()),
                _ => None,
            }
        };
        let reliability = match enum_of("reliability")?.as_str() {
            "1" | "reliable" => Reliability::Reliable,
            "2" | "best_effort" => Reliability::BestEffort,
            _ => return None,
        };
        let durability = match enum_of("durability").as_deref() {
            Some("1" | "transient_local") => Durability::TransientLocal,
            _ => Durability::Volatile,
        };
        let depth = p["depth"]
            .as_u64()
            .filter(|&d| d > 0)
            .unwrap_or(10)
            .min(10_000) as u32;
        Some(Qos {
            reliability,
            durability,
            depth,
        })
    }
}

impl Default for Qos {
    fn default() -> Self {
        Self::DEFAULT
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn qos_yaml_round_trips_and_reads_jazzy_strings() {
        for reliability in [Reliability::Reliable, Reliability::BestEffort] {
            for durability in [Durability::Volatile, Durability::TransientLocal] {
                let q = Qos {
                    reliability,
                    durability,
                    depth: 7,
                };
                assert_eq!(Qos::from_yaml(&q.to_yaml()), Some(q));
            }
        }
        let jazzy = "- history: keep_last\n  depth: 0\n  reliability: best_effort\n  durability: transient_local\n";
        assert_eq!(
            Qos::from_yaml(jazzy),
            Some(Qos {
                reliability: Reliability::BestEffort,
                durability: Durability::TransientLocal,
                depth: 10,
            })
        );
        assert_eq!(Qos::from_yaml(""), None);
        assert_eq!(Qos::from_yaml("- depth: 3\n"), None);
        assert_eq!(Qos::from_yaml("- reliability: 9\n"), None);
    }
}
