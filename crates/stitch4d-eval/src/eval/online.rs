//! Owns online evaluation: a bag's frames replayed into the engine at a stated rate, the
//! engine training only between arrivals, and the trajectory and seen views scored at
//! fixed clock checkpoints — an "anytime" curve of PSNR/SSIM/LPIPS against time, per
//! method. It measures what the reconstruction node delivers live.
//!
//! **Clock.** A replay clock that advances by the measured wall time of the engine's own
//! work (`add_frame` and `step`) and jumps to the next arrival when the engine has nothing
//! to train on; frame k arrives at k / rate. Scoring at a checkpoint stops the clock (it
//! is the observer, not the node). The training set (views, stereo depth, dynamic masks,
//! bridge panoramas — the ingest and bridge nodes' work) is built before the replay and is
//! not on the clock: in the node suite those run in their own nodes. On this 2-core machine
//! that is an optimistic assumption for the engine; the preprocessing time is reported.
//!
//! **Scopes.** At each checkpoint two cells per condition: `now`, the views of the newest
//! frame in the pool that has evaluation views of that condition (what a live user asks
//! for), and `window`, the views of every frame in the pool. Only the `full` setting:
//! every frame arrives, none is held out. Model time is the clip's (frame / (frames − 1),
//! `recon::TimeMap::clip`); `--window` seconds become model units by the clip's length.

use super::lpips::Lpips;
use super::protocol::{
    cell_samples, read_eval_views, score_views, CellMetrics, Condition, EvalSample, ProtocolError,
};
use crate::depth::SphericalSweepStereo;
use crate::method::{
    build_training_set, engine_config, frame_input, read_scene, rig_of, run_config, MethodConfig,
    MethodKind, PerLocationRender,
};
use crate::plot::{palette, LinePlot, Series};
use crate::recon::Engine;
use crate::splat::CpuBackend;
use serde::Serialize;
use std::path::Path;
use std::time::Instant;

/// The replay's settings.
#[derive(Clone, Debug)]
pub struct OnlineConfig {
    pub methods: Vec<MethodKind>,
    pub method: MethodConfig,
    /// Frames per second of the replay (`None`: the bag's own rate).
    pub rate_fps: Option<f64>,
    /// Clock checkpoints in seconds after the first frame (ascending after sorting).
    pub checkpoints_s: Vec<f64>,
    /// Sliding window in seconds (`None`: keep every frame).
    pub window_s: Option<f64>,
    pub profile: String,
}

/// Default checkpoints (seconds).
pub const DEFAULT_CHECKPOINTS_S: [f64; 5] = [15.0, 30.0, 60.0, 120.0, 300.0];

/// One point of an anytime curve.
#[derive(Clone, Debug, Serialize)]
pub struct AnytimePoint {
    /// The bag's file stem.
    pub scene: String,
    pub method: String,
    pub setting: String,
    /// `now` (the newest frame's views) or `window` (all frames in the pool).
    pub scope: String,
    /// Replay clock (s).
    pub seconds: f64,
    pub steps: u64,
    pub frames_seen: usize,
    pub frames_in_pool: usize,
    pub gaussians: usize,
    /// Engine-held memory (`recon::Engine::memory_bytes`), MiB (`None` when scored from
    /// outside the node, `eval::live`).
    pub engine_mib: Option<f64>,
    /// Resident set size of the process (Linux `VmRSS`), MiB; includes the prebuilt
    /// training set, which is constant during the replay.
    pub rss_mib: Option<f64>,
    /// Absent when no frame of the scope has views of the condition.
    pub trajectory: Option<CellMetrics>,
    pub seen: Option<CellMetrics>,
    /// The moving agents' pixels of the same views (`eval::regions`: ground-truth masks,
    /// views with ≥ `regions::MIN_DYNAMIC_PIXELS` of them); absent without such views.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub trajectory_dynamic: Option<CellMetrics>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub seen_dynamic: Option<CellMetrics>,
}

/// One condition's cells at a checkpoint: its whole views and their dynamic regions.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ConditionCells {
    pub whole: Option<CellMetrics>,
    pub dynamic: Option<CellMetrics>,
}

/// Online reports of several bags: all points in one list (each names its scene), and
/// each bag's replay facts.
#[derive(Clone, Debug, Serialize)]
pub struct OnlineSuite {
    pub anytime: Vec<AnytimePoint>,
    pub scenes: Vec<OnlineReport>,
}

impl OnlineSuite {
    pub fn new(reports: Vec<OnlineReport>) -> Self {
        let anytime = reports.iter().flat_map(|r| r.anytime.clone()).collect();
        Self {
            anytime,
            scenes: reports
                .into_iter()
                .map(|r| OnlineReport {
                    anytime: Vec::new(),
                    ..r
                })
                .collect(),
        }
    }
}

/// The online report of one bag.
#[derive(Clone, Debug, Serialize)]
pub struct OnlineReport {
    pub bag: String,
    pub profile: String,
    pub rate_fps: f64,
    pub window_s: Option<f64>,
    pub checkpoints_s: Vec<f64>,
    /// Training-set build time (views, depth, masks, bridges), not on the replay clock
    /// (`None` live, `eval::live`: the ingest and bridge nodes' work is on the clock).
    pub preprocessing_s: Option<f64>,
    /// Empty inside [`OnlineSuite::scenes`] (the points are in `OnlineSuite::anytime`).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub anytime: Vec<AnytimePoint>,
}

fn scope_cells(
    model: &crate::recon::TrainedModel,
    evals: &[EvalSample],
    frames: &[usize],
    frame_times: &[f32],
    lpips: Option<&Lpips>,
    newest_only: bool,
) -> Result<[ConditionCells; 2], ProtocolError> {
    let mut out = [ConditionCells::default(); 2];
    for (k, cond) in Condition::ALL.into_iter().enumerate() {
        let frames: Vec<usize> = if newest_only {
            frames
                .iter()
                .rev()
                .find(|&&f| evals.iter().any(|e| e.condition == cond && e.frame == f))
                .map(|&f| vec![f])
                .unwrap_or_default()
        } else {
            frames.to_vec()
        };
        let samples = cell_samples(evals, cond, &frames);
        let scored = score_views(
            model,
            PerLocationRender::Union,
            &samples,
            frame_times,
            lpips,
            0,
            &crate::gpu::BackendFactory::cpu(),
        )?;
        out[k] = ConditionCells {
            whole: CellMetrics::mean_of(&scored.views),
            dynamic: CellMetrics::mean_of(&scored.dynamic),
        };
    }
    Ok(out)
}

/// The process's resident set size in MiB (Linux; `None` elsewhere).
pub fn rss_mib() -> Option<f64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    let kb: f64 = s
        .lines()
        .find(|l| l.starts_with("VmRSS:"))?
        .split_whitespace()
        .nth(1)?
        .parse()
        .ok()?;
    Some(kb / 1024.0)
}

/// Replays `bag` into the engine for every method of `cfg` (module docs).
pub fn evaluate_online(
    bag: &Path,
    cfg: &OnlineConfig,
    lpips: Option<&Lpips>,
) -> Result<OnlineReport, ProtocolError> {
    let scene = read_scene(bag)?;
    let evals = read_eval_views(bag)?;
    let n = scene.frames.len();
    let bag_fps = if scene.info.fps.is_finite() && scene.info.fps > 0.0 {
        scene.info.fps
    } else {
        10.0
    };
    let rate = cfg.rate_fps.unwrap_or(bag_fps);
    if !(rate.is_finite() && rate > 0.0) {
        return Err(ProtocolError::from(crate::method::MethodError::Config(
            format!("replay rate {rate} fps must be > 0"),
        )));
    }
    // LPIPS-Alex needs ≥ 31 px a side: smaller evaluation views report it as absent
    let min_side = super::lpips::MIN_SIDE;
    let lpips = match lpips {
        Some(_)
            if evals
                .iter()
                .any(|e| e.image.width < min_side || e.image.height < min_side) =>
        {
            tracing::warn!(
                "LPIPS not reported: evaluation views are smaller than {min_side} px a side"
            );
            None
        }
        l => l,
    };
    let mut checkpoints = cfg.checkpoints_s.clone();
    checkpoints.retain(|c| c.is_finite() && *c >= 0.0);
    checkpoints.sort_by(f64::total_cmp);
    checkpoints.dedup();
    let t0 = Instant::now();
    let all: Vec<usize> = (0..n).collect();
    let with_bridges = cfg.methods.iter().any(|m| m.uses_bridges());
    let set = build_training_set(
        &scene,
        &all,
        &cfg.method,
        &SphericalSweepStereo::default(),
        with_bridges,
    )?;
    let preprocessing_s = t0.elapsed().as_secs_f64();
    // clip length in seconds → model units (model time spans the clip as [0, 1])
    let clip_s = (n.saturating_sub(1)) as f64 / bag_fps;
    let span = cfg.window_s.map(|w| {
        if clip_s > 0.0 {
            (w / clip_s) as f32
        } else {
            f32::INFINITY
        }
    });
    let mut anytime = Vec::new();
    for &kind in &cfg.methods {
        let (run_cfg, _) = run_config(kind, &cfg.method, set.num_cameras);
        let mut ecfg = engine_config(kind, &run_cfg, set.num_cameras);
        ecfg.extent_fallback_m = set.spacing_m.max(1.0);
        ecfg.window.span = span.filter(|s| s.is_finite());
        let mut engine = Engine::new(ecfg, CpuBackend::<f32>::new())?;
        engine.set_rig(rig_of(&set));
        let (mut clock, mut next, mut ci) = (0.0f64, 0usize, 0usize);
        let arrival = |k: usize| k as f64 / rate;
        while ci < checkpoints.len() {
            while next < n && arrival(next) <= clock {
                // cutting the frame's views is the feeder's work, off the clock
                let input = frame_input(&set, next, kind, &cfg.method);
                let t = Instant::now();
                engine.add_frame(input)?;
                clock += t.elapsed().as_secs_f64();
                next += 1;
            }
            if engine.frames() == 0 {
                if next >= n {
                    return Err(ProtocolError::from(crate::method::MethodError::BadInput(
                        format!(
                            "no frame of {} has training views for {}",
                            bag.display(),
                            kind.name()
                        ),
                    )));
                }
                clock = arrival(next);
                continue;
            }
            if checkpoints[ci] <= clock {
                let model = engine.model()?;
                let frames: Vec<usize> = engine.frame_ids().iter().map(|&f| f as usize).collect();
                for newest_only in [false, true] {
                    let cells = match &model {
                        Some(m) => {
                            scope_cells(m, &evals, &frames, &set.frame_times, lpips, newest_only)?
                        }
                        None => Default::default(),
                    };
                    let [trajectory, seen] = cells;
                    anytime.push(AnytimePoint {
                        scene: scene.name.clone(),
                        method: kind.name().into(),
                        setting: "full".into(),
                        scope: if newest_only { "now" } else { "window" }.into(),
                        seconds: checkpoints[ci],
                        steps: engine.steps(),
                        frames_seen: next,
                        frames_in_pool: frames.len(),
                        gaussians: engine.num_gaussians(),
                        engine_mib: Some(engine.memory_bytes() as f64 / (1 << 20) as f64),
                        rss_mib: rss_mib(),
                        trajectory: trajectory.whole,
                        seen: seen.whole,
                        trajectory_dynamic: trajectory.dynamic,
                        seen_dynamic: seen.dynamic,
                    });
                }
                tracing::info!(
                    "{} {}: {:.0} s, {} steps, {} frames",
                    scene.name,
                    kind.name(),
                    checkpoints[ci],
                    engine.steps(),
                    next
                );
                ci += 1;
                continue;
            }
            let t = Instant::now();
            engine.step()?;
            clock += t.elapsed().as_secs_f64();
        }
    }
    Ok(OnlineReport {
        bag: bag.display().to_string(),
        profile: cfg.profile.clone(),
        rate_fps: rate,
        window_s: cfg.window_s,
        checkpoints_s: checkpoints,
        preprocessing_s: Some(preprocessing_s),
        anytime,
    })
}

impl OnlineReport {
    /// A plain-text table of the curve.
    pub fn to_table(&self) -> String {
        use std::fmt::Write;
        let mut s = String::new();
        let _ = writeln!(
            s,
            "{}: replay at {} fps, window {}, {}",
            self.bag,
            self.rate_fps,
            self.window_s.map_or("none".into(), |w| format!("{w} s")),
            self.preprocessing_s.map_or(
                "live (ingest, depth and bridges on the clock)".into(),
                |p| format!("preprocessing {p:.1} s (not on the clock)")
            )
        );
        let _ = writeln!(
            s,
            "{:<16} {:<6} {:>7} {:>6} {:>6} {:>10} {:>9} {:>10} {:>13} {:>9} {:>9} {:>10} {:>13}",
            "method",
            "scope",
            "seconds",
            "steps",
            "frames",
            "engine MiB",
            "traj PSNR",
            "traj LPIPS",
            "traj dyn PSNR",
            "seen PSNR",
            "seen SSIM",
            "seen LPIPS",
            "seen dyn PSNR"
        );
        let f = |m: &Option<CellMetrics>, k: u8| match (m, k) {
            (Some(c), 0) => format!("{:.2}", c.psnr),
            (Some(c), 1) => format!("{:.4}", c.ssim),
            (Some(c), _) => c.lpips.map_or("-".into(), |l| format!("{l:.4}")),
            (None, _) => "-".into(),
        };
        for p in &self.anytime {
            let _ = writeln!(
                s,
                "{:<16} {:<6} {:>7.1} {:>6} {:>6} {:>10} {:>9} {:>10} {:>13} {:>9} {:>9} {:>10} {:>13}",
                p.method,
                p.scope,
                p.seconds,
                p.steps,
                p.frames_seen,
                p.engine_mib.map_or("-".into(), |m| format!("{m:.1}")),
                f(&p.trajectory, 0),
                f(&p.trajectory, 2),
                f(&p.trajectory_dynamic, 0),
                f(&p.seen, 0),
                f(&p.seen, 1),
                f(&p.seen, 2),
                f(&p.seen_dynamic, 0)
            );
        }
        s
    }

    /// PSNR against the clock, one line per method and condition (window scope).
    pub fn plot(&self) -> LinePlot {
        // every method once, in order of appearance (live points alternate methods)
        let mut methods: Vec<&str> = Vec::new();
        for p in &self.anytime {
            if !methods.contains(&p.method.as_str()) {
                methods.push(&p.method);
            }
        }
        let mut series = Vec::new();
        for (i, m) in methods.iter().enumerate() {
            for (cond, pick) in [("trajectory", 0), ("seen", 1)] {
                let points = self
                    .anytime
                    .iter()
                    .filter(|p| p.method == *m && p.scope == "window")
                    .filter_map(|p| {
                        let c = if pick == 0 { &p.trajectory } else { &p.seen };
                        c.as_ref().map(|c| (p.seconds, c.psnr))
                    })
                    .collect();
                let base = palette()[i % 8];
                let color = if pick == 0 {
                    base
                } else {
                    base.map(|v| 0.5 + 0.5 * v)
                };
                series.push(Series {
                    name: format!("{m} {cond}"),
                    color,
                    points,
                });
            }
        }
        LinePlot {
            title: format!("anytime PSNR, replay at {} fps", self.rate_fps),
            x_label: if self.preprocessing_s.is_some() {
                "seconds after the first frame"
            } else {
                "seconds after the client started"
            }
            .into(),
            y_label: "PSNR (dB)".into(),
            series,
            width: 800,
            height: 480,
        }
    }
}
