//! `stitch4d bench-scene`: times the scene generator's panorama renders (issue #2 budget:
//! a 1024×512 panorama with 4× supersampling in ≤ 1 s on a 2-core machine).

use crate::scene::bench::run_render_bench;
use crate::scene::{Area, SceneParams};

/// Benchmark procedural panorama rendering for every area preset.
///
/// Prints a table (median and fastest of --runs renders, colour samples per second), or
/// one JSON object `{"cases":[...]}` with --json. Scene construction is outside the timed
/// region. The machine is shared: compare medians from one run, not across runs.
#[derive(clap::Args, Debug)]
#[command(verbatim_doc_comment)]
pub struct Args {
    /// Panorama width (height = width / 2).
    #[arg(long, default_value_t = 1024)]
    pub erp_width: usize,
    /// Colour samples per pixel.
    #[arg(long, default_value_t = 4)]
    pub supersample: usize,
    /// Timed renders per area.
    #[arg(long, default_value_t = 5)]
    pub runs: usize,
    /// Print JSON instead of a table.
    #[arg(long)]
    pub json: bool,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    if args.erp_width < 2 || args.supersample == 0 || args.runs == 0 {
        anyhow::bail!("--erp-width ≥ 2, --supersample ≥ 1 and --runs ≥ 1 are required");
    }
    let mut cases = Vec::new();
    for area in Area::ALL {
        let params = SceneParams {
            area,
            erp_width: args.erp_width,
            erp_height: args.erp_width / 2,
            supersample: args.supersample,
            ..SceneParams::default()
        };
        params.validate()?;
        cases.push(run_render_bench(&params, args.runs));
    }
    if args.json {
        println!("{}", serde_json::json!({ "cases": cases }));
    } else {
        println!(
            "{:<13} {:>10} {:>4} {:>8} {:>10} {:>10} {:>14}",
            "area", "size", "spp", "threads", "median s", "min s", "samples/s"
        );
        for c in &cases {
            println!(
                "{:<13} {:>10} {:>4} {:>8} {:>10.3} {:>10.3} {:>14.3e}",
                c.area,
                format!("{}x{}", c.width, c.height),
                c.supersample,
                c.threads,
                c.median_s,
                c.min_s,
                c.samples_per_s
            );
        }
    }
    Ok(())
}
