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
    if args.json {
        println!("{}", serde_json::json!({ "cases": results }));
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
    }
    Ok(())
}
