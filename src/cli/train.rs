//! Owns `stitch4d train`: trains the SpacetimeGS backbone (the reconstruction engine,
//! joint layout, real views only) on the real views of one camera location (or of all
//! locations in one set — plain joint fitting, not the Stitch4D method) with a progress bar, atomic resumable checkpoints, PLY export (SpacetimeGS
//! layout and a plain 3DGS PLY baked at one time) and a PNG contact sheet of renders vs
//! training images.
//!
//! Output directory layout:
//! - `checkpoint.safetensors` — model + Adam + config; `--resume` continues from it.
//! - `model_spacetime.ply` — all 4D parameters (`train::ply`, SpacetimeGS layout).
//! - `model_baked_t<T>.ply` — positions/scales/opacities evaluated at time T (`--bake-t`).
//! - `contact_sheet.png` — top row training images, bottom row renders.
//! - `report.json` — settings, depth source, wall time, train / seen / held-out metrics.

use crate::eval::fit::{
    engine_config, evaluate, feed_views, load_views, lpips_from_env, scale_schedule, seen_targets,
    DepthChoice, FitConfig,
};
use crate::gpu::BackendFactory;
use crate::img::{contact_sheet, ImageF32};
use crate::recon::{Engine, StepEvent, TrainedModel};
use crate::splat::{Appearance, Backend};
use crate::train::ply::{self, PlyOptions};
use anyhow::{bail, Context};
use std::path::PathBuf;
use std::time::Instant;

#[derive(clap::Args, Debug)]
pub struct Args {
    /// Scene bag to train on (only its camera topics are read for training).
    pub bag: PathBuf,
    /// Output directory (created).
    #[arg(long)]
    pub out: PathBuf,
    /// Camera location to train.
    #[arg(long, conflicts_with = "all_locations")]
    pub location: Option<usize>,
    /// Put the real views of every location into one Gaussian set.
    #[arg(long)]
    pub all_locations: bool,
    /// Optimiser steps (schedules are scaled to it); default from the config, else 3000.
    #[arg(long)]
    pub iterations: Option<u64>,
    /// Appearance model (overrides the config file).
    #[arg(long, value_parser = super::bench_learn::parse_appearance)]
    pub appearance: Option<Appearance>,
    /// JSON file with an `eval::fit::FitConfig` (its `engine` member is the
    /// `recon::EngineConfig`; missing fields take the defaults); flags override it.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Continue from `OUT/checkpoint.safetensors`.
    #[arg(long)]
    pub resume: bool,
    /// Rasterizer for training and the evaluation renders: cpu (the reference), gpu (wgpu
    /// on the best adapter, lavapipe included; Lite appearance only so far) or auto (a
    /// hardware GPU if present, else cpu). The chosen adapter is logged and recorded in
    /// report.json.
    #[arg(long, value_enum, default_value = "cpu")]
    pub backend: crate::gpu::BackendChoice,
    /// Side of the square training views (px; overrides the config).
    #[arg(long)]
    pub size: Option<usize>,
    /// Views per frame out of 120 (overrides the config).
    #[arg(long)]
    pub views: Option<usize>,
    /// Initialisation depth: ground-sphere or stereo (training path) or upper-bound (ground truth,
    /// for comparison only; recorded in report.json).
    #[arg(long, value_parser = super::bench_learn::parse_depth)]
    pub depth: Option<DepthChoice>,
    /// BAG is a recording of real cameras (standard types, no /scene/info) described by
    /// this launch config: it is imported first (`stitch4d bag import`) into
    /// OUT/recording.mcap, with its import report in OUT/import.json.
    #[arg(long)]
    pub rig: Option<PathBuf>,
    /// Normalised time of the baked PLY.
    #[arg(long, default_value_t = 0.5)]
    pub bake_t: f32,
}

pub fn run(mut args: Args) -> anyhow::Result<()> {
    if let Some(rig) = &args.rig {
        std::fs::create_dir_all(&args.out)
            .with_context(|| format!("creating {}", args.out.display()))?;
        let scene = args.out.join("recording.mcap");
        let rep = super::bag::import_with_rig(&args.bag, rig, &scene)?;
        print!("{}", rep.to_table());
        std::fs::write(
            args.out.join("import.json"),
            serde_json::to_string_pretty(&rep)?,
        )?;
        args.bag = scene;
    }
    let mut cfg: FitConfig = match &args.config {
        Some(p) => {
            let text =
                std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?;
            serde_json::from_str(&text).with_context(|| format!("parsing {}", p.display()))?
        }
        None => FitConfig::default(),
    };
    if let Some(a) = args.appearance {
        cfg.appearance = a;
    }
    if let Some(s) = args.size {
        cfg.view_size = s;
    }
    if let Some(v) = args.views {
        cfg.views = v;
    }
    if let Some(d) = args.depth {
        cfg.depth = d;
    }
    if let Some(n) = args.iterations {
        scale_schedule(&mut cfg, n);
    }
    if !(0.0..=1.0).contains(&args.bake_t) {
        bail!("--bake-t {} must be in [0, 1]", args.bake_t);
    }
    let info = crate::training_reader::TrainingReader::open(&args.bag)
        .with_context(|| format!("opening {}", args.bag.display()))?
        .info()
        .clone();
    cfg.locations = if args.all_locations {
        (0..info.num_cameras as usize).collect()
    } else {
        vec![args.location.unwrap_or(0)]
    };
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating {}", args.out.display()))?;
    let ckpt = args.out.join("checkpoint.safetensors");

    tracing::info!(
        "loading {} views/frame at {} px of locations {:?}",
        cfg.views.min(120),
        cfg.view_size,
        cfg.locations
    );
    let mut scene = load_views(&args.bag, &cfg)?;
    let total = cfg.iterations;
    // One device for training and the contact sheet / evaluation renders.
    let backends = BackendFactory::open(args.backend)?;
    let train_backend = backends.make();
    let backend_name = train_backend.name();
    tracing::info!("training on the {backend_name} backend");
    let mut engine = if args.resume {
        if !ckpt.exists() {
            bail!("--resume: no checkpoint at {}", ckpt.display());
        }
        let e = Engine::resume(&ckpt, train_backend)
            .with_context(|| format!("resuming {}", ckpt.display()))?;
        tracing::info!("resumed at step {} of {total}", e.steps());
        e
    } else {
        Engine::new(engine_config(&cfg), train_backend)?
    };
    if engine.is_initialised() {
        scene.drop_points();
    }
    feed_views(&mut engine, &scene)?;
    if !engine.is_initialised() {
        engine.initialise()?;
        tracing::info!(
            "initial model: {} Gaussians from {} depth",
            engine.num_gaussians(),
            cfg.depth.name()
        );
    }
    let t0 = Instant::now();
    let pb = crate::util::progress_bar(total, "train");
    pb.set_position(engine.steps().min(total));
    let mut last = None;
    engine.train_to(total, |engine, event| -> anyhow::Result<()> {
        let StepEvent::After(rep) = event else {
            return Ok(());
        };
        pb.inc(1);
        if rep.step % cfg.log_every.max(1) == 0 {
            let msg = format!("loss {:.4}  {} gaussians", rep.loss, rep.gaussians);
            tracing::debug!(iteration = rep.step, "{msg}");
            pb.set_message(msg);
        }
        let ce = cfg.checkpoint_every;
        if (ce > 0 && rep.step % ce == 0) || rep.step == total {
            engine.save(&ckpt)?;
        }
        last = Some(rep.clone());
        Ok(())
    })?;
    pb.finish();
    if last.is_none() && !ckpt.exists() {
        engine.save(&ckpt)?;
    }
    let seconds = t0.elapsed().as_secs_f64();
    let steps = engine.steps();
    let engine_cfg = engine.config().clone();
    let opts = engine_cfg.render_options();
    let model = match engine.into_model()? {
        TrainedModel::Joint(g) => g,
        TrainedModel::PerLocation(_) => bail!("train: the engine must hold one joint set"),
    };
    tracing::info!(
        "trained to step {steps} in {seconds:.1} s: last loss {:.4}, {} Gaussians",
        last.map_or(f64::NAN, |r| r.loss),
        model.len()
    );

    let spacetime = args.out.join("model_spacetime.ply");
    ply::write(&spacetime, &model, &PlyOptions::default())?;
    let baked = args
        .out
        .join(format!("model_baked_t{:.2}.ply", args.bake_t));
    ply::write(&baked, &model, &PlyOptions::baked(args.bake_t))?;

    // contact sheet: 8 views spread over the training set, targets above renders
    let mut backend = backends.make();
    let n = scene.views.len().min(8);
    let picks: Vec<usize> = (0..n).map(|k| k * scene.views.len() / n).collect();
    let mut renders: Vec<ImageF32> = Vec::new();
    for &i in &picks {
        let v = &scene.views[i];
        renders.push(
            backend
                .forward(&model, &v.camera, v.time as f64, &opts)?
                .color_image(),
        );
    }
    let targets: Vec<&ImageF32> = picks.iter().map(|&i| &*scene.views[i].image).collect();
    let sheet = contact_sheet(&[targets, renders.iter().collect()], 2);
    let sheet_path = args.out.join("contact_sheet.png");
    sheet.save_png(&sheet_path)?;

    // metrics: training views (all), seen evaluation views and held-out views
    let lpips = lpips_from_env()?;
    let views = scene.views.iter().map(|v| (&v.camera, v.time, &*v.image));
    let train_m = evaluate(&mut backend, &model, &opts, views, None, true)?;
    let seen = seen_targets(&args.bag, &scene.info, &cfg.locations, cfg.view_size)?;
    let seen_m = evaluate(
        &mut backend,
        &model,
        &opts,
        seen.iter().map(|e| (&e.camera, e.time, &e.image)),
        lpips.as_ref(),
        true,
    )?;
    let held = scene
        .held_out
        .iter()
        .map(|v| (&v.camera, v.time, &*v.image));
    let held_m = evaluate(&mut backend, &model, &opts, held, lpips.as_ref(), true)?;
    let report = serde_json::json!({
        "bag": args.bag.display().to_string(),
        "locations": cfg.locations,
        "depth_source": if args.resume { "from checkpoint".to_string() } else { cfg.depth.name().to_string() },
        "appearance": model.appearance,
        "view_size": cfg.view_size,
        "train_views": scene.views.len(),
        "iterations": steps,
        "seconds_this_run": seconds,
        "backend": backend_name,
        "gaussians": model.len(),
        "train": train_m,
        "seen": seen_m,
        "held_out": held_m,
        "config": engine_cfg,
    });
    std::fs::write(
        args.out.join("report.json"),
        serde_json::to_string_pretty(&report)?,
    )?;
    println!(
        "train PSNR {:.2} dB | seen PSNR {:.2} dB SSIM {:.4} ({} views) | held-out PSNR {:.2} dB",
        train_m.psnr, seen_m.psnr, seen_m.ssim, seen_m.views, held_m.psnr
    );
    println!(
        "wrote {}, {}, {}, {}",
        ckpt.display(),
        spacetime.display(),
        baked.display(),
        sheet_path.display()
    );
    Ok(())
}
