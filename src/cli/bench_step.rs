//! Owns `stitch4d bench-step`: where one engine training step of a method profile goes.
//! It builds the training set of a scene bag the way `eval` does (full setting, stereo
//! depth, no ground truth), trains the method's engine on the CPU reference backend on
//! `--threads` threads, and sums each step's phases (`recon::StepPhases`: view sampling,
//! the rasterizer's stages from the backend's stage clock, the loss, the L_inter renders,
//! Adam, densification, pruning). With `--baseline BIN` the same measurement runs in
//! that binary too (a subprocess with `--json`), rounds alternating, and the table puts
//! the two side by side with their ratio: the machines are shared, so only ratios from
//! one run mean anything.

use crate::depth::SphericalSweepStereo;
use crate::eval::protocol::{split, Setting};
use crate::gpu::BackendFactory;
use crate::method::{
    build_training_set, initialised_engine, read_scene, MethodConfig, MethodKind, Profile,
    TrainingSet,
};
use crate::recon::StepPhases;
use anyhow::Context;
use serde::{Deserialize, Serialize};
use std::path::PathBuf;
use std::time::Instant;

/// Time one training step of a method profile, phase by phase.
///
/// Prints a table of ms per step by phase (or one JSON object with --json). The
/// training set is built once per process and is not timed; every round trains a fresh
/// engine on it for --steps steps (densification and pruning included where the
/// profile's schedule puts them).
///
/// Examples:
///   stitch4d bench-step bags/intersection_s1.mcap
///   stitch4d bench-step bags/intersection_s1.mcap --baseline /tmp/old/stitch4d --rounds 3
#[derive(clap::Args, Debug)]
#[command(verbatim_doc_comment)]
pub struct Args {
    /// Scene bag (e.g. bags/intersection_s1.mcap).
    pub bag: PathBuf,
    /// Size preset whose step is timed.
    #[arg(long, value_enum, default_value = "mini")]
    pub profile: Profile,
    /// Method whose engine is trained.
    #[arg(long, value_enum, default_value = "stitch4d")]
    pub method: MethodKind,
    /// Steps per round (default: the profile's iteration count, 600 for mini).
    #[arg(long)]
    pub steps: Option<u64>,
    /// Worker threads of the rasterizer (a pool of its own; the target is 2).
    #[arg(long, default_value_t = 2)]
    pub threads: usize,
    /// Rounds (each trains a fresh engine; the table gives the median round).
    #[arg(long, default_value_t = 1)]
    pub rounds: usize,
    /// Another stitch4d binary to time side by side (it must have `bench-step`); its
    /// rounds alternate with this one's.
    #[arg(long)]
    pub baseline: Option<PathBuf>,
    /// Print one JSON object instead of a table.
    #[arg(long)]
    pub json: bool,
}

/// One round: a fresh engine trained for `steps` steps.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Round {
    pub steps: u64,
    pub gaussians_start: usize,
    pub gaussians_end: usize,
    /// Wall time of the steps (s).
    pub train_s: f64,
    pub ms_per_step: f64,
    /// Phases in step order; they sum to `ms_per_step`.
    pub phases: Vec<Phase>,
    /// Rasterizer passes per step (views and L_inter together).
    pub forwards_per_step: f64,
    pub backwards_per_step: f64,
    /// Per forward pass of the batch views / of the L_inter renders: visible Gaussians,
    /// tile intersections, (Gaussian, pixel) alpha evaluations.
    #[serde(default)]
    pub per_view_pass: [f64; 3],
    #[serde(default)]
    pub per_inter_pass: [f64; 3],
    pub final_loss: f64,
}

/// One phase of a step.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Phase {
    pub phase: String,
    pub ms_per_step: f64,
}

/// What one binary measured.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct StepBench {
    pub bag: String,
    pub profile: String,
    pub method: String,
    pub threads: usize,
    pub view_size: usize,
    pub batch_size: usize,
    pub real_views: usize,
    pub bridge_views: usize,
    /// Building the training set (s, not part of a step).
    pub build_s: f64,
    pub rounds: Vec<Round>,
}

impl StepBench {
    /// The round with the median ms per step.
    pub fn median(&self) -> Option<&Round> {
        let mut r: Vec<&Round> = self.rounds.iter().collect();
        r.sort_by(|a, b| a.ms_per_step.total_cmp(&b.ms_per_step));
        r.get(r.len() / 2).copied()
    }
}

/// The side-by-side report (`--baseline`).
#[derive(Serialize)]
struct Compared<'a> {
    this: &'a StepBench,
    baseline: &'a StepBench,
    /// baseline ms per step / this ms per step (median rounds): > 1 is faster.
    speedup: f64,
}

/// Trains a fresh engine of `kind` on `set` for `steps` steps and sums its phases.
fn time_round(
    set: &TrainingSet,
    kind: MethodKind,
    cfg: &MethodConfig,
    steps: u64,
) -> anyhow::Result<Round> {
    let (mut engine, _) = initialised_engine(kind, set, cfg, BackendFactory::cpu().make())?;
    let gaussians_start = engine.num_gaussians();
    let mut sum = StepPhases::default();
    let mut final_loss = f64::NAN;
    let t0 = Instant::now();
    for _ in 0..steps {
        let r = engine.step()?;
        sum.add(&r.phases);
        final_loss = r.loss;
    }
    let train_s = t0.elapsed().as_secs_f64();
    let n = steps.max(1) as f64;
    Ok(Round {
        steps,
        gaussians_start,
        gaussians_end: engine.num_gaussians(),
        train_s,
        ms_per_step: sum.total_ms / n,
        phases: sum
            .rows()
            .into_iter()
            .map(|(k, v)| Phase {
                phase: k.to_string(),
                ms_per_step: v / n,
            })
            .collect(),
        forwards_per_step: (sum.views.forwards + sum.inter.forwards) as f64 / n,
        backwards_per_step: (sum.views.backwards + sum.inter.backwards) as f64 / n,
        per_view_pass: per_pass(&sum.views),
        per_inter_pass: per_pass(&sum.inter),
        final_loss,
    })
}

/// (visible, intersections, alpha evaluations) per forward pass of `s`.
fn per_pass(s: &crate::splat::StageTotals) -> [f64; 3] {
    let n = s.forwards.max(1) as f64;
    [
        s.visible as f64 / n,
        s.intersections as f64 / n,
        s.gaussian_pixel_evals as f64 / n,
    ]
}

/// Runs `bin bench-step` with this run's arguments and one round, and parses its JSON.
fn run_baseline(bin: &PathBuf, a: &Args, steps: u64) -> anyhow::Result<StepBench> {
    let profile = format!("{:?}", a.profile).to_lowercase();
    let out = std::process::Command::new(bin)
        .arg("bench-step")
        .arg(&a.bag)
        .args(["--profile", &profile, "--method", a.method.name()])
        .args(["--steps", &steps.to_string()])
        .args([
            "--threads",
            &a.threads.to_string(),
            "--rounds",
            "1",
            "--json",
        ])
        .stderr(std::process::Stdio::inherit())
        .output()
        .with_context(|| format!("running the baseline {}", bin.display()))?;
    if !out.status.success() {
        anyhow::bail!(
            "the baseline {} bench-step failed ({})",
            bin.display(),
            out.status
        );
    }
    serde_json::from_slice(&out.stdout).with_context(|| {
        format!(
            "parsing the JSON of the baseline {} bench-step",
            bin.display()
        )
    })
}

fn table(this: &StepBench, base: Option<&StepBench>) -> String {
    use std::fmt::Write;
    let mut s = String::new();
    let Some(r) = this.median() else {
        return s;
    };
    let _ = writeln!(
        s,
        "{} · {} · {} profile ({} px views, batch {}) · {} threads · {} real + {} bridge views · {} steps, {} → {} Gaussians · median of {} round(s)",
        this.bag,
        this.method,
        this.profile,
        this.view_size,
        this.batch_size,
        this.threads,
        this.real_views,
        this.bridge_views,
        r.steps,
        r.gaussians_start,
        r.gaussians_end,
        this.rounds.len()
    );
    let b = base.and_then(|b| b.median());
    let col = r
        .phases
        .iter()
        .map(|p| p.phase.chars().count())
        .max()
        .unwrap_or(5)
        .max(14);
    match b {
        Some(_) => {
            let _ = writeln!(
                s,
                "{:<col$} {:>10} {:>7} {:>12} {:>9}",
                "phase", "ms/step", "share", "baseline ms", "speedup"
            );
        }
        None => {
            let _ = writeln!(s, "{:<col$} {:>10} {:>7}", "phase", "ms/step", "share");
        }
    }
    let total = r.ms_per_step.max(1e-12);
    let mut rows: Vec<(String, f64)> = r
        .phases
        .iter()
        .map(|p| (p.phase.clone(), p.ms_per_step))
        .collect();
    rows.push(("step total".into(), r.ms_per_step));
    for (name, ms) in rows {
        let share = 100.0 * ms / total;
        match b {
            Some(br) => {
                let bms = if name == "step total" {
                    Some(br.ms_per_step)
                } else {
                    br.phases
                        .iter()
                        .find(|p| p.phase == name)
                        .map(|p| p.ms_per_step)
                };
                let (bcol, ratio) = match bms {
                    Some(v) => (
                        format!("{v:.2}"),
                        if ms > 0.005 {
                            format!("{:.2}×", v / ms)
                        } else {
                            "-".into()
                        },
                    ),
                    None => ("-".into(), "-".into()),
                };
                let _ = writeln!(
                    s,
                    "{name:<col$} {ms:>10.2} {share:>6.1}% {bcol:>12} {ratio:>9}"
                );
            }
            None => {
                let _ = writeln!(s, "{name:<col$} {ms:>10.2} {share:>6.1}%");
            }
        }
    }
    let list = |b: &StepBench| {
        b.rounds
            .iter()
            .map(|r| format!("{:.1}", r.ms_per_step))
            .collect::<Vec<_>>()
            .join(", ")
    };
    let fastest = |b: &StepBench| {
        b.rounds
            .iter()
            .map(|r| r.ms_per_step)
            .fold(f64::INFINITY, f64::min)
    };
    match base {
        Some(bb) if !bb.rounds.is_empty() => {
            let _ = writeln!(
                s,
                "rounds (ms/step, in order): this {}; baseline {}; fastest rounds {:.1} vs {:.1} ({:.2}×)",
                list(this),
                list(bb),
                fastest(this),
                fastest(bb),
                fastest(bb) / fastest(this)
            );
        }
        _ => {
            let _ = writeln!(s, "rounds (ms/step, in order): {}", list(this));
        }
    }
    let _ = writeln!(
        s,
        "per forward pass: views {:.0} visible, {:.0} intersections, {:.0} alpha evaluations; L_inter {:.0}, {:.0}, {:.0}",
        r.per_view_pass[0],
        r.per_view_pass[1],
        r.per_view_pass[2],
        r.per_inter_pass[0],
        r.per_inter_pass[1],
        r.per_inter_pass[2]
    );
    let _ = writeln!(
        s,
        "{:.1} forwards + {:.1} backwards per step; final loss {:.4}{}",
        r.forwards_per_step,
        r.backwards_per_step,
        r.final_loss,
        match b {
            Some(br) => format!(
                " (baseline {:.4}, {} → {} Gaussians)",
                br.final_loss, br.gaussians_start, br.gaussians_end
            ),
            None => String::new(),
        }
    );
    s
}

pub fn run(a: Args) -> anyhow::Result<()> {
    if a.threads == 0 || a.rounds == 0 {
        anyhow::bail!("--threads ≥ 1 and --rounds ≥ 1 are required");
    }
    if let Some(b) = &a.baseline {
        if !b.is_file() {
            anyhow::bail!("--baseline {}: no such binary", b.display());
        }
    }
    let cfg = MethodConfig::profile(a.profile);
    cfg.validate()?;
    let steps = a.steps.unwrap_or(cfg.iterations);
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(a.threads)
        .build()
        .context("building the worker pool")?;
    let scene = read_scene(&a.bag).with_context(|| format!("reading {}", a.bag.display()))?;
    let (train_frames, _) = split(scene.frames.len(), Setting::Full, 1);
    let t0 = Instant::now();
    let set = pool
        .install(|| {
            build_training_set(
                &scene,
                &train_frames,
                &cfg,
                &SphericalSweepStereo::default(),
                a.method.uses_bridges(),
            )
        })
        .with_context(|| format!("building the training set of {}", a.bag.display()))?;
    let build_s = t0.elapsed().as_secs_f64();
    tracing::info!(
        "training set: {} real + {} bridge views in {build_s:.1} s",
        set.real.len(),
        set.bridge_views.len()
    );
    let mut this = StepBench {
        bag: a.bag.display().to_string(),
        profile: format!("{:?}", a.profile).to_lowercase(),
        method: a.method.name().to_string(),
        threads: a.threads,
        view_size: cfg.view_size,
        batch_size: cfg.batch_size,
        real_views: set.real.len(),
        bridge_views: set.bridge_views.len(),
        build_s,
        rounds: Vec::new(),
    };
    let mut base: Option<StepBench> = None;
    for round in 0..a.rounds {
        let r = pool.install(|| time_round(&set, a.method, &cfg, steps))?;
        tracing::info!(
            "round {}: {:.2} ms/step ({} steps)",
            round + 1,
            r.ms_per_step,
            r.steps
        );
        this.rounds.push(r);
        if let Some(bin) = &a.baseline {
            let b = run_baseline(bin, &a, steps)?;
            tracing::info!(
                "round {}: baseline {:.2} ms/step",
                round + 1,
                b.median().map_or(f64::NAN, |r| r.ms_per_step)
            );
            match &mut base {
                Some(acc) => acc.rounds.extend(b.rounds),
                None => base = Some(b),
            }
        }
    }
    if a.json {
        match &base {
            Some(b) => {
                let speedup = match (b.median(), this.median()) {
                    (Some(x), Some(y)) => x.ms_per_step / y.ms_per_step,
                    _ => f64::NAN,
                };
                println!(
                    "{}",
                    serde_json::to_string_pretty(&Compared {
                        this: &this,
                        baseline: b,
                        speedup
                    })?
                );
            }
            None => println!("{}", serde_json::to_string_pretty(&this)?),
        }
    } else {
        print!("{}", table(&this, base.as_ref()));
    }
    Ok(())
}
