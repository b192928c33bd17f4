//! Owns the training loop: view batches at random timestamps, render → loss → backward →
//! Adam, the densification schedule, progress reporting, periodic checkpoints and resume.
//!
//! Input is a list of [`TrainView`]s, so real camera views and synthesized bridge views
//! (with a per-pixel confidence map and a seam-aware view weight β) enter the same way.
//!
//! One iteration (SpacetimeGS `train.py`, generalised to a batch of B views):
//! 1. Draw a view uniformly; with `same_time_batches` (SpacetimeGS renders its batch at
//!    one random timestamp) the other B−1 views are drawn without replacement from the
//!    views of that view's time, else from all views.
//! 2. For each view: render at its time, loss `(1−λ)·L1 + λ·(1−SSIM)` weighted by the
//!    view's map and β (`train::loss`), backward with upstream ∂L/∂image / B (the batch
//!    mean), densification statistics from the per-view gradient (the 1/B undone, as
//!    gsplat's ×n_cameras).
//! 3. Optionally the seam loss γ(δ)·L_inter of one [`SeamPair`] (`train::seam`).
//! 4. Adam step on all groups; then the density-control schedule (`train::densify`).
//!
//! Resume restores model, Adam state, iteration and densification round count from the
//! checkpoint. The gradient statistics restart empty and the random stream is re-seeded
//! from (seed, iteration), so a resumed run is deterministic but not bit-identical to an
//! uninterrupted one.

use super::adam::{Adam, AdamConfig, AdamError};
use super::checkpoint::{self, Checkpoint, CheckpointError};
use super::densify::{Densifier, DensifyConfig, DensifyError};
use super::init::{InitConfig, InitError};
use super::loss::{view_loss, LossError};
use super::seam::{inter_loss, SeamConfig, SeamError};
use crate::eval::metrics;
use crate::geometry::PinholeCamera;
use crate::img::ImageF32;
use crate::splat::{
    Appearance, Backend, Gaussians, Gradients, PixelGrads, RenderOptions, SplatError,
};
use crate::util::Rng;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// One training sample.
#[derive(Clone, Debug)]
pub struct TrainView {
    pub camera: PinholeCamera,
    /// Normalised time in the model's window.
    pub time: f32,
    /// Target RGB in [0, 1], the camera's size.
    pub image: ImageF32,
    /// Optional per-pixel confidence (1 channel or 3), e.g. for synthesized views.
    pub weight_map: Option<ImageF32>,
    /// Scalar loss weight (seam-aware β; 1 for plain views).
    pub view_weight: f32,
    /// Whether the view is synthesized (bridge view) rather than captured.
    pub synthetic: bool,
}

/// Two renders of the same boundary region from neighbouring viewpoints (one on each
/// side of the boundary between two camera locations), for the seam loss L_inter.
/// Both cameras must have the same image size.
#[derive(Clone, Copy, Debug)]
pub struct SeamPair {
    pub a: PinholeCamera,
    pub b: PinholeCamera,
    /// Normalised time at which both are rendered.
    pub time: f32,
    /// Distance δ (metres) of the pair from the boundary; γ(δ) weights its loss.
    pub delta: f32,
}

/// Errors from training.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    /// Occurs when there is nothing to train on.
    #[error("no training views")]
    NoViews,
    /// Occurs when a view's image does not match its camera.
    #[error("training view {index}: {detail}")]
    BadView { index: usize, detail: String },
    /// Occurs when the configuration is unusable.
    #[error("invalid training config: {0}")]
    Config(String),
    /// Occurs when rendering or the backward pass rejects the model or a camera.
    #[error(transparent)]
    Render(#[from] SplatError),
    /// Occurs when the loss or a metric rejects a render/target pair.
    #[error(transparent)]
    Loss(#[from] LossError),
    /// Occurs when optimiser state and model disagree in shape.
    #[error(transparent)]
    Adam(#[from] AdamError),
    /// Occurs when density control fails to edit the model.
    #[error(transparent)]
    Densify(#[from] DensifyError),
    /// Occurs when saving or loading a checkpoint fails.
    #[error(transparent)]
    Checkpoint(#[from] CheckpointError),
    /// Occurs when initialisation input is unusable.
    #[error(transparent)]
    Init(#[from] InitError),
    /// Occurs when a seam pair's renders cannot be compared.
    #[error(transparent)]
    Seam(#[from] SeamError),
}

/// Training settings (one serde struct for config files and checkpoints).
///
/// YAML example:
/// ```yaml
/// iterations: 30000
/// batch_size: 4
/// adam: { lr_opacity: 0.05 }
/// densify: { max_gaussians: 500000 }
/// ```
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TrainConfig {
    /// Total optimiser steps (SpacetimeGS 30 000; the paper 60 000).
    pub iterations: u64,
    /// Views per step (the paper: 4; SpacetimeGS: 2).
    pub batch_size: usize,
    /// SSIM weight λ (0.2).
    pub lambda_ssim: f64,
    /// Draw each batch from the views of one timestamp (SpacetimeGS).
    pub same_time_batches: bool,
    /// Lite background RGB (Full renders use a zero feature background).
    pub background: [f32; 3],
    /// SpacetimeGS's Δt.detach() in motion/rotation/time-feature terms.
    pub detach_dt: bool,
    /// Checkpoint interval in steps (0: only at the end).
    pub checkpoint_every: u64,
    /// Progress-message / log interval in steps.
    pub log_every: u64,
    /// Seed of the batch and densification random streams.
    pub seed: u64,
    /// Scene extent override (metres); `None`: from the cameras (3DGS rule).
    pub extent: Option<f64>,
    pub adam: AdamConfig,
    pub densify: DensifyConfig,
    pub init: InitConfig,
    /// Seam-aware terms (β for callers building views, γ and the L_inter weight here).
    pub seam: SeamConfig,
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            iterations: 30_000,
            batch_size: 4,
            lambda_ssim: super::loss::DEFAULT_LAMBDA_SSIM,
            same_time_batches: true,
            background: [0.0; 3],
            detach_dt: true,
            checkpoint_every: 5000,
            log_every: 100,
            seed: 0,
            extent: None,
            adam: AdamConfig::default(),
            densify: DensifyConfig::default(),
            init: InitConfig::default(),
            seam: SeamConfig::default(),
        }
    }
}

impl TrainConfig {
    /// The scene extent: the `extent` override, else 3DGS's camera rule over the views
    /// (`train::init::camera_extent`), falling back to `fallback` when all views share
    /// one centre (a single panorama).
    pub fn resolve_extent(&self, views: &[TrainView], fallback: f64) -> f64 {
        self.extent.unwrap_or_else(|| {
            super::init::camera_extent(views.iter().map(|v| &v.camera), fallback)
        })
    }
}

/// What one step measured.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct StepReport {
    /// Mean weighted loss over the batch.
    pub loss: f64,
    /// Mean PSNR of the batch renders against their targets (dB).
    pub psnr: f64,
    /// γ-weighted L_inter of the sampled seam pair (0 without pairs).
    pub inter: f64,
    pub gaussians: usize,
}

/// The trainer state; `B` is the rasterizer backend.
pub struct Trainer<B: Backend<f32>> {
    pub config: TrainConfig,
    pub model: Gaussians,
    pub adam: Adam,
    pub densifier: Densifier,
    /// Completed optimiser steps.
    pub iteration: u64,
    pub extent: f64,
    backend: B,
    rng: Rng,
    grads: Gradients,
}

fn check_views(views: &[TrainView]) -> Result<(), TrainError> {
    if views.is_empty() {
        return Err(TrainError::NoViews);
    }
    for (index, v) in views.iter().enumerate() {
        let (w, h) = (v.camera.intrinsics.width, v.camera.intrinsics.height);
        if v.image.width != w || v.image.height != h || v.image.channels != 3 {
            return Err(TrainError::BadView {
                index,
                detail: format!(
                    "image {}x{}x{} for a {w}x{h} camera (RGB expected)",
                    v.image.width, v.image.height, v.image.channels
                ),
            });
        }
        if !v.time.is_finite() || !v.view_weight.is_finite() || v.view_weight < 0.0 {
            return Err(TrainError::BadView {
                index,
                detail: format!("time {} / view weight {}", v.time, v.view_weight),
            });
        }
    }
    Ok(())
}

impl<B: Backend<f32>> Trainer<B> {
    /// A trainer for an initial `model` (e.g. from `train::init::init_from_depth`).
    pub fn new(
        config: TrainConfig,
        model: Gaussians,
        extent: f64,
        backend: B,
    ) -> Result<Self, TrainError> {
        if config.batch_size == 0 {
            return Err(TrainError::Config("batch_size must be ≥ 1".into()));
        }
        if !(extent.is_finite() && extent > 0.0) {
            return Err(TrainError::Config(format!("extent {extent} must be > 0")));
        }
        model.validate()?;
        let adam = Adam::new(config.adam.clone(), extent, &model);
        let densifier = Densifier::new(config.densify.clone(), model.len());
        let rng = Rng::new(config.seed);
        let grads = model.zeros_like();
        Ok(Self {
            config,
            model,
            adam,
            densifier,
            iteration: 0,
            extent,
            backend,
            rng,
            grads,
        })
    }

    /// Restores a trainer from a checkpoint written by [`Trainer::save`].
    pub fn resume(path: &Path, backend: B) -> Result<Self, TrainError> {
        let ck = checkpoint::load(path)?;
        let config: TrainConfig = serde_json::from_value(ck.config["train"].clone())
            .map_err(|e| TrainError::Config(format!("checkpoint config: {e}")))?;
        let rounds = ck.config["densify_rounds"].as_u64().unwrap_or(0) as u32;
        let mut densifier = Densifier::new(config.densify.clone(), ck.model.len());
        densifier.rounds = rounds;
        let grads = ck.model.zeros_like();
        let rng = Rng::new(config.seed).fork(ck.iteration);
        Ok(Self {
            extent: ck.adam.extent,
            config,
            model: ck.model,
            adam: ck.adam,
            densifier,
            iteration: ck.iteration,
            backend,
            rng,
            grads,
        })
    }

    /// The resumable state as a checkpoint.
    pub fn checkpoint(&self) -> Checkpoint {
        Checkpoint {
            iteration: self.iteration,
            model: self.model.clone(),
            adam: self.adam.clone(),
            config: serde_json::json!({
                "train": self.config,
                "densify_rounds": self.densifier.rounds,
            }),
        }
    }

    /// Writes the checkpoint atomically to `path`.
    pub fn save(&self, path: &Path) -> Result<(), TrainError> {
        Ok(checkpoint::save(path, &self.checkpoint())?)
    }

    fn render_options(&self) -> RenderOptions<f32> {
        RenderOptions {
            background: match self.model.appearance {
                Appearance::Lite => self.config.background.to_vec(),
                Appearance::Full => Vec::new(),
            },
            detach_dt: self.config.detach_dt,
        }
    }

    /// Indices of the next batch (see the module docs).
    fn sample_batch(&mut self, views: &[TrainView]) -> Vec<usize> {
        let first = self.rng.below(views.len());
        let mut pool: Vec<usize> = if self.config.same_time_batches {
            let t = views[first].time;
            (0..views.len())
                .filter(|&i| i != first && (views[i].time - t).abs() <= 1e-6)
                .collect()
        } else {
            (0..views.len()).filter(|&i| i != first).collect()
        };
        let mut batch = vec![first];
        while batch.len() < self.config.batch_size && !pool.is_empty() {
            let k = self.rng.below(pool.len());
            batch.push(pool.swap_remove(k));
        }
        batch
    }

    /// One optimisation step over a sampled batch, then the density schedule.
    pub fn step(&mut self, views: &[TrainView]) -> Result<StepReport, TrainError> {
        self.step_with_pairs(views, &[])
    }

    /// [`Self::step`] plus, when `pairs` is not empty and `seam.weight_inter` > 0, the
    /// seam loss of one uniformly drawn pair: L = mean batch loss + γ(δ)·L_inter. The pair
    /// renders do not feed the densification statistics.
    pub fn step_with_pairs(
        &mut self,
        views: &[TrainView],
        pairs: &[SeamPair],
    ) -> Result<StepReport, TrainError> {
        let batch = self.sample_batch(views);
        let opts = self.render_options();
        if self.grads.len() != self.model.len() || self.grads.mlp.len() != self.model.mlp.len() {
            self.grads = self.model.zeros_like();
        } else {
            self.grads.fill_zero();
        }
        let inv_b = 1.0 / batch.len() as f32;
        let (mut loss_sum, mut psnr_sum) = (0.0, 0.0);
        for &vi in &batch {
            let v = &views[vi];
            let out = self
                .backend
                .forward(&self.model, &v.camera, v.time as f64, &opts)?;
            let render = out.color_image();
            let radii = out.radii.clone();
            let l = view_loss(
                &render,
                &v.image,
                v.weight_map.as_ref(),
                v.view_weight,
                self.config.lambda_ssim,
            )?;
            loss_sum += l.value;
            psnr_sum += metrics::psnr(&render, &v.image).map_err(LossError::from)?;
            let upstream: Vec<f32> = l.grad.data.iter().map(|g| g * inv_b).collect();
            let stats = self.backend.backward(
                &self.model,
                &PixelGrads {
                    color: &upstream,
                    alpha: None,
                    depth: None,
                },
                &mut self.grads,
            )?;
            // statistic of the per-view loss: undo the batch mean
            let norms: Vec<f32> = stats
                .mean2d_grad_norm
                .iter()
                .map(|g| g * batch.len() as f32)
                .collect();
            self.densifier.stats.add_view_norms(
                &norms,
                &radii,
                v.camera.intrinsics.width,
                v.camera.intrinsics.height,
            )?;
        }
        let mut inter = 0.0;
        if !pairs.is_empty() && self.config.seam.weight_inter > 0.0 {
            let p = pairs[self.rng.below(pairs.len())];
            inter = self.seam_backward(&p, &opts)?;
        }
        self.adam.step(&mut self.model, &self.grads)?;
        self.iteration += 1;
        self.densifier.step(
            self.iteration,
            &mut self.model,
            &mut self.adam,
            self.extent,
            &mut self.rng,
        )?;
        let n = batch.len() as f64;
        Ok(StepReport {
            loss: loss_sum / n,
            psnr: psnr_sum / n,
            inter,
            gaussians: self.model.len(),
        })
    }

    /// Adds the gradients of γ·L_inter for one pair into `self.grads`; returns its value.
    /// The backend keeps only the last forward's state, so `a` is rendered twice.
    fn seam_backward(
        &mut self,
        p: &SeamPair,
        opts: &RenderOptions<f32>,
    ) -> Result<f64, TrainError> {
        let t = p.time as f64;
        let img_a = self
            .backend
            .forward(&self.model, &p.a, t, opts)?
            .color_image();
        let img_b = self
            .backend
            .forward(&self.model, &p.b, t, opts)?
            .color_image();
        let gamma = self.config.seam.inter_weight(p.delta);
        let l = inter_loss(&img_a, &img_b, gamma as f64)?;
        for (img, cam, g) in [(1, &p.b, &l.grad2), (0, &p.a, &l.grad1)] {
            if img == 0 {
                self.backend.forward(&self.model, cam, t, opts)?;
            }
            self.backend.backward(
                &self.model,
                &PixelGrads {
                    color: g,
                    alpha: None,
                    depth: None,
                },
                &mut self.grads,
            )?;
        }
        Ok(l.value)
    }

    /// Runs until `config.iterations`, with a progress bar when `progress` is set and
    /// checkpoints to `checkpoint_path` every `checkpoint_every` steps and at the end.
    /// Returns the last step's report.
    pub fn train(
        &mut self,
        views: &[TrainView],
        pairs: &[SeamPair],
        checkpoint_path: Option<&Path>,
        progress: bool,
    ) -> Result<StepReport, TrainError> {
        check_views(views)?;
        for (index, p) in pairs.iter().enumerate() {
            let (ia, ib) = (&p.a.intrinsics, &p.b.intrinsics);
            if (ia.width, ia.height) != (ib.width, ib.height) || !p.time.is_finite() {
                return Err(TrainError::Config(format!(
                    "seam pair {index}: sizes {}x{} vs {}x{} must match, time finite",
                    ia.width, ia.height, ib.width, ib.height
                )));
            }
        }
        let total = self.config.iterations;
        let pb = if progress {
            crate::util::progress_bar(total, "train")
        } else {
            indicatif::ProgressBar::hidden()
        };
        pb.set_position(self.iteration);
        let mut last = StepReport::default();
        let (mut ema_loss, mut ema_psnr) = (None::<f64>, None::<f64>);
        while self.iteration < total {
            last = self.step_with_pairs(views, pairs)?;
            let ema = |e: Option<f64>, x: f64| Some(e.map_or(x, |e| 0.9 * e + 0.1 * x));
            ema_loss = ema(ema_loss, last.loss);
            ema_psnr = ema(ema_psnr, last.psnr);
            pb.inc(1);
            let every = self.config.log_every.max(1);
            if self.iteration % every == 0 || self.iteration == total {
                let msg = format!(
                    "loss {:.4} psnr {:.2} dB  {} gaussians",
                    ema_loss.unwrap_or(0.0),
                    ema_psnr.unwrap_or(0.0),
                    last.gaussians
                );
                tracing::debug!(iteration = self.iteration, "{msg}");
                pb.set_message(msg);
            }
            if let Some(p) = checkpoint_path {
                let ce = self.config.checkpoint_every;
                if (ce > 0 && self.iteration % ce == 0) || self.iteration == total {
                    self.save(p)?;
                }
            }
        }
        pb.finish();
        Ok(last)
    }

    /// Mean PSNR over `views` rendered with the current model (no training).
    pub fn evaluate_psnr(&mut self, views: &[TrainView]) -> Result<f64, TrainError> {
        check_views(views)?;
        let opts = self.render_options();
        let mut sum = 0.0;
        for v in views {
            let out = self
                .backend
                .forward(&self.model, &v.camera, v.time as f64, &opts)?;
            sum += metrics::psnr(&out.color_image(), &v.image).map_err(LossError::from)?;
        }
        Ok(sum / views.len() as f64)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::{Pinhole, Pose};
    use crate::splat::{CpuBackend, Gaussian};
    use crate::train::init::{init_from_depth, InitFrame};
    use glam::DVec3;

    /// Ground truth: five coloured Gaussians around the origin; six 40×40 cameras on a
    /// circle of radius 4 looking at the origin.
    fn toy_scene() -> (Gaussians, Vec<PinholeCamera>) {
        let mut gt = Gaussians::new(Appearance::Lite, false);
        let blobs = [
            ([0.0, 0.0, 0.0], [0.9, 0.2, 0.2]),
            ([0.6, 0.3, 0.2], [0.2, 0.9, 0.2]),
            ([-0.5, 0.4, -0.3], [0.2, 0.3, 0.9]),
            ([0.2, -0.6, 0.4], [0.9, 0.9, 0.2]),
            ([-0.3, -0.3, 0.5], [0.8, 0.4, 0.9]),
        ];
        for (p, c) in blobs {
            gt.push(&Gaussian::isotropic(p, 0.35, 3.0, &c));
        }
        let cams = (0..6)
            .map(|k| {
                let a = k as f64 * std::f64::consts::TAU / 6.0;
                let pos = DVec3::new(4.0 * a.cos(), 4.0 * a.sin(), 0.8);
                PinholeCamera {
                    intrinsics: Pinhole::from_fov(40, 40, 50.0),
                    pose: Pose::look_along(pos, -pos),
                }
            })
            .collect();
        (gt, cams)
    }

    fn setup(iterations: u64) -> (Trainer<CpuBackend<f32>>, Vec<TrainView>) {
        setup_with(iterations, Appearance::Lite)
    }

    fn setup_with(
        iterations: u64,
        appearance: Appearance,
    ) -> (Trainer<CpuBackend<f32>>, Vec<TrainView>) {
        let (gt, cams) = toy_scene();
        let mut backend = CpuBackend::<f32>::new();
        // Full decodes empty pixels to sigmoid(MLP(ray)) ≈ 0.5, so its targets get a grey
        // background (a black one would dominate the first hundreds of steps).
        let bg = match appearance {
            Appearance::Lite => 0.0,
            Appearance::Full => 0.5,
        };
        let opts = RenderOptions {
            background: vec![bg; 3],
            ..Default::default()
        };
        let mut views = Vec::new();
        let mut depths = Vec::new();
        for cam in &cams {
            let out = backend.forward(&gt, cam, 0.5, &opts).unwrap();
            // normalised expected depth where the render is opaque: the "estimated" depth
            let d: Vec<f32> = out
                .depth
                .iter()
                .zip(&out.alpha)
                .map(|(z, a)| if *a > 0.5 { z / a } else { f32::NAN })
                .collect();
            depths.push(ImageF32::from_vec(40, 40, 1, d).unwrap());
            views.push(TrainView {
                camera: *cam,
                time: 0.5,
                image: out.color_image(),
                weight_map: None,
                view_weight: 1.0,
                synthetic: false,
            });
        }
        let config = TrainConfig {
            iterations,
            batch_size: 2,
            checkpoint_every: 0,
            log_every: 10,
            densify: DensifyConfig {
                start_iter: 40,
                stop_iter: 120,
                every: 40,
                opacity_reset_every: 0,
                ..Default::default()
            },
            init: InitConfig {
                pixel_stride: 3,
                ..Default::default()
            },
            ..Default::default()
        };
        let frames: Vec<InitFrame> = (0..3)
            .map(|k| InitFrame {
                camera: &cams[2 * k],
                time: 0.5,
                image: &views[2 * k].image,
                depth: &depths[2 * k],
                mask: None,
            })
            .collect();
        let model = init_from_depth(&frames, appearance, &config.init, &mut Rng::new(1)).unwrap();
        let extent = config.resolve_extent(&views, 1.0);
        assert!(
            (extent - 4.4).abs() < 1e-9,
            "1.1 × camera radius 4, got {extent}"
        );
        let trainer = Trainer::new(config, model, extent, CpuBackend::new()).unwrap();
        (trainer, views)
    }

    #[test]
    fn fits_a_toy_scene() {
        let (mut tr, views) = setup(150);
        let before = tr.evaluate_psnr(&views).unwrap();
        let n0 = tr.model.len();
        tr.train(&views, &[], None, false).unwrap();
        let after = tr.evaluate_psnr(&views).unwrap();
        eprintln!(
            "toy fit: PSNR {before:.2} → {after:.2} dB, {n0} → {} Gaussians",
            tr.model.len()
        );
        assert!(after > before + 3.0, "{before} → {after}");
        assert!(after > 32.0, "PSNR {after}");
        tr.adam.check(&tr.model).unwrap();
    }

    /// The Full appearance (9 features + MLP decoder) trains through the same loop.
    #[test]
    fn full_appearance_improves() {
        let (mut tr, views) = setup_with(60, Appearance::Full);
        let before = tr.evaluate_psnr(&views).unwrap();
        let mlp0 = tr.model.mlp.clone();
        tr.train(&views, &[], None, false).unwrap();
        let after = tr.evaluate_psnr(&views).unwrap();
        eprintln!("toy fit (Full): PSNR {before:.2} → {after:.2} dB");
        assert!(after > before + 2.0 && after > 30.0, "{before} → {after}");
        assert_ne!(tr.model.mlp, mlp0);
    }

    #[test]
    fn checkpoint_resume_continues_the_run() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("ck.safetensors");
        let (mut tr, views) = setup(6);
        tr.train(&views, &[], Some(&path), false).unwrap();
        let resumed = Trainer::resume(&path, CpuBackend::new()).unwrap();
        assert_eq!(resumed.iteration, 6);
        assert_eq!(resumed.model, tr.model);
        assert_eq!(resumed.adam, tr.adam);
        assert_eq!(resumed.config, tr.config);
        let mut resumed = resumed;
        resumed.config.iterations = 8;
        resumed.train(&views, &[], None, false).unwrap();
        assert_eq!(resumed.iteration, 8);
        assert_eq!(resumed.adam.state(crate::splat::ParamGroup::Means).step, 8);
    }

    /// Seam pairs add a γ-weighted L_inter term that training drives down. The view
    /// weights are 0 so that only L_inter acts (the two true views differ in gradient).
    #[test]
    fn seam_pairs_train() {
        let (mut tr, mut views) = setup(40);
        for v in &mut views {
            v.view_weight = 0.0;
        }
        tr.config.seam.weight_inter = 1.0;
        let pairs = [SeamPair {
            a: views[0].camera,
            b: views[1].camera,
            time: 0.5,
            delta: 0.0,
        }];
        let first = tr.step_with_pairs(&views, &pairs).unwrap();
        assert!(first.inter > 0.0);
        tr.train(&views, &pairs, None, false).unwrap();
        let last = tr.step_with_pairs(&views, &pairs).unwrap();
        eprintln!("seam pair L_inter {:.5} → {:.5}", first.inter, last.inter);
        assert!(
            last.inter < 0.8 * first.inter,
            "{} → {}",
            first.inter,
            last.inter
        );
        tr.adam.check(&tr.model).unwrap();
        let mut bad = pairs[0];
        bad.b.intrinsics.width = 30;
        assert!(matches!(
            tr.train(&views, &[bad], None, false),
            Err(TrainError::Config(_))
        ));
    }

    #[test]
    fn bad_views_are_rejected() {
        let (mut tr, mut views) = setup(1);
        views[1].image = ImageF32::new(39, 40, 3);
        assert!(matches!(
            tr.train(&views, &[], None, false),
            Err(TrainError::BadView { index: 1, .. })
        ));
        assert!(matches!(
            tr.train(&[], &[], None, false),
            Err(TrainError::NoViews)
        ));
    }
}
