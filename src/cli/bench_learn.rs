//! Owns `stitch4d bench-learn`: the larger "it learns" benchmark — one camera location of
//! a scene bag fitted from its 120 views per frame, with a table (or JSON) of PSNR vs
//! iterations and wall time and the final seen / held-out metrics (`eval::fit`).
//!
//! Measured before the fit moved onto the method's training-data pipeline (2026-12-24;
//! the one-location test of `tests/learns.rs` moved 31.19 → 30.72 dB with it, the figures
//! below were not re-run) (dev profile, 2 shared cores under load ≈ 8, Lite, ground-sphere depth,
//! `stitch4d bench-learn bags/intersection_s1.mcap --iterations 1000 --size 64
//! --depth ground-sphere`):
//! 1200 views, 46 080 → 59 993 Gaussians, 409 s of training; seen-view PSNR
//! 14.1 → 29.2 (100 steps, 18 s) → 32.9 (500, 186 s) → 33.7 dB (1000; SSIM 0.940);
//! held-out training-style views 38.1 dB; training subset 39.4 dB. The seen views are
//! rendered from the scene at 128 px and box-downsampled, the training ERP has 64 px per
//! 90°, which bounds the seen PSNR below the held-out one. At `--size 96` (103 680
//! initial Gaussians, above the 60 000 cap, so no growth): 756 s, seen 13.9 → 28.1 (100
//! steps) → 30.0 (500) → 30.35 dB (1000), held-out 38.3 dB — the 256 × 128 panoramas
//! hold only ~64 px per 90°, so larger views do not add detail.

use crate::eval::fit::{fit, scale_schedule, DepthChoice, FitConfig};
use crate::splat::Appearance;
use anyhow::Context;
use std::path::PathBuf;

#[derive(clap::Args, Debug)]
pub struct Args {
    /// Scene bag (e.g. bags/intersection_s1.mcap).
    pub bag: PathBuf,
    /// Print the report as JSON instead of a table.
    #[arg(long)]
    pub json: bool,
    /// Optimiser steps.
    #[arg(long, default_value_t = 1500)]
    pub iterations: u64,
    /// Views per frame out of the 120-view set (evenly spaced indices).
    #[arg(long, default_value_t = 120)]
    pub views: usize,
    /// Side of the square training views (px).
    #[arg(long, default_value_t = 64)]
    pub size: usize,
    /// Camera location to fit.
    #[arg(long, default_value_t = 0)]
    pub location: usize,
    /// Curve sampling interval (steps); default iterations / 10.
    #[arg(long)]
    pub eval_every: Option<u64>,
    /// Initialisation depth: ground-sphere or stereo (training path) or upper-bound (ground truth,
    /// for comparison only; the report names it).
    #[arg(long, default_value = "stereo", value_parser = parse_depth)]
    pub depth: DepthChoice,
    /// Appearance model.
    #[arg(long, default_value = "lite", value_parser = parse_appearance)]
    pub appearance: Appearance,
    /// Upper bound on the number of Gaussians.
    #[arg(long, default_value_t = 60_000)]
    pub max_gaussians: usize,
}

/// The fitting benchmark's depth choices (`DepthChoice` is the protocol's one choice;
/// `mono` is not one of them).
pub(crate) fn parse_depth(s: &str) -> Result<DepthChoice, String> {
    match s {
        "ground-sphere" => Ok(DepthChoice::GroundSphere),
        "stereo" => Ok(DepthChoice::Stereo),
        "upper-bound" | "gt-upper-bound" => Ok(DepthChoice::UpperBound),
        _ => Err(format!(
            "unknown depth {s:?} (ground-sphere | stereo | upper-bound)"
        )),
    }
}

pub(crate) fn parse_appearance(s: &str) -> Result<Appearance, String> {
    match s {
        "lite" => Ok(Appearance::Lite),
        "full" => Ok(Appearance::Full),
        _ => Err(format!("unknown appearance {s:?} (lite | full)")),
    }
}

pub fn run(args: Args) -> anyhow::Result<()> {
    let mut cfg = FitConfig {
        locations: vec![args.location],
        view_size: args.size,
        views: args.views,
        depth: args.depth,
        appearance: args.appearance,
        eval_every: args.eval_every.unwrap_or((args.iterations / 10).max(1)),
        ..Default::default()
    };
    scale_schedule(&mut cfg, args.iterations);
    cfg.engine.densify.max_gaussians = args.max_gaussians;
    let rep = fit(&args.bag, &cfg, !args.json)
        .with_context(|| format!("fitting {}", args.bag.display()))?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&rep)?);
    } else {
        print!("{}", rep.to_table());
    }
    Ok(())
}
