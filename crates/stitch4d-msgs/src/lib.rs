//! The message layer of stitch4d: the ROS 2 message types the nodes and bags exchange,
//! one CDR codec for all of them, their `.msg` definitions (from the repository's `msgs/`),
//! conversions between image messages and images ([`msgs`]), and `/tf` chains as a pose
//! source ([`tf`]). Stands on `stitch4d-core` only. See ARCHITECTURE.md, "Crates".
#![cfg_attr(test, allow(clippy::unwrap_used))]

// the core modules under their usual paths (`crate::geometry`, ...), as in every crate
pub(crate) use stitch4d_core::{geometry, img, limits};

pub mod msgs;
pub mod tf;
