//! Render benchmark: times full panoramas so the CLI (`stitch4d bench scene`) can report
//! whether the generator meets its budget (1024×512, 4× supersampling, ≤ 1 s).

use super::{Scene, SceneParams};
use serde::{Deserialize, Serialize};
use std::time::Instant;

/// Timings of repeated ERP renders of camera 0 at t = 0.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BenchResult {
    pub area: String,
    pub width: usize,
    pub height: usize,
    pub supersample: usize,
    pub shadows: bool,
    /// rayon worker threads used.
    pub threads: usize,
    /// Scene construction (layout + grid) in seconds.
    pub build_s: f64,
    /// Every render's wall time in seconds.
    pub times_s: Vec<f64>,
    /// Median render time (the number to compare against the budget).
    pub median_s: f64,
    pub min_s: f64,
    /// Colour samples per second at the median.
    pub samples_per_s: f64,
}

/// Builds the scene of `params` and renders camera 0's panorama `repeats` times (≥ 1)
/// at the parameters' ERP size and supersampling.
pub fn run_render_bench(params: &SceneParams, repeats: usize) -> BenchResult {
    let t0 = Instant::now();
    let scene = Scene::new(params);
    let build_s = t0.elapsed().as_secs_f64();
    let p = scene.params().clone();
    let pose = scene.camera_poses()[0];
    let mut times = Vec::new();
    for _ in 0..repeats.max(1) {
        let t = Instant::now();
        let r = scene.render_erp(&pose, 0.0, p.erp(), p.supersample);
        std::hint::black_box(&r);
        times.push(t.elapsed().as_secs_f64());
    }
    let mut sorted = times.clone();
    sorted.sort_by(f64::total_cmp);
    let median_s = sorted[sorted.len() / 2];
    let spp = super::sample_offsets(p.supersample).len();
    BenchResult {
        area: p.area.name().to_string(),
        width: p.erp_width,
        height: p.erp_height,
        supersample: spp,
        shadows: p.shadows,
        threads: rayon::current_num_threads(),
        build_s,
        min_s: sorted[0],
        median_s,
        samples_per_s: (p.erp_width * p.erp_height * spp) as f64 / median_s,
        times_s: times,
    }
}
