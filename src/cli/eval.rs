//! `stitch4d eval`: train every compared method on scene bags and score them with the
//! U-S4D protocol (settings full/temporal, conditions trajectory/seen, PSNR/SSIM/LPIPS);
//! writes markdown tables, JSON and PNG contact sheets.

use crate::depth::{DepthProvider, MonoParams, OnnxMonoDepth};
use crate::eval::online::{evaluate_online, OnlineConfig, OnlineSuite, DEFAULT_CHECKPOINTS_S};
use crate::eval::protocol::{
    evaluate_scene_with_depth, load_lpips, DepthChoice, ProtocolConfig, Setting, SuiteReport,
};
use crate::eval::report::write_reports;
use crate::method::{AppearanceArg, MethodConfig, MethodKind, Profile, SeamConfig};
use anyhow::Context;
use clap::ValueEnum;
use std::path::{Path, PathBuf};

#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum Suite {
    /// Every `*.mcap` in `--bags-dir` (default `bags/`: the s1 scene of each area, the
    /// scenes the method was tuned on) and the s2 scene of each area (seed 2, never tuned
    /// on), generated into OUT/scenes/ by `stitch4d synth` first; reported per group and
    /// together.
    Mini,
    /// Only the `*.mcap` in `--bags-dir` (the tuned s1 scenes by default).
    MiniS1,
    /// Only the generated s2 scenes (into OUT/scenes/).
    MiniS2,
}

/// Writes the mini suite's s2 scenes into `dir` (deterministic: the same bytes every
/// time, about 5 s each on 2 cores) and returns their paths.
fn generate_s2(dir: &Path) -> anyhow::Result<Vec<PathBuf>> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let mut out = Vec::new();
    for (name, opts) in crate::generate::mini_scenes(2) {
        let path = dir.join(&name);
        let r = crate::generate::write_scene_bag(&opts, &path, &|_| {})
            .with_context(|| format!("generating {}", path.display()))?;
        tracing::info!(
            "generated {} ({} eval views) in {:.1} s",
            path.display(),
            r.eval_views,
            r.seconds
        );
        out.push(path);
    }
    Ok(out)
}

/// Reconstruct scene bags with each method and evaluate them.
///
/// Examples:
///   stitch4d eval bags/intersection_s1.mcap --profile ci --json
///   stitch4d eval --suite mini --out out/eval       (s1 bundled + s2 generated)
///   stitch4d eval --suite mini-s1 --out out/eval    (the bundled s1 scenes only)
///   stitch4d eval --suite mini --method stitch4d --method per-location --pose-noise 0.05
///
/// Methods: `stitch4d` (bridges + joint + β/L_inter), `per-location` (each location alone,
/// the sets rendered together as one union in the world frame, as in the paper; the report
/// adds `per-location-nearest`, the same sets rendering only the nearest one, as a
/// reference), `no-bridge`, `no-inter`.
///
/// Profiles: `ci` (tiny: 24 px views, 12 steps, 3k initial Gaussians), `mini` (default:
/// 20 centre views of 64 px per panorama, 9 bridges per segment, 600 steps of batch 2,
/// 15k initial / 30k max Gaussians, full setting scored on every 2nd frame; the 3 s1
/// scenes take 18 min on 2 cores, 36 min with their s2 twins), `paper` (120 views of
/// 512 px, 60 000 steps, batch 4, all frames scored). A JSON `--config` file (a serialized `MethodConfig`,
/// missing fields take the mini defaults) replaces the preset; flags override both.
///
/// Online (`--online`): each bag's frames are replayed into the engine at `--rate` fps
/// (default the bag's own) on a replay clock that advances with the engine's own work;
/// at each `--checkpoints` second the trajectory and seen views of the newest frame
/// ("now") and of all frames in the pool ("window") are scored. Writes online.json and
/// anytime.png to --out; --json prints {"anytime": [...], "scenes": [...]}. The training
/// set (depth, masks, bridges) is built before the replay, off the clock.
///   stitch4d eval bags/intersection_s1.mcap --online --checkpoints 15,30,60,120
///   stitch4d eval bags/intersection_s1.mcap --online --profile ci --checkpoints 1,2,4 --json
#[derive(clap::Args, Debug)]
#[command(verbatim_doc_comment)]
pub struct Args {
    /// Scene bags to evaluate.
    pub bags: Vec<PathBuf>,
    /// Evaluate a suite instead of listed bags.
    #[arg(long, value_enum)]
    pub suite: Option<Suite>,
    /// Directory of the suite's bags.
    #[arg(long, default_value = "bags")]
    pub bags_dir: PathBuf,
    /// Output directory (report.md, <scene>.md, report.json, sheets/).
    #[arg(long, default_value = "out/eval")]
    pub out: PathBuf,
    /// Also print the JSON report to stdout.
    #[arg(long)]
    pub json: bool,
    /// Size preset.
    #[arg(long, value_enum, default_value = "mini")]
    pub profile: Profile,
    /// A `MethodConfig` JSON file replacing the preset.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Methods (repeatable; default all four).
    #[arg(long = "method", value_enum)]
    pub methods: Vec<MethodKind>,
    /// Settings (repeatable; default full and temporal).
    #[arg(long = "setting", value_enum)]
    pub settings: Vec<Setting>,
    /// Depth that feeds training: estimated (stereo), a monocular ONNX model aligned by
    /// stereo (mono, needs --mono-model) or the simulator's (upper bound).
    #[arg(long, value_enum, default_value = "stereo")]
    pub depth: DepthChoice,
    /// ONNX model for `--depth mono`: input `[1,3,H,W]` f32 RGB (ImageNet-normalised), output
    /// relative inverse depth `[1,H,W]` or `[1,1,H,W]`, e.g. Depth Anything V2 Small. Needs
    /// a build with the ONNX runtime (`cargo build --features onnx`).
    #[arg(long)]
    pub mono_model: Option<PathBuf>,
    /// Cube-face size for a mono model without fixed input size (rounded to a multiple
    /// of 14; smaller is faster on CPU).
    #[arg(long, default_value_t = 518)]
    pub mono_input_size: usize,
    /// LPIPS-Alex safetensors weights (else env STITCH4D_LPIPS_WEIGHTS; else the copy
    /// shipped in the repository, weights/lpips_alex_v0.1.safetensors).
    #[arg(long)]
    pub lpips_weights: Option<PathBuf>,
    /// Report LPIPS as null instead of loading weights (for views smaller than the 31 px
    /// each side LPIPS-Alex needs, or to save its time).
    #[arg(long, conflicts_with = "lpips_weights")]
    pub no_lpips: bool,
    #[arg(long, value_enum)]
    pub appearance: Option<AppearanceArg>,
    /// Camera-position noise as a fraction of the inter-location distance (training only).
    #[arg(long)]
    pub pose_noise: Option<f64>,
    /// Optimiser steps per scene (every method; the profile's schedules — densification,
    /// pruning, means' learning-rate decay — are scaled to keep their shape).
    #[arg(long)]
    pub iterations: Option<u64>,
    #[arg(long)]
    pub view_size: Option<usize>,
    #[arg(long)]
    pub seed: Option<u64>,
    /// Full setting: score every n-th frame (default from the profile: ci 3, mini 2,
    /// paper 1 = all).
    #[arg(long)]
    pub full_eval_stride: Option<usize>,
    /// Views per contact sheet (0: none).
    #[arg(long, default_value_t = 6)]
    pub sheet_views: usize,
    /// Rasterizer for training every method and for the evaluation renders: cpu (the
    /// reference), gpu (wgpu on the best adapter, lavapipe included) or auto (a hardware
    /// GPU if present, else cpu). The adapter is logged (not in report.json, which holds
    /// results only). `--online` runs on cpu only.
    #[arg(long, value_enum, default_value = "cpu")]
    pub backend: crate::gpu::BackendChoice,
    /// Override the seam-aware weights (β, L_inter) of the preset.
    #[arg(long)]
    pub seam_override: bool,
    #[command(flatten)]
    pub seam: SeamConfig,
    /// The bags are recordings of real cameras (standard types, no /scene/info) described
    /// by this launch config: each is imported first (`stitch4d bag import`) into
    /// OUT/imported/NAME.mcap, with its import report beside it. Without /eval/views only
    /// the temporal split is scored, on seen views resampled from the held-out panoramas.
    #[arg(long)]
    pub rig: Option<PathBuf>,
    /// Online evaluation: replay frames at `--rate` and score at `--checkpoints`.
    #[arg(long)]
    pub online: bool,
    /// Online: replay rate in frames per second (default: the bag's fps).
    #[arg(long, requires = "online")]
    pub rate: Option<f64>,
    /// Online: clock checkpoints in seconds after the first frame (comma-separated;
    /// default 15,30,60,120,300).
    #[arg(long, value_delimiter = ',', requires = "online")]
    pub checkpoints: Vec<f64>,
    /// Online: sliding window in seconds (default: keep every frame).
    #[arg(long, requires = "online")]
    pub window: Option<f64>,
}

pub fn run(a: Args) -> anyhow::Result<()> {
    let mut cfg = match &a.config {
        Some(p) => {
            let text =
                std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?;
            serde_json::from_str::<MethodConfig>(&text)
                .with_context(|| format!("parsing method config {}", p.display()))?
        }
        None => MethodConfig::profile(a.profile),
    };
    if let Some(x) = a.appearance {
        cfg.appearance = x;
    }
    if let Some(x) = a.pose_noise {
        cfg.pose_noise = x;
    }
    if let Some(x) = a.iterations {
        // keep the schedule shape: densification window, prune window and the means'
        // learning-rate decay scale with the step count
        cfg = cfg.with_steps(x);
    }
    if let Some(x) = a.view_size {
        cfg.view_size = x;
    }
    if let Some(x) = a.seed {
        cfg.seed = x;
    }
    if a.seam_override {
        cfg.seam = a.seam.clone();
    }
    cfg.validate()?;
    let mut bags = a.bags.clone();
    if matches!(a.suite, Some(Suite::Mini | Suite::MiniS1)) {
        let mut found: Vec<PathBuf> = std::fs::read_dir(&a.bags_dir)
            .with_context(|| format!("listing {}", a.bags_dir.display()))?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.extension().is_some_and(|x| x == "mcap"))
            .collect();
        found.sort();
        bags.extend(found);
    }
    if matches!(a.suite, Some(Suite::Mini | Suite::MiniS2)) {
        bags.extend(generate_s2(&a.out.join("scenes"))?);
    }
    if bags.is_empty() {
        anyhow::bail!("no bags: give BAG... or --suite mini (with --bags-dir)");
    }
    if let Some(rig) = &a.rig {
        bags = import_recordings(&bags, rig, &a.out.join("imported"))?;
    }
    let mono = match (a.depth, &a.mono_model) {
        (DepthChoice::Mono, Some(p)) => Some(
            OnnxMonoDepth::load(
                p,
                MonoParams {
                    input_size: a.mono_input_size,
                    ..Default::default()
                },
            )
            .with_context(|| format!("loading mono-depth model {}", p.display()))?,
        ),
        (DepthChoice::Mono, None) => anyhow::bail!("--depth mono needs --mono-model PATH"),
        (_, Some(_)) => {
            tracing::warn!("--mono-model is ignored without --depth mono");
            None
        }
        _ => None,
    };
    let (lpips, lpips_path) = if a.no_lpips {
        tracing::info!("--no-lpips: LPIPS is reported as null");
        (None, None)
    } else {
        load_lpips(a.lpips_weights.as_deref())
    };
    let methods = if a.methods.is_empty() {
        MethodKind::ALL.to_vec()
    } else {
        a.methods.clone()
    };
    if a.online {
        if a.backend != crate::gpu::BackendChoice::Cpu {
            anyhow::bail!("--online runs on the CPU backend only (drop --backend)");
        }
        return run_online(&a, &bags, cfg, methods, lpips.as_ref());
    }
    let backends = crate::gpu::BackendFactory::open(a.backend)?;
    tracing::info!("training and rendering on the {} backend", backends.name());
    let pcfg = ProtocolConfig {
        methods,
        settings: if a.settings.is_empty() {
            Setting::ALL.to_vec()
        } else {
            a.settings.clone()
        },
        method: cfg,
        depth: a.depth,
        lpips_weights: lpips_path.clone(),
        full_eval_stride: a
            .full_eval_stride
            .unwrap_or_else(|| MethodConfig::full_eval_stride(a.profile))
            .max(1),
        sheet_views: a.sheet_views,
        depth_eval_max_range: 150.0,
        profile: format!("{:?}", a.profile).to_lowercase(),
        backends,
    };
    if a.depth == DepthChoice::UpperBound {
        tracing::warn!("--depth upper-bound: training uses simulator depth (upper bound only)");
    }
    let mut scenes = Vec::new();
    for b in &bags {
        tracing::info!("evaluating {}", b.display());
        scenes.push(
            evaluate_scene_with_depth(
                b,
                &pcfg,
                lpips.as_ref(),
                &a.out,
                mono.as_ref().map(|m| m as &dyn DepthProvider),
            )
            .with_context(|| format!("evaluating {}", b.display()))?,
        );
    }
    let suite = SuiteReport::new(scenes);
    let json = write_reports(&a.out, &suite, lpips_path.as_deref())?;
    tracing::info!("reports in {}", a.out.display());
    if a.json {
        println!("{}", serde_json::to_string_pretty(&json)?);
    }
    Ok(())
}

/// `--rig`: imports each recording into `dir/NAME.mcap` (report in `dir/NAME.import.json`)
/// and returns the scene bags.
pub fn import_recordings(bags: &[PathBuf], rig: &Path, dir: &Path) -> anyhow::Result<Vec<PathBuf>> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let mut out = Vec::with_capacity(bags.len());
    for b in bags {
        let stem = b
            .file_stem()
            .map_or("recording".into(), |s| s.to_string_lossy().into_owned());
        let scene = dir.join(format!("{stem}.mcap"));
        let rep = super::bag::import_with_rig(b, rig, &scene)?;
        print!("{}", rep.to_table());
        std::fs::write(
            dir.join(format!("{stem}.import.json")),
            serde_json::to_string_pretty(&rep)?,
        )?;
        out.push(scene);
    }
    Ok(out)
}

/// `--online`: the anytime curves of every bag (see `eval::online`).
fn run_online(
    a: &Args,
    bags: &[PathBuf],
    method: MethodConfig,
    methods: Vec<MethodKind>,
    lpips: Option<&crate::eval::lpips::Lpips>,
) -> anyhow::Result<()> {
    if a.depth != DepthChoice::Stereo {
        anyhow::bail!("--online supports --depth stereo only");
    }
    if !a.settings.is_empty() && a.settings != [Setting::Full] {
        anyhow::bail!("--online evaluates the full setting only (every frame arrives)");
    }
    let ocfg = OnlineConfig {
        methods,
        method,
        rate_fps: a.rate,
        checkpoints_s: if a.checkpoints.is_empty() {
            DEFAULT_CHECKPOINTS_S.to_vec()
        } else {
            a.checkpoints.clone()
        },
        window_s: a.window,
        profile: format!("{:?}", a.profile).to_lowercase(),
    };
    let mut reports = Vec::new();
    for b in bags {
        tracing::info!("online replay of {}", b.display());
        let r = evaluate_online(b, &ocfg, lpips)
            .with_context(|| format!("online evaluation of {}", b.display()))?;
        print!("{}", r.to_table());
        reports.push(r);
    }
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    let plot_path = a.out.join("anytime.png");
    if let [one] = reports.as_slice() {
        one.plot().render().save_png(&plot_path)?;
    } else {
        for r in &reports {
            let stem = Path::new(&r.bag)
                .file_stem()
                .map_or("scene".into(), |s| s.to_string_lossy().into_owned());
            r.plot()
                .render()
                .save_png(&a.out.join(format!("anytime_{stem}.png")))?;
        }
    }
    let suite = OnlineSuite::new(reports);
    let text = serde_json::to_string_pretty(&suite)?;
    std::fs::write(a.out.join("online.json"), &text)?;
    tracing::info!("online.json and anytime plots in {}", a.out.display());
    if a.json {
        println!("{text}");
    }
    Ok(())
}
