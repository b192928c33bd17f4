//! The procedural scene generator of stitch4d ([`scene`]): U-S4D-style streets with
//! static layout, materials, moving agents, an exact ray tracer and the evaluation
//! views; and [`generate`], which writes a generated scene as a scene bag (the bundled bags'
//! presets). A development tool — `stitch4d synth` makes the bundled bags with it, tests and
//! benchmarks render from it — kept out of the pipeline's dependencies (the pipeline
//! crates take it as a dev-dependency only), so the training path cannot read its ground
//! truth by accident. Stands on `stitch4d-core`, `stitch4d-msgs` and `stitch4d-bag` (to write bags). See ARCHITECTURE.md, "Crates".
#![cfg_attr(test, allow(clippy::unwrap_used))]

// the core modules under their usual paths (`crate::geometry`, ...), as in every crate
pub(crate) use stitch4d_bag::bag;
pub(crate) use stitch4d_core::{geometry, img, util};
pub(crate) use stitch4d_msgs::msgs;

pub mod generate;
pub mod scene;
