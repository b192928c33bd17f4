//! `stitch4d bench-bridge`: times MVBM's stages (stereo, one bridge synthesis, its 120
//! views, dynamic masks) on a generated intersection scene; the bridge budget (≤ 1 s at
//! 256×128 on 2 cores) is checked here, not by a timed unit test.

use crate::bridge_bench::run_bridge_bench;
use crate::scene::SceneParams;

/// Benchmark the bridge-view pipeline on frame 0 of a generated scene.
///
/// Prints a table (median and fastest of --runs per stage) or one JSON object with
/// --json. Scene construction and input renders are outside the timed regions. The machine
/// is shared: compare medians from one run, not across runs.
///
/// Examples:
///   stitch4d bench-bridge                      # 256×128, the bundled bags' size
///   stitch4d bench-bridge --erp-width 1024     # U-S4D's 1024×512
#[derive(clap::Args, Debug)]
#[command(verbatim_doc_comment)]
pub struct Args {
    /// Panorama width (height = width / 2).
    #[arg(long, default_value_t = 256)]
    pub erp_width: usize,
    /// Timed runs per stage.
    #[arg(long, default_value_t = 3)]
    pub runs: usize,
    /// Print JSON instead of a table.
    #[arg(long)]
    pub json: bool,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    if args.erp_width < 16 || args.runs == 0 {
        anyhow::bail!("--erp-width ≥ 16 and --runs ≥ 1 are required");
    }
    let params = SceneParams {
        erp_width: args.erp_width,
        erp_height: args.erp_width / 2,
        supersample: 1,
        ..SceneParams::default()
    };
    params.validate()?;
    let b = run_bridge_bench(&params, args.runs).map_err(|e| anyhow::anyhow!(e))?;
    if args.json {
        println!("{}", serde_json::to_string(&b)?);
        return Ok(());
    }
    println!(
        "{} {}x{}, {} threads, {} runs",
        b.area, b.width, b.height, b.threads, b.runs
    );
    let col = b
        .stages
        .iter()
        .map(|s| s.stage.len())
        .max()
        .unwrap_or(5)
        .max(5);
    println!("{:<col$} {:>10} {:>10}", "stage", "median s", "min s");
    for s in &b.stages {
        println!("{:<col$} {:>10.3} {:>10.3}", s.stage, s.median_s, s.min_s);
    }
    if let (Some(budget), Some(s)) = (b.bridge_budget_s, b.stages.get(1)) {
        println!(
            "bridge budget {budget:.1} s: {}",
            if s.median_s <= budget {
                "met"
            } else {
                "MISSED"
            }
        );
    }
    Ok(())
}
