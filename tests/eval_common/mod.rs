//! Shared fixtures of the evaluation tests: a tiny generated scene bag (64×32 ERP, 16 px
//! evaluation views, 2 headings) and the `ci` protocol config at 16 px views.
#![allow(dead_code, clippy::unwrap_used)]

use std::path::{Path, PathBuf};
use stitch4d::eval::protocol::{DepthChoice, ProtocolConfig, Setting};
use stitch4d::generate::{write_scene_bag, SceneOptions};
use stitch4d::method::{MethodConfig, MethodKind, Profile};
use stitch4d::scene::{EvalParams, SceneParams};

/// Seed 4, 2 cameras 10 m apart, 10 frames; `gt` adds `/gt/*` and `/eval/views`.
pub fn tiny_opts(gt: bool) -> SceneOptions {
    SceneOptions {
        scene: SceneParams {
            seed: 4,
            erp_width: 64,
            erp_height: 32,
            supersample: 1,
            shadows: false,
            ..SceneParams::default()
        },
        eval: EvalParams {
            size: 16,
            fov_deg: 90.0,
            headings: 2,
        },
        ground_truth: gt,
        eval_views: gt,
        eval_supersample: Some(1),
        eval_every: 1,
    }
}

pub fn tiny_bag(dir: &Path, name: &str, gt: bool) -> PathBuf {
    let p = dir.join(name);
    write_scene_bag(&tiny_opts(gt), &p, &|_| {}).unwrap();
    p
}

/// Every method and setting, `ci` profile with 16 px views, no LPIPS.
pub fn ci_config() -> ProtocolConfig {
    let mut method = MethodConfig::profile(Profile::Ci);
    method.view_size = 16;
    ProtocolConfig {
        methods: MethodKind::ALL.to_vec(),
        settings: Setting::ALL.to_vec(),
        method,
        depth: DepthChoice::Stereo,
        lpips_weights: None,
        full_eval_stride: 3,
        sheet_views: 2,
        depth_eval_max_range: 150.0,
        profile: "ci".into(),
        backends: Default::default(),
    }
}
