//! The procedural scene generator of stitch4d ([`scene`]): U-S4D-style streets with
//! static layout, materials, moving agents, an exact ray tracer and the evaluation
//! views. A development tool — `stitch4d synth` makes the bundled bags with it, tests and
//! benchmarks render from it — kept out of the pipeline's dependencies (the pipeline
//! crates take it as a dev-dependency only), so the training path cannot read its ground
//! truth by accident. Stands on `stitch4d-core`. See ARCHITECTURE.md, "Crates".
#![cfg_attr(test, allow(clippy::unwrap_used))]

// the core modules under their usual paths (`crate::geometry`, ...), as in every crate
pub(crate) use stitch4d_core::{geometry, img, util};

pub mod scene;
