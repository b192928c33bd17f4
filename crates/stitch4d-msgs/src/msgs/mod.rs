//! Owns the wire types: the CDR (XCDR1 little-endian) codec and Rust mirrors of the
//! standard ROS 2 messages used and of the project types in `msgs/`.
//!
//! One submodule per ROS package, fields in `.msg` order (CDR is positional):
//!
//! | module | types |
//! |---|---|
//! | [`builtin_interfaces`] | `Time` |
//! | [`std_msgs`] | `Header` |
//! | [`sensor_msgs`] | `Image`, `CompressedImage`, `CameraInfo`, `RegionOfInterest` |
//! | [`geometry_msgs`] | `Point`, `Quaternion`, `Pose`, `PoseStamped`, `Vector3`, `Transform`, `TransformStamped` |
//! | [`tf2_msgs`] | `TFMessage` |
//! | [`diagnostic_msgs`] | `DiagnosticArray`, `DiagnosticStatus`, `KeyValue` |
//! | [`stitch4d`] | `SceneInfo`, `EvalView`, `RenderRequest`, `RenderResult`, `ReconStatus`, `Render` service halves (from `msgs/`, the single source of truth) |
//!
//! Every type implements [`RosMessage`]: its full type name (`sensor_msgs/msg/Image`), its
//! rosbag2 `ros2msg` schema text ([`msgdef`]), and CDR encode/decode ([`cdr`]). Decoding is
//! total: bad bytes give a [`DecodeError`] naming the field and body offset, never a panic.
//! Image and pose conversion to the crate's own types lives in [`convert`].

pub mod builtin_interfaces;
pub mod cdr;
pub mod convert;
pub mod diagnostic_msgs;
pub mod geometry_msgs;
pub mod msgdef;
pub mod rosgraph_msgs;
pub mod sensor_msgs;
pub mod std_msgs;
pub mod stitch4d;
pub mod tf2_msgs;

pub use cdr::{CdrField, CdrReader, CdrWriter};
pub use convert::ImageDecodeError;

/// Errors from decoding a CDR payload. `offset` is the body offset (after the 4-byte header)
/// where the offending field starts.
#[derive(Debug, Clone, thiserror::Error, PartialEq)]
pub enum DecodeError {
    /// Occurs when the payload ends before a field does.
    #[error("field {field} at offset {offset}: truncated (needs {need} bytes, {remaining} left)")]
    Truncated {
        field: &'static str,
        offset: usize,
        need: usize,
        remaining: usize,
    },
    /// Occurs when a string lacks its NUL terminator or is not UTF-8.
    #[error("field {field} at offset {offset}: bad string ({reason})")]
    BadString {
        field: &'static str,
        offset: usize,
        reason: &'static str,
    },
    /// Occurs when a string length or sequence count cannot fit in the bytes left.
    #[error(
        "field {field} at offset {offset}: length {count} too large for the {remaining} bytes left"
    )]
    LengthTooLarge {
        field: &'static str,
        offset: usize,
        count: usize,
        remaining: usize,
    },
    /// Occurs when the payload does not start with `00 01 00 00` (XCDR1 little-endian);
    /// big-endian and XCDR2 payloads are not supported.
    #[error("bad CDR encapsulation header {found:02x?} (only 00 01 00 00, XCDR1 little-endian, is supported)")]
    BadEncapsulation { found: [u8; 4] },
}

/// A ROS 2 message type with a CDR layout and a `.msg` definition.
pub trait RosMessage: CdrField {
    /// Full ROS type name, e.g. `sensor_msgs/msg/Image`.
    const TYPE: &'static str;

    /// The rosbag2 `ros2msg` schema text (root then dependencies, like rosbags'
    /// `generate_msgdef`). Every registered type generates; tests check each one.
    fn definition() -> String {
        match msgdef::generate(Self::TYPE) {
            Ok(s) => s,
            Err(e) => {
                tracing::error!("{e}");
                String::new()
            }
        }
    }

    /// Serialises to a CDR payload including the encapsulation header.
    fn encode(&self) -> Vec<u8> {
        let mut w = CdrWriter::with_capacity(Self::MIN_SIZE);
        self.write(&mut w);
        w.into_bytes()
    }

    /// Parses a CDR payload (header included). Trailing bytes (alignment padding some
    /// writers add) are ignored.
    fn decode(payload: &[u8]) -> Result<Self, DecodeError> {
        let mut r = CdrReader::new(payload)?;
        Self::read(&mut r, Self::TYPE)
    }
}

/// Defines a message struct, its [`CdrField`] layout (fields in order) and [`RosMessage`].
macro_rules! ros_message {
    (
        $(#[$meta:meta])*
        pub struct $name:ident = $ty:literal {
            $( $(#[$fmeta:meta])* pub $field:ident : $fty:ty ),* $(,)?
        }
    ) => {
        $(#[$meta])*
        #[derive(Clone, Debug, PartialEq, Default)]
        pub struct $name {
            $( $(#[$fmeta])* pub $field: $fty, )*
        }

        impl $crate::msgs::CdrField for $name {
            const MIN_SIZE: usize = 0 $( + <$fty as $crate::msgs::CdrField>::MIN_SIZE )*;
            fn write(&self, _w: &mut $crate::msgs::CdrWriter) {
                $( $crate::msgs::CdrField::write(&self.$field, _w); )*
            }
            fn read(
                _r: &mut $crate::msgs::CdrReader<'_>,
                _field: &'static str,
            ) -> Result<Self, $crate::msgs::DecodeError> {
                Ok(Self {
                    $( $field: <$fty as $crate::msgs::CdrField>::read(
                        _r,
                        concat!($ty, ".", stringify!($field)),
                    )?, )*
                })
            }
        }

        impl $crate::msgs::RosMessage for $name {
            const TYPE: &'static str = $ty;
        }
    };
}
pub(crate) use ros_message;

/// The `.msg` text of every known type, by full name; the source for [`msgdef::generate`].
pub fn msg_text(ty: &str) -> Option<&'static str> {
    Some(match ty {
        "builtin_interfaces/msg/Time" => builtin_interfaces::TIME_MSG,
        "std_msgs/msg/Header" => std_msgs::HEADER_MSG,
        "rosgraph_msgs/msg/Clock" => rosgraph_msgs::CLOCK_MSG,
        "sensor_msgs/msg/Image" => sensor_msgs::IMAGE_MSG,
        "sensor_msgs/msg/CompressedImage" => sensor_msgs::COMPRESSED_IMAGE_MSG,
        "sensor_msgs/msg/CameraInfo" => sensor_msgs::CAMERA_INFO_MSG,
        "sensor_msgs/msg/RegionOfInterest" => sensor_msgs::REGION_OF_INTEREST_MSG,
        "sensor_msgs/msg/PointField" => sensor_msgs::POINT_FIELD_MSG,
        "sensor_msgs/msg/PointCloud2" => sensor_msgs::POINT_CLOUD2_MSG,
        "geometry_msgs/msg/Point" => geometry_msgs::POINT_MSG,
        "geometry_msgs/msg/Quaternion" => geometry_msgs::QUATERNION_MSG,
        "geometry_msgs/msg/Pose" => geometry_msgs::POSE_MSG,
        "geometry_msgs/msg/PoseStamped" => geometry_msgs::POSE_STAMPED_MSG,
        "geometry_msgs/msg/Vector3" => geometry_msgs::VECTOR3_MSG,
        "geometry_msgs/msg/Transform" => geometry_msgs::TRANSFORM_MSG,
        "geometry_msgs/msg/TransformStamped" => geometry_msgs::TRANSFORM_STAMPED_MSG,
        "tf2_msgs/msg/TFMessage" => tf2_msgs::TF_MESSAGE_MSG,
        "diagnostic_msgs/msg/KeyValue" => diagnostic_msgs::KEY_VALUE_MSG,
        "diagnostic_msgs/msg/DiagnosticStatus" => diagnostic_msgs::DIAGNOSTIC_STATUS_MSG,
        "diagnostic_msgs/msg/DiagnosticArray" => diagnostic_msgs::DIAGNOSTIC_ARRAY_MSG,
        "stitch4d/msg/SceneInfo" => stitch4d::SCENE_INFO_MSG,
        "stitch4d/msg/EvalView" => stitch4d::EVAL_VIEW_MSG,
        "stitch4d/msg/RenderRequest" => stitch4d::RENDER_REQUEST_MSG,
        "stitch4d/msg/RenderResult" => stitch4d::RENDER_RESULT_MSG,
        "stitch4d/msg/ReconStatus" => stitch4d::RECON_STATUS_MSG,
        "stitch4d/msg/CameraFrame" => stitch4d::CAMERA_FRAME_MSG,
        "stitch4d/msg/BridgeView" => stitch4d::BRIDGE_VIEW_MSG,
        "stitch4d/msg/FrameSet" => stitch4d::FRAME_SET_MSG,
        "stitch4d/msg/RigPlan" => stitch4d::RIG_PLAN_MSG,
        "stitch4d/msg/SynthesisSource" => stitch4d::SYNTHESIS_SOURCE_MSG,
        _ => return None,
    })
}

/// Every type name [`msg_text`] knows.
pub const KNOWN_TYPES: &[&str] = &[
    "builtin_interfaces/msg/Time",
    "std_msgs/msg/Header",
    "rosgraph_msgs/msg/Clock",
    "sensor_msgs/msg/Image",
    "sensor_msgs/msg/CompressedImage",
    "sensor_msgs/msg/CameraInfo",
    "sensor_msgs/msg/RegionOfInterest",
    "sensor_msgs/msg/PointField",
    "sensor_msgs/msg/PointCloud2",
    "geometry_msgs/msg/Point",
    "geometry_msgs/msg/Quaternion",
    "geometry_msgs/msg/Pose",
    "geometry_msgs/msg/PoseStamped",
    "geometry_msgs/msg/Vector3",
    "geometry_msgs/msg/Transform",
    "geometry_msgs/msg/TransformStamped",
    "tf2_msgs/msg/TFMessage",
    "diagnostic_msgs/msg/KeyValue",
    "diagnostic_msgs/msg/DiagnosticStatus",
    "diagnostic_msgs/msg/DiagnosticArray",
    "stitch4d/msg/SceneInfo",
    "stitch4d/msg/EvalView",
    "stitch4d/msg/RenderRequest",
    "stitch4d/msg/RenderResult",
    "stitch4d/msg/ReconStatus",
    "stitch4d/msg/CameraFrame",
    "stitch4d/msg/BridgeView",
    "stitch4d/msg/FrameSet",
    "stitch4d/msg/RigPlan",
    "stitch4d/msg/SynthesisSource",
];

/// Decodes `data` as the known type `type_name` and drops the value: `None` for a type
/// not in [`KNOWN_TYPES`] (what `bag check` uses to verify every message it can).
pub fn decode_known(type_name: &str, data: &[u8]) -> Option<Result<(), DecodeError>> {
    fn d<T: RosMessage>(data: &[u8]) -> Result<(), DecodeError> {
        T::decode(data).map(|_| ())
    }
    Some(match type_name {
        "builtin_interfaces/msg/Time" => d::<builtin_interfaces::Time>(data),
        "std_msgs/msg/Header" => d::<std_msgs::Header>(data),
        "rosgraph_msgs/msg/Clock" => d::<rosgraph_msgs::Clock>(data),
        "sensor_msgs/msg/Image" => d::<sensor_msgs::Image>(data),
        "sensor_msgs/msg/CompressedImage" => d::<sensor_msgs::CompressedImage>(data),
        "sensor_msgs/msg/CameraInfo" => d::<sensor_msgs::CameraInfo>(data),
        "sensor_msgs/msg/RegionOfInterest" => d::<sensor_msgs::RegionOfInterest>(data),
        "sensor_msgs/msg/PointField" => d::<sensor_msgs::PointField>(data),
        "sensor_msgs/msg/PointCloud2" => d::<sensor_msgs::PointCloud2>(data),
        "geometry_msgs/msg/Point" => d::<geometry_msgs::Point>(data),
        "geometry_msgs/msg/Quaternion" => d::<geometry_msgs::Quaternion>(data),
        "geometry_msgs/msg/Pose" => d::<geometry_msgs::Pose>(data),
        "geometry_msgs/msg/PoseStamped" => d::<geometry_msgs::PoseStamped>(data),
        "geometry_msgs/msg/Vector3" => d::<geometry_msgs::Vector3>(data),
        "geometry_msgs/msg/Transform" => d::<geometry_msgs::Transform>(data),
        "geometry_msgs/msg/TransformStamped" => d::<geometry_msgs::TransformStamped>(data),
        "tf2_msgs/msg/TFMessage" => d::<tf2_msgs::TFMessage>(data),
        "diagnostic_msgs/msg/KeyValue" => d::<diagnostic_msgs::KeyValue>(data),
        "diagnostic_msgs/msg/DiagnosticStatus" => d::<diagnostic_msgs::DiagnosticStatus>(data),
        "diagnostic_msgs/msg/DiagnosticArray" => d::<diagnostic_msgs::DiagnosticArray>(data),
        "stitch4d/msg/SceneInfo" => d::<stitch4d::SceneInfo>(data),
        "stitch4d/msg/EvalView" => d::<stitch4d::EvalView>(data),
        "stitch4d/msg/RenderRequest" => d::<stitch4d::RenderRequest>(data),
        "stitch4d/msg/RenderResult" => d::<stitch4d::RenderResult>(data),
        "stitch4d/msg/ReconStatus" => d::<stitch4d::ReconStatus>(data),
        "stitch4d/msg/CameraFrame" => d::<stitch4d::CameraFrame>(data),
        "stitch4d/msg/BridgeView" => d::<stitch4d::BridgeView>(data),
        "stitch4d/msg/FrameSet" => d::<stitch4d::FrameSet>(data),
        "stitch4d/msg/RigPlan" => d::<stitch4d::RigPlan>(data),
        "stitch4d/msg/SynthesisSource" => d::<stitch4d::SynthesisSource>(data),
        _ => return None,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_known_type_decodes_by_name() {
        for ty in KNOWN_TYPES {
            // an empty payload is refused by every decoder, by name
            let r = decode_known(ty, &[]);
            assert!(matches!(r, Some(Err(_))), "{ty}: {r:?}");
        }
        assert!(decode_known("pkg/msg/Unknown", &[]).is_none());
        let h = std_msgs::Header::new(5, "cam0");
        assert!(matches!(
            decode_known("std_msgs/msg/Header", &h.encode()),
            Some(Ok(()))
        ));
    }

    #[test]
    fn every_known_type_generates_a_definition() {
        for ty in KNOWN_TYPES {
            let d = msgdef::generate(ty).unwrap();
            assert!(!d.is_empty(), "{ty}");
        }
    }
}
