//! The bridge node's logic: the cameras' [`CameraFrame`]s are synchronised into frame sets
//! ([`crate::sync::CameraSync`], message_filters' ApproximateTime), each set gets its
//! cross-location depth and its bridge panoramas (MVBM), and goes out as a
//! [`PreparedSet`] for the reconstruction node. Transport-free, like every node here.
//!
//! The rig (camera poses, bridge plan) is fixed by the first complete set: cameras on
//! poles do not move. A later frame whose pose differs by more than
//! [`RIG_TOLERANCE_M`] is reported once per camera and the planned pose kept.
//! A set with a silent camera goes on with the cameras present: depth over those, only
//! the bridges whose two endpoints are present.

use crate::bridge::{BridgeView, ViewSynthesizer};
use crate::depth::DepthMap;
use crate::geometry::{Erp, Pose};
use crate::img::ImageF32;
use crate::method::{
    set_bridges, set_depth_with_history, FrameDepth, MethodConfig, MethodError, RigPlan, SetImages,
    StereoDepth,
};
use crate::sync::{CameraCounts, CameraEvent, CameraSync, SyncConfig, SyncError};

use super::ingest::CameraFrame;

/// A pose change (metres) above which a camera is reported as moved.
pub const RIG_TOLERANCE_M: f64 = 0.05;

/// One synchronised, prepared frame set.
#[derive(Clone, Debug)]
pub struct PreparedSet {
    /// Sequence number of the set (0, 1, …).
    pub index: u64,
    /// Set time (mean of its members' stamps, ns).
    pub stamp_ns: i64,
    /// The rig's poses (every camera, also absent ones), as planned from the first set.
    pub rig_poses: Vec<Pose>,
    /// Rig indices of the cameras present, ascending, and their panoramas and masks.
    pub cameras: Vec<usize>,
    pub rgb: Vec<ImageF32>,
    pub masks: Vec<ImageF32>,
    /// One depth map per present camera.
    pub depth: Vec<DepthMap>,
    /// (bridge index in the plan, bridge panorama), in plan order.
    pub bridges: Vec<(usize, BridgeView)>,
}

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
}

/// What the stage reports besides sets.
#[derive(Debug)]
pub enum StageEvent {
    Set(Box<PreparedSet>),
    /// A frame or a set that was not used, and why (already logged).
    Lost(String),
}

/// Frame sets from camera frames: sync, depth, bridges.
pub struct BridgeStage {
    cfg: BridgeStageConfig,
    sync: CameraSync<CameraFrame>,
    plan: Option<RigPlan>,
    moved_reported: Vec<bool>,
    depth: Box<dyn FrameDepth>,
    synth: Box<dyn ViewSynthesizer>,
    first_stamp: Option<i64>,
    next_index: u64,
    sets_lost: u64,
    /// The last prepared sets, newest first, bounded by `FrameDepth::history_frames`.
    history: std::collections::VecDeque<SetImages>,
}

impl BridgeStage {
    /// With the default depth (cross-location stereo) and synthesizer (the depth warp
    /// with the method's settings).
    pub fn new(cfg: BridgeStageConfig) -> Result<Self, SyncError> {
        let synth = cfg.method.synthesizer();
        Self::with(cfg, Box::new(StereoDepth::default()), Box::new(synth))
    }

    pub fn with(
        cfg: BridgeStageConfig,
        depth: Box<dyn FrameDepth>,
        synth: Box<dyn ViewSynthesizer>,
    ) -> Result<Self, SyncError> {
        let sync = CameraSync::new(cfg.cameras.clone(), cfg.sync.clone())?;
        Ok(Self {
            moved_reported: vec![false; cfg.cameras.len()],
            cfg,
            sync,
            plan: None,
            depth,
            synth,
            first_stamp: None,
            next_index: 0,
            sets_lost: 0,
            history: std::collections::VecDeque::new(),
        })
    }

    /// The rig plan, once the first complete set has fixed it.
    pub fn plan(&self) -> Option<&RigPlan> {
        self.plan.as_ref()
    }

    /// Per-camera sync counts.
    pub fn counts(&self) -> &[CameraCounts] {
        self.sync.counts()
    }

    /// Sets that were synchronised but could not be prepared.
    pub fn sets_lost(&self) -> u64 {
        self.sets_lost
    }

    /// Adds one camera frame; returns the sets it completed and anything lost.
    pub fn push(&mut self, frame: CameraFrame) -> Vec<StageEvent> {
        let (camera, stamp) = (frame.camera, frame.stamp_ns);
        let events = match self.sync.add(camera, stamp, frame) {
            Ok(e) => e,
            Err(e) => {
                let m = format!("frame of camera {camera} at {stamp} ns refused: {e}");
                tracing::warn!("{m}");
                return vec![StageEvent::Lost(m)];
            }
        };
        self.handle(events)
    }

    /// The input has ended: the sync publishes the set it still holds (a live stream
    /// would have completed it with the next frame), then nothing more comes.
    pub fn finish(&mut self) -> Vec<StageEvent> {
        let events = self.sync.finish();
        self.handle(events)
    }

    fn handle(&mut self, events: Vec<CameraEvent<CameraFrame>>) -> Vec<StageEvent> {
        let mut out = Vec::new();
        for ev in events {
            match ev {
                CameraEvent::Set(set) => match self.prepare(set) {
                    Ok(Some(p)) => out.push(StageEvent::Set(Box::new(p))),
                    Ok(None) => {}
                    Err(m) => {
                        self.sets_lost += 1;
                        tracing::warn!("{m}");
                        out.push(StageEvent::Lost(m));
                    }
                },
                CameraEvent::Dropped {
                    camera,
                    stamp,
                    reason,
                    ..
                } => {
                    let m = format!(
                        "frame of {} at {stamp} ns not synchronised: {reason:?}",
                        self.cfg.cameras[camera]
                    );
                    tracing::debug!("{m}");
                    out.push(StageEvent::Lost(m));
                }
                CameraEvent::Silent { camera, .. } => {
                    tracing::warn!(
                        "camera {} is silent; frame sets go on without it",
                        self.cfg.cameras[camera]
                    );
                }
                CameraEvent::Resumed { camera } => {
                    tracing::info!("camera {} is back", self.cfg.cameras[camera]);
                }
            }
        }
        out
    }

    /// Depth and bridges of one synchronised set. `Ok(None)`: waiting for the first
    /// complete set to fix the rig.
    fn prepare(
        &mut self,
        set: crate::sync::FrameSet<CameraFrame>,
    ) -> Result<Option<PreparedSet>, String> {
        let stamp = set.stamp;
        let members: Vec<CameraFrame> = set.members.into_iter().flatten().map(|m| m.1).collect();
        if self.plan.is_none() {
            if members.len() < self.cfg.cameras.len() {
                return Err(format!(
                    "set at {stamp} ns lacks cameras before the rig is known; waiting for a complete set"
                ));
            }
            let poses: Vec<Pose> = members.iter().map(|m| m.pose).collect();
            let erp = Erp::new(members[0].rgb.width, members[0].rgb.height);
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
            self.plan = Some(plan);
        }
        let Some(plan) = self.plan.as_ref() else {
            return Ok(None);
        };
        for m in &members {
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
        let first = *self.first_stamp.get_or_insert(stamp);
        let index = self.next_index;
        let mut images = SetImages {
            cameras: Vec::with_capacity(members.len()),
            // seconds since the first set: carried to a temporal synthesizer only; the
            // reconstruction node maps stamps to model time itself
            time: (stamp.saturating_sub(first)) as f32 * 1e-9,
            rgb: Vec::with_capacity(members.len()),
            masks: Vec::with_capacity(members.len()),
        };
        for m in members {
            images.cameras.push(m.camera);
            images.rgb.push(m.rgb);
            images.masks.push(m.mask);
        }
        let err = |e: MethodError| format!("set {index} at {stamp} ns: {e}");
        let earlier: Vec<&SetImages> = self.history.iter().collect();
        let depth =
            set_depth_with_history(plan, &images, &earlier, index as usize, self.depth.as_ref())
                .map_err(err)?;
        let bridges = set_bridges(plan, &images, &depth, self.synth.as_ref()).map_err(err)?;
        self.next_index += 1;
        let keep = self.depth.history_frames();
        if keep > 0 {
            self.history.push_front(images.clone());
            self.history.truncate(keep);
        }
        Ok(Some(PreparedSet {
            index,
            stamp_ns: stamp,
            rig_poses: plan.poses.clone(),
            cameras: images.cameras,
            rgb: images.rgb,
            masks: images.masks,
            depth,
            bridges,
        }))
    }
}
