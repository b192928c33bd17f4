//! The bridge node's logic: the cameras' [`IngestedFrame`]s are synchronised into frame sets
//! ([`crate::sync::CameraSync`], message_filters' ApproximateTime), each set gets its
//! cross-location depth and its bridge panoramas (MVBM), and goes out as a
//! [`PreparedSet`] for the reconstruction node. Transport-free, like every node here.
//!
//! The rig (camera poses, bridge plan) is fixed by the first complete set: cameras on
//! poles do not move. A later frame whose pose differs by more than
//! [`RIG_TOLERANCE_M`] is reported once per camera and the planned pose kept.
//! A set with a silent camera goes on with the cameras present: depth over those, only
//! the bridges whose two endpoints are present.
//!
//! Two parts, so that a node can keep reading frames while a set is prepared:
//! [`SetSync`] (cheap: the ApproximateTime policy) and [`SetPreparer`] (depth and
//! bridges). By default the preparer reuses the rig's static scene
//! ([`super::static_scene`]): after a warm-up of a few frames, a set costs only what its
//! moving things cost. Sets that arrive before the first static scene is ready wait in a
//! bounded warm-up buffer (oldest out, counted); [`BridgeStage`] chains both in one
//! thread for offline use and tests.

use std::collections::VecDeque;
use std::sync::Arc;

use super::static_scene::{
    set_bridges_from_static, set_depth_from_static, StaticCache, StaticSceneConfig,
};
use crate::bridge::{BridgeView, DepthWarpSynthesizer, ViewSynthesizer};
use crate::depth::{DepthMap, DepthProvider, SphericalSweepStereo};
use crate::geometry::{Erp, Pose};
use crate::img::ImageF32;
use crate::method::{
    set_bridges, set_depth_with_history, MethodConfig, MethodError, RigGeometry, RigPlan, SetImages,
};
use crate::sync::{CameraCounts, CameraEvent, CameraSync, SyncConfig, SyncError};

use super::ingest::IngestedFrame;

/// A pose change (metres) above which a camera is reported as moved.
pub const RIG_TOLERANCE_M: f64 = 0.05;

/// One synchronised, prepared frame set.
#[derive(Clone, Debug)]
pub struct PreparedSet {
    /// Sequence number of the set (0, 1, …).
    pub index: u64,
    /// Set time (mean of its members' stamps, ns).
    pub stamp_ns: i64,
    /// The rig the set was made in (every camera's pose, also absent ones, and the
    /// bridges that `bridges` index), as planned from the first complete set: shared by
    /// every set of the plan, and sent once between nodes (`/stitch4d/rig_plan`).
    pub rig: Arc<RigGeometry>,
    /// Rig indices of the cameras present, ascending, and their panoramas and masks.
    pub cameras: Vec<usize>,
    pub rgb: Vec<ImageF32>,
    pub masks: Vec<ImageF32>,
    /// One depth map per present camera.
    pub depth: Vec<DepthMap>,
    /// (bridge index in the plan, bridge panorama), in plan order.
    pub bridges: Vec<(usize, BridgeView)>,
    /// Where the set's time went and what it was made from.
    pub timing: SetTiming,
}

/// Wall-clock times (ns since the Unix epoch, this host's clock; 0: unknown) of one set
/// on its way, and what its depth came from: the latency figures of the suite
/// (`nodes::latency`).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SetTiming {
    /// Ingest received the newest member's image.
    pub received_ns: i64,
    /// Ingest published the last member.
    pub ingest_published_ns: i64,
    /// The bridge node published the set.
    pub bridge_published_ns: i64,
    /// The static scene whose depth and bridges the set used (its generation; 0: the
    /// set's own stereo and warp) and its age: the set's stamp minus the newest frame the
    /// static scene's backgrounds came from (s).
    pub static_scene: u64,
    pub static_age_s: f64,
    /// Sets the bridge stage had skipped until this one, by reason (cumulative): taken
    /// over by a newer set while the preparation was busy, and pushed out of the full
    /// warm-up buffer.
    pub skipped_busy: u64,
    pub skipped_warmup: u64,
}

pub use super::runtime::wall_ns;

/// Settings of the frame-set stage.
#[derive(Clone, Debug)]
pub struct BridgeStageConfig {
    /// Camera names, rig order.
    pub cameras: Vec<String>,
    pub sync: SyncConfig,
    /// The method's settings (bridge plan: `bridges_per_segment`, `bridge_offset_m`).
    pub method: MethodConfig,
    /// Whether to synthesize bridges (methods without bridge views skip MVBM).
    pub with_bridges: bool,
    /// Camera height above the ground (metres) for the depth's ground prior.
    pub camera_height_m: Option<f64>,
    /// The static-scene cache (on by default).
    pub static_scene: StaticSceneConfig,
    /// Bytes of frame sets the warm-up buffer holds at most before the first static scene
    /// is ready (oldest out, counted; default 128 MiB: 160 sets of 2 × 256×128).
    pub warmup_bytes: usize,
}

/// Default of `BridgeStageConfig::warmup_bytes`.
pub const DEFAULT_WARMUP_BYTES: usize = 128 << 20;

/// What the stage reports besides sets.
#[derive(Debug)]
pub enum StageEvent {
    Set(Box<PreparedSet>),
    /// A frame or a set that was not used, and why (already logged).
    Lost(String),
}

/// A synchronised set, before preparation: its stamp and its members (rig order).
#[derive(Clone, Debug)]
pub struct SyncedSet {
    pub stamp_ns: i64,
    pub members: Vec<IngestedFrame>,
}

impl SyncedSet {
    /// Bytes of image data it holds.
    pub fn bytes(&self) -> usize {
        self.members
            .iter()
            .map(|m| 4 * (m.rgb.data.len() + m.mask.data.len()))
            .sum()
    }
}

/// What the sync reports.
#[derive(Debug)]
pub enum SyncEvent {
    Set(SyncedSet),
    /// A frame that was not used, and why (already logged).
    Lost(String),
}

/// Camera frames → synchronised sets (message_filters' ApproximateTime over named
/// cameras, `sync::CameraSync`).
pub struct SetSync {
    names: Vec<String>,
    sync: CameraSync<IngestedFrame>,
}

impl SetSync {
    pub fn new(cameras: Vec<String>, cfg: SyncConfig) -> Result<Self, SyncError> {
        Ok(Self {
            sync: CameraSync::new(cameras.clone(), cfg)?,
            names: cameras,
        })
    }

    /// Per-camera sync counts.
    pub fn counts(&self) -> &[CameraCounts] {
        self.sync.counts()
    }

    /// Adds one camera frame; returns the sets it completed and what was lost.
    pub fn push(&mut self, frame: IngestedFrame) -> Vec<SyncEvent> {
        let (camera, stamp) = (frame.camera, frame.stamp_ns);
        match self.sync.add(camera, stamp, frame) {
            Ok(e) => self.handle(e),
            Err(e) => {
                let m = format!("frame of camera {camera} at {stamp} ns refused: {e}");
                tracing::warn!("{m}");
                vec![SyncEvent::Lost(m)]
            }
        }
    }

    /// The input has ended: the set the sync still holds comes out.
    pub fn finish(&mut self) -> Vec<SyncEvent> {
        let e = self.sync.finish();
        self.handle(e)
    }

    fn handle(&mut self, events: Vec<CameraEvent<IngestedFrame>>) -> Vec<SyncEvent> {
        let mut out = Vec::new();
        for ev in events {
            match ev {
                CameraEvent::Set(set) => out.push(SyncEvent::Set(SyncedSet {
                    stamp_ns: set.stamp,
                    members: set.members.into_iter().flatten().map(|m| m.1).collect(),
                })),
                CameraEvent::Dropped {
                    camera,
                    stamp,
                    reason,
                    ..
                } => {
                    let m = format!(
                        "frame of {} at {stamp} ns not synchronised: {reason:?}",
                        self.names[camera]
                    );
                    tracing::debug!("{m}");
                    out.push(SyncEvent::Lost(m));
                }
                CameraEvent::Silent { camera, .. } => {
                    tracing::warn!(
                        "camera {} is silent; frame sets go on without it",
                        self.names[camera]
                    );
                }
                CameraEvent::Resumed { camera } => {
                    tracing::info!("camera {} is back", self.names[camera]);
                }
            }
        }
        out
    }
}

/// Synchronised sets → prepared sets: the rig plan (fixed by the first complete set),
/// depth and bridges, from the static scene when it is on and ready.
pub struct SetPreparer {
    cfg: BridgeStageConfig,
    plan: Option<Arc<RigPlan>>,
    /// The plan's geometry, what every prepared set carries.
    rig: Option<Arc<RigGeometry>>,
    moved_reported: Vec<bool>,
    depth: Arc<dyn DepthProvider>,
    synth: Box<dyn ViewSynthesizer>,
    /// The depth warp, when it is the synthesizer: the static scene keeps its bridges.
    warp: Option<DepthWarpSynthesizer>,
    statics: StaticCache,
    warmup: VecDeque<SyncedSet>,
    warmup_bytes: usize,
    first_stamp: Option<i64>,
    next_index: u64,
    sets_lost: u64,
    skipped_warmup: u64,
    /// Set by the caller: sets it skipped because this preparer was busy.
    pub skipped_busy: u64,
    /// The last prepared sets, newest first, bounded by `DepthProvider::history_frames`
    /// (per-set stereo only).
    history: VecDeque<SetImages>,
}

/// How a synthesizer is given to the preparer.
pub enum Synthesizer {
    /// The depth warp: with the static scene on, each bridge's static part is warped once.
    Warp(DepthWarpSynthesizer),
    /// Anything else (a remote view model), asked for every bridge of every set.
    Other(Box<dyn ViewSynthesizer>),
}

impl SetPreparer {
    pub fn new(cfg: BridgeStageConfig, depth: Arc<dyn DepthProvider>, synth: Synthesizer) -> Self {
        let (warp, synth): (Option<DepthWarpSynthesizer>, Box<dyn ViewSynthesizer>) = match synth {
            Synthesizer::Warp(w) => (Some(w.clone()), Box::new(w)),
            Synthesizer::Other(s) => (None, s),
        };
        Self {
            moved_reported: vec![false; cfg.cameras.len()],
            statics: StaticCache::new(cfg.static_scene.clone(), cfg.cameras.len()),
            cfg,
            plan: None,
            rig: None,
            depth,
            synth,
            warp,
            warmup: VecDeque::new(),
            warmup_bytes: 0,
            first_stamp: None,
            next_index: 0,
            sets_lost: 0,
            skipped_warmup: 0,
            skipped_busy: 0,
            history: VecDeque::new(),
        }
    }

    /// The rig plan, once the first complete set has fixed it.
    pub fn plan(&self) -> Option<&RigPlan> {
        self.plan.as_deref()
    }

    /// Sets that were synchronised but could not be prepared.
    pub fn sets_lost(&self) -> u64 {
        self.sets_lost
    }

    /// Sets pushed out of the full warm-up buffer.
    pub fn skipped_warmup(&self) -> u64 {
        self.skipped_warmup
    }

    /// Sets waiting for the first static scene.
    pub fn waiting(&self) -> usize {
        self.warmup.len()
    }

    /// Takes one synchronised set; returns what could be prepared now (this set and the
    /// warm-up buffer once the static scene is ready).
    pub fn push(&mut self, set: SyncedSet) -> Vec<StageEvent> {
        let mut out = Vec::new();
        if let Err(m) = self.fix_rig(&set) {
            self.sets_lost += 1;
            tracing::warn!("{m}");
            out.push(StageEvent::Lost(m));
            return out;
        }
        if self.cfg.static_scene.enabled {
            if let Some(plan) = self.plan.clone() {
                let images = images_of(&set, 0.0);
                self.statics.observe(
                    &plan,
                    &images,
                    set.stamp_ns,
                    &self.depth,
                    self.warp.as_ref(),
                );
            }
        }
        self.warmup_bytes += set.bytes();
        self.warmup.push_back(set);
        while self.warmup_bytes > self.cfg.warmup_bytes && self.warmup.len() > 1 {
            if let Some(old) = self.warmup.pop_front() {
                self.warmup_bytes -= old.bytes();
                self.skipped_warmup += 1;
                tracing::warn!(
                    "set at {} ns skipped: the warm-up buffer is full ({} MiB) before the static scene is ready",
                    old.stamp_ns,
                    self.cfg.warmup_bytes >> 20
                );
            }
        }
        self.poll_into(&mut out);
        out
    }

    /// Prepares what waits once the static scene is ready (call between sets).
    pub fn poll(&mut self) -> Vec<StageEvent> {
        let mut out = Vec::new();
        self.poll_into(&mut out);
        out
    }

    /// The stream has ended: the static scene is built from what came (awaited), and every
    /// waiting set prepared.
    pub fn finish(&mut self) -> Vec<StageEvent> {
        if self.cfg.static_scene.enabled && !self.warmup.is_empty() {
            if let Some(plan) = self.plan.clone() {
                if self.statics.current().is_none() {
                    self.statics
                        .build_now(&plan, &self.depth, self.warp.as_ref());
                }
                self.statics.wait();
            }
        }
        let mut out = Vec::new();
        self.poll_into(&mut out);
        // the static scene could not be built: what waits is prepared set by set
        while let Some(set) = self.warmup.pop_front() {
            self.warmup_bytes -= set.bytes();
            self.prepare_into(set, None, &mut out);
        }
        out
    }

    fn poll_into(&mut self, out: &mut Vec<StageEvent>) {
        let scene = if self.cfg.static_scene.enabled {
            match self.statics.current() {
                Some(s) => Some(s),
                None => return,
            }
        } else {
            None
        };
        while let Some(set) = self.warmup.pop_front() {
            self.warmup_bytes -= set.bytes();
            self.prepare_into(set, scene.clone(), out);
        }
    }

    fn prepare_into(
        &mut self,
        set: SyncedSet,
        scene: Option<Arc<super::static_scene::StaticScene>>,
        out: &mut Vec<StageEvent>,
    ) {
        match self.prepare(set, scene) {
            Ok(p) => out.push(StageEvent::Set(Box::new(p))),
            Err(m) => {
                self.sets_lost += 1;
                tracing::warn!("{m}");
                out.push(StageEvent::Lost(m));
            }
        }
    }

    /// Plans the rig from the first complete set; reports cameras that moved.
    fn fix_rig(&mut self, set: &SyncedSet) -> Result<(), String> {
        let stamp = set.stamp_ns;
        if self.plan.is_none() {
            if set.members.len() < self.cfg.cameras.len() {
                return Err(format!(
                    "set at {stamp} ns lacks cameras before the rig is known; waiting for a complete set"
                ));
            }
            let poses: Vec<Pose> = set.members.iter().map(|m| m.pose).collect();
            let erp = Erp::new(set.members[0].rgb.width, set.members[0].rgb.height);
            let plan = RigPlan::new(
                poses,
                erp,
                self.cfg.camera_height_m,
                &self.cfg.method,
                self.cfg.with_bridges,
            )
            .map_err(|e| format!("cannot plan the rig: {e}"))?;
            tracing::info!(
                "rig fixed: {} cameras, {} bridges, panoramas {}x{}",
                plan.num_cameras(),
                plan.bridges.len(),
                erp.width,
                erp.height
            );
            self.rig = Some(Arc::new(plan.geometry()));
            self.plan = Some(Arc::new(plan));
        }
        let Some(plan) = self.plan.as_ref() else {
            return Err("no rig plan".into());
        };
        for m in &set.members {
            let planned = plan.poses[m.camera].translation;
            if m.pose.translation.distance(planned) > RIG_TOLERANCE_M
                && !self.moved_reported[m.camera]
            {
                self.moved_reported[m.camera] = true;
                tracing::warn!(
                    "camera {} moved {:.2} m from its planned pose; the plan is kept",
                    self.cfg.cameras[m.camera],
                    m.pose.translation.distance(planned)
                );
            }
        }
        Ok(())
    }

    /// Depth and bridges of one synchronised set: from the static scene when given, else
    /// the set's own stereo and synthesizer.
    fn prepare(
        &mut self,
        set: SyncedSet,
        scene: Option<Arc<super::static_scene::StaticScene>>,
    ) -> Result<PreparedSet, String> {
        let stamp = set.stamp_ns;
        let (Some(plan), Some(rig)) = (self.plan.clone(), self.rig.clone()) else {
            return Err(format!("set at {stamp} ns: no rig plan"));
        };
        let first = *self.first_stamp.get_or_insert(stamp);
        let index = self.next_index;
        let timing = SetTiming {
            received_ns: set.members.iter().map(|m| m.received_ns).max().unwrap_or(0),
            ingest_published_ns: set
                .members
                .iter()
                .map(|m| m.published_ns)
                .max()
                .unwrap_or(0),
            bridge_published_ns: 0,
            static_scene: scene.as_ref().map_or(0, |s| s.generation),
            static_age_s: scene
                .as_ref()
                .map_or(0.0, |s| stamp.saturating_sub(s.to_stamp_ns) as f64 * 1e-9),
            skipped_busy: self.skipped_busy,
            skipped_warmup: self.skipped_warmup,
        };
        // seconds since the first set: carried to a temporal synthesizer only; the
        // reconstruction node maps stamps to model time itself
        let images = images_of_owned(set, stamp.saturating_sub(first) as f32 * 1e-9);
        let err = |e: MethodError| format!("set {index} at {stamp} ns: {e}");
        let (depth, bridges) = match (&scene, &self.warp) {
            (Some(scene), warp) => {
                images.validate(&plan).map_err(err)?;
                let depth = set_depth_from_static(&plan, scene, &images);
                let bridges = match warp {
                    Some(w) if self.cfg.with_bridges => {
                        set_bridges_from_static(&plan, scene, &images, &depth, w)
                            .map_err(|e| format!("set {index} at {stamp} ns: {e}"))?
                    }
                    _ => set_bridges(&plan, &images, &depth, self.synth.as_ref()).map_err(err)?,
                };
                (depth, bridges)
            }
            (None, _) => {
                let earlier: Vec<&SetImages> = self.history.iter().collect();
                let depth = set_depth_with_history(
                    &plan,
                    &images,
                    &earlier,
                    index as usize,
                    self.depth.as_ref(),
                )
                .map_err(err)?;
                let bridges =
                    set_bridges(&plan, &images, &depth, self.synth.as_ref()).map_err(err)?;
                (depth, bridges)
            }
        };
        self.next_index += 1;
        let keep = if scene.is_some() {
            0
        } else {
            self.depth.history_frames()
        };
        if keep > 0 {
            self.history.push_front(images.clone());
            self.history.truncate(keep);
        }
        Ok(PreparedSet {
            index,
            stamp_ns: stamp,
            rig,
            cameras: images.cameras,
            rgb: images.rgb,
            masks: images.masks,
            depth,
            bridges,
            timing,
        })
    }
}

fn images_of(set: &SyncedSet, time: f32) -> SetImages {
    SetImages {
        cameras: set.members.iter().map(|m| m.camera).collect(),
        rgb: set.members.iter().map(|m| m.rgb.clone()).collect(),
        masks: set.members.iter().map(|m| m.mask.clone()).collect(),
        time,
    }
}

fn images_of_owned(set: SyncedSet, time: f32) -> SetImages {
    let mut images = SetImages {
        cameras: Vec::with_capacity(set.members.len()),
        time,
        rgb: Vec::with_capacity(set.members.len()),
        masks: Vec::with_capacity(set.members.len()),
    };
    for m in set.members {
        images.cameras.push(m.camera);
        images.rgb.push(m.rgb);
        images.masks.push(m.mask);
    }
    images
}

/// Sync and preparation chained in one thread (offline chains and tests): the static
/// scene is built inline, so every set comes out, in order.
pub struct BridgeStage {
    sync: SetSync,
    prep: SetPreparer,
}

impl BridgeStage {
    /// With the default depth (cross-location stereo) and synthesizer (the depth warp
    /// with the method's settings).
    pub fn new(cfg: BridgeStageConfig) -> Result<Self, SyncError> {
        let synth = cfg.method.synthesizer();
        Self::with(
            cfg,
            Arc::new(SphericalSweepStereo::default()),
            Synthesizer::Warp(synth),
        )
    }

    pub fn with(
        mut cfg: BridgeStageConfig,
        depth: Arc<dyn DepthProvider>,
        synth: Synthesizer,
    ) -> Result<Self, SyncError> {
        cfg.static_scene.background_thread = false;
        Ok(Self {
            sync: SetSync::new(cfg.cameras.clone(), cfg.sync.clone())?,
            prep: SetPreparer::new(cfg, depth, synth),
        })
    }

    /// The rig plan, once the first complete set has fixed it.
    pub fn plan(&self) -> Option<&RigPlan> {
        self.prep.plan()
    }

    /// Per-camera sync counts.
    pub fn counts(&self) -> &[CameraCounts] {
        self.sync.counts()
    }

    /// Sets that were synchronised but could not be prepared.
    pub fn sets_lost(&self) -> u64 {
        self.prep.sets_lost()
    }

    /// Adds one camera frame; returns the sets it completed and anything lost.
    pub fn push(&mut self, frame: IngestedFrame) -> Vec<StageEvent> {
        let events = self.sync.push(frame);
        self.handle(events)
    }

    /// The input has ended: the sync publishes the set it still holds (a live stream
    /// would have completed it with the next frame), and every waiting set is prepared.
    pub fn finish(&mut self) -> Vec<StageEvent> {
        let events = self.sync.finish();
        let mut out = self.handle(events);
        out.extend(self.prep.finish());
        out
    }

    fn handle(&mut self, events: Vec<SyncEvent>) -> Vec<StageEvent> {
        let mut out = Vec::new();
        for ev in events {
            match ev {
                SyncEvent::Set(s) => out.extend(self.prep.push(s)),
                SyncEvent::Lost(m) => out.push(StageEvent::Lost(m)),
            }
        }
        out
    }
}
