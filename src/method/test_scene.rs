//! Tiny generated scene bags for unit tests of the method and the nodes (seed 4, two
//! cameras 10 m apart, 64×32 panoramas, no ground truth): seconds to build a training set.
#![allow(clippy::unwrap_used)]

use super::{read_scene, SceneFrames};
use crate::scene::{EvalParams, SceneParams};
use crate::synth::{write_scene_bag, SynthOptions};

/// Writes `dir/tiny.mcap` with `frames` frames and reads it back.
pub fn tiny_scene(dir: &std::path::Path, frames: usize) -> (std::path::PathBuf, SceneFrames) {
    let opts = SynthOptions {
        scene: SceneParams {
            seed: 4,
            erp_width: 64,
            erp_height: 32,
            supersample: 1,
            shadows: false,
            frames,
            ..SceneParams::default()
        },
        eval: EvalParams {
            size: 16,
            fov_deg: 90.0,
            headings: 2,
        },
        ground_truth: false,
        eval_views: false,
        eval_supersample: Some(1),
        eval_every: 1,
    };
    let p = dir.join("tiny.mcap");
    write_scene_bag(&opts, &p, &|_| {}).unwrap();
    let scene = read_scene(&p).unwrap();
    (p, scene)
}
