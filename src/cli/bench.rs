//! Owns `stitch4d bench`: times the rasterizer backends (forward and backward) on seeded
//! synthetic scenes and prints a table or one JSON object.

use crate::splat::bench::{run_case, BenchCase, BenchResult};
use crate::splat::{Appearance, CpuBackend};

#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum BackendKind {
    /// The CPU reference rasterizer (rayon over tiles).
    Cpu,
}

#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum AppearanceArg {
    Lite,
    Full,
}

/// Benchmark the rasterizer: 10k/100k/1M Gaussians at 256×256 and 512×512.
#[derive(clap::Args, Debug)]
pub struct Args {
    /// Which backend to time.
    #[arg(long, value_enum, default_value = "cpu")]
    pub backend: BackendKind,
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
        let r = match args.backend {
            BackendKind::Cpu => {
                run_case(&mut CpuBackend::<f32>::new(), "cpu", c, appearance, runs)?
            }
        };
        results.push(r);
    }
    if args.json {
        println!("{}", serde_json::json!({ "cases": results }));
    } else {
        println!(
            "{:<7} {:>9} {:>9} {:>8} {:>10} {:>11} {:>8} {:>8} {:>8} {:>8} {:>8} {:>9} {:>11} {:>8}",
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
            println!(
                "{:<7} {:>9} {:>9} {:>8} {:>10.2} {:>11.2} {:>8.2} {:>8.2} {:>8.2} {:>8.2} {:>8.2} {:>9} {:>11.1} {:>8.0}",
                r.backend,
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
