//! Owns MVJOM's joint step loop (Stitch4D's multi-view joint optimisation) and the
//! per-location baseline, built from the `train` blocks (Adam, loss, densification,
//! initial points) and a `splat::Backend`. `train::trainer::Trainer` has no hook for a
//! loss term that couples two renders, so the loop lives here.
//!
//! One step (batch B):
//! 1. Draw a training frame (time) uniformly; for each batch slot draw real (probability
//!    `real_fraction`, always when the method has no bridges) or bridge, then a location
//!    uniformly among those with views at that time, then a view of it uniformly.
//! 2. Per view: render, L = β(δ)·[(1−λ)·L1 + λ·(1−SSIM)] with the bridge confidence as the
//!    per-pixel weight (`train::loss::view_loss`), backward of ∂L/∂Î / B.
//! 3. Stitch4D only: one L_inter pair: a boundary, δ ~ U(0, δ_max), a viewing direction
//!    from the 20 view-set directions (rotated by the segment's interpolated camera
//!    orientation); cameras at m − δ·n̂ and m + δ·n̂ with the same orientation, both at the
//!    step's time, L = λ_inter·γ(δ)·‖∇Î₁ − ∇Î₂‖₁ (`seam::inter_loss`); its gradient flows
//!    into both renders through the rasterizer backward (render 1 is re-rendered before
//!    its backward, since the backend keeps only the last forward's state).
//! 4. Adam on all groups, then the densification schedule.

use super::dataset::{SampleView, TrainingSet};
use super::seam::{beta, gamma, inter_loss};
use super::{MethodConfig, MethodError, MethodKind};
use crate::geometry::{view_set, Pinhole, PinholeCamera, Pose, ViewSetParams};
use crate::img::ImageF32;
use crate::splat::{Appearance, Backend, CpuBackend, Gaussians, PixelGrads, RenderOptions};
use crate::train::adam::Adam;
use crate::train::densify::Densifier;
use crate::train::init::{camera_extent, gaussians_from_points, select_isolated, InitConfig};
use crate::train::loss::view_loss;
use crate::util::Rng;
use glam::{DQuat, DVec3};
use serde::Serialize;
use std::time::Instant;

/// How a per-location model renders a camera.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum PerLocationRender {
    /// All per-location sets placed together in the world frame and rasterised as one (the
    /// paper's "w/o MVJOM, MVBM" baseline and the definition): each set's Gaussians
    /// are unconstrained outside its own camera's views, so they may occlude the other
    /// location's surfaces. The default and the reported `per-location` row.
    Union,
    /// Only the set of the location nearest to the render camera: a stronger reference
    /// that needs a choice per render and cannot show seams; reported as
    /// `per-location-nearest`, never as the baseline.
    Nearest,
}

/// One set per location, with each location's camera centre and their union.
#[derive(Clone, Debug)]
pub struct PerLocationModel {
    pub sets: Vec<(DVec3, Gaussians)>,
    /// The sets appended in location order (`None` when the appearance is `full`: each set
    /// has its own feature decoder, so one rasterisation of the union is undefined and the
    /// union falls back to the nearest set, with a warning at construction).
    union: Option<Gaussians>,
}

impl PerLocationModel {
    /// Builds the union once (renders reuse it).
    pub fn new(sets: Vec<(DVec3, Gaussians)>) -> Result<Self, MethodError> {
        let union = match sets.first() {
            Some((_, first)) if first.appearance == Appearance::Lite => {
                let mut u = first.clone();
                for (_, g) in &sets[1..] {
                    u.append(g)?;
                }
                Some(u)
            }
            Some(_) => {
                tracing::warn!(
                    "per-location with full appearance: the union of sets with separate \
                     decoders is undefined; renders use the nearest location's set"
                );
                None
            }
            None => None,
        };
        Ok(Self { sets, union })
    }

    /// Whether `Union` renders really use the union (see the `union` field).
    pub fn has_union(&self) -> bool {
        self.union.is_some()
    }

    fn nearest(&self, camera: &PinholeCamera) -> Option<&Gaussians> {
        let c = camera.centre();
        self.sets
            .iter()
            .min_by(|a, b| a.0.distance(c).total_cmp(&b.0.distance(c)))
            .map(|e| &e.1)
    }
}

/// A trained model of one method.
#[derive(Clone, Debug)]
#[allow(clippy::large_enum_variant)] // one value per trained method; never in bulk
pub enum TrainedModel {
    /// One shared set.
    Joint(Gaussians),
    /// One set per location (see [`PerLocationRender`] for how it renders).
    PerLocation(PerLocationModel),
}

impl TrainedModel {
    pub fn num_gaussians(&self) -> usize {
        match self {
            TrainedModel::Joint(g) => g.len(),
            TrainedModel::PerLocation(p) => p.sets.iter().map(|(_, g)| g.len()).sum(),
        }
    }

    /// The set that renders `camera` under `mode` (`None` for an empty per-location
    /// list); joint models ignore `mode`.
    pub fn model_for(&self, camera: &PinholeCamera, mode: PerLocationRender) -> Option<&Gaussians> {
        match self {
            TrainedModel::Joint(g) => Some(g),
            TrainedModel::PerLocation(p) => match (mode, &p.union) {
                (PerLocationRender::Union, Some(u)) => Some(u),
                _ => p.nearest(camera),
            },
        }
    }

    /// Renders `camera` at model time `t` (per-location models: the union, the baseline's
    /// definition).
    pub fn render<B: Backend<f32>>(
        &self,
        backend: &mut B,
        camera: &PinholeCamera,
        t: f32,
    ) -> Result<ImageF32, MethodError> {
        self.render_as(backend, camera, t, PerLocationRender::Union)
    }

    /// Renders `camera` at model time `t`, per-location models as `mode` says.
    pub fn render_as<B: Backend<f32>>(
        &self,
        backend: &mut B,
        camera: &PinholeCamera,
        t: f32,
        mode: PerLocationRender,
    ) -> Result<ImageF32, MethodError> {
        let m = self
            .model_for(camera, mode)
            .ok_or_else(|| MethodError::BadInput("per-location model without locations".into()))?;
        let opts = render_options(m.appearance);
        Ok(backend.forward(m, camera, t as f64, &opts)?.color_image())
    }
}

/// What a method's training measured.
#[derive(Clone, Debug, Default, Serialize)]
pub struct TrainStats {
    pub iterations: u64,
    /// Wall-clock training time (reported in `timings.json`, not in `report.json`).
    #[serde(skip)]
    pub seconds: f64,
    pub gaussians: usize,
    pub inter_pairs: u64,
    /// Views in the pool(s) the method trained on.
    pub real_views: usize,
    pub bridge_views: usize,
    /// One entry per optimised set (one for joint methods, one per location for
    /// `per-location`): what it was trained on, so a test or a reader of the report can
    /// check each method's definition.
    pub sets: Vec<SetStats>,
}

/// What one optimised Gaussian set was trained on.
#[derive(Clone, Debug, Default, Serialize, PartialEq)]
pub struct SetStats {
    /// The location whose set this is (`None`: the one joint set).
    pub location: Option<usize>,
    pub steps: u64,
    /// Views drawn into batches, grouped by the view's `SampleView::location` (a real
    /// camera index, or `num_cameras + bridge index`) and kind, ascending.
    pub drawn: Vec<DrawnViews>,
    /// L_inter pairs rendered.
    pub inter_pairs: u64,
    /// Mean step loss over the first and over the last [`loss_window`] steps.
    pub loss_start: f64,
    pub loss_end: f64,
}

/// Batch draws of one (location, kind) group, with the range of the β weight applied to
/// their reconstruction loss.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct DrawnViews {
    pub location: usize,
    pub bridge: bool,
    pub count: u64,
    pub beta_min: f64,
    pub beta_max: f64,
}

/// Steps averaged for [`SetStats::loss_start`] / `loss_end`: a tenth of the run, 1 to 50.
pub fn loss_window(steps: u64) -> u64 {
    (steps / 10).clamp(1, 50)
}

impl SetStats {
    fn record_draw(&mut self, location: usize, bridge: bool, beta: f64) {
        let key = (location, bridge);
        match self
            .drawn
            .binary_search_by(|d| (d.location, d.bridge).cmp(&key))
        {
            Ok(i) => {
                let d = &mut self.drawn[i];
                d.count += 1;
                d.beta_min = d.beta_min.min(beta);
                d.beta_max = d.beta_max.max(beta);
            }
            Err(i) => self.drawn.insert(
                i,
                DrawnViews {
                    location,
                    bridge,
                    count: 1,
                    beta_min: beta,
                    beta_max: beta,
                },
            ),
        }
    }
}

fn render_options(a: Appearance) -> RenderOptions<f32> {
    RenderOptions {
        background: match a {
            Appearance::Lite => vec![0.0; 3],
            Appearance::Full => Vec::new(),
        },
        detach_dt: true,
    }
}

/// Initial Gaussians from depth-unprojected points (SpacetimeGS selection, subsampled to
/// `init_max_points`).
fn init_model(
    points: Vec<crate::train::init::TimedPoint>,
    cfg: &MethodConfig,
    rng: &mut Rng,
) -> Result<Gaussians, MethodError> {
    let mut pts = select_isolated(points, cfg.init_later_keep);
    if pts.is_empty() {
        return Err(MethodError::BadInput(
            "no initial points (depth empty everywhere?)".into(),
        ));
    }
    if pts.len() > cfg.init_max_points {
        for i in 0..cfg.init_max_points {
            let j = i + rng.below(pts.len() - i);
            pts.swap(i, j);
        }
        pts.truncate(cfg.init_max_points);
    }
    let icfg = InitConfig {
        init_opacity: cfg.init_opacity,
        ..InitConfig::default()
    };
    let appearance: Appearance = cfg.appearance.into();
    let mut model = gaussians_from_points(&pts, appearance, &icfg);
    if appearance == Appearance::Full {
        model.init_mlp(rng);
    }
    Ok(model)
}

/// Views grouped by training frame slot, then by kind (0 real, 1 bridge), then location.
struct Bins {
    /// `[slot][kind]` → list of (location, view indices).
    by: Vec<[Vec<Vec<usize>>; 2]>,
}

impl Bins {
    fn new(views: &[&SampleView], slots: usize) -> Self {
        let mut by: Vec<[Vec<Vec<usize>>; 2]> = (0..slots).map(|_| [vec![], vec![]]).collect();
        let mut loc_ids: Vec<[Vec<usize>; 2]> = (0..slots).map(|_| [vec![], vec![]]).collect();
        for (i, v) in views.iter().enumerate() {
            let k = usize::from(v.view.synthetic);
            let s = v.frame_slot;
            let pos = match loc_ids[s][k].iter().position(|&l| l == v.location) {
                Some(p) => p,
                None => {
                    loc_ids[s][k].push(v.location);
                    by[s][k].push(Vec::new());
                    by[s][k].len() - 1
                }
            };
            by[s][k][pos].push(i);
        }
        Self { by }
    }
}

/// The L_inter camera pair of one step (see the module docs).
fn inter_pair(
    set: &TrainingSet,
    size: usize,
    fov_deg: f64,
    max_offset: f64,
    rng: &mut Rng,
) -> Option<(PinholeCamera, PinholeCamera, f64)> {
    let b = *set.bounds.get(rng.below(set.bounds.len().max(1)))?;
    let delta = rng.range(0.0, max_offset);
    let dirs = view_set(&ViewSetParams {
        size,
        ..ViewSetParams::default()
    });
    let centres: Vec<_> = dirs
        .iter()
        .filter(|v| v.kind == crate::geometry::ViewKind::Centre)
        .collect();
    let spec = centres[rng.below(centres.len())];
    let (pa, pb) = (set.camera_poses[b.segment], set.camera_poses[b.segment + 1]);
    let rot: DQuat = pa.rotation.slerp(pb.rotation, 0.5).normalize() * spec.rotation;
    let intr = Pinhole::from_fov(size, size, fov_deg);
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

/// Joint (or single-location) optimisation over `views`; what it drew goes to `stats`.
fn optimise(
    views: &[&SampleView],
    points: Vec<crate::train::init::TimedPoint>,
    set: &TrainingSet,
    cfg: &MethodConfig,
    kind: MethodKind,
    seed: u64,
    stats: &mut SetStats,
) -> Result<Gaussians, MethodError> {
    let mut rng = Rng::new(seed);
    let mut model = init_model(points, cfg, &mut rng)?;
    let extent = camera_extent(views.iter().map(|v| &v.view.camera), set.spacing_m.max(1.0));
    let mut adam = Adam::new(cfg.adam.clone(), extent, &model);
    let mut densifier = Densifier::new(cfg.densify.clone(), model.len());
    let mut backend = CpuBackend::<f32>::new();
    let opts = render_options(model.appearance);
    let bins = Bins::new(views, set.frames.len());
    let slots: Vec<usize> = (0..set.frames.len())
        .filter(|&s| !bins.by[s][0].is_empty() || !bins.by[s][1].is_empty())
        .collect();
    if slots.is_empty() {
        return Err(MethodError::BadInput("no training views".into()));
    }
    let mut grads = model.zeros_like();
    let inter_size = cfg.inter_view_size;
    let window = loss_window(cfg.iterations);
    let (mut loss_start, mut loss_end) = (0.0, 0.0);
    for it in 0..cfg.iterations {
        if grads.len() != model.len() || grads.mlp.len() != model.mlp.len() {
            grads = model.zeros_like();
        } else {
            grads.fill_zero();
        }
        let s = slots[rng.below(slots.len())];
        let b = cfg.batch_size;
        let inv_b = 1.0 / b as f32;
        let mut loss = 0.0;
        for _ in 0..b {
            let want_bridge = !bins.by[s][1].is_empty()
                && (bins.by[s][0].is_empty() || rng.f64() >= cfg.real_fraction);
            let locs = &bins.by[s][usize::from(want_bridge)];
            let list = &locs[rng.below(locs.len())];
            let v = views[list[rng.below(list.len())]];
            let w = if kind.uses_beta() {
                beta(v.delta, cfg.seam.lambda_seam, cfg.seam.tau_seam) as f32
            } else {
                1.0
            };
            stats.record_draw(v.location, v.view.synthetic, w as f64);
            let out = backend.forward(&model, &v.view.camera, v.view.time as f64, &opts)?;
            let render = out.color_image();
            let radii = out.radii.clone();
            let l = view_loss(
                &render,
                &v.view.image,
                v.view.weight_map.as_ref(),
                w,
                cfg.lambda_ssim,
            )?;
            loss += l.value / b as f64;
            let up: Vec<f32> = l.grad.data.iter().map(|g| g * inv_b).collect();
            let vs = backend.backward(
                &model,
                &PixelGrads {
                    color: &up,
                    alpha: None,
                    depth: None,
                },
                &mut grads,
            )?;
            let norms: Vec<f32> = vs.mean2d_grad_norm.iter().map(|g| g * b as f32).collect();
            densifier.stats.add_view_norms(
                &norms,
                &radii,
                v.view.camera.intrinsics.width,
                v.view.camera.intrinsics.height,
            )?;
        }
        let every = cfg.seam.inter_every.max(1);
        if kind.uses_inter() && cfg.seam.lambda_inter > 0.0 && it % every == 0 {
            if let Some((c1, c2, delta)) = inter_pair(
                set,
                inter_size,
                cfg.view_fov_deg,
                cfg.seam.inter_max_offset_m,
                &mut rng,
            ) {
                let t = set.frame_times[set.frames[s]] as f64;
                let weight = cfg.seam.lambda_inter * gamma(delta, cfg.seam.tau_inter);
                let i1 = backend.forward(&model, &c1, t, &opts)?.color_image();
                let i2 = backend.forward(&model, &c2, t, &opts)?.color_image();
                let il = inter_loss(&i1, &i2, weight)?;
                loss += il.value;
                backend.backward(
                    &model,
                    &PixelGrads {
                        color: &il.grad2,
                        alpha: None,
                        depth: None,
                    },
                    &mut grads,
                )?;
                backend.forward(&model, &c1, t, &opts)?;
                backend.backward(
                    &model,
                    &PixelGrads {
                        color: &il.grad1,
                        alpha: None,
                        depth: None,
                    },
                    &mut grads,
                )?;
                stats.inter_pairs += 1;
            }
        }
        adam.step(&mut model, &grads)?;
        densifier.step(it + 1, &mut model, &mut adam, extent, &mut rng)?;
        if it < window {
            loss_start += loss / window as f64;
        }
        if it >= cfg.iterations.saturating_sub(window) {
            loss_end += loss / window as f64;
        }
        stats.steps += 1;
    }
    stats.loss_start = loss_start;
    stats.loss_end = loss_end;
    Ok(model)
}

/// Trains `kind` on `set` (see the module docs of `method` for the variants).
pub fn train_method(
    kind: MethodKind,
    set: &TrainingSet,
    cfg: &MethodConfig,
) -> Result<(TrainedModel, TrainStats), MethodError> {
    cfg.validate()?;
    let start = Instant::now();
    let mut stats = TrainStats::default();
    let model = match kind {
        MethodKind::PerLocation => {
            // Fair budget: the scene's `iterations` steps are split evenly over the
            // locations (a joint model spends them all on one set), with the schedules
            // scaled to the shorter runs.
            let l = set.num_cameras.max(1) as u64;
            let lcfg = cfg.with_steps((cfg.iterations / l).max(1));
            let mut sets = Vec::new();
            for loc in 0..set.num_cameras {
                let views: Vec<&SampleView> =
                    set.real.iter().filter(|v| v.location == loc).collect();
                stats.real_views += views.len();
                let mut st = SetStats {
                    location: Some(loc),
                    ..SetStats::default()
                };
                let g = optimise(
                    &views,
                    set.init_points[loc].clone(),
                    set,
                    &lcfg,
                    kind,
                    cfg.seed.wrapping_add(loc as u64 + 1),
                    &mut st,
                )?;
                stats.iterations += st.steps;
                stats.sets.push(st);
                sets.push((set.locations[loc], g));
            }
            TrainedModel::PerLocation(PerLocationModel::new(sets)?)
        }
        _ => {
            let mut views: Vec<&SampleView> = set.real.iter().collect();
            stats.real_views = views.len();
            if kind.uses_bridges() {
                if set.bridge_views.is_empty() {
                    return Err(MethodError::BadInput(format!(
                        "{} needs bridge views; the training set has none",
                        kind.name()
                    )));
                }
                views.extend(set.bridge_views.iter());
                stats.bridge_views = set.bridge_views.len();
            }
            let points = set.init_points.iter().flatten().copied().collect();
            // The Gaussian budget is per location: a joint model of L locations gets L×
            // the caps, so every method has the same total budget as `per-location`.
            let l = set.num_cameras.max(1);
            let mut jcfg = cfg.clone();
            jcfg.init_max_points = cfg.init_max_points.saturating_mul(l);
            jcfg.densify.max_gaussians = cfg.densify.max_gaussians.saturating_mul(l);
            let mut st = SetStats::default();
            let g = optimise(&views, points, set, &jcfg, kind, cfg.seed, &mut st)?;
            stats.iterations = st.steps;
            stats.sets.push(st);
            TrainedModel::Joint(g)
        }
    };
    stats.seconds = start.elapsed().as_secs_f64();
    stats.gaussians = model.num_gaussians();
    stats.inter_pairs = stats.sets.iter().map(|s| s.inter_pairs).sum();
    Ok((model, stats))
}
