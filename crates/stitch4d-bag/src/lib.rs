//! The storage layer of stitch4d ([`bag`]): rosbag2 MCAP bags — a streaming reader that
//! checks every chunk's CRC and every size against the stated limits before allocating,
//! the writer, rosbag2 directories with `metadata.yaml`, `bag info` and `bag check` — and
//! the scene-bag topic layout: its writer, the training side's topic filter and the
//! ground-truth readers kept apart from it. Stands on `stitch4d-core` and `stitch4d-msgs`;
//! the reader that turns a scene bag into frame sets (checks, camera sync) is processing
//! and lives above (`stitch4d::training_reader`). See ARCHITECTURE.md, "Crates".
#![cfg_attr(test, allow(clippy::unwrap_used))]

// the lower modules under their usual paths (`crate::geometry`, `crate::msgs`, ...)
pub(crate) use stitch4d_core::{geometry, img, limits};
pub(crate) use stitch4d_msgs::msgs;

pub mod bag;
