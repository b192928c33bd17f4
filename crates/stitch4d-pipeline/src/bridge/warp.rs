//! Geometric bridge synthesis: bidirectional depth-based forward warping of the endpoint
//! panoramas into the bridge ERP with softmax splatting, distance-weighted blending,
//! push-pull hole filling and a confidence map.
//!
//! Per endpoint s and source pixel p with range r: X = c_s + r·R_s d(p) is projected into
//! the target ERP (continuous position q, target range ρ = |X − c_t|) and splatted with a
//! separable tent of radius f + ½ px, f the local footprint (half the projected spacing of
//! the pixel's neighbours on the same surface, clamped to `max_footprint`).
//! **Softmax splatting** (Niklaus & Liu, CVPR 2020, "Softmax splatting for video frame
//! interpolation") weights each splat by exp(−α·(ρ/ρ_min − 1)), ρ_min the nearest splat
//! range at that target pixel over both endpoints (a z-buffer pass first), i.e. the
//! relative-depth form of their exp(Z) weights: occluded surfaces fade out smoothly
//! instead of a hard z-test that cracks at sub-pixel gaps.
//! **Blending**: endpoint weight b_s = 1 − d_s / Σ d (d_s its distance to the bridge), times
//! its splat coverage min(Σw, 1), times (floor + its splatted depth confidence): the
//! nearer endpoint and the trusted depth dominate, a surface only one endpoint sees comes
//! from that one.
//! **Holes**: push-pull (Gortler et al. 1996, "The Lumigraph", §3.3 pull-push), with
//! wrap-around in longitude.
//! **Confidence**: where both endpoints cover a pixel, exp(−‖c_A − c_B‖² / 2σ²) (their
//! agreement); ½·coverage where one does; the coverage weight (→ 0) in filled holes; times
//! the splatted depth confidence when given.
//! **Dynamic objects** (`DynamicPolicy`, default `NearestSourceOnly`): both endpoints show
//! the same timestamp, so a moving object stands at the same place in both, but its depth
//! is the least reliable (stereo excludes dynamic pixels), so two copies warped with
//! imperfect depth would land apart as a double image. Dynamic pixels are therefore warped
//! (with their depth) only from the endpoint nearer the bridge — the one whose view of the
//! object is temporally and geometrically most consistent with the bridge's — and dropped
//! from the other; what they hid is filled by the other endpoint's static pixels or holes.

use super::{BridgeError, BridgeRequest, BridgeView, ViewSynthesizer};
use crate::geometry::Erp;
use crate::img::ImageF32;
use glam::DVec2;
use rayon::prelude::*;

/// Tent weight from which a splat takes part in the z-buffer pass (measured on the test
/// scenes: 0.1 → 0.8 moves GT-depth bridge PSNR by ~1 dB, best around 0.4–0.6).
const Z_TEST_MIN_WEIGHT: f32 = 0.5;

/// Which endpoints' dynamic pixels are splatted.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DynamicPolicy {
    /// Only the endpoint nearest the bridge (default; see the module docs).
    NearestSourceOnly,
    /// Both (ghosts when depth is imperfect; for comparison).
    Both,
    /// None (dynamic regions become holes filled from the static surroundings).
    Drop,
}

/// Parameters of `DepthWarpSynthesizer`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WarpParams {
    /// Softmax sharpness α on relative range: a surface 5 % behind the front one gets
    /// weight e^(−α/20). PSNR on the test scenes varies < 0.3 dB for α in 12–80.
    pub alpha: f32,
    /// Largest splat footprint radius (pixels).
    pub max_footprint: f32,
    /// Range used for non-finite (sky) source pixels.
    pub sky_range: f32,
    /// Colour σ of the two-endpoint agreement in the confidence.
    pub agreement_sigma: f32,
    pub dynamic_policy: DynamicPolicy,
    /// Endpoint weights are multiplied by (floor + splatted depth confidence), so that
    /// where both endpoints land on a pixel the one with trusted depth dominates; the
    /// floor keeps low-confidence surfaces from vanishing where only one source sees them.
    pub depth_confidence_floor: f32,
    /// Parallax below which a bridge pixel's confidence is scaled down (degrees; 0: off):
    /// the angle at the surface point between the bridge's ray and the nearest endpoint's
    /// ray to it, θ; the confidence is multiplied by min(1, θ / this). A pixel the nearest
    /// real camera sees from almost the same direction adds only a blurred copy of what
    /// that camera's real views already supervise sharply.
    pub min_parallax_deg: f32,
}

impl Default for WarpParams {
    fn default() -> Self {
        Self {
            alpha: 15.0,
            max_footprint: 2.5,
            sky_range: 1000.0,
            agreement_sigma: 0.1,
            dynamic_policy: DynamicPolicy::NearestSourceOnly,
            depth_confidence_floor: 0.1,
            min_parallax_deg: 0.0,
        }
    }
}

/// The default, geometric `ViewSynthesizer`.
#[derive(Clone, Debug, Default)]
pub struct DepthWarpSynthesizer {
    pub params: WarpParams,
}

/// One source pixel's splat in the target.
#[derive(Clone, Copy)]
struct Splat {
    q: DVec2,
    range: f32,
    radius: f32,
    src: usize,
}

/// Wrapped horizontal difference in [−W/2, W/2).
fn wrap_dx(dx: f64, w: f64) -> f64 {
    (dx + 0.5 * w).rem_euclid(w) - 0.5 * w
}

/// Calls `f(target index, tent weight)` for the target pixels a splat touches.
fn for_footprint(s: &Splat, w: usize, h: usize, mut f: impl FnMut(usize, f32)) {
    let rad = s.radius as f64 + 0.5;
    let x0 = (s.q.x - rad - 0.5).ceil() as i64;
    let x1 = (s.q.x + rad - 0.5).floor() as i64;
    let y0 = ((s.q.y - rad - 0.5).ceil() as i64).max(0);
    let y1 = ((s.q.y + rad - 0.5).floor() as i64).min(h as i64 - 1);
    for y in y0..=y1 {
        let wy = 1.0 - ((y as f64 + 0.5 - s.q.y).abs() / rad);
        if wy <= 0.0 {
            continue;
        }
        for x in x0..=x1 {
            let wx = 1.0 - ((x as f64 + 0.5 - s.q.x).abs() / rad);
            if wx <= 0.0 {
                continue;
            }
            let xi = x.rem_euclid(w as i64) as usize;
            f(y as usize * w + xi, (wx * wy) as f32);
        }
    }
}

impl DepthWarpSynthesizer {
    pub fn new(params: WarpParams) -> Self {
        Self { params }
    }

    fn validate(&self, req: &BridgeRequest) -> Result<(), BridgeError> {
        let p = &self.params;
        if !(p.alpha.is_finite()
            && p.alpha >= 0.0
            && p.max_footprint.is_finite()
            && p.max_footprint >= 0.5
            && p.sky_range.is_finite()
            && p.sky_range > 0.0
            && p.agreement_sigma > 0.0
            && p.depth_confidence_floor.is_finite()
            && p.depth_confidence_floor >= 0.0
            && p.min_parallax_deg.is_finite()
            && p.min_parallax_deg >= 0.0)
        {
            return Err(BridgeError::BadRequest(format!(
                "invalid warp parameters {p:?}"
            )));
        }
        let finite = |pose: &crate::geometry::Pose| {
            pose.translation.is_finite() && pose.rotation.is_finite()
        };
        if !finite(&req.target) || req.sources.iter().any(|s| !finite(&s.pose)) {
            return Err(BridgeError::BadRequest("non-finite pose".into()));
        }
        if req.sources.is_empty() {
            return Err(BridgeError::BadRequest("no source frames".into()));
        }
        if req.erp.width < 2 || req.erp.height < 2 {
            return Err(BridgeError::BadRequest(format!(
                "output ERP too small: {:?}",
                req.erp
            )));
        }
        for (i, s) in req.sources.iter().enumerate() {
            let (w, h) = (s.image.width, s.image.height);
            let ok_img = s.image.channels == 3 && s.image.data.len() == w * h * 3 && w > 1 && h > 1;
            let same = |m: &ImageF32| {
                m.width == w && m.height == h && m.channels == 1 && m.data.len() == w * h
            };
            if !ok_img || !same(&s.range) {
                return Err(BridgeError::BadRequest(format!(
                    "source {i}: image {}x{}x{} and range {}x{}x{} must be RGB and 1-channel of one size",
                    w, h, s.image.channels, s.range.width, s.range.height, s.range.channels
                )));
            }
            if s.dynamic_mask.as_ref().is_some_and(|m| !same(m))
                || s.depth_confidence.as_ref().is_some_and(|m| !same(m))
            {
                return Err(BridgeError::BadRequest(format!(
                    "source {i}: mask/confidence size differs from the image"
                )));
            }
        }
        Ok(())
    }
}

impl ViewSynthesizer for DepthWarpSynthesizer {
    fn name(&self) -> &str {
        "depth-warp softmax splatting + push-pull"
    }

    fn synthesize(&self, req: &BridgeRequest) -> Result<BridgeView, BridgeError> {
        Ok(self.warp(req)?.view)
    }
}

/// One endpoint of a frame, borrowed ([`DepthWarpSynthesizer::overlay_sources`]).
#[derive(Clone, Copy, Debug)]
pub struct DynamicSource<'a> {
    pub pose: crate::geometry::Pose,
    pub image: &'a ImageF32,
    pub range: &'a ImageF32,
    pub dynamic_mask: Option<&'a ImageF32>,
    pub depth_confidence: Option<&'a ImageF32>,
}

/// A bridge panorama of the static scene with its front range per pixel (the z-buffer of
/// the warp; ∞ where no splat landed): what `DepthWarpSynthesizer::overlay_dynamic`
/// composites each frame's moving things over.
#[derive(Clone, Debug)]
pub struct StaticBridge {
    pub view: BridgeView,
    pub front_range: Vec<f32>,
}

impl DepthWarpSynthesizer {
    /// The warp of `req` (the `ViewSynthesizer` output) with its front ranges.
    // Index loops over parallel per-pixel buffers read clearer than zipped iterators here.
    #[allow(clippy::needless_range_loop)]
    pub fn warp(&self, req: &BridgeRequest) -> Result<StaticBridge, BridgeError> {
        self.validate(req)?;
        let p = &self.params;
        let (w, h) = (req.erp.width, req.erp.height);
        let n = w * h;
        let ns = req.sources.len();
        let ct = req.target.translation;
        let inv_rot_t = req.target.rotation.conjugate();
        // Blend weights: 1 − d_s / Σd (one source: 1; coincident: equal).
        let dists: Vec<f64> = req
            .sources
            .iter()
            .map(|s| s.pose.translation.distance(ct))
            .collect();
        let dsum: f64 = dists.iter().sum();
        let blend: Vec<f32> = if ns == 1 || dsum < 1e-9 {
            vec![1.0; ns]
        } else {
            dists.iter().map(|d| (1.0 - d / dsum) as f32).collect()
        };
        let nearest = blend
            .iter()
            .enumerate()
            .max_by(|a, b| a.1.total_cmp(b.1))
            .map_or(0, |(i, _)| i);
        // Project every source pixel.
        let mut splats: Vec<Splat> = Vec::new();
        for (si, s) in req.sources.iter().enumerate() {
            let (sw, sh) = (s.image.width, s.image.height);
            let serp = Erp::new(sw, sh);
            let proj: Vec<(DVec2, f32)> = (0..sw * sh)
                .into_par_iter()
                .map(|i| {
                    let r = s.range.data[i];
                    let r = if r.is_finite() && r > 0.0 {
                        r.min(p.sky_range)
                    } else {
                        p.sky_range
                    };
                    let d = s.pose.transform_vector(serp.pixel_dir(i % sw, i / sw));
                    let x = s.pose.translation + d * r as f64 - ct;
                    let y = inv_rot_t * x;
                    (req.erp.project(y), y.length() as f32)
                })
                .collect();
            let keep_dynamic = match p.dynamic_policy {
                DynamicPolicy::Both => true,
                DynamicPolicy::Drop => false,
                DynamicPolicy::NearestSourceOnly => si == nearest,
            };
            for i in 0..sw * sh {
                if !keep_dynamic && s.dynamic_mask.as_ref().is_some_and(|m| m.data[i] > 0.5) {
                    continue;
                }
                let (u, v) = (i % sw, i / sw);
                let r0 = s.range.data[i];
                // Footprint from neighbours on the same surface (range within 10 %).
                let mut ext: f64 = 0.0;
                for j in [v * sw + (u + 1) % sw, (v + 1).min(sh - 1) * sw + u] {
                    if j == i {
                        continue;
                    }
                    let rj = s.range.data[j];
                    if (rj - r0).abs() <= 0.1 * r0.abs().max(1e-3) {
                        let dq = proj[j].0 - proj[i].0;
                        let dx = wrap_dx(dq.x, w as f64);
                        ext = ext.max(dx.abs()).max(dq.y.abs());
                    }
                }
                splats.push(Splat {
                    q: proj[i].0,
                    range: proj[i].1,
                    radius: (0.5 * ext as f32).clamp(0.5, p.max_footprint),
                    src: si * sw * sh + i,
                });
            }
        }
        let src_of = |k: usize| -> (usize, usize) {
            let mut k = k;
            for (si, s) in req.sources.iter().enumerate() {
                let m = s.image.width * s.image.height;
                if k < m {
                    return (si, k);
                }
                k -= m;
            }
            (0, 0)
        };
        // Pass 1: z-buffer of the nearest splat range.
        let mut zmin = vec![f32::INFINITY; n];
        for s in &splats {
            // Only splats that substantially cover a pixel may occlude others there; a
            // grazing tent tail of a foreground splat must not black out the background.
            for_footprint(s, w, h, |t, tw| {
                if tw >= Z_TEST_MIN_WEIGHT {
                    zmin[t] = zmin[t].min(s.range)
                }
            });
        }
        // Pass 2: softmax-weighted accumulation per source (colour, depth confidence).
        let mut col = vec![0.0f32; ns * n * 3];
        let mut wsum = vec![0.0f32; ns * n];
        let mut dconf = vec![0.0f32; ns * n];
        for s in &splats {
            let (si, i) = src_of(s.src);
            let src = &req.sources[si];
            let c = &src.image.data[3 * i..3 * i + 3];
            let dc = src.depth_confidence.as_ref().map_or(1.0, |m| m.data[i]);
            for_footprint(s, w, h, |t, tw| {
                let z = if zmin[t].is_finite() {
                    zmin[t]
                } else {
                    s.range
                };
                let wt = tw * (-p.alpha * (s.range / z - 1.0).max(0.0)).exp();
                let o = si * n + t;
                wsum[o] += wt;
                dconf[o] += wt * dc;
                col[3 * o] += wt * c[0];
                col[3 * o + 1] += wt * c[1];
                col[3 * o + 2] += wt * c[2];
            });
        }
        // Blend the endpoints.
        let mut image = ImageF32::new(w, h, 3);
        let mut cover = vec![0.0f32; n];
        let mut confidence = ImageF32::new(w, h, 1);
        let bsum: f32 = blend.iter().sum();
        for t in 0..n {
            let (mut acc, mut wacc, mut dacc) = ([0.0f32; 3], 0.0f32, 0.0f32);
            // the first two endpoints that cover this pixel well (no allocation per pixel)
            let mut covered = [[0.0f32; 3]; 2];
            let mut n_cov = 0usize;
            for si in 0..ns {
                let o = si * n + t;
                if wsum[o] <= 1e-6 {
                    continue;
                }
                let inv = 1.0 / wsum[o];
                let cs = [col[3 * o] * inv, col[3 * o + 1] * inv, col[3 * o + 2] * inv];
                let dc = dconf[o] * inv;
                let om = blend[si] * wsum[o].min(1.0) * (p.depth_confidence_floor + dc);
                for k in 0..3 {
                    acc[k] += om * cs[k];
                }
                wacc += om;
                dacc += om * dc;
                if wsum[o] >= 0.3 {
                    if n_cov < 2 {
                        covered[n_cov] = cs;
                    }
                    n_cov += 1;
                }
            }
            if wacc > 0.0 {
                for (k, a) in acc.iter().enumerate() {
                    image.set(t % w, t / w, k, a / wacc);
                }
            }
            let cov = (wacc / (bsum * (p.depth_confidence_floor + 1.0)).max(1e-6)).min(1.0);
            cover[t] = cov;
            let depth_conf = if wacc > 0.0 { dacc / wacc } else { 0.0 };
            let c = if n_cov >= 2 {
                let d2: f32 = (0..3)
                    .map(|k| (covered[0][k] - covered[1][k]).powi(2))
                    .sum();
                (-d2 / (2.0 * p.agreement_sigma * p.agreement_sigma)).exp()
            } else if n_cov == 1 {
                0.5 * cov
            } else {
                0.25 * cov
            };
            let parallax = if p.min_parallax_deg > 0.0 && zmin[t].is_finite() {
                let d = req.target.transform_vector(req.erp.pixel_dir(t % w, t / w));
                let x = ct + d * zmin[t] as f64;
                let to_nearest = x - req.sources[nearest].pose.translation;
                let theta = d.angle_between(to_nearest).to_degrees() as f32;
                (theta / p.min_parallax_deg).min(1.0)
            } else {
                1.0
            };
            confidence.set(t % w, t / w, 0, (c * depth_conf * parallax).clamp(0.0, 1.0));
        }
        let image = push_pull(&image, &cover);
        Ok(StaticBridge {
            view: BridgeView { image, confidence },
            front_range: zmin,
        })
    }

    /// One frame's bridge from the static bridge `base` (the warp of the background) and
    /// the frame's endpoints `req`: only the sources' dynamic pixels (`dynamic_mask`, by
    /// `dynamic_policy`: the endpoint nearest the bridge by default) are warped, with
    /// their ranges, softmax-splatted among themselves as in [`Self::warp`], kept only
    /// where they lie in front of the static surface (`base.front_range` + 5 %), and
    /// composited over `base` by their coverage c = min(Σw, 1):
    /// colour c·dynamic + (1 − c)·static; confidence (1 − c)·static + c·(½·c·depth
    /// confidence), the warp's rule for a pixel one endpoint covers. Static pixels are not
    /// touched, so a frame costs what its moving things cost (`nodes::static_scene`).
    pub fn overlay_dynamic(
        &self,
        base: &StaticBridge,
        req: &BridgeRequest,
    ) -> Result<BridgeView, BridgeError> {
        self.validate(req)?;
        let sources: Vec<DynamicSource<'_>> = req
            .sources
            .iter()
            .map(|s| DynamicSource {
                pose: s.pose,
                image: &s.image,
                range: &s.range,
                dynamic_mask: s.dynamic_mask.as_ref(),
                depth_confidence: s.depth_confidence.as_ref(),
            })
            .collect();
        self.overlay_sources(base, &req.target, req.erp, &sources)
    }

    /// [`Self::overlay_dynamic`] on borrowed endpoints (no copy of the frame's images per
    /// bridge); the endpoints must have passed the checks of `overlay_dynamic`'s request
    /// (one size per endpoint, finite poses) — `nodes::static_scene` checks them once per set.
    #[allow(clippy::needless_range_loop)]
    pub fn overlay_sources(
        &self,
        base: &StaticBridge,
        target: &crate::geometry::Pose,
        erp: Erp,
        sources: &[DynamicSource<'_>],
    ) -> Result<BridgeView, BridgeError> {
        let p = &self.params;
        let (w, h) = (erp.width, erp.height);
        let n = w * h;
        let (bi, bc) = (&base.view.image, &base.view.confidence);
        if bi.width != w || bi.height != h || bi.channels != 3 || bc.data.len() != n {
            return Err(BridgeError::BadRequest(format!(
                "static bridge {}x{}x{} for an output of {w}x{h}",
                bi.width, bi.height, bi.channels
            )));
        }
        if base.front_range.len() != n {
            return Err(BridgeError::BadRequest(format!(
                "static bridge front range of {} pixels for {n}",
                base.front_range.len()
            )));
        }
        for (i, s) in sources.iter().enumerate() {
            let m = s.image.width * s.image.height;
            let ok = s.image.data.len() == 3 * m
                && s.range.data.len() == m
                && s.dynamic_mask.is_none_or(|x| x.data.len() == m)
                && s.depth_confidence.is_none_or(|x| x.data.len() == m);
            if !ok {
                return Err(BridgeError::BadRequest(format!(
                    "source {i}: image, range, mask and confidence sizes differ"
                )));
            }
        }
        let ct = target.translation;
        let inv_rot_t = target.rotation.conjugate();
        let nearest = sources
            .iter()
            .enumerate()
            .min_by(|a, b| {
                let da = a.1.pose.translation.distance(ct);
                let db = b.1.pose.translation.distance(ct);
                da.total_cmp(&db)
            })
            .map_or(0, |(i, _)| i);
        let req_erp = erp;
        let mut splats: Vec<(Splat, f32, [f32; 3])> = Vec::new();
        for (si, s) in sources.iter().enumerate() {
            let keep = match p.dynamic_policy {
                DynamicPolicy::Both => true,
                DynamicPolicy::Drop => false,
                DynamicPolicy::NearestSourceOnly => si == nearest,
            };
            let Some(mask) = s.dynamic_mask.filter(|_| keep) else {
                continue;
            };
            let (sw, sh) = (s.image.width, s.image.height);
            let serp = Erp::new(sw, sh);
            let range_at = |i: usize| {
                let r = s.range.data[i];
                if r.is_finite() && r > 0.0 {
                    r.min(p.sky_range)
                } else {
                    p.sky_range
                }
            };
            let project = |i: usize| {
                let d = s.pose.transform_vector(serp.pixel_dir(i % sw, i / sw));
                let x = s.pose.translation + d * range_at(i) as f64 - ct;
                let y = inv_rot_t * x;
                (req_erp.project(y), y.length() as f32)
            };
            for i in (0..sw * sh).filter(|&i| mask.data[i] > 0.5) {
                let (u, v) = (i % sw, i / sw);
                let (q, range) = project(i);
                let r0 = s.range.data[i];
                let mut ext: f64 = 0.0;
                for j in [v * sw + (u + 1) % sw, (v + 1).min(sh - 1) * sw + u] {
                    if j == i {
                        continue;
                    }
                    let rj = s.range.data[j];
                    if (rj - r0).abs() <= 0.1 * r0.abs().max(1e-3) {
                        let dq = project(j).0 - q;
                        ext = ext.max(wrap_dx(dq.x, w as f64).abs()).max(dq.y.abs());
                    }
                }
                let dc = s.depth_confidence.map_or(1.0, |m| m.data[i]);
                let c = [
                    s.image.data[3 * i],
                    s.image.data[3 * i + 1],
                    s.image.data[3 * i + 2],
                ];
                splats.push((
                    Splat {
                        q,
                        range,
                        radius: (0.5 * ext as f32).clamp(0.5, p.max_footprint),
                        src: i,
                    },
                    dc,
                    c,
                ));
            }
        }
        let mut view = base.view.clone();
        if splats.is_empty() {
            return Ok(view);
        }
        let in_front = |t: usize, range: f32| {
            let f = base.front_range[t];
            !f.is_finite() || range <= f * 1.05
        };
        let mut zmin = vec![f32::INFINITY; n];
        for (s, _, _) in &splats {
            for_footprint(s, w, h, |t, tw| {
                if tw >= Z_TEST_MIN_WEIGHT && in_front(t, s.range) {
                    zmin[t] = zmin[t].min(s.range)
                }
            });
        }
        let mut col = vec![0.0f32; n * 3];
        let mut wsum = vec![0.0f32; n];
        let mut dconf = vec![0.0f32; n];
        for (s, dc, c) in &splats {
            for_footprint(s, w, h, |t, tw| {
                if !in_front(t, s.range) {
                    return;
                }
                let z = if zmin[t].is_finite() {
                    zmin[t]
                } else {
                    s.range
                };
                let wt = tw * (-p.alpha * (s.range / z - 1.0).max(0.0)).exp();
                wsum[t] += wt;
                dconf[t] += wt * dc;
                for k in 0..3 {
                    col[3 * t + k] += wt * c[k];
                }
            });
        }
        for t in 0..n {
            if wsum[t] <= 1e-6 {
                continue;
            }
            let cov = wsum[t].min(1.0);
            let inv = 1.0 / wsum[t];
            for k in 0..3 {
                let o = 3 * t + k;
                view.image.data[o] = cov * col[o] * inv + (1.0 - cov) * view.image.data[o];
            }
            let dyn_conf = 0.5 * cov * dconf[t] * inv;
            let c = &mut view.confidence.data[t];
            *c = ((1.0 - cov) * *c + cov * dyn_conf).clamp(0.0, 1.0);
        }
        Ok(view)
    }
}

/// Push-pull hole filling (Gortler et al. 1996): a weighted pyramid is pulled down by 2×2
/// weighted averages (weights capped at 1), then pushed up, each level keeping its own
/// value where its weight is 1 and blending toward the coarser level's bilinear estimate
/// (longitude wraps) where it is less.
pub fn push_pull(image: &ImageF32, weight: &[f32]) -> ImageF32 {
    let c = image.channels;
    let mut levels: Vec<(ImageF32, Vec<f32>)> = vec![(
        image.clone(),
        weight.iter().map(|w| w.clamp(0.0, 1.0)).collect(),
    )];
    while let Some((img, wt)) = levels.last() {
        if (img.width <= 2 && img.height <= 2) || wt.iter().all(|w| *w >= 1.0) {
            break;
        }
        let (w2, h2) = (img.width.div_ceil(2), img.height.div_ceil(2));
        let mut ci = ImageF32::new(w2, h2, c);
        let mut cw = vec![0.0f32; w2 * h2];
        for y in 0..h2 {
            for x in 0..w2 {
                let mut acc = vec![0.0f32; c];
                let mut ws = 0.0f32;
                for (dx, dy) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
                    let xx = (2 * x + dx) % img.width;
                    let yy = (2 * y + dy).min(img.height - 1);
                    let wv = wt[yy * img.width + xx];
                    ws += wv;
                    for (k, a) in acc.iter_mut().enumerate() {
                        *a += wv * img.get(xx, yy, k);
                    }
                }
                if ws > 0.0 {
                    for (k, a) in acc.iter().enumerate() {
                        ci.set(x, y, k, a / ws);
                    }
                }
                cw[y * w2 + x] = ws.min(1.0);
            }
        }
        levels.push((ci, cw));
    }
    // Push: from the coarsest level up.
    let mut filled = match levels.pop() {
        Some((img, _)) => img,
        None => return image.clone(),
    };
    let mut px = vec![0.0f32; c];
    while let Some((mut img, wt)) = levels.pop() {
        let (sx, sy) = (
            filled.width as f64 / img.width as f64,
            filled.height as f64 / img.height as f64,
        );
        for y in 0..img.height {
            for x in 0..img.width {
                let wv = wt[y * img.width + x];
                if wv >= 1.0 {
                    continue;
                }
                filled.sample_bilinear((x as f64 + 0.5) * sx, (y as f64 + 0.5) * sy, true, &mut px);
                for (k, v) in px.iter().enumerate() {
                    let cur = img.get(x, y, k);
                    img.set(x, y, k, wv * cur + (1.0 - wv) * v);
                }
            }
        }
        filled = img;
    }
    filled
}
