//! The method layer of stitch4d: the training reader of scene bags
//! ([`training_reader`]: frame checks and camera sync over the training topics only) and
//! the Stitch4D method ([`method`]): the training-set builder — depth, bridge views and
//! training views per frame set — and each compared method as a configuration of the one
//! reconstruction engine. Joins the pipeline and the engine; stands on core, msgs, bag,
//! pipeline and engine, never on evaluation, nodes or transport. See ARCHITECTURE.md,
//! "Crates".
#![cfg_attr(test, allow(clippy::unwrap_used))]

// the lower modules under their usual paths (`crate::geometry`, `crate::recon`, ...)
pub(crate) use stitch4d_bag::bag;
pub(crate) use stitch4d_core::{geometry, img, util};
pub(crate) use stitch4d_engine::{gpu, recon, splat, train};
pub(crate) use stitch4d_msgs::msgs;
pub(crate) use stitch4d_pipeline::{bridge, depth, ingest, sync};
// the generator, for test scenes only
#[cfg(any(test, feature = "test-support"))]
pub(crate) use stitch4d_scene::{generate, scene};

pub mod method;
pub mod training_reader;
