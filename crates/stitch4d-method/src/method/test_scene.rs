//! Tiny generated scene bags for unit tests of the method and the nodes (seed 4, two
//! cameras 10 m apart, 64×32 panoramas, no ground truth): seconds to build a training set.
#![allow(clippy::unwrap_used)]

use super::TrainingSet;
use super::{build_training_set, read_scene, MethodConfig, Profile, SceneFrames};
use crate::depth::SphericalSweepStereo;
use crate::generate::{write_scene_bag, SceneOptions};
use crate::scene::{EvalParams, SceneParams};

/// Writes `dir/tiny.mcap` with `frames` frames and reads it back.
pub fn tiny_scene(dir: &std::path::Path, frames: usize) -> (std::path::PathBuf, SceneFrames) {
    let opts = SceneOptions {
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

/// The ci profile with 8 px views: what the method's unit tests train with.
pub fn tiny_config() -> MethodConfig {
    let mut c = MethodConfig::profile(Profile::Ci);
    c.view_size = 8;
    c
}

/// Frames 0, 1 and 3 of a 4-frame tiny scene, with bridges, under [`tiny_config`].
pub fn tiny_training_set() -> TrainingSet {
    let dir = tempfile::tempdir().unwrap();
    let (_, scene) = tiny_scene(dir.path(), 4);
    build_training_set(
        &scene,
        &[0, 1, 3],
        &tiny_config(),
        &SphericalSweepStereo::default(),
        true,
    )
    .unwrap()
}
