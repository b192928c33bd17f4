//! The reconstruction node's training side: prepared frame sets arrive, the engine trains
//! between arrivals, and a snapshot is published after every `snapshot_every` steps for
//! the render side ([`super::RenderServer`]) to read without waiting.
//!
//! [`SetFeeder`] turns a [`PreparedSet`] into the engine's [`FrameInput`] (views cut from
//! the panoramas, β(δ) by method, initial points). A bag is replayed through the same
//! chain the graph runs, wired with channels: replay thread → one [`CameraIngest`] per
//! camera → [`BridgeStage`] thread (sync, depth, MVBM) → this loop.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc;
use std::sync::Arc;
use std::time::{Duration, Instant};

use super::bridge::{BridgeStage, BridgeStageConfig, PreparedSet, StageEvent};
use super::ingest::{CameraIngest, IngestConfig};
use super::render::{fixed_time_map, TimeMapCell};
use crate::geometry::Pose;
use crate::gpu::SplatBackend;
use crate::method::{
    engine_config, read_scene, run_config, set_frame_input, set_views, MethodConfig, MethodError,
    MethodKind, RigGeometry, RigPlan, SceneFrames, SetImages,
};
use crate::recon::{Engine, FrameInput, ReconError, Rig, SnapshotCell, TimeMap};
use crate::sync::SyncConfig;

/// Settings of the training side.
#[derive(Debug, Clone)]
pub struct ReconNodeConfig {
    pub method: MethodConfig,
    pub kind: MethodKind,
    /// Frame sets per second of the replay.
    pub rate_fps: f64,
    /// Sliding window, seconds of scene time (`None`: keep every frame).
    pub window_s: Option<f64>,
    /// Publish a snapshot after this many steps (≥ 1).
    pub snapshot_every: u64,
    /// Checkpoint file: resumed from when it exists, written every `checkpoint_every_s`
    /// seconds and on stop (atomically: a crash never leaves a torn file).
    pub checkpoint: Option<PathBuf>,
    pub checkpoint_every_s: f64,
    /// Rasterizer backends of the engine (the CPU reference by default).
    pub backends: crate::gpu::BackendFactory,
    /// Admission policy, a token bucket over stream time: sets enter the model at
    /// `admit_hz` per second of stream on average, bursts of up to `admit_burst` at once
    /// (a short clip enters whole); the others are skipped and counted
    /// (`skipped_admission`). 0: every set. Why: adding a set costs the training loop
    /// its views and new Gaussians (73 ms at the ci profile on 2 cores, most of it the
    /// views), so at 10 sets/s the loop would do little but add.
    pub admit_hz: f64,
    pub admit_burst: f64,
    /// How steps share between new and old frames on a stream (see `RecentSampling`).
    pub recent: crate::recon::RecentSampling,
    /// Frames the model may hold that no step has trained yet; a set from a source that
    /// may skip (the graph) arriving beyond that is skipped and counted as training busy
    /// (`skipped_recon_busy`). Why: a loop that adds sets faster than it steps (a loaded
    /// host: adding costs as much as a step) would otherwise fall behind without bound;
    /// this keeps its latency to the model at a few steps and takes the newest sets.
    /// 0: no bound (a lossless source, e.g. a bag replay, is never skipped).
    pub max_untrained: usize,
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
    /// Latest frame latency (ms, f64 bits): ingest's receipt of the newest set's image to
    /// the end of the first step that trained it.
    pub latency_ms_bits: AtomicU64,
    /// Frames and sets lost on the way (refused by ingest, not synchronised, not prepared).
    pub frames_dropped: AtomicU64,
    /// Sets skipped on purpose, by reason (see `ReconStatus`).
    pub skipped_bridge_busy: AtomicU64,
    pub skipped_bridge_warmup: AtomicU64,
    pub skipped_admission: AtomicU64,
    pub skipped_recon_busy: AtomicU64,
    /// The newest set's static scene (0: its own stereo) and its age (s, f64 bits).
    pub static_scene: AtomicU64,
    pub static_age_bits: AtomicU64,
    /// Sets trained by at least one step.
    pub frames_trained: AtomicU64,
    /// Mean wall time of adding one set to the engine (views cut, new Gaussians, window),
    /// ms (f64 bits).
    pub add_ms_bits: AtomicU64,
    /// p50/p99 of each latency (ms), refreshed after every step.
    pub latency: std::sync::Mutex<LatencyFigures>,
    /// The rig the model is trained in, once its first set is in (the node without a
    /// bridge node of its own — a bag replay — publishes it for viewers).
    pub rig: std::sync::OnceLock<Arc<RigGeometry>>,
}

/// p50 / p99 (ms) of the suite's latencies (`nodes::latency`), and how many sets each
/// is taken over.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct LatencyFigures {
    pub ingest: [f64; 2],
    pub bridge: [f64; 2],
    pub model: [f64; 2],
    pub render: [f64; 2],
    pub samples: usize,
}

impl LatencyFigures {
    pub fn of(l: &super::latency::SuiteLatency) -> Self {
        let q = |w: &super::latency::LatencyWindow| [w.p50(), w.p99()];
        Self {
            ingest: q(&l.ingest),
            bridge: q(&l.bridge),
            model: q(&l.model),
            render: q(&l.render),
            samples: l.model.len(),
        }
    }
}

impl ReconLive {
    pub fn loss(&self) -> f64 {
        f64::from_bits(self.loss_bits.load(Ordering::Relaxed))
    }
    pub fn step_ms(&self) -> f64 {
        f64::from_bits(self.step_ms_bits.load(Ordering::Relaxed))
    }
    pub fn latency_ms(&self) -> f64 {
        f64::from_bits(self.latency_ms_bits.load(Ordering::Relaxed))
    }
    pub fn add_ms(&self) -> f64 {
        f64::from_bits(self.add_ms_bits.load(Ordering::Relaxed))
    }
    pub fn static_age_s(&self) -> f64 {
        f64::from_bits(self.static_age_bits.load(Ordering::Relaxed))
    }
    pub fn latency(&self) -> LatencyFigures {
        *self.latency.lock().unwrap_or_else(|e| e.into_inner())
    }
}

/// Where the training loop's frame sets come from: a channel (the in-process chain of a
/// bag replay, which holds the replay back rather than lose a set) or a newest-wins queue
/// (the graph, where the node must never fall behind its cameras).
pub trait SetSource {
    /// Every set waiting now, oldest first (never blocks).
    fn take_ready(&self) -> Vec<PreparedSet>;
    /// Sets the source itself pushed out so far (newest wins).
    fn replaced(&self) -> u64 {
        0
    }
    /// Whether the loop may skip a set it cannot train in time (false: every set is
    /// trained, the producer waits instead).
    fn may_skip(&self) -> bool {
        false
    }
}

impl SetSource for mpsc::Receiver<PreparedSet> {
    fn take_ready(&self) -> Vec<PreparedSet> {
        self.try_iter().collect()
    }
}

impl SetSource for super::latest::LatestQueue<PreparedSet> {
    fn take_ready(&self) -> Vec<PreparedSet> {
        self.drain()
    }
    fn replaced(&self) -> u64 {
        super::latest::LatestQueue::replaced(self)
    }
    fn may_skip(&self) -> bool {
        true
    }
}

/// Prepared sets → engine frames for one rig and method.
pub struct SetFeeder {
    plan: RigPlan,
    /// The geometry the plan was made from (the bridge stage's, as sent).
    rig: Arc<RigGeometry>,
    kind: MethodKind,
    method: MethodConfig,
    time_map: TimeMap,
}

impl SetFeeder {
    /// Cuts views from the rig the bridge stage planned and sent (`rig`): this side's
    /// method settings choose only the views, so bridge indices agree whatever they are.
    pub fn new(
        rig: Arc<RigGeometry>,
        kind: MethodKind,
        method: &MethodConfig,
        time_map: TimeMap,
    ) -> Result<Self, MethodError> {
        let mut cut = (*rig).clone();
        if !kind.uses_bridges() {
            // a method without bridges trains on the real views only
            cut.bridges.clear();
        }
        let plan = RigPlan::with_geometry(cut, method)?;
        Ok(Self {
            plan,
            rig,
            kind,
            method: method.clone(),
            time_map,
        })
    }

    pub fn plan(&self) -> &RigPlan {
        &self.plan
    }

    pub fn time_map(&self) -> TimeMap {
        self.time_map
    }

    /// The engine's rig (poses and boundaries, for L_inter and per-location centres).
    pub fn rig(&self) -> Rig {
        Rig {
            camera_poses: self.plan.poses.clone(),
            bounds: self.plan.bounds.clone(),
        }
    }

    /// One prepared set as the engine takes it (a set whose rig differs from the
    /// feeder's, or whose parts disagree, is refused by name). The set is moved in: its
    /// images become the views' sources without a copy.
    pub fn input(&self, set: PreparedSet) -> Result<FrameInput, MethodError> {
        let PreparedSet {
            index,
            stamp_ns,
            rig,
            cameras,
            rgb,
            masks,
            depth,
            bridges,
            ..
        } = set;
        if !Arc::ptr_eq(&rig, &self.rig) && *rig != *self.rig {
            return Err(MethodError::BadInput(format!(
                "set {index} was made in another rig plan ({} cameras, {} bridges) than the one this node trains in ({} cameras, {} bridges): the bridge stage planned again",
                rig.poses.len(),
                rig.bridges.len(),
                self.rig.poses.len(),
                self.rig.bridges.len()
            )));
        }
        let time = self.time_map.model_time(stamp_ns) as f32;
        let images = SetImages {
            cameras,
            rgb,
            masks,
            time,
        };
        let bridges: &[_] = if self.kind.uses_bridges() {
            &bridges
        } else {
            &[]
        };
        let views = set_views(&self.plan, &images, &depth, bridges, index as usize)?;
        Ok(set_frame_input(
            &self.plan,
            &views,
            index,
            time,
            self.kind,
            &self.method,
        ))
    }
}

/// The training side's state: the engine, and the feeder once the first set has fixed
/// the rig.
pub struct Trainer {
    pub engine: Engine<SplatBackend>,
    feeder: Option<SetFeeder>,
    num_cameras: usize,
    time_map: TimeMapCell,
    /// Seconds per model unit when the first set fixes the time origin (live streams).
    live_unit_s: f64,
    /// Where the live time map is kept beside the checkpoint (so a resumed node maps
    /// stamps as before).
    time_file: Option<PathBuf>,
}

impl Trainer {
    /// An engine for `num_cameras` cameras and `cfg.kind` (or the checkpoint's, resumed).
    /// `time_map` may be set already (a bag replay: the clip's map) or be filled by the
    /// first set (a live stream: origin at its stamp, `live_unit_s` per model unit).
    pub fn new(
        num_cameras: usize,
        clip_s: Option<f64>,
        spacing_m: f64,
        cfg: &ReconNodeConfig,
        time_map: TimeMapCell,
        live_unit_s: f64,
    ) -> Result<Self, MethodError> {
        cfg.method.validate()?;
        if num_cameras == 0 {
            return Err(MethodError::BadInput("no cameras".into()));
        }
        if !(live_unit_s.is_finite() && live_unit_s > 0.0) {
            return Err(MethodError::Config(format!(
                "time unit {live_unit_s} s must be > 0"
            )));
        }
        let (run_cfg, _) = run_config(cfg.kind, &cfg.method, num_cameras);
        let mut ecfg = engine_config(cfg.kind, &run_cfg, num_cameras);
        ecfg.extent_fallback_m = spacing_m.max(1.0);
        ecfg.recent = cfg.recent;
        let span_s = clip_s.filter(|c| *c > 0.0).unwrap_or(live_unit_s);
        ecfg.window.span = cfg.window_s.map(|w| (w / span_s) as f32);
        let engine = match cfg.checkpoint.as_deref().filter(|p| p.exists()) {
            // The checkpoint's own engine settings win over the profile's: the run goes
            // on as it started. A checkpoint that does not load is an error, never
            // overwritten.
            Some(p) => {
                let e = Engine::resume(p, cfg.backends.make()).map_err(|e| {
                    MethodError::Config(format!(
                        "cannot resume from {}: {e} (move it away to start afresh)",
                        p.display()
                    ))
                })?;
                tracing::info!("resumed from {} at step {}", p.display(), e.steps());
                e
            }
            None => Engine::new(ecfg, cfg.backends.make())
                .map_err(|e| MethodError::Config(e.to_string()))?,
        };
        let time_file = cfg.checkpoint.as_ref().map(|p| {
            let mut f = p.clone().into_os_string();
            f.push(".time.json");
            PathBuf::from(f)
        });
        if time_map.get().is_none() {
            if let Some(tf) = time_file.as_deref().filter(|f| f.exists()) {
                let text = std::fs::read_to_string(tf)
                    .map_err(|e| MethodError::Config(format!("{}: {e}", tf.display())))?;
                let map: TimeMap = serde_json::from_str(&text)
                    .map_err(|e| MethodError::Config(format!("{}: {e}", tf.display())))?;
                let _ = time_map.set(map);
            }
        }
        Ok(Self {
            engine,
            feeder: None,
            num_cameras,
            time_map,
            live_unit_s,
            time_file,
        })
    }

    /// Adds one prepared set to the engine (the first fixes the rig and, live, the time
    /// origin).
    pub fn add(&mut self, set: PreparedSet, cfg: &ReconNodeConfig) -> Result<(), String> {
        if self.feeder.is_none() {
            if set.rig.poses.len() != self.num_cameras {
                return Err(format!(
                    "set {}: rig of {} cameras, this node was started for {}",
                    set.index,
                    set.rig.poses.len(),
                    self.num_cameras
                ));
            }
            let map = *self.time_map.get_or_init(|| {
                let m = TimeMap::live(set.stamp_ns, self.live_unit_s);
                if let Some(tf) = &self.time_file {
                    let saved = serde_json::to_string(&m)
                        .map_err(|e| e.to_string())
                        .and_then(|t| std::fs::write(tf, t).map_err(|e| e.to_string()));
                    if let Err(e) = saved {
                        tracing::warn!("time map not saved to {}: {e}", tf.display());
                    }
                }
                tracing::info!(
                    "time origin fixed at {} ns ({} s per model unit)",
                    m.origin_ns,
                    m.unit_s()
                );
                m
            });
            let feeder = SetFeeder::new(set.rig.clone(), cfg.kind, &cfg.method, map)
                .map_err(|e| e.to_string())?;
            self.engine.set_rig(feeder.rig());
            self.feeder = Some(feeder);
        }
        let Some(feeder) = &self.feeder else {
            return Err("no rig".into());
        };
        let t = Instant::now();
        let index = set.index;
        let input = feeder.input(set).map_err(|e| e.to_string())?;
        let views_ms = t.elapsed().as_secs_f64() * 1e3;
        // a window for the process tests: a signal while a set is entering the model
        crate::util::failpoint("recon.mid_set");
        let t = Instant::now();
        let added = self.engine.add_frame(input).map_err(|e| e.to_string())?;
        tracing::debug!(
            "set {}: views and points {views_ms:.1} ms, engine {:.1} ms ({} observations, {} Gaussians added, {} pruned)",
            index,
            t.elapsed().as_secs_f64() * 1e3,
            added.observations,
            added.gaussians_added,
            added.gaussians_pruned
        );
        Ok(())
    }

    pub fn time_map(&self) -> Option<TimeMap> {
        self.time_map.get().copied()
    }
}

/// A bag ready for replay: its frames (training topics only) and the trainer.
pub struct BagFeed {
    pub scene: SceneFrames,
    pub trainer: Trainer,
    pub frames: usize,
}

/// Reads `bag` and makes the trainer for `cfg.kind` (or resumes it from the checkpoint).
/// Nothing is prepared here: frames go through ingest and the bridge stage as they are
/// replayed ([`run_bag_feed`]).
pub fn prepare_bag_feed(bag: &Path, cfg: &ReconNodeConfig) -> Result<BagFeed, MethodError> {
    let scene = read_scene(bag)?;
    let n = scene.frames.len();
    let (Some(first), Some(last)) = (scene.frames.first(), scene.frames.last()) else {
        return Err(MethodError::BadInput(format!(
            "{} has no frames",
            bag.display()
        )));
    };
    let (first_ns, last_ns) = (first.stamp_ns as i64, last.stamp_ns as i64);
    let poses: Vec<Pose> = first.cameras.iter().map(|c| c.pose).collect();
    let spacing = if scene.info.spacing_m > 0.0 {
        scene.info.spacing_m
    } else {
        poses
            .windows(2)
            .map(|w| w[0].translation.distance(w[1].translation))
            .fold(0.0, f64::max)
    };
    let trainer = Trainer::new(
        poses.len(),
        Some((last_ns - first_ns) as f64 * 1e-9),
        spacing,
        cfg,
        fixed_time_map(TimeMap::clip(first_ns, last_ns)),
        1.0,
    )?;
    Ok(BagFeed {
        scene,
        trainer,
        frames: n,
    })
}

/// The replay and bridge-stage threads of a bag feed, wired with channels: frame `f` is
/// handed to its cameras' ingest at `f / rate_fps` seconds; prepared sets come out of the
/// returned receiver. Both threads end when `stop` is set or the bag is done.
pub(crate) fn spawn_replay_chain(
    scene: SceneFrames,
    cfg: &ReconNodeConfig,
    stop: Arc<AtomicBool>,
    dropped: Arc<AtomicU64>,
) -> std::io::Result<mpsc::Receiver<PreparedSet>> {
    let frames = scene.frames;
    let ncam = frames.first().map_or(0, |f| f.cameras.len());
    let names: Vec<String> = (0..ncam).map(|c| format!("cam{c}")).collect();
    // Bag stamps are exact and evenly spaced: the smallest gap tells the policy when a
    // set is complete without waiting for the next frame (message_filters'
    // inter_message_lower_bound), so the last frame set is not held back.
    let min_gap_ns = frames
        .windows(2)
        .map(|w| w[1].stamp_ns.saturating_sub(w[0].stamp_ns))
        .min()
        .unwrap_or(0);
    let sync = SyncConfig {
        inter_message_lower_bound_ms: min_gap_ns as f64 * 0.9e-6,
        max_interval_ms: Some((min_gap_ns as f64 * 0.45e-6).max(1.0)),
        silence_timeout_ms: (min_gap_ns as f64 * 5e-6).max(2000.0),
        ..SyncConfig::default()
    };
    let stage_cfg = BridgeStageConfig {
        cameras: names.clone(),
        sync,
        method: cfg.method.clone(),
        with_bridges: cfg.kind.uses_bridges(),
        camera_height_m: (scene.info.camera_height_m > 0.0).then_some(scene.info.camera_height_m),
        static_scene: Default::default(),
        warmup_bytes: super::bridge::DEFAULT_WARMUP_BYTES,
    };
    let mut stage = BridgeStage::new(stage_cfg)
        .map_err(|e| std::io::Error::new(std::io::ErrorKind::InvalidInput, e.to_string()))?;
    let (frame_tx, frame_rx) = mpsc::sync_channel(4 * ncam.max(1));
    let (set_tx, set_rx) = mpsc::sync_channel::<PreparedSet>(4);
    let rate = cfg.rate_fps;
    {
        let (stop, dropped) = (stop.clone(), dropped.clone());
        std::thread::Builder::new()
            .name("replay".into())
            .spawn(move || {
                let mut ingest: Vec<CameraIngest> = names
                    .iter()
                    .enumerate()
                    .map(|(index, name)| {
                        CameraIngest::new(IngestConfig {
                            name: name.clone(),
                            index,
                            fixed_pose: None,
                            masks: None,
                            mask_max_width: crate::nodes::ingest::DEFAULT_MASK_MAX_WIDTH,
                            max_stamp_jump_s: crate::ingest::DEFAULT_MAX_STAMP_JUMP_S,
                        })
                    })
                    .collect();
                let t0 = Instant::now();
                for (f, fs) in frames.into_iter().enumerate() {
                    let due = Duration::from_secs_f64(f as f64 / rate);
                    while t0.elapsed() < due {
                        if stop.load(Ordering::Relaxed) {
                            return;
                        }
                        std::thread::sleep(
                            due.saturating_sub(t0.elapsed())
                                .min(Duration::from_millis(20)),
                        );
                    }
                    for cam in fs.cameras {
                        let Some(ing) = ingest.get_mut(cam.camera) else {
                            dropped.fetch_add(1, Ordering::Relaxed);
                            continue;
                        };
                        match ing.push(fs.stamp_ns as i64, cam.rgb, Some(cam.pose)) {
                            Ok(ready) => {
                                for fr in ready {
                                    if frame_tx.send(fr).is_err() {
                                        return;
                                    }
                                }
                            }
                            Err(e) => {
                                dropped.fetch_add(1, Ordering::Relaxed);
                                tracing::warn!("frame {f}: {e}");
                            }
                        }
                    }
                }
            })?;
    }
    std::thread::Builder::new()
        .name("bridge".into())
        .spawn(move || {
            // forwards prepared sets; false once the trainer is gone or stopping
            let forward = |events: Vec<StageEvent>| {
                for ev in events {
                    match ev {
                        StageEvent::Set(set) => {
                            if set_tx.send(*set).is_err() || stop.load(Ordering::Relaxed) {
                                return false;
                            }
                        }
                        StageEvent::Lost(_) => {
                            dropped.fetch_add(1, Ordering::Relaxed);
                        }
                    }
                }
                true
            };
            for fr in frame_rx {
                if !forward(stage.push(fr)) {
                    return;
                }
            }
            // the replay's end closed the channel: the sync publishes what it still holds
            forward(stage.finish());
        })?;
    Ok(set_rx)
}

/// Replays the feed's frames at `cfg.rate_fps` through ingest and the bridge stage and
/// trains until `stop` is set or `duration` has passed.
pub fn run_bag_feed(
    feed: BagFeed,
    cfg: &ReconNodeConfig,
    stop: &AtomicBool,
    duration: Option<Duration>,
    live: &ReconLive,
) -> Result<Engine<SplatBackend>, ReconError> {
    let chain_stop = Arc::new(AtomicBool::new(false));
    let dropped = Arc::new(AtomicU64::new(0));
    let sets = spawn_replay_chain(feed.scene, cfg, chain_stop.clone(), dropped.clone())
        .map_err(|e| ReconError::Config(format!("starting the replay: {e}")))?;
    let r = run_sets(
        feed.trainer,
        &sets,
        &|| Vec::new(),
        &dropped,
        cfg,
        stop,
        duration,
        live,
    );
    chain_stop.store(true, Ordering::Relaxed);
    r
}

/// The one training loop: takes the prepared sets waiting in `sets` between steps
/// (admitted by `cfg.admit_hz`), trains, publishes snapshots, checkpoints; until `stop` or
/// `duration`. `rendered` hands over the renders answered since its last call (snapshot
/// step, wall clock) for the latency figures; `dropped` counts what the chain before lost.
#[allow(clippy::too_many_arguments)]
pub fn run_sets(
    mut trainer: Trainer,
    sets: &dyn SetSource,
    rendered: &dyn Fn() -> Vec<(u64, i64)>,
    dropped: &AtomicU64,
    cfg: &ReconNodeConfig,
    stop: &AtomicBool,
    duration: Option<Duration>,
    live: &ReconLive,
) -> Result<Engine<SplatBackend>, ReconError> {
    let t0 = Instant::now();
    let mut received = 0u64;
    let mut step_ms = 0.0f64;
    let every = cfg.snapshot_every.max(1);
    let mut last_save = Instant::now();
    let mut latency = super::latency::LatencyTracker::default();
    let mut add_ms = 0.0f64;
    let mut admission = Admission::new(cfg.admit_hz, cfg.admit_burst);
    // sets skipped because training was `max_untrained` frames behind
    let mut behind = 0u64;
    let save = |engine: &mut Engine<SplatBackend>| {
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
        for set in sets.take_ready() {
            let t = &set.timing;
            live.skipped_bridge_busy
                .fetch_max(t.skipped_busy, Ordering::Relaxed);
            live.skipped_bridge_warmup
                .fetch_max(t.skipped_warmup, Ordering::Relaxed);
            if sets.may_skip()
                && cfg.max_untrained > 0
                && trainer.engine.untrained_frames() >= cfg.max_untrained
            {
                behind += 1;
                tracing::debug!(
                    "set {} skipped: {} frames not trained yet (max_untrained)",
                    set.index,
                    cfg.max_untrained
                );
                continue;
            }
            if !admission.admit(set.stamp_ns) {
                live.skipped_admission.fetch_add(1, Ordering::Relaxed);
                tracing::debug!(
                    "set {} not admitted: {} sets/s on average, bursts of {} (--admit-hz, --admit-burst)",
                    set.index,
                    cfg.admit_hz,
                    cfg.admit_burst
                );
                continue;
            }
            // a set the engine refuses is lost on its own; the node goes on
            let t_add = Instant::now();
            let (index, timing, rig) = (set.index, set.timing.clone(), set.rig.clone());
            let added = trainer.add(set, cfg);
            let ms = t_add.elapsed().as_secs_f64() * 1e3;
            add_ms = if add_ms == 0.0 {
                ms
            } else {
                0.9 * add_ms + 0.1 * ms
            };
            live.add_ms_bits.store(add_ms.to_bits(), Ordering::Relaxed);
            if let Err(e) = added {
                tracing::warn!("set {index} not used: {e}");
                dropped.fetch_add(1, Ordering::Relaxed);
                continue;
            }
            live.rig.get_or_init(|| rig);
            latency.added(index, &timing);
            live.static_scene
                .store(timing.static_scene, Ordering::Relaxed);
            live.static_age_bits
                .store(timing.static_age_s.to_bits(), Ordering::Relaxed);
            received += 1;
            live.frames_received.store(received, Ordering::Relaxed);
        }
        live.skipped_recon_busy
            .store(sets.replaced() + behind, Ordering::Relaxed);
        live.frames_dropped
            .store(dropped.load(Ordering::Relaxed), Ordering::Relaxed);
        for (step, at) in rendered() {
            latency.rendered(step, at);
        }
        let engine = &mut trainer.engine;
        if engine.frames() == 0 {
            std::thread::sleep(Duration::from_millis(5));
            continue;
        }
        let t = Instant::now();
        let rep = engine.step()?;
        let ms = t.elapsed().as_secs_f64() * 1e3;
        step_ms = if step_ms == 0.0 {
            ms
        } else {
            0.9 * step_ms + 0.1 * ms
        };
        let steps = engine.steps();
        if steps.is_multiple_of(every) || steps == 1 {
            engine.publish();
        }
        latency.stepped(steps, &rep.frames_drawn, super::bridge::wall_ns());
        live.frames_trained
            .store(latency.trained, Ordering::Relaxed);
        *live.latency.lock().unwrap_or_else(|e| e.into_inner()) =
            LatencyFigures::of(&latency.windows);
        live.latency_ms_bits
            .store(latency.newest_model_ms.to_bits(), Ordering::Relaxed);
        live.steps.store(steps, Ordering::Relaxed);
        live.gaussians
            .store(engine.num_gaussians() as u64, Ordering::Relaxed);
        if let (Some((lo, hi)), Some(map)) = (engine.time_range(), trainer.time_map.get()) {
            let ns = |t: f32| map.stamp_ns(t as f64).max(0.0) as u64;
            live.window_start_ns.store(ns(lo), Ordering::Relaxed);
            live.window_end_ns.store(ns(hi), Ordering::Relaxed);
        }
        live.frames_in_window
            .store(engine.frames() as u64, Ordering::Relaxed);
        live.loss_bits.store(rep.loss.to_bits(), Ordering::Relaxed);
        live.step_ms_bits
            .store(step_ms.to_bits(), Ordering::Relaxed);
        if last_save.elapsed().as_secs_f64() >= cfg.checkpoint_every_s {
            save(engine);
            last_save = Instant::now();
        }
    }
    let mut engine = trainer.engine;
    engine.publish();
    if engine.steps() > 0 {
        save(&mut engine);
    }
    Ok(engine)
}

/// The admission policy of [`ReconNodeConfig::admit_hz`]: a token bucket refilled by
/// stream time (stamps), so a replay at any speed admits the same sets.
#[derive(Clone, Debug)]
pub struct Admission {
    rate_hz: f64,
    burst: f64,
    tokens: f64,
    last_ns: Option<i64>,
}

impl Admission {
    /// `rate_hz` ≤ 0 or non-finite: every set.
    pub fn new(rate_hz: f64, burst: f64) -> Self {
        let burst = if burst.is_finite() {
            burst.max(1.0)
        } else {
            1.0
        };
        Self {
            rate_hz: if rate_hz.is_finite() { rate_hz } else { 0.0 },
            burst,
            tokens: burst,
            last_ns: None,
        }
    }

    /// Whether the set stamped `stamp_ns` enters the model.
    pub fn admit(&mut self, stamp_ns: i64) -> bool {
        if self.rate_hz <= 0.0 {
            return true;
        }
        if let Some(l) = self.last_ns {
            let dt = stamp_ns.saturating_sub(l).max(0) as f64 * 1e-9;
            self.tokens = (self.tokens + dt * self.rate_hz).min(self.burst);
        }
        self.last_ns = Some(self.last_ns.map_or(stamp_ns, |l| l.max(stamp_ns)));
        if self.tokens >= 1.0 {
            self.tokens -= 1.0;
            true
        } else {
            false
        }
    }
}

/// The snapshot handle and time mapping the render side needs from a feed.
pub fn render_side(trainer: &Trainer) -> (SnapshotCell, TimeMapCell) {
    (trainer.engine.snapshots(), trainer.time_map.clone())
}

#[cfg(test)]
mod admission_tests {
    use super::Admission;

    #[test]
    fn the_bucket_admits_a_burst_then_the_rate_by_stream_time() {
        let ms = 1_000_000i64;
        // 10 fps for 10 s, 5 per second on average, bursts of 4
        let mut a = Admission::new(5.0, 4.0);
        let admitted: Vec<bool> = (0..100).map(|k| a.admit(k * 100 * ms)).collect();
        assert!(admitted[..4].iter().all(|x| *x), "the burst enters whole");
        let n = admitted.iter().filter(|x| **x).count();
        // 4 at once, then 5/s over the remaining 9.9 s: 4 + 49 (±1 for the phase)
        assert!((52..=54).contains(&n), "{n} of 100 admitted");
        // the second half admits every other set exactly
        let late: Vec<bool> = admitted[60..70].to_vec();
        assert_eq!(late.iter().filter(|x| **x).count(), 5, "{late:?}");
        // a short clip within the burst enters whole; rate 0 admits everything
        let mut a = Admission::new(5.0, 20.0);
        assert!((0..10).all(|k| a.admit(k * 100 * ms)));
        let mut all = Admission::new(0.0, 1.0);
        assert!((0..50).all(|k| all.admit(k * ms)));
        // stamps that go back do not refill the bucket
        let mut a = Admission::new(1.0, 1.0);
        assert!(a.admit(10_000 * ms));
        assert!(!a.admit(0));
        assert!(!a.admit(10_500 * ms));
        assert!(a.admit(11_000 * ms));
    }
}
