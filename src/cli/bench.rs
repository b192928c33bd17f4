//! Owns `stitch4d bench`: times the rasterizer backends (forward and backward) on seeded
//! synthetic scenes, and optionally on a trained checkpoint, and prints a table or one
//! JSON object. Several `--backend`s run case by case, side by side in one process.

use crate::geometry::{Pinhole, PinholeCamera, Pose};
use crate::gpu::{BackendChoice, SplatBackend};
use crate::splat::bench::{run_case, run_scene, BenchCase, BenchResult};
use crate::splat::Appearance;
use anyhow::Context;

#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum AppearanceArg {
    Lite,
    Full,
}

/// Benchmark the rasterizer: 10k/100k/1M Gaussians at 256×256 and 512×512.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Backends to time, comma-separated (e.g. `cpu,gpu`: each case runs on each, side by
    /// side). gpu = the wgpu backend on the best adapter (lavapipe included); auto = a
    /// hardware GPU if present, else cpu.
    #[arg(long, value_enum, value_delimiter = ',', default_value = "cpu")]
    pub backend: Vec<BackendChoice>,
    /// Also time a trained scene: a checkpoint written by `stitch4d train`
    /// (OUT/checkpoint.safetensors), rendered at 512×512 (90° pinhole) from `--eye`.
    #[arg(long)]
    pub checkpoint: Option<std::path::PathBuf>,
    /// Camera centre for the checkpoint case, "x,y,z" in metres (default: the mean of the
    /// Gaussian centres); it looks along world +x.
    #[arg(long, value_delimiter = ',', num_args = 3)]
    pub eye: Option<Vec<f64>>,
    /// Appearance model of the scene (lite = RGB, full = 9 features + MLP).
    #[arg(long, value_enum, default_value = "lite")]
    pub appearance: AppearanceArg,
    /// Print one JSON object `{"cases": [...]}` to stdout instead of a table.
    #[arg(long)]
    pub json: bool,
    /// Small subset: 10k at 256×256 and 100k at 512×512.
    #[arg(long)]
    pub quick: bool,
    /// Run one custom case with this many Gaussians instead of the standard set.
    #[arg(long)]
    pub gaussians: Option<usize>,
    /// Image side in pixels for the custom case (square).
    #[arg(long, default_value_t = 512)]
    pub size: usize,
    /// Timed runs per case (median reported; one extra warm-up run). Default 5 (3 for 1M).
    #[arg(long)]
    pub runs: Option<usize>,
    /// Also time whole training steps (this many views forward + backward, then Adam) on
    /// the custom or 100k × 512² case: the CPU reference, and on a GPU both the host step
    /// (model uploaded per view, gradients read back, Adam on the CPU) and the resident
    /// step (model, gradient sum and Adam on the device), with the bytes each moves.
    #[arg(long)]
    pub train_batch: Option<usize>,
}

/// One row of the training-step table.
#[derive(serde::Serialize)]
struct StepResult {
    backend: String,
    /// "host" (gradients to the host, `Adam::step`) or "resident" (`train::resident`).
    step: &'static str,
    gaussians: usize,
    width: usize,
    height: usize,
    batch: usize,
    runs: usize,
    step_ms: f64,
    uploaded_mb_per_step: f64,
    read_back_mb_per_step: f64,
}

/// Median of `runs` training steps of `batch` views (after one warm-up step) on `b`;
/// `resident` uses the backend's resident step (it must have one).
fn time_steps(
    b: &mut SplatBackend,
    model: &crate::splat::Gaussians,
    cam: &PinholeCamera,
    batch: usize,
    runs: usize,
    resident: bool,
) -> anyhow::Result<StepResult> {
    use crate::splat::RenderOptions;
    use crate::train::adam::{Adam, AdamConfig};
    use crate::train::densify::DensifyStats;
    use crate::train::resident::{ResidentStep, ViewTarget};
    let mut model = model.clone();
    let mut adam = Adam::new(AdamConfig::default(), 5.0, &model);
    let mut grads = model.zeros_like();
    let mut stats = DensifyStats::new(model.len());
    let (w, h) = (cam.intrinsics.width, cam.intrinsics.height);
    let mut rng = crate::util::Rng::new(11);
    // a random target: the step's loss is the training loss (L1 + D-SSIM)
    let data: Vec<f32> = (0..3 * w * h).map(|_| rng.f64() as f32).collect();
    let image = std::sync::Arc::new(crate::img::ImageF32::from_vec(w, h, 3, data)?);
    let target = ViewTarget {
        image: &image,
        weight_map: None,
        view_weight: 1.0,
        lambda: crate::train::loss::DEFAULT_LAMBDA_SSIM,
        densify: true,
    };
    let opts = RenderOptions::default();
    let mut times = Vec::new();
    let mut moved = (0u64, 0u64);
    for r in 0..=runs.max(1) {
        let before = b.traffic().unwrap_or_default();
        let t = std::time::Instant::now();
        let on_device = resident && b.begin_step(&model, &adam, &stats)?;
        if resident && !on_device {
            anyhow::bail!("{} has no resident step", b.name());
        }
        if !on_device {
            grads.fill_zero();
        }
        for _ in 0..batch {
            b.view_step(
                &model, &mut grads, &mut stats, cam, 0.5, &opts, &target, batch,
            )?;
        }
        if on_device {
            b.finish_step(&model, &mut adam)?;
        } else {
            adam.step(&mut model, &grads)?;
        }
        let ms = t.elapsed().as_secs_f64() * 1e3;
        let after = b.traffic().unwrap_or_default();
        if r > 0 {
            times.push(ms);
            moved.0 += after.uploaded - before.uploaded;
            moved.1 += after.read_back - before.read_back;
        }
    }
    if resident {
        b.pull(&mut model, &mut adam, &mut stats)?;
        b.release();
    }
    let n = times.len().max(1) as f64;
    times.sort_by(f64::total_cmp);
    Ok(StepResult {
        backend: b.name(),
        step: if resident { "resident" } else { "host" },
        gaussians: model.len(),
        width: cam.intrinsics.width,
        height: cam.intrinsics.height,
        batch,
        runs: times.len(),
        step_ms: times[times.len() / 2],
        uploaded_mb_per_step: moved.0 as f64 / n / 1e6,
        read_back_mb_per_step: moved.1 as f64 / n / 1e6,
    })
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let appearance = match args.appearance {
        AppearanceArg::Lite => Appearance::Lite,
        AppearanceArg::Full => Appearance::Full,
    };
    let case = |n, s| BenchCase {
        gaussians: n,
        width: s,
        height: s,
    };
    if args.size == 0 || args.gaussians == Some(0) {
        anyhow::bail!("--size and --gaussians must be positive");
    }
    let cases: Vec<BenchCase> = if let Some(n) = args.gaussians {
        vec![case(n, args.size)]
    } else if args.quick {
        vec![case(10_000, 256), case(100_000, 512)]
    } else {
        let mut v = Vec::new();
        for n in [10_000, 100_000, 1_000_000] {
            for s in [256, 512] {
                v.push(case(n, s));
            }
        }
        v
    };
    let mut backends = Vec::new();
    for choice in &args.backend {
        backends.push(SplatBackend::open(*choice)?);
    }
    let mut results: Vec<BenchResult> = Vec::new();
    for c in cases {
        let runs = args
            .runs
            .unwrap_or(if c.gaussians >= 1_000_000 { 3 } else { 5 });
        tracing::info!(
            "bench {} Gaussians at {}x{}",
            c.gaussians,
            c.width,
            c.height
        );
        for b in backends.iter_mut() {
            let name = b.name();
            results.push(run_case(b, &name, c, appearance, runs)?);
        }
    }
    if let Some(path) = &args.checkpoint {
        let ck = crate::train::checkpoint::load(path)
            .with_context(|| format!("--checkpoint {}", path.display()))?;
        let model = ck.model;
        let eye = match &args.eye {
            Some(v) if v.len() == 3 && v.iter().all(|x| x.is_finite()) => {
                glam::DVec3::new(v[0], v[1], v[2])
            }
            Some(v) => anyhow::bail!("--eye needs three finite numbers, got {v:?}"),
            None => {
                let n = model.len().max(1) as f64;
                let mut c = glam::DVec3::ZERO;
                for p in model.means.chunks_exact(3) {
                    c += glam::DVec3::new(p[0] as f64, p[1] as f64, p[2] as f64);
                }
                c / n
            }
        };
        let cam = PinholeCamera {
            intrinsics: Pinhole::from_fov(512, 512, 90.0),
            pose: Pose::new(glam::DQuat::IDENTITY, eye),
        };
        let scene = format!("checkpoint {}", path.display());
        for b in backends.iter_mut() {
            let name = b.name();
            tracing::info!("bench {scene} ({} Gaussians) on {name}", model.len());
            results.push(run_scene(
                b,
                &name,
                &scene,
                &model,
                &cam,
                args.runs.unwrap_or(5),
            )?);
        }
    }
    let mut steps: Vec<StepResult> = Vec::new();
    if let Some(batch) = args.train_batch {
        if batch == 0 {
            anyhow::bail!("--train-batch must be positive");
        }
        let (n, size) = (args.gaussians.unwrap_or(100_000), args.size);
        let model = crate::splat::bench::bench_scene(n, appearance, 42);
        let cam = crate::splat::bench::bench_camera(size, size);
        let runs = args.runs.unwrap_or(5);
        for b in backends.iter_mut() {
            tracing::info!(
                "bench training steps: {n} Gaussians at {size}² on {}",
                b.name()
            );
            steps.push(time_steps(b, &model, &cam, batch, runs, false)?);
            if b.traffic().is_some() {
                steps.push(time_steps(b, &model, &cam, batch, runs, true)?);
            }
        }
    }
    if args.json {
        println!(
            "{}",
            serde_json::json!({ "cases": results, "train_steps": steps })
        );
    } else {
        println!(
            "{:<24} {:>9} {:>9} {:>8} {:>10} {:>11} {:>8} {:>8} {:>8} {:>8} {:>8} {:>9} {:>11} {:>8}",
            "backend",
            "gaussians",
            "size",
            "threads",
            "fwd ms",
            "bwd ms",
            "proj",
            "sort",
            "blend",
            "b.rast",
            "b.proj",
            "isects",
            "Mevals/s",
            "cpu ms"
        );
        for r in &results {
            let name: String = r.backend.chars().take(24).collect();
            println!(
                "{:<24} {:>9} {:>9} {:>8} {:>10.2} {:>11.2} {:>8.2} {:>8.2} {:>8.2} {:>8.2} {:>8.2} {:>9} {:>11.1} {:>8.0}",
                name,
                r.gaussians,
                format!("{}x{}", r.width, r.height),
                r.threads,
                r.forward_ms,
                r.backward_ms,
                r.projection_ms,
                r.sort_ms,
                r.blend_ms,
                r.bwd_raster_ms,
                r.bwd_project_ms,
                r.intersections,
                r.gaussian_pixel_evals_per_s / 1e6,
                r.cpu_ms_per_iteration.unwrap_or(f64::NAN)
            );
        }
        if !steps.is_empty() {
            println!(
                "\n{:<24} {:>9} {:>9} {:>9} {:>6} {:>10} {:>12} {:>12}",
                "training step",
                "mode",
                "gaussians",
                "size",
                "batch",
                "step ms",
                "kB up/step",
                "kB down/step"
            );
            for r in &steps {
                let name: String = r.backend.chars().take(24).collect();
                println!(
                    "{:<24} {:>9} {:>9} {:>9} {:>6} {:>10.2} {:>12.3} {:>12.3}",
                    name,
                    r.step,
                    r.gaussians,
                    format!("{}x{}", r.width, r.height),
                    r.batch,
                    r.step_ms,
                    r.uploaded_mb_per_step * 1e3,
                    r.read_back_mb_per_step * 1e3
                );
            }
        }
    }
    Ok(())
}
