//! Owns the rasterizer benchmark: seeded synthetic scenes with trained-scene-like
//! statistics and the timing of forward and backward passes on any `Backend`.
//!
//! Scene model (so numbers are comparable between runs and backends): a camera at the
//! origin looking along +x (60° hfov); Gaussian centres uniform over the view (10% margin)
//! with log-uniform optical depth in [2, 30] m; world scales chosen so the projected
//! standard deviation is log-normal in pixels (at 512 px width: median 1 px for N = 100k,
//! σ_log 0.6, scaling as N^(−1/3) so denser scenes have smaller splats; trained 3DGS
//! scenes adapt splat size to the pixel footprint, so most cover a few pixels), per-axis
//! anisotropy e^{N(0, 0.4)}, random rotations; opacities skewed to both ends (45% in
//! [0.01, 0.2], 35% in [0.8, 0.99], 20% uniform), as after 3DGS training; small random
//! motion and a temporal RBF centred near the render time.
//!
//! Measured on the 100k / 512² case (seed 42): 71.8k visible, 175k tile intersections,
//! 6.5M splat-pixel evaluations (~25 per pixel, ~3.5 pixels per splat row), and only ~500
//! of the 262k pixels reach the early-stop transmittance (T ≤ 1e-4). So the benchmark is
//! dominated by per-row and per-pixel blend cost and exercises no early termination; a
//! trained scene with opaque surfaces saturates more pixels, which would make the
//! per-tile early exit (`n_done == n_pix`) matter. The scene is kept as is so figures stay
//! comparable across versions.

use super::backend::{Backend, PixelGrads, RenderOptions};
use super::model::{Appearance, Gaussian, Gaussians};
use super::SplatError;
use crate::geometry::{Pinhole, PinholeCamera, Pose};
use crate::util::Rng;
use std::time::Instant;

/// One benchmark configuration.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct BenchCase {
    pub gaussians: usize,
    pub width: usize,
    pub height: usize,
}

/// Timings (medians over `runs`) of one case.
#[derive(Clone, Debug, serde::Serialize)]
pub struct BenchResult {
    pub backend: String,
    /// "synthetic" (`bench_scene`) or the checkpoint a trained scene came from.
    pub scene: String,
    pub appearance: String,
    pub gaussians: usize,
    pub width: usize,
    pub height: usize,
    pub threads: usize,
    pub runs: usize,
    pub forward_ms: f64,
    pub backward_ms: f64,
    pub projection_ms: f64,
    pub sort_ms: f64,
    pub blend_ms: f64,
    pub decode_ms: f64,
    pub visible: usize,
    pub intersections: usize,
    pub gaussian_pixel_evals: u64,
    /// Blend-stage evaluations per second (evals / blend time).
    pub gaussian_pixel_evals_per_s: f64,
    /// Backward stages (medians, ms): per-pixel upstream, tile raster, per-Gaussian
    /// reduction, projection backward (zero where the backend does not report them).
    pub bwd_pixel_ms: f64,
    pub bwd_raster_ms: f64,
    pub bwd_reduce_ms: f64,
    pub bwd_project_ms: f64,
    /// Mean process CPU time (all threads) per forward + backward pair, ms (Linux only).
    pub cpu_ms_per_iteration: Option<f64>,
}

/// The benchmark camera for a size: origin, looking along world +x, 60° hfov.
pub fn bench_camera(width: usize, height: usize) -> PinholeCamera {
    PinholeCamera {
        intrinsics: Pinhole::from_fov(width, height, 60.0),
        pose: Pose::IDENTITY,
    }
}

/// A seeded synthetic scene of `n` Gaussians (see the module docs for its statistics).
pub fn bench_scene(n: usize, appearance: Appearance, seed: u64) -> Gaussians<f32> {
    let mut rng = Rng::new(seed);
    let mut m = Gaussians::<f32>::new(appearance, false);
    m.init_mlp(&mut rng);
    // Geometry is resolution independent; define it for a 512×512 60° camera.
    let cam = bench_camera(512, 512);
    let f = cam.intrinsics.fx;
    let density = (1e5 / n.max(1) as f64).cbrt();
    let median_px = 1.0 * density;
    let (lo, hi) = (2.0f64.ln(), 30.0f64.ln());
    let fd = appearance.feature_dim();
    for _ in 0..n {
        let z = rng.range(lo, hi).exp();
        let u = rng.range(-0.1, 1.1) * 512.0;
        let v = rng.range(-0.1, 1.1) * 512.0;
        let p = cam.rot_world_optical() * (cam.intrinsics.ray(u, v) * z);
        let base = median_px * (0.6 * rng.normal()).exp() * z / f;
        let r = rng.f64();
        let op = if r < 0.45 {
            rng.range(0.01, 0.2)
        } else if r < 0.8 {
            rng.range(0.8, 0.99)
        } else {
            rng.range(0.01, 0.99)
        };
        let feats: Vec<f32> = (0..fd).map(|_| rng.f64() as f32).collect();
        let mut g = Gaussian::isotropic(
            [p.x as f32, p.y as f32, p.z as f32],
            base as f32,
            (op / (1.0 - op)).ln() as f32,
            &feats,
        );
        for k in 0..3 {
            g.log_scale[k] = (base.ln() + 0.4 * rng.normal()) as f32;
            g.motion[k] = (0.05 * base * rng.normal()) as f32;
        }
        for k in 0..4 {
            g.rotation[k] = rng.normal() as f32;
            g.omega[k] = (0.1 * rng.normal()) as f32;
        }
        g.t_center = rng.range(0.3, 0.7) as f32;
        g.t_scale = rng.range(0.0, 1.0) as f32;
        m.push(&g);
    }
    m
}

/// CPU time (user + system, all threads) of this process in ms, from /proc/self/stat
/// (Linux; 10 ms ticks). Reported next to wall time because shared machines make wall time
/// noisy.
fn process_cpu_ms() -> Option<f64> {
    let s = std::fs::read_to_string("/proc/self/stat").ok()?;
    let rest = s.rsplit_once(')')?.1;
    let f: Vec<&str> = rest.split_whitespace().collect();
    let ut: f64 = f.get(11)?.parse().ok()?;
    let st: f64 = f.get(12)?.parse().ok()?;
    Some((ut + st) * 10.0)
}

fn median(v: &mut [f64]) -> f64 {
    v.sort_by(f64::total_cmp);
    if v.is_empty() {
        return 0.0;
    }
    v[v.len() / 2]
}

/// Times `runs` forward + backward passes (after one warm-up) of `case` on `backend`.
/// Scene generation, upstream-gradient images and gradient zeroing are outside the timed
/// regions.
pub fn run_case<B: Backend<f32>>(
    backend: &mut B,
    backend_name: &str,
    case: BenchCase,
    appearance: Appearance,
    runs: usize,
) -> Result<BenchResult, SplatError> {
    let model = bench_scene(case.gaussians, appearance, 42);
    let cam = bench_camera(case.width, case.height);
    run_scene(backend, backend_name, "synthetic", &model, &cam, runs)
}

/// As `run_case`, for a given model and camera (e.g. a trained checkpoint); `scene`
/// names it in the result.
pub fn run_scene<B: Backend<f32>>(
    backend: &mut B,
    backend_name: &str,
    scene: &str,
    model: &Gaussians<f32>,
    cam: &PinholeCamera,
    runs: usize,
) -> Result<BenchResult, SplatError> {
    let appearance = model.appearance;
    let case = BenchCase {
        gaussians: model.len(),
        width: cam.intrinsics.width,
        height: cam.intrinsics.height,
    };
    let np = case.width * case.height;
    let mut rng = Rng::new(7);
    let d_color: Vec<f32> = (0..3 * np).map(|_| rng.range(-1.0, 1.0) as f32).collect();
    let d_alpha: Vec<f32> = (0..np).map(|_| rng.range(-0.1, 0.1) as f32).collect();
    let up = PixelGrads {
        color: &d_color,
        alpha: Some(&d_alpha),
        depth: None,
    };
    let opts = RenderOptions::default();
    let mut grads = model.zeros_like();
    let runs = runs.max(1);
    let (mut fwd, mut bwd, mut proj, mut sort, mut blend, mut dec) =
        (vec![], vec![], vec![], vec![], vec![], vec![]);
    let mut bstages: [Vec<f64>; 4] = Default::default();
    let mut last = None;
    let mut cpu_start = None;
    for r in 0..=runs {
        if r == 1 {
            cpu_start = process_cpu_ms();
        }
        grads.fill_zero();
        let t0 = Instant::now();
        let out = backend.forward(model, cam, 0.5, &opts)?;
        let f_ms = t0.elapsed().as_secs_f64() * 1e3;
        let stats = out.stats;
        let t1 = Instant::now();
        backend.backward(model, &up, &mut grads)?;
        let b_ms = t1.elapsed().as_secs_f64() * 1e3;
        if r == 0 {
            continue; // warm-up: first-touch allocation of the workspace
        }
        fwd.push(f_ms);
        bwd.push(b_ms);
        proj.push(stats.projection_ms);
        sort.push(stats.sort_ms);
        blend.push(stats.blend_ms);
        dec.push(stats.decode_ms);
        let bt = backend.backward_timings().unwrap_or_default();
        for (v, x) in
            bstages
                .iter_mut()
                .zip([bt.pixel_ms, bt.raster_ms, bt.reduce_ms, bt.project_ms])
        {
            v.push(x);
        }
        last = Some(stats);
    }
    let cpu_ms_per_iteration = match (cpu_start, process_cpu_ms()) {
        (Some(a), Some(b)) => Some((b - a) / runs as f64),
        _ => None,
    };
    let stats = last.unwrap_or_default();
    let blend_ms = median(&mut blend);
    Ok(BenchResult {
        backend: backend_name.to_string(),
        scene: scene.to_string(),
        appearance: format!("{appearance:?}").to_lowercase(),
        gaussians: case.gaussians,
        width: case.width,
        height: case.height,
        threads: rayon::current_num_threads(),
        runs,
        forward_ms: median(&mut fwd),
        backward_ms: median(&mut bwd),
        projection_ms: median(&mut proj),
        sort_ms: median(&mut sort),
        blend_ms,
        decode_ms: median(&mut dec),
        visible: stats.visible,
        intersections: stats.intersections,
        gaussian_pixel_evals: stats.gaussian_pixel_evals,
        gaussian_pixel_evals_per_s: if blend_ms > 0.0 {
            stats.gaussian_pixel_evals as f64 / (blend_ms * 1e-3)
        } else {
            0.0
        },
        bwd_pixel_ms: median(&mut bstages[0]),
        bwd_raster_ms: median(&mut bstages[1]),
        bwd_reduce_ms: median(&mut bstages[2]),
        bwd_project_ms: median(&mut bstages[3]),
        cpu_ms_per_iteration,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::splat::CpuBackend;

    #[test]
    fn bench_scene_is_seeded_and_covers_the_view() {
        let a = bench_scene(2000, Appearance::Lite, 1);
        assert_eq!(a, bench_scene(2000, Appearance::Lite, 1));
        a.validate().unwrap();
        let mut b = CpuBackend::<f32>::new();
        let r = run_case(
            &mut b,
            "cpu",
            BenchCase {
                gaussians: 2000,
                width: 64,
                height: 48,
            },
            Appearance::Lite,
            1,
        )
        .unwrap();
        assert!(r.visible > 1000, "{}", r.visible);
        assert!(r.intersections >= r.visible);
        assert!(r.forward_ms > 0.0 && r.backward_ms > 0.0);
        let out = b.output();
        let covered = out.alpha.iter().filter(|&&a| a > 0.5).count();
        assert!(covered * 2 > out.alpha.len(), "{covered}");
    }
}
