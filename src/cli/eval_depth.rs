//! `stitch4d eval-depth`: scores the training path's depth provider against the bag's
//! ground-truth range (evaluation only) and writes a contact sheet a person can read
//! (panorama | estimated range | ground-truth range | relative error | confidence).
//!
//! The estimate is made exactly as training makes it (training topics only: dynamic masks
//! from all frames' video, the known camera height for the ground prior); ground truth is
//! read afterwards, only to score and to draw.
//!
//! Finding recorded here (2026-12-14): most of the error is unmatched pixels near
//! buildings filled with the ground plane below the horizon ("below horizon, filled":
//! AbsRel 1.9 / 1.0 for residential's cameras, vs 0.05–0.08 where stereo matched). A
//! contact-line wall test (a vertical surface above each column's last matched ground
//! pixel, accepted by photo-consistency) lowered AbsRel (residential cam 0 1.20 → 1.02,
//! intersection cam 1 0.57 → 0.49) but lowered stitch4d's trajectory PSNR (mini profile,
//! full setting: residential 20.91 → 20.63, intersection 19.74 → 19.15 dB), so it was
//! not kept: a wrong near wall occludes more than a wrong far ground hurts.
//!
//! Issue 11 item 1 (2026-12-18), `--frame 0 --frame 5`, overall AbsRel before → after:
//! `StereoParams::facade_bound` (the ground fill no farther than the vertical surface
//! through the nearest *matched* façade pixel above, instead of a wall at the contact
//! line) intersection_s1 0.564 → 0.279, residential_s1 0.924 → 0.692, arterial_s1
//! 0.150 → 0.145, untuned intersection_s2 0.564 → 0.351, residential_s2 2.655 → 2.369.
//! Stitch4d, full setting, mini profile, trajectory / seen PSNR: intersection_s1
//! 20.67/26.35 → 20.56/26.40, residential_s1 21.30/25.96 → 21.83/26.23, arterial_s1
//! 20.52/25.48 → 19.99/25.08 (AbsRel only 0.147 → 0.144: below-horizon filled δ<1.25
//! falls 0.84 → 0.79; probably matched tree canopies bound the ground seen past their
//! thin trunks),
//! intersection_s2 18.91/25.57 → 18.96/25.58, residential_s2 25.36/29.63 → 25.33/29.74.
//! The s1 mean falls (20.83/25.93 → 20.79/25.90), so it stays off, like the peak-ratio
//! test and the multi-frame cost (`peak_ratio`, `history_frames`; numbers in their docs).

use crate::bag::ground_truth::GroundTruthReader;
use crate::depth::{
    depth_errors, DepthCamera, DepthInputs, DepthProvider, EarlierFrame, MonoParams, OnnxMonoDepth,
    SphericalSweepStereo,
};
use crate::geometry::Erp;
use crate::img::{contact_sheet, ImageF32};
use crate::ingest::{dynamic_masks, DynamicMaskParams};
use crate::method::read_scene;
use anyhow::Context;
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::PathBuf;

/// Score a bag's stereo (or mono ONNX) depth against its ground-truth range.
///
/// Prints AbsRel and δ<1.25 per camera, split by region (below / above the horizon) and
/// by confidence (≥ the stereo's fill threshold: "matched", else "filled" by a prior);
/// writes `<bag>_depth.png` and `<bag>_depth.json` to `--out`.
///
/// Example:
///   stitch4d eval-depth bags/residential_s1.mcap --frame 0 --frame 5
#[derive(clap::Args, Debug)]
#[command(verbatim_doc_comment)]
pub struct Args {
    /// The scene bag (.mcap) with `/gt/cam*/depth`.
    pub bag: PathBuf,
    /// Frames to score (repeatable; default: the first).
    #[arg(long = "frame")]
    pub frames: Vec<usize>,
    /// Output directory.
    #[arg(long, default_value = "out/eval-depth")]
    pub out: PathBuf,
    /// Ground-truth pixels farther than this (metres) are not scored.
    #[arg(long, default_value_t = 150.0)]
    pub max_range: f32,
    /// Range (metres) drawn white in the range images (log scale from 1 m).
    #[arg(long, default_value_t = 100.0)]
    pub view_range: f32,
    /// Score a monocular ONNX depth model (aligned per cube face by the stereo and the
    /// ground prior, as `eval --depth mono` trains with) instead of the stereo itself.
    #[arg(long)]
    pub mono_model: Option<PathBuf>,
    /// Cube-face size for a mono model without a fixed input size.
    #[arg(long, default_value_t = 518)]
    pub mono_input_size: usize,
}

/// Errors of one region.
#[derive(Clone, Copy, Debug, Default, Serialize)]
struct RegionScore {
    abs_rel: f64,
    delta1: f64,
    pixels: usize,
}

fn score(pred: &ImageF32, gt: &ImageF32, region: &ImageF32, max_range: f32) -> Option<RegionScore> {
    depth_errors(pred, gt, Some(region), max_range)
        .ok()
        .map(|e| RegionScore {
            abs_rel: e.abs_rel,
            delta1: e.delta1,
            pixels: e.count,
        })
}

/// log(range) in [1 m, `max`] → [0, 1] grey.
fn range_view(r: &ImageF32, max: f32) -> ImageF32 {
    let lm = max.max(1.01).ln();
    let mut o = r.clone();
    for v in &mut o.data {
        *v = if v.is_finite() && *v > 0.0 {
            (v.max(1.0).ln() / lm).min(1.0)
        } else {
            1.0
        };
    }
    o
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let scene = read_scene(&args.bag).with_context(|| format!("reading {}", args.bag.display()))?;
    let n = scene.frames.len();
    let frames = if args.frames.is_empty() {
        vec![0]
    } else {
        args.frames.clone()
    };
    if let Some(f) = frames.iter().find(|&&f| f >= n) {
        anyhow::bail!("frame {f} not in the bag ({n} frames)");
    }
    let ncam = scene.info.num_cameras as usize;
    let first = scene
        .frames
        .first()
        .and_then(|f| f.cameras.first())
        .context("bag has no frames")?;
    let (w, h) = (first.rgb.width, first.rgb.height);
    let params = DynamicMaskParams::for_width(w);
    let mut masks = Vec::with_capacity(ncam);
    for c in 0..ncam {
        let video: Vec<ImageF32> = scene
            .frames
            .iter()
            .map(|f| f.cameras[c].rgb.clone())
            .collect();
        masks.push(dynamic_masks(&video, &params)?);
    }
    let mut gt: BTreeMap<(usize, usize), ImageF32> = BTreeMap::new();
    for g in GroundTruthReader::open(&args.bag)? {
        let g = g?;
        if frames.contains(&g.frame_index) {
            if let Some(d) = g.depth {
                gt.insert((g.frame_index, g.camera), d);
            }
        }
    }
    let stereo = SphericalSweepStereo::default();
    let history = stereo.params.history_frames;
    let thr = stereo.params.confidence_threshold;
    let provider: Box<dyn DepthProvider> = match &args.mono_model {
        None => Box::new(stereo.clone()),
        Some(p) => Box::new(
            OnnxMonoDepth::load(
                p,
                MonoParams {
                    input_size: args.mono_input_size,
                    ..Default::default()
                },
            )
            .with_context(|| format!("loading mono-depth model {}", p.display()))?,
        ),
    };
    let erp = Erp::new(w, h);
    let mut rows: Vec<Vec<ImageF32>> = Vec::new();
    let mut table: BTreeMap<String, BTreeMap<String, RegionScore>> = BTreeMap::new();
    println!(
        "{:<10} {:>4} {:<22} {:>8} {:>7} {:>8}",
        "frame/cam", "", "region", "AbsRel", "δ<1.25", "pixels"
    );
    for &f in &frames {
        let inputs = DepthInputs {
            frame_index: None,
            cameras: (0..ncam)
                .map(|c| DepthCamera {
                    pose: scene.frames[f].cameras[c].pose,
                    image: scene.frames[f].cameras[c].rgb.clone(),
                    dynamic_mask: Some(masks[c][f].clone()),
                    height_above_ground: (scene.info.camera_height_m > 0.0)
                        .then_some(scene.info.camera_height_m),
                })
                .collect(),
            // the training path's causal history: the preceding frames, newest first
            earlier: (1..=history.min(f))
                .map(|t| EarlierFrame {
                    images: (0..ncam)
                        .map(|c| scene.frames[f - t].cameras[c].rgb.clone())
                        .collect(),
                    dynamic_masks: (0..ncam).map(|c| Some(masks[c][f - t].clone())).collect(),
                })
                .collect(),
        };
        let maps = provider.estimate_with_confidence(&inputs)?;
        for (c, m) in maps.iter().enumerate() {
            let Some(g) = gt.get(&(f, c)) else {
                anyhow::bail!("bag has no /gt/cam{c}/depth for frame {f}");
            };
            let region = |pred: &dyn Fn(usize, usize, f32) -> bool| {
                let mut r = ImageF32::new(w, h, 1);
                for y in 0..h {
                    for x in 0..w {
                        let i = y * w + x;
                        r.data[i] = f32::from(u8::from(pred(x, y, m.confidence.data[i])));
                    }
                }
                r
            };
            let below = |_x: usize, y: usize| erp.pixel_dir(0, y).z < 0.0;
            let regions: [(&str, ImageF32); 5] = [
                ("all", region(&|_, _, _| true)),
                (
                    "below horizon, matched",
                    region(&|x, y, c| below(x, y) && c >= thr),
                ),
                (
                    "below horizon, filled",
                    region(&|x, y, c| below(x, y) && c < thr),
                ),
                (
                    "above horizon, matched",
                    region(&|x, y, c| !below(x, y) && c >= thr),
                ),
                (
                    "above horizon, filled",
                    region(&|x, y, c| !below(x, y) && c < thr),
                ),
            ];
            let key = format!("{f}/{c}");
            for (name, reg) in &regions {
                if let Some(s) = score(&m.range, g, reg, args.max_range) {
                    println!(
                        "{:<10} {:>4} {:<22} {:>8.3} {:>7.3} {:>8}",
                        key, "", name, s.abs_rel, s.delta1, s.pixels
                    );
                    table
                        .entry(key.clone())
                        .or_default()
                        .insert((*name).into(), s);
                }
            }
            let mut err = ImageF32::new(w, h, 1);
            for i in 0..err.data.len() {
                let (p, t) = (m.range.data[i], g.data[i]);
                err.data[i] = if t.is_finite() && t > 0.0 && t <= args.max_range {
                    ((p - t).abs() / t).min(1.0)
                } else {
                    0.0
                };
            }
            let rgb = scene.frames[f].cameras[c].rgb.clone();
            rows.push(vec![
                rgb,
                range_view(&m.range, args.view_range),
                range_view(g, args.view_range),
                err,
                m.confidence.clone(),
            ]);
        }
    }
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let stem = super::bag_stem(&args.bag);
    let refs: Vec<Vec<&ImageF32>> = rows.iter().map(|r| r.iter().collect()).collect();
    let png = args.out.join(format!("{stem}_depth.png"));
    contact_sheet(&refs, 4).save_png(&png)?;
    let json = args.out.join(format!("{stem}_depth.json"));
    std::fs::write(
        &json,
        serde_json::to_string_pretty(&serde_json::json!({
            "provider": provider.name(),
            "frames": frames,
            "max_range_m": args.max_range,
            "scores": table,
        }))?,
    )?;
    println!(
        "sheet (panorama | estimate | ground truth | rel. error ≤ 1 | confidence): {}",
        png.display()
    );
    println!("scores: {}", json.display());
    Ok(())
}
