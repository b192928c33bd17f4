//! `stitch4d inspect`: a person's first look at a scene bag — the topic table, and a PNG
//! contact sheet of the panoramas, ground-truth depth and masks, and evaluation views.

use crate::bag::ground_truth::{EvalViewReader, GroundTruthReader};
use crate::img::{contact_sheet, ImageF32};
use crate::msgs::convert::image_to_rgb;
use crate::training_reader::TrainingReader;
use anyhow::Context;
use std::path::PathBuf;

/// Show what a scene bag holds and write a contact sheet PNG.
///
/// The sheet has one row per camera for the first, middle and last frame (panorama,
/// ground-truth range scaled to 50 m, dynamic mask), then the first frame's evaluation
/// views (trajectory, then seen).
#[derive(clap::Args, Debug)]
#[command(verbatim_doc_comment)]
pub struct Args {
    /// The scene bag (.mcap).
    pub bag: PathBuf,
    /// Output directory for `<bag>_sheet.png` and `<bag>_info.json`.
    #[arg(long, default_value = "out/inspect")]
    pub out: PathBuf,
    /// Evaluation views shown per condition.
    #[arg(long, default_value_t = 12)]
    pub eval_views: usize,
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let info =
        crate::bag::info(&args.bag).with_context(|| format!("reading {}", args.bag.display()))?;
    println!("{}", info.to_table());
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let stem = super::bag_stem(&args.bag);

    let training = TrainingReader::open(&args.bag)?;
    let scene = training.info().clone();
    let frames = scene.frames.max(1) as usize;
    let pick = [0, frames / 2, frames - 1];
    let mut rows: Vec<Vec<ImageF32>> = Vec::new();
    let mut gt = GroundTruthReader::open(&args.bag)?.peekable();
    for set in training {
        let set = set?;
        if !pick.contains(&set.frame_index) {
            continue;
        }
        for cam in &set.cameras {
            let mut row = vec![cam.rgb.clone()];
            // Ground truth of the same stamp and camera, if the bag has it.
            while let Some(Ok(g)) = gt.peek() {
                if (g.stamp_ns, g.camera) < (set.stamp_ns, cam.camera) {
                    gt.next();
                    continue;
                }
                if (g.stamp_ns, g.camera) == (set.stamp_ns, cam.camera) {
                    if let Some(d) = &g.depth {
                        row.push(d.normalized_for_view(50.0));
                    }
                    if let Some(m) = &g.dynamic_mask {
                        row.push(m.clone());
                    }
                }
                break;
            }
            rows.push(row);
        }
    }
    let mut traj = Vec::new();
    let mut seen = Vec::new();
    for v in EvalViewReader::open(&args.bag)? {
        let v = v?;
        if v.frame != 0 {
            break;
        }
        let list = if v.condition == "trajectory" {
            &mut traj
        } else {
            &mut seen
        };
        if list.len() < args.eval_views {
            list.push(image_to_rgb(&v.image)?);
        }
    }
    rows.push(traj);
    rows.push(seen);
    let refs: Vec<Vec<&ImageF32>> = rows
        .iter()
        .filter(|r| !r.is_empty())
        .map(|r| r.iter().collect())
        .collect();
    let sheet = contact_sheet(&refs, 4);
    let png = args.out.join(format!("{stem}_sheet.png"));
    sheet.save_png(&png)?;
    let json = args.out.join(format!("{stem}_info.json"));
    std::fs::write(&json, serde_json::to_string_pretty(&info)?)?;
    println!(
        "scene: area {} seed {}, {} cameras {} m apart, {} frames at {} fps, ERP {}x{}",
        scene.area,
        scene.seed,
        scene.num_cameras,
        scene.spacing_m,
        scene.frames,
        scene.fps,
        scene.erp_width,
        scene.erp_height
    );
    println!("contact sheet: {}", png.display());
    println!("topic table:   {}", json.display());
    Ok(())
}
