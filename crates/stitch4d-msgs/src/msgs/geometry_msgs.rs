//! Owns the mirror of ROS package `geometry_msgs`: `Point`, `Quaternion`, `Pose`,
//! `PoseStamped`, `Vector3`, `Transform`, `TransformStamped`, plus conversion to and from
//! [`crate::geometry::Pose`] with validation.

use super::ros_message;
use super::std_msgs::Header;
use crate::geometry::{self, GeometryError};
use glam::{DQuat, DVec3};

pub const POINT_MSG: &str = "float64 x\nfloat64 y\nfloat64 z\n";
pub const QUATERNION_MSG: &str = "float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n";
pub const POSE_MSG: &str = "Point position\nQuaternion orientation\n";
pub const POSE_STAMPED_MSG: &str = "std_msgs/Header header\nPose pose\n";
pub const VECTOR3_MSG: &str = "float64 x\nfloat64 y\nfloat64 z\n";
pub const TRANSFORM_MSG: &str = "Vector3 translation\nQuaternion rotation\n";
pub const TRANSFORM_STAMPED_MSG: &str =
    "std_msgs/Header header\nstring child_frame_id\nTransform transform\n";

ros_message! {
    /// The position of a point in free space.
    pub struct Point = "geometry_msgs/msg/Point" {
        pub x: f64,
        pub y: f64,
        pub z: f64,
    }
}

ros_message! {
    /// An orientation in free space in quaternion form (x, y, z, w).
    pub struct Quaternion = "geometry_msgs/msg/Quaternion" {
        pub x: f64,
        pub y: f64,
        pub z: f64,
        /// Scalar part; the `.msg` default is 1 (identity), which `Default` here does not
        /// apply, so use [`Quaternion::IDENTITY`].
        pub w: f64,
    }
}

impl Quaternion {
    pub const IDENTITY: Quaternion = Quaternion {
        x: 0.0,
        y: 0.0,
        z: 0.0,
        w: 1.0,
    };
}

ros_message! {
    /// A pose in free space: position and orientation.
    pub struct Pose = "geometry_msgs/msg/Pose" {
        pub position: Point,
        pub orientation: Quaternion,
    }
}

ros_message! {
    /// A pose with a reference coordinate frame and timestamp.
    pub struct PoseStamped = "geometry_msgs/msg/PoseStamped" {
        pub header: Header,
        pub pose: Pose,
    }
}

ros_message! {
    /// A vector in free space (only direction and magnitude; for points use `Point`).
    pub struct Vector3 = "geometry_msgs/msg/Vector3" {
        pub x: f64,
        pub y: f64,
        pub z: f64,
    }
}

ros_message! {
    /// The transform between two coordinate frames: translation then rotation.
    pub struct Transform = "geometry_msgs/msg/Transform" {
        pub translation: Vector3,
        pub rotation: Quaternion,
    }
}

ros_message! {
    /// A transform from frame `header.frame_id` to frame `child_frame_id`.
    pub struct TransformStamped = "geometry_msgs/msg/TransformStamped" {
        /// `frame_id` names the parent frame.
        pub header: Header,
        /// The frame this transform places in the parent.
        pub child_frame_id: String,
        pub transform: Transform,
    }
}

impl From<&geometry::Pose> for Pose {
    fn from(p: &geometry::Pose) -> Self {
        let q = p.rotation;
        Self {
            position: Point {
                x: p.translation.x,
                y: p.translation.y,
                z: p.translation.z,
            },
            orientation: Quaternion {
                x: q.x,
                y: q.y,
                z: q.z,
                w: q.w,
            },
        }
    }
}

impl Pose {
    /// Validated conversion: rejects NaN/inf and non-unit quaternions
    /// ([`geometry::Pose::try_from_parts`]).
    pub fn to_pose(&self) -> Result<geometry::Pose, GeometryError> {
        let (p, q) = (&self.position, &self.orientation);
        geometry::Pose::try_from_parts([q.x, q.y, q.z, q.w], [p.x, p.y, p.z])
    }
}

impl From<&geometry::Pose> for Transform {
    fn from(p: &geometry::Pose) -> Self {
        let m = Pose::from(p);
        Self {
            translation: Vector3 {
                x: m.position.x,
                y: m.position.y,
                z: m.position.z,
            },
            rotation: m.orientation,
        }
    }
}

impl Transform {
    /// Validated conversion (as [`Pose::to_pose`]).
    pub fn to_pose(&self) -> Result<geometry::Pose, GeometryError> {
        let (t, q) = (&self.translation, &self.rotation);
        geometry::Pose::try_from_parts([q.x, q.y, q.z, q.w], [t.x, t.y, t.z])
    }
}

/// Shorthand used by tests and writers.
pub fn pose_from_parts(rotation: DQuat, translation: DVec3) -> Pose {
    Pose::from(&geometry::Pose::new(rotation, translation))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::msgs::RosMessage;

    #[test]
    fn pose_stamped_layout_pads_after_frame_id() {
        let m = PoseStamped {
            header: Header::new(5_000_000_001, "cam0"),
            pose: pose_from_parts(DQuat::IDENTITY, DVec3::new(1.0, 2.0, 3.0)),
        };
        let b = m.encode();
        // body: sec 0..4, nanosec 4..8, len 8..12, "cam0\0" 12..17, pad to 24, 7 f64.
        assert_eq!(b.len(), 4 + 24 + 56);
        assert_eq!(f64::from_le_bytes(b[28..36].try_into().unwrap()), 1.0);
        assert_eq!(
            f64::from_le_bytes(b[4 + 24 + 48..].try_into().unwrap()),
            1.0
        );
        assert_eq!(PoseStamped::decode(&b).unwrap(), m);
    }

    #[test]
    fn pose_validation() {
        let mut p = Pose::from(&geometry::Pose::IDENTITY);
        assert!(p.to_pose().is_ok());
        p.position.y = f64::NAN;
        assert!(matches!(p.to_pose(), Err(GeometryError::NonFinite(_))));
        let mut p = Pose::from(&geometry::Pose::IDENTITY);
        p.orientation.w = 0.5;
        assert!(matches!(
            p.to_pose(),
            Err(GeometryError::NonUnitQuaternion { .. })
        ));
    }
}
