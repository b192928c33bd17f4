//! Owns depth refinement from the reconstruction (issue 11 item 1): after a warm-up, the
//! jointly optimised Gaussians are rendered at every camera (range per panorama pixel,
//! `splat::render_erp`), fused with the stereo depth and the bridge views re-synthesized
//! from the fused depth, then training goes on with them. Off by default: see
//! [`DepthRefine`] for what was measured.
//!
//! Ground truth never enters here: the fused depth comes from the stereo and the model;
//! scoring it against the generator's range is the evaluation's business (it receives the
//! fused maps through `train_method_with`'s callback).

use super::dataset::{bridge_views, set_bridges, RigPlan, SetImages, TrainingSet};
use super::{MethodConfig, MethodError};
use crate::depth::DepthMap;
use crate::geometry::Erp;
use crate::splat::{render_erp, Backend, Gaussians, RenderOptions};
use serde::{Deserialize, Serialize};

/// Called with (round, steps done, the fused depth `[slot][camera]`) after every round.
pub type OnRefine<'a> = dyn FnMut(usize, u64, &[Vec<DepthMap>]) + 'a;

/// When and how the depth is refined (`MethodConfig::depth_refine`).
///
/// Measured 2026-12-18. A one-off probe (not kept: stitch4d trained on intersection_s1
/// with the mini profile, its rendered range at both cameras of frames 0/3/6/9 scored
/// against `/gt` depth per region like `stitch4d eval-depth`): the model's rendered
/// (expected, alpha-normalised) range is far worse than the stereo where the stereo
/// matched (below the horizon AbsRel 0.05 → 0.22–0.39, δ<1.25 0.97 → 0.15–0.57 at steps
/// 0/300/600) — Gaussians fitted to one viewpoint per location have arbitrary depth along
/// the ray, and blobs cut grazing rays short — but lower in AbsRel where the stereo only
/// filled (below the horizon: 0.84 → 0.29 at step 300, δ<1.25 though 0.78 → 0.47). Hence
/// this design: rendered range replaces only the stereo's filled pixels.
///
/// One round after 300 of 600 steps, stitch4d, full setting, mini profile, trajectory /
/// seen PSNR, depth AbsRel / δ<1.25 (all pixels; the stereo's filled pixels) from the
/// report's diagnostics (`stitch4d eval bags/X_s1.mcap --setting full --method stitch4d
/// --config C.json` with `{"depth_refine": {"at_steps": [300]}}`):
/// - intersection_s1: off 20.43 / 26.62, depth 0.553 / 0.789 (0.753 / 0.714); filled
///   pixels refined 20.08 / 26.44, depth 0.334 / 0.521 (0.428 / 0.318); `only_nearer`
///   19.84 / 26.13, depth 0.311 / 0.525 (0.393 / 0.324);
/// - residential_s1: off 21.43 / 26.37, depth 0.916 / 0.705 (1.337 / 0.588); refined
///   21.46 / 26.16, depth 0.384 / 0.560 (0.479 / 0.352); `only_nearer` 21.34 / 26.15,
///   0.354 / 0.574 (0.431 / 0.374).
///
/// AbsRel falls by 40–60 % (the far ground the fill put where façades stand is gone) but
/// δ<1.25 falls too, and the bridges built from it cost PSNR on both tuned scenes, so
/// refinement stays off and was not run on the s2 scenes. The warp is hurt more by many
/// moderately wrong depths than helped by fewer gross ones: a better depth *from the
/// model* needs Gaussians whose geometry is constrained (e.g. a median-depth render, or
/// depth/normal regularisers), not the colour fit alone.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DepthRefine {
    /// Steps after which a round runs (ascending; e.g. `[300]` for one round halfway
    /// through the mini profile's 600). Scaled with the schedules by `with_steps`.
    pub at_steps: Vec<u64>,
    /// Stereo confidence below which a pixel counts as filled (the stereo's own fill
    /// threshold, 0.3, by default).
    #[serde(default = "default_fill_below")]
    pub fill_below: f32,
    /// Confidence given to a filled pixel that took the rendered range.
    #[serde(default = "default_rendered_confidence")]
    pub rendered_confidence: f32,
    /// Take the rendered range only where it is nearer than the stereo's fill by more than
    /// a factor 1.25 (the fill's failure is ground where a façade stands: too far).
    #[serde(default)]
    pub only_nearer: bool,
}

/// [`DepthRefine::only_nearer`]'s factor (δ<1.25's).
const NEARER_FACTOR: f32 = 1.25;

fn default_fill_below() -> f32 {
    0.3
}

fn default_rendered_confidence() -> f32 {
    0.3
}

impl DepthRefine {
    /// A problem with the settings, named.
    pub fn problem(&self) -> Option<String> {
        if !self.at_steps.windows(2).all(|w| w[0] < w[1]) {
            return Some(format!(
                "depth_refine.at_steps {:?} must ascend",
                self.at_steps
            ));
        }
        if !(0.0..=1.0).contains(&self.fill_below) {
            return Some(format!(
                "depth_refine.fill_below {} not in [0, 1]",
                self.fill_below
            ));
        }
        if !(0.0..=1.0).contains(&self.rendered_confidence) {
            return Some(format!(
                "depth_refine.rendered_confidence {} not in [0, 1]",
                self.rendered_confidence
            ));
        }
        None
    }
}

/// The stereo depth of every slot and camera with its filled pixels replaced by the range
/// `model` renders at the camera (where the render shows a surface), `[slot][camera]`.
pub fn fused_depth<B: Backend<f32>>(
    backend: &mut B,
    model: &Gaussians<f32>,
    set: &TrainingSet,
    refine: &DepthRefine,
) -> Result<Vec<Vec<DepthMap>>, MethodError> {
    let opts = RenderOptions {
        background: vec![0.0; model.appearance.feature_dim()],
        detach_dt: true,
        jacobian_clamp_of: None,
    };
    let mut out = Vec::with_capacity(set.depth.len());
    for (slot, maps) in set.depth.iter().enumerate() {
        let time = set.frame_times[set.frames[slot]] as f64;
        let mut fused = Vec::with_capacity(maps.len());
        for (c, stereo) in maps.iter().enumerate() {
            let erp = Erp::new(stereo.range.width, stereo.range.height);
            let r = render_erp(
                backend,
                model,
                &set.camera_poses[c],
                erp,
                (erp.width / 4).max(8),
                time,
                &opts,
            )?;
            let mut d = stereo.clone();
            for i in 0..d.range.data.len() {
                let rendered = r.range.data[i];
                let nearer = rendered * NEARER_FACTOR < d.range.data[i];
                if d.confidence.data[i] < refine.fill_below
                    && rendered.is_finite()
                    && (nearer || !refine.only_nearer)
                {
                    d.range.data[i] = rendered;
                    d.confidence.data[i] = refine.rendered_confidence;
                }
            }
            fused.push(d);
        }
        out.push(fused);
    }
    Ok(out)
}

/// The bridge views of every slot of `set` synthesized again from `depth`
/// (`[slot][camera]`), exactly as the builder made them (same plan, same synthesizer):
/// per slot, the `SampleView`s of its bridges.
pub fn rebuilt_bridges(
    set: &TrainingSet,
    depth: &[Vec<DepthMap>],
    cfg: &MethodConfig,
) -> Result<Vec<Vec<super::SampleView>>, MethodError> {
    let Some(first) = set.panoramas.first().and_then(|p| p.first()) else {
        return Ok(Vec::new());
    };
    let plan = RigPlan::new(
        set.camera_poses.clone(),
        Erp::new(first.width, first.height),
        None,
        cfg,
        true,
    )?;
    let synth = cfg.synthesizer();
    let mut out = Vec::with_capacity(set.frames.len());
    for (slot, d) in depth.iter().enumerate() {
        let images = SetImages {
            cameras: (0..set.num_cameras).collect(),
            rgb: set.panoramas[slot].clone(),
            masks: set.masks[slot].clone(),
            time: set.frame_times[set.frames[slot]],
        };
        let mut views = Vec::new();
        for (bi, bv) in set_bridges(&plan, &images, d, &synth)? {
            views.extend(bridge_views(&plan, bi, &bv, images.time, slot)?);
        }
        out.push(views);
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use crate::method::test_scene::{tiny_config as cfg, tiny_training_set};
    use crate::splat::{Appearance, CpuBackend, Gaussian};

    /// Rebuilding from the builder's own depth gives the builder's bridge views bit for
    /// bit (same plan, same synthesizer, same cuts).
    #[test]
    fn bridges_rebuilt_from_the_same_depth_are_the_same() {
        let set = tiny_training_set();
        let rebuilt = rebuilt_bridges(&set, &set.depth, &cfg()).unwrap();
        let flat: Vec<_> = rebuilt.iter().flatten().collect();
        assert_eq!(flat.len(), set.bridge_views.len());
        assert!(!flat.is_empty());
        for (a, b) in flat.iter().zip(&set.bridge_views) {
            assert_eq!((a.location, a.frame_slot), (b.location, b.frame_slot));
            assert_eq!(a.view.image.data, b.view.image.data);
            assert_eq!(a.view.weight_map, b.view.weight_map);
            assert_eq!(a.view.camera.pose, b.view.camera.pose);
        }
    }

    /// Only the stereo's filled pixels take the rendered range (where the render shows a
    /// surface), with the configured confidence; matched pixels keep the stereo's.
    #[test]
    fn fusion_fills_only_unmatched_pixels_that_the_model_covers() {
        let set = tiny_training_set();
        // one large opaque blob 3 m ahead of camera 0: covers part of its panorama
        let p =
            set.camera_poses[0].translation + set.camera_poses[0].rotation * glam::DVec3::X * 3.0;
        let mut model = Gaussians::<f32>::new(Appearance::Lite, false);
        model.push(&Gaussian::isotropic(
            [p.x as f32, p.y as f32, p.z as f32],
            1.0,
            4.0,
            &[0.5, 0.5, 0.5],
        ));
        let refine = DepthRefine {
            at_steps: vec![1],
            fill_below: 0.3,
            rendered_confidence: 0.25,
            only_nearer: false,
        };
        let fused = fused_depth(&mut CpuBackend::new(), &model, &set, &refine).unwrap();
        let (mut kept, mut filled, mut uncovered) = (0, 0, 0);
        for (s, maps) in fused.iter().enumerate() {
            for (c, d) in maps.iter().enumerate() {
                let st = &set.depth[s][c];
                for i in 0..d.range.data.len() {
                    let (r, conf) = (d.range.data[i], d.confidence.data[i]);
                    if st.confidence.data[i] >= refine.fill_below {
                        assert_eq!((r, conf), (st.range.data[i], st.confidence.data[i]));
                        kept += 1;
                    } else if r != st.range.data[i] || conf != st.confidence.data[i] {
                        assert_eq!(conf, 0.25);
                        // camera 0 sees the blob 2–4 m away, the others farther
                        let near = if c == 0 { 1.5..4.5 } else { 0.5..50.0 };
                        assert!(near.contains(&r), "camera {c}: blob range {r}");
                        filled += 1;
                    } else {
                        uncovered += 1;
                    }
                }
            }
        }
        assert!(
            kept > 0 && filled > 0 && uncovered > 0,
            "{kept} {filled} {uncovered}"
        );
        assert!(DepthRefine {
            at_steps: vec![3, 2],
            ..refine.clone()
        }
        .problem()
        .is_some());
        assert!(DepthRefine {
            fill_below: 2.0,
            ..refine
        }
        .problem()
        .is_some());
    }
}
