//! Owns the static transform tree: the `/tf_static` transforms (each a parent frame, a child
//! frame and the child's pose in the parent, as tf2 defines them) and the lookup of a
//! frame's pose in the world frame by composing the chain up to it. Only static transforms:
//! the cameras of a network do not move, and a moving tf tree would need tf2's time
//! interpolation, which nothing here uses.
//!
//! Transport-free: the ingest node feeds it from the `/tf_static` topic, the recording
//! import from a bag's `/tf_static` messages.

use std::collections::HashMap;

use crate::geometry::Pose;
use crate::msgs::tf2_msgs::TFMessage;

/// Longest parent chain followed (tf trees of camera rigs are a few levels deep; a longer
/// walk means a loop).
const MAX_DEPTH: usize = 64;

/// Static transforms by child frame.
#[derive(Clone, Debug, Default)]
pub struct StaticTree {
    /// child → (parent, pose of the child in the parent)
    edges: HashMap<String, (String, Pose)>,
}

/// Why a frame's pose is not known.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum TfError {
    #[error("no /tf_static transform has child frame {0:?}")]
    Unknown(String),
    #[error("frame {frame:?} chains up to {root:?}, not to the world frame {world:?}")]
    OtherRoot {
        frame: String,
        root: String,
        world: String,
    },
    #[error("the /tf_static parents of {0:?} form a loop")]
    Loop(String),
}

fn trim(frame: &str) -> &str {
    // tf2 ignores a leading slash (ROS 1 style names)
    frame.strip_prefix('/').unwrap_or(frame)
}

impl StaticTree {
    /// Adds every transform of a message; returns how many were refused (bad pose, empty
    /// or self-referencing names), with the reasons.
    pub fn insert(&mut self, msg: &TFMessage) -> Vec<String> {
        let mut refused = Vec::new();
        for t in &msg.transforms {
            let (parent, child) = (trim(&t.header.frame_id), trim(&t.child_frame_id));
            if parent.is_empty() || child.is_empty() || parent == child {
                refused.push(format!(
                    "transform {parent:?} → {child:?}: parent and child must be two named frames"
                ));
                continue;
            }
            match t.transform.to_pose() {
                Ok(p) => {
                    self.edges
                        .insert(child.to_string(), (parent.to_string(), p));
                }
                Err(e) => refused.push(format!("transform {parent:?} → {child:?}: {e}")),
            }
        }
        refused
    }

    pub fn is_empty(&self) -> bool {
        self.edges.is_empty()
    }

    /// The pose of `frame` in `world` (child-to-world), composing parents up the chain.
    pub fn lookup(&self, world: &str, frame: &str) -> Result<Pose, TfError> {
        let (world, frame) = (trim(world), trim(frame));
        if frame == world {
            return Ok(Pose::IDENTITY);
        }
        let mut pose = Pose::IDENTITY;
        let mut at = frame;
        for _ in 0..MAX_DEPTH {
            let Some((parent, p)) = self.edges.get(at) else {
                return Err(if at == frame {
                    TfError::Unknown(frame.to_string())
                } else {
                    TfError::OtherRoot {
                        frame: frame.to_string(),
                        root: at.to_string(),
                        world: world.to_string(),
                    }
                });
            };
            // T_parent_frame = T_parent_at · T_at_frame
            pose = p.compose(&pose);
            if parent == world {
                return Ok(pose);
            }
            at = parent;
        }
        Err(TfError::Loop(frame.to_string()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::msgs::geometry_msgs::{Quaternion, Transform, TransformStamped, Vector3};
    use crate::msgs::std_msgs::Header;
    use glam::{DQuat, DVec3};

    fn tf(parent: &str, child: &str, t: [f64; 3], yaw: f64) -> TransformStamped {
        let q = DQuat::from_rotation_z(yaw);
        TransformStamped {
            header: Header {
                frame_id: parent.into(),
                ..Default::default()
            },
            child_frame_id: child.into(),
            transform: Transform {
                translation: Vector3 {
                    x: t[0],
                    y: t[1],
                    z: t[2],
                },
                rotation: Quaternion {
                    x: q.x,
                    y: q.y,
                    z: q.z,
                    w: q.w,
                },
            },
        }
    }

    #[test]
    fn chains_compose_parent_first() {
        let mut tree = StaticTree::default();
        // mast 10 m east of the world origin, turned 90° left; the camera 2 m ahead of
        // the mast on its own x axis, 3 m up
        let refused = tree.insert(&TFMessage {
            transforms: vec![
                tf(
                    "world",
                    "mast",
                    [10.0, 0.0, 0.0],
                    std::f64::consts::FRAC_PI_2,
                ),
                tf("/mast", "cam", [2.0, 0.0, 3.0], 0.0),
            ],
        });
        assert!(refused.is_empty());
        let p = tree.lookup("world", "cam").unwrap();
        // 2 m along the mast's x (= world +y) from (10, 0, 0)
        assert!((p.translation - DVec3::new(10.0, 2.0, 3.0)).length() < 1e-12);
        let fwd = p.rotation * DVec3::X;
        assert!((fwd - DVec3::Y).length() < 1e-12);
        assert_eq!(tree.lookup("world", "world").unwrap(), Pose::IDENTITY);
        // the intermediate frame is found too
        assert!((tree.lookup("world", "mast").unwrap().translation.x - 10.0).abs() < 1e-12);
    }

    #[test]
    fn missing_foreign_and_looping_frames_are_named() {
        let mut tree = StaticTree::default();
        tree.insert(&TFMessage {
            transforms: vec![
                tf("map", "cam0", [0.0; 3], 0.0),
                tf("a", "b", [0.0; 3], 0.0),
                tf("b", "a", [0.0; 3], 0.0),
            ],
        });
        assert_eq!(
            tree.lookup("world", "cam9"),
            Err(TfError::Unknown("cam9".into()))
        );
        assert!(matches!(
            tree.lookup("world", "cam0"),
            Err(TfError::OtherRoot { ref root, .. }) if root == "map"
        ));
        assert_eq!(tree.lookup("world", "a"), Err(TfError::Loop("a".into())));
        let mut bad = tf("world", "x", [f64::NAN, 0.0, 0.0], 0.0);
        let refused = tree.insert(&TFMessage {
            transforms: vec![bad.clone(), {
                bad.child_frame_id = "world".into();
                bad.transform.translation.x = 0.0;
                bad
            }],
        });
        assert_eq!(refused.len(), 2, "{refused:?}");
        assert!(tree.lookup("world", "x").is_err());
    }
}
