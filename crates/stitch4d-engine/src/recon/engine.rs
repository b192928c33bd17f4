//! Owns the engine: the optimised sets, their pools, one step, frames in while running,
//! the sliding window, snapshots and checkpoints.
//!
//! One step of one set (batch B; MVJOM's sampler, the Stitch4D paper's Sec. 3.3 made
//! concrete):
//! 1. Draw a frame of the pool uniformly; for each batch slot draw real (probability
//!    `real_fraction`, or its ramp's value at the step; always when the frame has no
//!    bridge views) or bridge, then a
//!    location uniformly among those with views of that kind at that frame, then one of
//!    its views uniformly.
//! 2. Per view: render, L = β·[(1−λ)·L1 + λ·(1−SSIM)] with the view's confidence as the
//!    per-pixel weight (`train::loss::view_loss`), backward of ∂L/∂Î / B; densification
//!    statistics from the per-view gradient (the 1/B undone, as gsplat's ×n_cameras).
//! 3. With an [`super::LossTerm::Inter`] term, every `every` steps one L_inter pair: a
//!    boundary of the [`Rig`], δ ~ U(0, δ_max), a viewing direction from the 20 view-set
//!    centre directions rotated by the segment's interpolated camera orientation; cameras
//!    at m − δ·n̂ and m + δ·n̂ with that orientation, both at the frame's time,
//!    L = λ_inter·γ(δ)·‖∇Î₁ − ∇Î₂‖₁; its gradient flows into both renders (render 1 is
//!    re-rendered before its backward: the backend keeps only the last forward's state).
//! 4. Adam on all groups, then the densification schedule (`train::densify`).
//!
//! Resume restores the model, Adam state, step count, densification round count, the
//! random stream and the window; the pool is refilled by the feeder (frames already seen
//! add no Gaussians again) and the densification statistics restart empty, so a resumed
//! run is deterministic but not bit-identical to an uninterrupted one unless the
//! checkpoint fell on a densification boundary.

use super::config::{EngineConfig, InterTerm, SetLayout};
use super::model::{PerLocationModel, Snapshot, SnapshotCell, TrainedModel};
use super::pool::{FrameInput, Observation, PoolFrame};
use super::stats::{SetStats, StepPhases, TrainStats};
use super::ReconError;
use crate::geometry::{view_set, Pinhole, PinholeCamera, Pose, ViewKind, ViewSetParams};
use crate::splat::{Appearance, Backend, Gaussians, Gradients, RenderOptions};
use crate::train::adam::Adam;
use crate::train::checkpoint::{self, Checkpoint};
use crate::train::densify::{Densifier, DensifyStats};
use crate::train::init::TimedPoint;
use crate::train::init::{
    camera_extent, gaussians_from_points, gaussians_from_points_among, most_isolated,
    select_isolated, PointGrid,
};
use crate::train::resident::{ResidentStep, ViewTarget};
use crate::train::seam::{gamma, Boundary};
use crate::util::Rng;
use glam::DQuat;
use serde::{Deserialize, Serialize};
use std::collections::VecDeque;
use std::path::Path;
use std::sync::Arc;
use std::time::Instant;

/// The camera rig: training camera poses in trajectory order and the boundaries between
/// consecutive locations (for the L_inter term).
#[derive(Clone, Debug, Default)]
pub struct Rig {
    pub camera_poses: Vec<Pose>,
    pub bounds: Vec<Boundary>,
}

/// What [`Engine::add_frame`] did.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct FrameAdded {
    pub observations: usize,
    /// Gaussians added from the frame's points (0 before the first step: those points
    /// go into the initial sets).
    pub gaussians_added: usize,
    /// Frames that left the window.
    pub frames_evicted: usize,
    /// Gaussians pruned because their temporal support ended before the window.
    pub gaussians_pruned: usize,
}

/// What [`Engine::train_to`] tells its caller around each step.
#[derive(Clone, Copy, Debug)]
pub enum StepEvent<'a> {
    /// A step is about to run; `steps` have been taken so far.
    Before { steps: u64 },
    /// A step has run.
    After(&'a StepReport),
}

/// What one engine step measured (summed over the sets).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct StepReport {
    /// Engine steps done after this one.
    pub step: u64,
    /// Step loss (mean batch reconstruction loss + L_inter), mean over the sets.
    pub loss: f64,
    /// L_inter of this step (0 without a pair).
    pub inter: f64,
    pub gaussians: usize,
    /// Ids of the frames this step trained (one per Gaussian set).
    pub frames_drawn: Vec<u64>,
    /// Where the step's time went.
    pub phases: StepPhases,
}

/// An optimised set after initialisation.
struct Optimised {
    model: Gaussians,
    adam: Adam,
    densifier: Densifier,
    extent: f64,
    grads: Gradients,
}

/// One Gaussian set with its own pool, random stream and statistics.
struct OptimSet {
    rng: Rng,
    pool: Vec<PoolFrame>,
    /// Points waiting for initialisation.
    pending: Vec<TimedPoint>,
    opt: Option<Optimised>,
    stats: SetStats,
    first_losses: Vec<f64>,
    last_losses: VecDeque<f64>,
}

impl OptimSet {
    /// `None`: the joint set; `Some(l)`: the per-location set of location l.
    fn location(&self) -> Option<usize> {
        self.stats.location
    }

    fn accepts(&self, o: &Observation) -> bool {
        match self.location() {
            None => true,
            Some(l) => !o.synthetic && o.location == l,
        }
    }

    fn views(&self) -> impl Iterator<Item = &Arc<Observation>> {
        // real views of every frame first, then bridge views (the order 3DGS's camera
        // extent and the reports see)
        (0..2).flat_map(move |k| {
            self.pool
                .iter()
                .flat_map(move |f| f.kinds[k].iter().flat_map(|l| l.views.iter()))
        })
    }
}

/// Checkpoint metadata of the engine (stored as the checkpoint's `config` JSON).
#[derive(Serialize, Deserialize)]
struct EngineState {
    engine: EngineConfig,
    steps: u64,
    densify_rounds: u32,
    rng_state: u64,
    newest_time: Option<f32>,
    last_point_frame: Option<u64>,
    stats: SetStatsState,
}

#[derive(Serialize, Deserialize)]
struct SetStatsState {
    first_losses: Vec<f64>,
    last_losses: Vec<f64>,
    inter_pairs: u64,
}

/// The reconstruction engine over backend `B` (see the module docs).
pub struct Engine<B: Backend<f32> + ResidentStep> {
    config: EngineConfig,
    backend: B,
    sets: Vec<OptimSet>,
    rig: Rig,
    steps: u64,
    newest_time: Option<f32>,
    /// Frames up to this id have contributed their points (to the initial set or as
    /// added Gaussians); their points are not used again (resume re-feeds them).
    last_point_frame: Option<u64>,
    snapshots: SnapshotCell,
    /// The set whose model and Adam state the backend holds on its device between steps
    /// (`train::resident`; always `None` on the CPU reference).
    resident: Option<usize>,
}

fn empty_snapshot() -> Snapshot {
    Snapshot {
        step: 0,
        time_range: None,
        frames: 0,
        model: None,
    }
}

impl<B: Backend<f32> + ResidentStep> Engine<B> {
    pub fn new(config: EngineConfig, backend: B) -> Result<Self, ReconError> {
        config.validate()?;
        let sets = match &config.layout {
            SetLayout::Joint => vec![(None, config.seed)],
            SetLayout::PerLocation(locs) => locs
                .iter()
                .map(|&l| (Some(l), config.seed.wrapping_add(l as u64 + 1)))
                .collect(),
        }
        .into_iter()
        .map(|(location, seed)| OptimSet {
            rng: Rng::new(seed),
            pool: Vec::new(),
            pending: Vec::new(),
            opt: None,
            stats: SetStats {
                location,
                ..SetStats::default()
            },
            first_losses: Vec::new(),
            last_losses: VecDeque::new(),
        })
        .collect();
        Ok(Self {
            config,
            backend,
            sets,
            rig: Rig::default(),
            steps: 0,
            newest_time: None,
            last_point_frame: None,
            snapshots: SnapshotCell::new(empty_snapshot()),
            resident: None,
        })
    }

    /// Brings the resident set's parameters and Adam moments to the host (a no-op on
    /// the CPU reference, and when the host is current).
    fn sync_host(&mut self) -> Result<(), ReconError> {
        if let Some(opt) = self
            .resident
            .and_then(|i| self.sets.get_mut(i))
            .and_then(|s| s.opt.as_mut())
        {
            self.backend
                .pull(&mut opt.model, &mut opt.adam, &mut opt.densifier.stats)?;
        }
        Ok(())
    }

    /// `sync_host`, then the backend forgets its copy: before the host edits a model or
    /// its optimiser state, or another set takes the device.
    fn release_resident(&mut self) -> Result<(), ReconError> {
        self.sync_host()?;
        if self.resident.take().is_some() {
            self.backend.release();
        }
        Ok(())
    }

    pub fn config(&self) -> &EngineConfig {
        &self.config
    }

    /// Sets the camera rig (poses and boundaries; needed by the L_inter term).
    pub fn set_rig(&mut self, rig: Rig) {
        self.rig = rig;
    }

    /// Engine steps done.
    pub fn steps(&self) -> u64 {
        self.steps
    }

    /// Whether the sets have been initialised (the first step, or [`Self::initialise`]).
    pub fn is_initialised(&self) -> bool {
        self.sets.iter().all(|s| s.opt.is_some())
    }

    /// Frames in the pool (the largest over the sets).
    pub fn frames(&self) -> usize {
        self.sets.iter().map(|s| s.pool.len()).max().unwrap_or(0)
    }

    /// Frames in the pool that no step has trained yet (the most of any set): how far
    /// training is behind its input.
    pub fn untrained_frames(&self) -> usize {
        self.sets
            .iter()
            .map(|s| s.pool.iter().filter(|f| f.draws == 0).count())
            .max()
            .unwrap_or(0)
    }

    /// Ids of the frames in the pool (ascending).
    pub fn frame_ids(&self) -> Vec<u64> {
        let mut ids: Vec<u64> = self
            .sets
            .iter()
            .flat_map(|s| s.pool.iter().map(|f| f.id))
            .collect();
        ids.sort_unstable();
        ids.dedup();
        ids
    }

    /// Model time range of the pool's frames.
    pub fn time_range(&self) -> Option<(f32, f32)> {
        let times = self.sets.iter().flat_map(|s| s.pool.iter().map(|f| f.time));
        times.fold(None, |acc, t| match acc {
            None => Some((t, t)),
            Some((a, b)) => Some((a.min(t), b.max(t))),
        })
    }

    pub fn num_gaussians(&self) -> usize {
        self.sets
            .iter()
            .filter_map(|s| s.opt.as_ref())
            .map(|o| o.model.len())
            .sum()
    }

    /// Bytes the engine holds: every set's parameters, Adam moments and gradient buffer
    /// (4 × the parameters) plus the pool's images and confidence maps (an observation in
    /// several sets' pools is counted once per set, an upper bound).
    pub fn memory_bytes(&self) -> usize {
        let params: usize = self
            .sets
            .iter()
            .filter_map(|s| s.opt.as_ref())
            .map(|o| {
                crate::splat::ParamGroup::ALL
                    .iter()
                    .map(|g| o.model.group(*g).len())
                    .sum::<usize>()
            })
            .sum();
        let images: usize = self
            .sets
            .iter()
            .flat_map(|s| s.views())
            .map(|v| v.image.data.len() + v.confidence.as_ref().map_or(0, |c| c.data.len()))
            .sum();
        4 * (4 * params + images)
    }

    /// Observations in the pools.
    pub fn num_observations(&self) -> usize {
        self.sets.iter().map(|s| s.views().count()).sum()
    }

    /// Adds a frame set between steps: its observations join the pool of every set that
    /// accepts them, its points the pending initial points (before the first step) or new
    /// Gaussians (after it). Then the window is applied. Nothing changes on error.
    pub fn add_frame(&mut self, frame: FrameInput) -> Result<FrameAdded, ReconError> {
        frame.validate()?;
        if self
            .sets
            .iter()
            .any(|s| s.pool.iter().any(|f| f.id == frame.id))
        {
            return Err(ReconError::BadFrame {
                frame: frame.id,
                detail: "a frame with this id is already in the pool".into(),
            });
        }
        if let (Some(span), Some(newest)) = (self.config.window.span, self.newest_time) {
            if frame.time < newest - span {
                return Err(ReconError::BadFrame {
                    frame: frame.id,
                    detail: format!(
                        "time {} is before the window start {} (newest {newest}, span {span})",
                        frame.time,
                        newest - span
                    ),
                });
            }
        }
        let mut added = FrameAdded {
            observations: frame.observations.len(),
            ..FrameAdded::default()
        };
        let use_points = self.last_point_frame.is_none_or(|l| frame.id > l);
        if use_points && self.is_initialised() {
            // new Gaussians are appended on the host
            self.release_resident()?;
        }
        let obs: Vec<Arc<Observation>> = frame.observations.into_iter().map(Arc::new).collect();
        for set in &mut self.sets {
            let mut pf = PoolFrame::new(frame.id, frame.time);
            for o in obs.iter().filter(|o| set.accepts(o)) {
                pf.push(Arc::clone(o));
            }
            if !pf.is_empty() {
                // keep the pool in time order (a late frame within the window slots in)
                let at = set.pool.partition_point(|f| f.time <= frame.time);
                set.pool.insert(at, pf);
            }
            if !use_points {
                continue;
            }
            let only = set.location();
            let pts = frame
                .points
                .iter()
                .filter(|lp| only.is_none_or(|l| l == lp.location))
                .flat_map(|lp| lp.points.iter().copied());
            match &mut set.opt {
                None => set.pending.extend(pts),
                Some(opt) => {
                    let pts: Vec<TimedPoint> = pts.collect();
                    added.gaussians_added +=
                        grow_from_points(opt, &pts, &self.config, &mut set.rng);
                }
            }
        }
        if use_points {
            self.last_point_frame = Some(frame.id);
        }
        self.newest_time = Some(self.newest_time.map_or(frame.time, |t| t.max(frame.time)));
        let (ev, pr) = self.apply_window()?;
        added.frames_evicted = ev;
        added.gaussians_pruned = pr;
        Ok(added)
    }

    /// Replaces the synthesized (bridge) observations of frame `id` in every set with
    /// `bridges` (each joins the sets that accept it, as in [`Engine::add_frame`]): used when
    /// bridges are re-synthesized from refined depth. Real views, Gaussians and optimiser
    /// state are untouched; returns how many observations were replaced. Nothing changes on
    /// error (an unknown frame, a real observation among `bridges`, invalid images).
    pub fn replace_bridges(
        &mut self,
        id: u64,
        bridges: Vec<Observation>,
    ) -> Result<usize, ReconError> {
        let bad = |detail: String| Err(ReconError::BadFrame { frame: id, detail });
        let Some(time) = self
            .sets
            .iter()
            .flat_map(|s| s.pool.iter())
            .find(|f| f.id == id)
            .map(|f| f.time)
        else {
            return bad("no frame with this id in the pool".into());
        };
        if bridges.iter().any(|o| !o.synthetic) {
            return bad("replace_bridges takes synthesized observations only".into());
        }
        let frame = FrameInput {
            id,
            time,
            observations: bridges,
            points: Vec::new(),
        };
        frame.validate()?;
        let obs: Vec<Arc<Observation>> = frame.observations.into_iter().map(Arc::new).collect();
        let mut replaced = 0;
        for set in &mut self.sets {
            let accepted: Vec<Arc<Observation>> = obs
                .iter()
                .filter(|o| set.accepts(o))
                .map(Arc::clone)
                .collect();
            let Some(frame) = set.pool.iter_mut().find(|f| f.id == id) else {
                continue;
            };
            replaced += frame.count(1);
            frame.kinds[1].clear();
            for o in accepted {
                frame.push(o);
            }
        }
        Ok(replaced)
    }

    /// Evicts frames before the window and prunes Gaussians whose temporal support ended
    /// before it; returns (frames evicted, Gaussians pruned).
    fn apply_window(&mut self) -> Result<(usize, usize), ReconError> {
        let (Some(span), Some(newest)) = (self.config.window.span, self.newest_time) else {
            return Ok((0, 0));
        };
        let start = newest - span;
        let mut evicted = 0;
        for set in &mut self.sets {
            let before = set.pool.len();
            set.pool.retain(|f| f.time >= start);
            evicted = evicted.max(before - set.pool.len());
        }
        Ok((evicted, self.prune_expired()?))
    }

    /// Prunes the Gaussians whose temporal support (`window.support_opacity`) ends before
    /// the window start (after frames arrive, and after every step, since steps move
    /// temporal centres and scales); returns how many.
    fn prune_expired(&mut self) -> Result<usize, ReconError> {
        let (Some(span), Some(newest)) = (self.config.window.span, self.newest_time) else {
            return Ok(0);
        };
        let start = newest - span;
        let reach = (1.0 / self.config.window.support_opacity).ln().sqrt();
        // The temporal centres and scales move every step: read the current ones.
        self.sync_host()?;
        let masks: Vec<Option<Vec<bool>>> = self
            .sets
            .iter()
            .map(|set| {
                let m = &set.opt.as_ref()?.model;
                let mask: Vec<bool> = (0..m.len())
                    .map(|i| m.t_center[i] + m.t_scale[i].exp() * reach < start)
                    .collect();
                let n = mask.iter().filter(|&&x| x).count();
                // keep at least one Gaussian so the set stays renderable
                (n > 0 && n < mask.len()).then_some(mask)
            })
            .collect();
        if self
            .resident
            .is_some_and(|i| masks.get(i).is_some_and(Option::is_some))
        {
            self.release_resident()?;
        }
        let mut pruned = 0;
        for (set, mask) in self.sets.iter_mut().zip(masks) {
            let (Some(opt), Some(mask)) = (&mut set.opt, mask) else {
                continue;
            };
            let n = mask.iter().filter(|&&x| x).count();
            opt.model.remove(&mask)?;
            opt.adam.remove(&mask, opt.model.appearance)?;
            retain_stats(&mut opt.densifier.stats, &mask);
            pruned += n;
        }
        Ok(pruned)
    }

    /// Initialises every set not yet initialised from its pending points and pool (done
    /// by the first step; call it to get the initial model without training).
    pub fn initialise(&mut self) -> Result<(), ReconError> {
        for set in &mut self.sets {
            if set.opt.is_some() {
                continue;
            }
            let pts = select_isolated(
                std::mem::take(&mut set.pending),
                self.config.init.later_frames_keep,
            );
            if pts.is_empty() {
                return Err(ReconError::NoData(match set.location() {
                    None => "no initial points (depth empty everywhere?)".into(),
                    Some(l) => format!("location {l}: no initial points (depth empty everywhere?)"),
                }));
            }
            let pts = subsample(pts, self.config.init.max_points, &mut set.rng);
            let appearance = self.config.appearance;
            let mut model =
                gaussians_from_points(&pts, appearance, &self.config.init_for_new_gaussians());
            if appearance == Appearance::Full {
                model.init_mlp(&mut set.rng);
            }
            let extent = self.config.extent.unwrap_or_else(|| {
                camera_extent(
                    set.views().map(|v| &v.camera),
                    self.config.extent_fallback_m,
                )
            });
            let adam = Adam::new(self.config.adam.clone(), extent, &model);
            let densifier = Densifier::new(self.config.densify.clone(), model.len());
            let grads = model.zeros_like();
            set.opt = Some(Optimised {
                model,
                adam,
                densifier,
                extent,
                grads,
            });
        }
        if self.last_point_frame.is_none() {
            self.last_point_frame = self
                .sets
                .iter()
                .flat_map(|s| s.pool.iter().map(|f| f.id))
                .max();
        }
        Ok(())
    }

    /// The one offline training loop (the fitting benchmark, `stitch4d train`, a method's
    /// run): steps until the engine has taken `total` steps, telling `each` before every
    /// step ([`StepEvent::Before`], where a caller may change the engine's input, e.g.
    /// replace bridge views) and after it ([`StepEvent::After`], with the step's report:
    /// progress, curves, checkpoints). Stops at the first error of a step or of `each`.
    /// Streams, whose frames arrive while training, run their own loop (the node's
    /// `run_sets`, the online replay's simulated clock): they differ in when frames come,
    /// not in what a step is.
    pub fn train_to<E: From<ReconError>>(
        &mut self,
        total: u64,
        mut each: impl FnMut(&mut Self, StepEvent<'_>) -> Result<(), E>,
    ) -> Result<(), E> {
        while self.steps() < total {
            each(
                self,
                StepEvent::Before {
                    steps: self.steps(),
                },
            )?;
            let report = self.step()?;
            each(self, StepEvent::After(&report))?;
        }
        Ok(())
    }

    /// One optimisation step of every set (see the module docs); initialises first when
    /// needed. Publishes a snapshot every `snapshot_every` steps.
    pub fn step(&mut self) -> Result<StepReport, ReconError> {
        if !self.is_initialised() {
            self.initialise()?;
        }
        if let Some(set) = self.sets.iter().find(|s| s.pool.is_empty()) {
            return Err(ReconError::NoData(match set.location() {
                None => "no training views".into(),
                Some(l) => format!("location {l}: no training views"),
            }));
        }
        let clock = Instant::now();
        let opts = self.config.render_options();
        let n_sets = self.sets.len() as f64;
        let mut report = StepReport::default();
        for j in 0..self.sets.len() {
            if self.resident.is_some_and(|i| i != j) {
                self.release_resident()?;
            }
            let done = step_set(
                &mut self.sets[j],
                &self.config,
                &self.rig,
                &mut self.backend,
                &opts,
                self.steps,
            )?;
            self.resident = done.resident.then_some(j);
            report.loss += done.loss / n_sets;
            report.inter += done.inter;
            report.frames_drawn.push(done.frame);
            report.phases.add(&done.phases);
        }
        self.steps += 1;
        let lap = Instant::now();
        self.prune_expired()?;
        report.phases.prune_ms = ms_since(lap);
        report.step = self.steps;
        report.gaussians = self.num_gaussians();
        let every = self.config.snapshot_every;
        if every > 0 && self.steps.is_multiple_of(every) {
            let lap = Instant::now();
            self.publish();
            report.phases.snapshot_ms = ms_since(lap);
        }
        report.phases.total_ms = ms_since(clock);
        Ok(report)
    }

    /// The current model (a copy; `None` before initialisation).
    pub fn model(&mut self) -> Result<Option<TrainedModel>, ReconError> {
        if !self.is_initialised() {
            return Ok(None);
        }
        self.sync_host()?;
        let mut sets = Vec::new();
        for s in &self.sets {
            let Some(o) = &s.opt else { continue };
            sets.push((s.location(), o.model.clone()));
        }
        assemble_with(sets, &self.location_centres()).map(Some)
    }

    /// The model, consuming the engine (no copy).
    pub fn into_model(mut self) -> Result<TrainedModel, ReconError> {
        if !self.is_initialised() {
            return Err(ReconError::NoData(
                "the engine has not been initialised".into(),
            ));
        }
        self.sync_host()?;
        let rig_locations = self.location_centres();
        let sets: Vec<(Option<usize>, Gaussians)> = self
            .sets
            .into_iter()
            .filter_map(|s| s.opt.map(|o| (s.stats.location, o.model)))
            .collect();
        assemble_with(sets, &rig_locations)
    }

    fn location_centres(&self) -> Vec<glam::DVec3> {
        self.rig
            .camera_poses
            .iter()
            .map(|p| p.translation)
            .collect()
    }

    /// Publishes the current state as the latest snapshot.
    pub fn publish(&mut self) {
        let model = match self.model() {
            Ok(m) => m,
            Err(e) => {
                tracing::warn!("snapshot not published: {e}");
                return;
            }
        };
        self.snapshots.store(Snapshot {
            step: self.steps,
            time_range: self.time_range(),
            frames: self.frames(),
            model,
        });
    }

    /// A handle that always reads the latest published snapshot (for render threads).
    pub fn snapshots(&self) -> SnapshotCell {
        self.snapshots.clone()
    }

    /// What each set was trained on so far.
    pub fn stats(&self) -> TrainStats {
        let mut t = TrainStats::default();
        for s in &self.sets {
            let mut st = s.stats.clone();
            st.loss_start = mean_of(s.first_losses.iter());
            st.loss_end = mean_of(s.last_losses.iter());
            t.iterations += st.steps;
            t.inter_pairs += st.inter_pairs;
            for f in &s.pool {
                t.real_views += f.count(0);
                t.bridge_views += f.count(1);
            }
            t.sets.push(st);
        }
        t.gaussians = self.num_gaussians();
        t
    }

    /// Writes the resumable state atomically to `path` (joint layout only).
    pub fn save(&mut self, path: &Path) -> Result<(), ReconError> {
        self.sync_host()?;
        let [set] = self.sets.as_slice() else {
            return Err(ReconError::Checkpoint(
                "checkpoints hold one set; the per-location layout is not checkpointed".into(),
            ));
        };
        let Some(opt) = &set.opt else {
            return Err(ReconError::Checkpoint(
                "nothing to save before the first step".into(),
            ));
        };
        let state = EngineState {
            engine: self.config.clone(),
            steps: self.steps,
            densify_rounds: opt.densifier.rounds,
            rng_state: set.rng.state(),
            newest_time: self.newest_time,
            last_point_frame: self.last_point_frame,
            stats: SetStatsState {
                first_losses: set.first_losses.clone(),
                last_losses: set.last_losses.iter().copied().collect(),
                inter_pairs: set.stats.inter_pairs,
            },
        };
        let config = serde_json::to_value(&state)
            .map_err(|e| ReconError::Checkpoint(format!("state: {e}")))?;
        checkpoint::save(
            path,
            &Checkpoint {
                iteration: self.steps,
                model: opt.model.clone(),
                adam: opt.adam.clone(),
                config,
            },
        )?;
        Ok(())
    }

    /// Restores an engine written by [`Self::save`]; feed the frames again (those already
    /// seen add no Gaussians) and go on stepping.
    pub fn resume(path: &Path, backend: B) -> Result<Self, ReconError> {
        let ck = checkpoint::load(path)?;
        let state: EngineState = serde_json::from_value(ck.config.clone()).map_err(|e| {
            ReconError::Checkpoint(format!(
                "{}: not an engine checkpoint ({e})",
                path.display()
            ))
        })?;
        let mut engine = Self::new(state.engine, backend)?;
        let [set] = engine.sets.as_mut_slice() else {
            return Err(ReconError::Checkpoint(
                "checkpoint config is not a joint layout".into(),
            ));
        };
        let mut densifier = Densifier::new(engine.config.densify.clone(), ck.model.len());
        densifier.rounds = state.densify_rounds;
        set.rng = Rng::from_state(state.rng_state);
        set.stats.steps = state.steps;
        set.stats.inter_pairs = state.stats.inter_pairs;
        set.first_losses = state.stats.first_losses;
        set.last_losses = state.stats.last_losses.into();
        set.opt = Some(Optimised {
            grads: ck.model.zeros_like(),
            extent: ck.adam.extent,
            model: ck.model,
            adam: ck.adam,
            densifier,
        });
        engine.steps = state.steps;
        engine.newest_time = state.newest_time;
        engine.last_point_frame = state.last_point_frame;
        Ok(engine)
    }
}

fn assemble_with(
    sets: Vec<(Option<usize>, Gaussians)>,
    centres: &[glam::DVec3],
) -> Result<TrainedModel, ReconError> {
    match sets.as_slice() {
        [(None, _)] => {
            let mut sets = sets;
            let Some((_, g)) = sets.pop() else {
                unreachable!("one set checked above")
            };
            Ok(TrainedModel::Joint(g))
        }
        _ => {
            let placed = sets
                .into_iter()
                .map(|(l, g)| {
                    let l = l.unwrap_or(0);
                    let c = centres.get(l).copied().ok_or_else(|| {
                        ReconError::NoData(format!(
                            "location {l} has no camera pose in the rig (set_rig)"
                        ))
                    })?;
                    Ok((c, g))
                })
                .collect::<Result<Vec<_>, ReconError>>()?;
            PerLocationModel::new(placed).map(TrainedModel::PerLocation)
        }
    }
}

/// Mean in insertion order as Σ xᵢ/n (the order the reports were computed in before the
/// engine, kept so report.json stays byte-identical).
fn mean_of<'a>(xs: impl ExactSizeIterator<Item = &'a f64>) -> f64 {
    let n = xs.len();
    if n == 0 {
        return 0.0;
    }
    xs.fold(0.0, |acc, x| acc + x / n as f64)
}

/// Partial Fisher–Yates: a uniform subsample of `max` without replacement.
fn subsample(mut pts: Vec<TimedPoint>, max: usize, rng: &mut Rng) -> Vec<TimedPoint> {
    if pts.len() > max {
        for i in 0..max {
            let j = i + rng.below(pts.len() - i);
            pts.swap(i, j);
        }
        pts.truncate(max);
    }
    pts
}

/// Drops the rows of the densification statistics whose mask entry is true.
fn retain_stats(stats: &mut DensifyStats, remove: &[bool]) {
    let keep = |i: &usize| !remove.get(*i).copied().unwrap_or(false);
    let n = stats.len();
    stats.grad_accum = (0..n).filter(keep).map(|i| stats.grad_accum[i]).collect();
    stats.count = (0..n).filter(keep).map(|i| stats.count[i]).collect();
    stats.max_radius = (0..n).filter(keep).map(|i| stats.max_radius[i]).collect();
}

/// Adds Gaussians for a frame that arrives after initialisation: of its points, the
/// `later_frames_keep` fraction farthest from the current means (SpacetimeGS's rule for
/// later frames), subsampled to the room left under `densify.max_gaussians`. Returns how
/// many were added.
fn grow_from_points(
    opt: &mut Optimised,
    points: &[TimedPoint],
    cfg: &EngineConfig,
    rng: &mut Rng,
) -> usize {
    let room = cfg.densify.max_gaussians.saturating_sub(opt.model.len());
    if points.is_empty() || room == 0 {
        return 0;
    }
    let m = &opt.model;
    let means: Vec<glam::DVec3> = (0..m.len())
        .map(|i| {
            glam::DVec3::new(
                m.means[3 * i] as f64,
                m.means[3 * i + 1] as f64,
                m.means[3 * i + 2] as f64,
            )
        })
        .collect();
    let grid = PointGrid::new(means.clone(), PointGrid::auto_cell(&means, 4.0));
    // the new Gaussians' scales come from their neighbours among the set and each other
    let chosen = most_isolated(&grid, points.iter(), cfg.init.later_frames_keep);
    let chosen = subsample(chosen, room, rng);
    if chosen.is_empty() {
        return 0;
    }
    let mut extra =
        gaussians_from_points_among(&chosen, &means, m.appearance, &cfg.init_for_new_gaussians());
    // a Full model's features feed the one shared decoder; the new rows take no MLP
    extra.mlp = opt.model.mlp.clone();
    let k = extra.len();
    if opt.model.append(&extra).is_err() {
        return 0;
    }
    opt.adam.append_zeros(k, opt.model.appearance);
    let s = &mut opt.densifier.stats;
    s.grad_accum.resize(s.grad_accum.len() + k, 0.0);
    s.count.resize(s.count.len() + k, 0);
    s.max_radius.resize(s.max_radius.len() + k, 0.0);
    k
}

/// The L_inter camera pair of one step (module docs).
fn inter_pair(
    rig: &Rig,
    term: &InterTerm,
    rng: &mut Rng,
) -> Option<(PinholeCamera, PinholeCamera, f64)> {
    let b = *rig.bounds.get(rng.below(rig.bounds.len().max(1)))?;
    let delta = rng.range(0.0, term.max_offset_m);
    // only the 20 centre directions are used (the pair has its own intrinsics)
    let dirs = view_set(&ViewSetParams::default());
    let centres: Vec<_> = dirs.iter().filter(|v| v.kind == ViewKind::Centre).collect();
    let spec = centres[rng.below(centres.len())];
    let (pa, pb) = (
        rig.camera_poses.get(b.segment)?,
        rig.camera_poses.get(b.segment + 1)?,
    );
    let rot: DQuat = pa.rotation.slerp(pb.rotation, 0.5).normalize() * spec.rotation;
    let intr = Pinhole::from_fov(term.view_size, term.view_size, term.fov_deg);
    Some((
        PinholeCamera {
            intrinsics: intr,
            pose: Pose::new(rot, b.midpoint - b.normal * delta),
        },
        PinholeCamera {
            intrinsics: intr,
            pose: Pose::new(rot, b.midpoint + b.normal * delta),
        },
        delta,
    ))
}

/// Milliseconds since `t`.
fn ms_since(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}

/// What one set's step did.
struct SetStepDone {
    /// Step loss and its L_inter part.
    loss: f64,
    inter: f64,
    /// Whether the backend holds the set resident afterwards.
    resident: bool,
    /// The frame it trained.
    frame: u64,
    phases: StepPhases,
}

/// The backend's stage clock now (zeros on a backend without one).
fn stages<B: Backend<f32>>(b: &B) -> crate::splat::StageTotals {
    b.stage_totals().unwrap_or_default()
}

/// One step of one set (`SetStepDone`). The step is resident when the backend keeps the model
/// on its device (`train::resident`): gradients then accumulate there and Adam runs
/// there; otherwise host gradients and `Adam::step`. Same draws, same losses either way.
fn step_set<B: Backend<f32> + ResidentStep>(
    set: &mut OptimSet,
    cfg: &EngineConfig,
    rig: &Rig,
    backend: &mut B,
    opts: &RenderOptions<f32>,
    it: u64,
) -> Result<SetStepDone, ReconError> {
    let mut phases = StepPhases::default();
    let lap = Instant::now();
    let lambda_ssim = cfg.lambda_ssim();
    let Some(opt) = set.opt.as_mut() else {
        return Err(ReconError::NoData("set not initialised".into()));
    };
    let resident = backend.begin_step(&opt.model, &opt.adam, &opt.densifier.stats)?;
    let (model, grads) = (&mut opt.model, &mut opt.grads);
    if grads.len() != model.len() || grads.mlp.len() != model.mlp.len() {
        *grads = model.zeros_like();
    } else if !resident {
        grads.fill_zero();
    }
    phases.begin_ms = ms_since(lap);
    let lap = Instant::now();
    let densify_stats = &mut opt.densifier.stats;
    let picked = pick_frame(&set.pool, &cfg.recent, &mut set.rng);
    let drawn = set.pool[picked].id;
    set.pool[picked].draws += 1;
    phases.sample_ms = ms_since(lap);
    let batch = (|| -> Result<(f64, f64), ReconError> {
        let rng = &mut set.rng;
        let frame = &set.pool[picked];
        let b = cfg.batch_size;
        let mut loss = 0.0;
        let real_fraction = cfg.real_fraction_at(it);
        for _ in 0..b {
            let lap = Instant::now();
            let want_bridge = !frame.kinds[1].is_empty()
                && (frame.kinds[0].is_empty() || rng.f64() >= real_fraction);
            let locs = &frame.kinds[usize::from(want_bridge)];
            let list = &locs[rng.below(locs.len())].views;
            let v = &list[rng.below(list.len())];
            set.stats
                .record_draw(v.location, v.synthetic, v.beta as f64);
            phases.sample_ms += ms_since(lap);
            let (lap, before) = (Instant::now(), stages(backend));
            let target = ViewTarget {
                image: &v.image,
                weight_map: v.confidence.as_ref(),
                view_weight: v.beta,
                lambda: lambda_ssim,
                densify: cfg.densify_from_bridges || !v.synthetic,
            };
            // Some: the loss ran on the host; None: on the device, summed by finish_step
            if let Some(l) = backend.view_step(
                model,
                grads,
                densify_stats,
                &v.camera,
                frame.time as f64,
                opts,
                &target,
                b,
            )? {
                loss += l;
            }
            let stage = stages(backend).since(&before);
            phases.views_rest_ms += ms_since(lap) - stage.total_ms();
            phases.views.add(&stage);
        }
        let mut inter = 0.0;
        if let Some(term) = cfg.inter() {
            if term.weight > 0.0 && it.is_multiple_of(term.every.max(1)) {
                if let Some((c1, c2, delta)) = inter_pair(rig, term, rng) {
                    let (lap, before) = (Instant::now(), stages(backend));
                    let t = frame.time as f64;
                    let weight = term.weight * gamma(delta, term.tau_m);
                    // Some: on the host; None: on the device, summed by finish_step
                    if let Some(v) = backend.inter_step(model, grads, &c1, &c2, t, opts, weight)? {
                        loss += v;
                        inter = v;
                    }
                    set.stats.inter_pairs += 1;
                    phases.inter = stages(backend).since(&before);
                    phases.inter_rest_ms = ms_since(lap) - phases.inter.total_ms();
                }
            }
        }
        Ok((loss, inter))
    })();
    let lap = Instant::now();
    let updated = batch.and_then(|li| {
        let (mut loss, mut inter) = li;
        if resident {
            let on_device = backend.finish_step(model, &mut opt.adam)?;
            loss += on_device.views + on_device.inter;
            inter += on_device.inter;
        } else {
            opt.adam.step(model, grads)?;
        }
        Ok((loss, inter))
    });
    let (loss, inter) = match updated {
        Ok(li) => li,
        Err(e) => {
            if resident {
                backend.abort_step();
            }
            return Err(e);
        }
    };
    phases.adam_ms = ms_since(lap);
    let lap = Instant::now();
    let mut still_resident = resident;
    if resident && opt.densifier.due(it + 1) {
        // densification reads and edits the model and the optimiser on the host
        backend.pull(model, &mut opt.adam, &mut opt.densifier.stats)?;
        backend.release();
        still_resident = false;
    }
    opt.densifier
        .step(it + 1, model, &mut opt.adam, opt.extent, &mut set.rng)?;
    phases.densify_ms = ms_since(lap);
    let w = cfg.stats_window.max(1) as usize;
    if set.first_losses.len() < w {
        set.first_losses.push(loss);
    }
    set.last_losses.push_back(loss);
    if set.last_losses.len() > w {
        set.last_losses.pop_front();
    }
    set.stats.steps += 1;
    Ok(SetStepDone {
        loss,
        inter,
        resident: still_resident,
        frame: drawn,
        phases,
    })
}

/// The pool index a step trains (`RecentSampling`): frames are in arrival order, so the
/// newest are at the end. On a stream (`fraction` > 0) a frame no step has trained yet
/// comes first, the newest such: every admitted frame is trained by one of the next steps
/// whenever the steps outpace the arrivals, however slow they are. Drawing new frames only
/// with probability `fraction` (as before 2026-12-24) let a frame drop out of the newest
/// `frames` untrained whenever `fraction` × steps/s fell below the arrival rate (steps of
/// 100 ms at 5 sets/s), and then wait for a uniform draw of a 50-frame window: seconds
/// (CI measured a p99 of 9.5 s to the model). Otherwise, with probability `fraction`, the
/// least-trained of the newest `frames` frames (the newest among equals), so the recent
/// frames share those steps evenly; else (and always with `fraction` 0, exactly one
/// `below(n)` draw, as offline) any frame, uniformly.
fn pick_frame(
    pool: &[PoolFrame],
    recent: &crate::recon::config::RecentSampling,
    rng: &mut Rng,
) -> usize {
    let n = pool.len();
    if recent.fraction > 0.0 {
        if let Some(i) = pool.iter().rposition(|f| f.draws == 0) {
            return i;
        }
    }
    if recent.fraction > 0.0 && recent.frames > 0 && rng.f64() < recent.fraction {
        let lo = n.saturating_sub(recent.frames);
        return (lo..n)
            .rev()
            .min_by_key(|&i| pool[i].draws)
            .unwrap_or(n.saturating_sub(1));
    }
    rng.below(n)
}

#[cfg(test)]
#[path = "engine_tests.rs"]
mod tests;
