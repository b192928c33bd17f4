//! The reconstruction node's training side: frames arrive at a rate, the engine trains
//! between arrivals, and a snapshot is published after every `snapshot_every` steps for
//! the render side ([`super::RenderServer`]) to read without waiting.
//!
//! Until the ingest and bridge nodes exist on the graph, frames come from a scene bag
//! through the offline training-set builder (the same views, depth and bridge panoramas
//! `stitch4d eval` trains on), replayed at `rate_fps` on the wall clock. The loop itself
//! only sees [`FrameInput`]s, which is what the graph-fed node will hand it.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use crate::method::{
    build_training_set, engine_config, frame_input, read_scene, rig_of, run_config, MethodConfig,
    MethodError, MethodKind, StereoDepth, TrainingSet,
};
use crate::recon::{Engine, ReconError, SnapshotCell, TimeMap};
use crate::splat::CpuBackend;

/// Settings of the training side.
#[derive(Debug, Clone)]
pub struct ReconNodeConfig {
    pub method: MethodConfig,
    pub kind: MethodKind,
    /// Frames per second of the replay.
    pub rate_fps: f64,
    /// Sliding window, seconds of scene time (`None`: keep every frame).
    pub window_s: Option<f64>,
    /// Publish a snapshot after this many steps (≥ 1).
    pub snapshot_every: u64,
    /// Checkpoint file: resumed from when it exists, written every `checkpoint_every_s`
    /// seconds and on stop (atomically: a crash never leaves a torn file).
    pub checkpoint: Option<PathBuf>,
    pub checkpoint_every_s: f64,
}

/// Live figures of the training side (read by the status publisher).
#[derive(Debug, Default)]
pub struct ReconLive {
    pub steps: AtomicU64,
    pub frames_received: AtomicU64,
    pub gaussians: AtomicU64,
    pub frames_in_window: AtomicU64,
    /// Scene-time bounds of the frames in the window (ROS ns; 0 before the first frame).
    pub window_start_ns: AtomicU64,
    pub window_end_ns: AtomicU64,
    /// Last loss and mean step time (ms), as f64 bits.
    pub loss_bits: AtomicU64,
    pub step_ms_bits: AtomicU64,
}

impl ReconLive {
    pub fn loss(&self) -> f64 {
        f64::from_bits(self.loss_bits.load(Ordering::Relaxed))
    }
    pub fn step_ms(&self) -> f64 {
        f64::from_bits(self.step_ms_bits.load(Ordering::Relaxed))
    }
}

/// A bag prepared for replay: the training set, the engine, and the clip's time mapping.
pub struct BagFeed {
    pub set: TrainingSet,
    pub engine: Engine<CpuBackend<f32>>,
    pub time_map: TimeMap,
    pub frames: usize,
}

/// Reads `bag`, builds its training set (every frame) and an engine for `cfg.kind`.
pub fn prepare_bag_feed(bag: &Path, cfg: &ReconNodeConfig) -> Result<BagFeed, MethodError> {
    let scene = read_scene(bag)?;
    let n = scene.frames.len();
    let (first, last) = match (scene.frames.first(), scene.frames.last()) {
        (Some(a), Some(b)) => (a.stamp_ns as i64, b.stamp_ns as i64),
        _ => {
            return Err(MethodError::BadInput(format!(
                "{} has no frames",
                bag.display()
            )))
        }
    };
    let all: Vec<usize> = (0..n).collect();
    let set = build_training_set(
        &scene,
        &all,
        &cfg.method,
        &StereoDepth::default(),
        cfg.kind.uses_bridges(),
    )?;
    let (run_cfg, _) = run_config(cfg.kind, &cfg.method, set.num_cameras);
    let mut ecfg = engine_config(cfg.kind, &run_cfg, set.num_cameras);
    ecfg.extent_fallback_m = set.spacing_m.max(1.0);
    let clip_s = (last - first) as f64 * 1e-9;
    ecfg.window.span = cfg
        .window_s
        .filter(|_| clip_s > 0.0)
        .map(|w| (w / clip_s) as f32);
    let mut engine = match cfg.checkpoint.as_deref().filter(|p| p.exists()) {
        // The checkpoint's own engine settings win over the profile's: the run goes on
        // as it started. A checkpoint that does not load is an error, never overwritten.
        Some(p) => {
            let e = Engine::resume(p, CpuBackend::<f32>::new()).map_err(|e| {
                MethodError::Config(format!(
                    "cannot resume from {}: {e} (move it away to start afresh)",
                    p.display()
                ))
            })?;
            tracing::info!("resumed from {} at step {}", p.display(), e.steps());
            e
        }
        None => Engine::new(ecfg, CpuBackend::<f32>::new())
            .map_err(|e| MethodError::Config(e.to_string()))?,
    };
    engine.set_rig(rig_of(&set));
    Ok(BagFeed {
        set,
        engine,
        time_map: TimeMap::clip(first, last),
        frames: n,
    })
}

/// Replays the feed's frames at `cfg.rate_fps` and trains until `stop` is set or
/// `duration` has passed; publishes snapshots to `feed.engine.snapshots()`.
pub fn run_bag_feed(
    mut feed: BagFeed,
    cfg: &ReconNodeConfig,
    stop: &AtomicBool,
    duration: Option<Duration>,
    live: &ReconLive,
) -> Result<Engine<CpuBackend<f32>>, ReconError> {
    let t0 = Instant::now();
    let mut next = 0usize;
    let mut step_ms = 0.0f64;
    let every = cfg.snapshot_every.max(1);
    let mut last_save = Instant::now();
    let save = |engine: &Engine<CpuBackend<f32>>| {
        if let Some(p) = &cfg.checkpoint {
            match engine.save(p) {
                Ok(()) => tracing::info!(
                    "checkpoint saved: step {} to {}",
                    engine.steps(),
                    p.display()
                ),
                Err(e) => tracing::warn!("checkpoint not saved to {}: {e}", p.display()),
            }
        }
    };
    while !stop.load(Ordering::Relaxed) && duration.is_none_or(|d| t0.elapsed() < d) {
        let now_s = t0.elapsed().as_secs_f64();
        while next < feed.frames && next as f64 / cfg.rate_fps <= now_s {
            let input = frame_input(&feed.set, next, cfg.kind, &cfg.method);
            feed.engine.add_frame(input)?;
            next += 1;
            live.frames_received.store(next as u64, Ordering::Relaxed);
        }
        if feed.engine.frames() == 0 {
            std::thread::sleep(Duration::from_millis(5));
            continue;
        }
        let t = Instant::now();
        let rep = feed.engine.step()?;
        let ms = t.elapsed().as_secs_f64() * 1e3;
        step_ms = if step_ms == 0.0 {
            ms
        } else {
            0.9 * step_ms + 0.1 * ms
        };
        let steps = feed.engine.steps();
        if steps.is_multiple_of(every) || steps == 1 {
            feed.engine.publish();
        }
        live.steps.store(steps, Ordering::Relaxed);
        live.gaussians
            .store(feed.engine.num_gaussians() as u64, Ordering::Relaxed);
        if let Some((lo, hi)) = feed.engine.time_range() {
            let ns = |t: f32| feed.time_map.stamp_ns(t as f64).max(0.0) as u64;
            live.window_start_ns.store(ns(lo), Ordering::Relaxed);
            live.window_end_ns.store(ns(hi), Ordering::Relaxed);
        }
        live.frames_in_window
            .store(feed.engine.frames() as u64, Ordering::Relaxed);
        live.loss_bits.store(rep.loss.to_bits(), Ordering::Relaxed);
        live.step_ms_bits
            .store(step_ms.to_bits(), Ordering::Relaxed);
        if last_save.elapsed().as_secs_f64() >= cfg.checkpoint_every_s {
            save(&feed.engine);
            last_save = Instant::now();
        }
    }
    feed.engine.publish();
    if feed.engine.steps() > 0 {
        save(&feed.engine);
    }
    Ok(feed.engine)
}

/// The snapshot handle and time mapping the render side needs from a feed.
pub fn render_side(feed: &BagFeed) -> (SnapshotCell, TimeMap) {
    (feed.engine.snapshots(), feed.time_map)
}
