//! Cross-location spherical plane-sweep stereo with semi-global aggregation and a
//! ground-plane prior: the default depth provider, which needs no model weights.
//!
//! For camera A and a neighbouring camera B (the nearest other locations):
//! 1. **Sweep** (Collins 1996 plane sweep, here over concentric spheres, as in spherical
//!    sweeps for omnidirectional stereo, e.g. Im et al. 2016): for each ERP pixel p of A and
//!    each of D range hypotheses r_k, sampled uniformly in inverse range between
//!    `min_range` and `max_range`, the point X = c_A + r_k·d_A(p) is projected into B's
//!    ERP and B's grey value is sampled (bilinear, longitude wraps).
//! 2. **Cost**: zero-mean normalised cross-correlation over a (2r+1)² window,
//!    C = (1 − ZNCC)/2 ∈ [0, 1], computed with box sums over the warped image (longitude
//!    wraps). Dynamic pixels (either side's mask) and textureless windows are excluded.
//!    With `history_frames` > 0 the cost of a pixel static in the current frame is the
//!    mean over the current and earlier frame sets (`DepthInputs::earlier`) in which the
//!    pixel and its partner sample are static (the cameras do not move).
//! 3. **Ground prior** (camera height h known): below the horizon, the plane range
//!    g = h/(−d_z) is an upper bound of the true range (nothing lies under the ground), so
//!    hypotheses beyond g(1 + 5 %) pay `beyond_ground_penalty`, and all pay a small
//!    `ground_weight`·min(|ln(r_k/g)|/0.15, 1) pull toward the plane.
//! 4. **SGM** (Hirschmüller 2008, "Stereo processing by semiglobal matching and mutual
//!    information"): L_r(p,k) = C(p,k) + min(L_r(p−r,k), L_r(p−r,k±1) + P1,
//!    minᵢ L_r(p−r,i) + P2) − minᵢ L_r(p−r,i), summed over 4 or 8 scanline directions;
//!    horizontal and diagonal paths wrap around in longitude.
//! 5. **WTA** with parabolic sub-hypothesis refinement (interpolated in inverse range).
//! 6. **Confidence** = uniqueness (gap to the best cost more than one step away; with
//!    `peak_ratio` > 0 also the peak-ratio test against the best distinct minimum of any
//!    family, Hirschmüller 2008 / OpenCV StereoSGBM's uniquenessRatio) × parallax
//!    (B-pixel motion per hypothesis step, so pixels near the baseline's epipoles where
//!    range is unobservable are rejected) × texture × not dynamic × left-right
//!    consistency (A's point, re-projected into B, must agree with B's own estimate
//!    within `lr_tolerance`).
//! 7. **Fill** (where confidence < `confidence_threshold`): below the horizon the ground
//!    range (with `facade_bound`, no farther than the vertical surface through the nearest
//!    confident non-ground pixel above in the column); above it, "sky" (textureless
//!    pixels connected to the zenith row through textureless pixels) gets `far_range`,
//!    everything else the horizontal distance of the nearest confident non-ground pixel
//!    in its column (façades are vertical; a matched road pixel has no façade above it).
//!    Dynamic pixels
//!    (excluded from matching) get the horizontal distance of the ground just below
//!    their blob's bottom in that column, i.e. objects stand upright on the road.
//!
//! With ~10 m baselines between cameras, overlap is partial: expect valid stereo on the
//! street surfaces and façades seen by both cameras, and prior/propagated values elsewhere;
//! the confidence map says which is which.

use super::{DepthError, DepthInputs, DepthMap, DepthProvider};
use crate::geometry::Erp;
use crate::img::ImageF32;
use glam::DVec3;
use rayon::prelude::*;

/// Parameters of `SphericalSweepStereo`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StereoParams {
    /// Width of the ERP on which matching runs (height keeps the aspect); results are
    /// upsampled to the input size. Stereo at reduced resolution is both faster and more
    /// robust to the large perspective change between far-apart cameras.
    pub work_width: usize,
    /// Number of range hypotheses D.
    pub num_hypotheses: usize,
    pub min_range: f64,
    pub max_range: f64,
    /// ZNCC window radius (window side 2r + 1). 3 (7×7) measured better than 2 on both test
    /// scenes at 256×128 (intersection overall AbsRel 0.66 vs 0.75).
    pub window_radius: usize,
    /// SGM penalty for a one-step change of hypothesis between neighbours.
    pub p1: f32,
    /// SGM penalty for larger jumps.
    pub p2: f32,
    /// 4 (horizontal + vertical) or 8 (plus diagonals) aggregation paths.
    pub num_paths: usize,
    /// How many nearest other cameras to match against (costs are averaged).
    pub max_neighbours: usize,
    pub ground_weight: f32,
    pub beyond_ground_penalty: f32,
    /// Relative range tolerance of the left-right check.
    pub lr_tolerance: f64,
    /// Minimum distance (working-resolution pixels) that the pixel's ray sweeps across B's
    /// panorama between `min_range` and `max_range`; below it (near the baseline's
    /// epipoles) range is unobservable and confidence falls off quadratically. 14 px ≈
    /// 0.3 px per step of the default 48 hypotheses, independent of the hypothesis count.
    pub min_parallax_px: f64,
    /// Also sweep planes of world-up and street-aligned normals (Gallup et al. 2007);
    /// fronto-parallel (spherical) windows fail on the oblique road and façades at
    /// ~10 m baselines.
    pub slanted_planes: bool,
    /// Minimum grey standard deviation of a matching window.
    pub min_texture_std: f32,
    /// Speckle rejection ratio (0 disables): see `reject_outliers`.
    pub outlier_ratio: f32,
    /// Window std below which a pixel may belong to the sky region (fill step).
    pub sky_texture_std: f32,
    /// Uniqueness margin: per-path cost gap that counts as fully unique.
    pub uniqueness_margin: f32,
    /// Peak-ratio test on the aggregated cost (0 disables): a pixel whose best cost S₁ is
    /// not below (1 − `peak_ratio`) × the best *distinct* minimum S₂ (a local minimum of any
    /// sweep family whose inverse range is more than 1.5 sphere steps away) is ambiguous
    /// and loses its confidence, as `uniquenessRatio` in OpenCV's StereoSGBM after
    /// Hirschmüller 2008. Repeating window grids give two near-equal minima one period
    /// apart; the gap term above does not see them when both are deep.
    /// Off: on the bundled scenes the façade false matches are not ambiguous in the
    /// aggregated cost (SGM locks whole façades onto one wrong range), so 0.1 rejects
    /// mostly good ground matches (eval-depth frames 0 + 5, overall AbsRel s1:
    /// intersection 0.564 → 0.566, residential 0.924 → 0.852, arterial 0.150 → 0.156;
    /// above-horizon matched residential 0.659 → 0.608; 0.05 alike).
    pub peak_ratio: f32,
    /// At most this many earlier frame sets (`DepthInputs::earlier`) are matched too and
    /// their costs averaged with the current one on pixels static in both frames (the rig
    /// does not move, so a static pixel's cost curve is the same surface's; a partner
    /// pixel hidden by a passing agent now may be visible then). Pixels dynamic in the
    /// current frame keep its cost alone. 0 = the current frame only.
    /// Off: 2 frames barely move depth on the bundled scenes (their static pixels look
    /// the same in every frame; overall AbsRel intersection_s1 0.279 → 0.272, residential
    /// unchanged, with `facade_bound`) for +50–80 % depth time, and the reconstruction
    /// moved both ways (stitch4d, full, mini: trajectory / seen PSNR vs `facade_bound`
    /// alone: intersection_s1 20.56/26.40 → 20.99/26.97, residential_s1 21.83/26.23 →
    /// 21.75/25.98, intersection_s2 18.96/25.58 → 18.94/25.24, residential_s2
    /// 25.33/29.74 → 25.35/29.29).
    pub history_frames: usize,
    /// Fill below the horizon with min(ground, vertical surface through the nearest
    /// confident non-ground pixel above in the column): ground farther than a matched
    /// façade cannot be seen through it, so unmatched lower façade pixels stop turning
    /// into far ground. Below-horizon filled AbsRel 0.842 → 0.191 (intersection_s1),
    /// 1.484 → 0.716 (residential_s1), 0.862 → 0.247 (intersection_s2), but off: it
    /// costs arterial_s1 0.5 dB (probably matched tree canopies bounding the ground seen
    /// past their trunks);
    /// PSNR in `cli::eval_depth`'s module docs.
    pub facade_bound: bool,
    /// Pixels below this confidence are filled from the priors.
    pub confidence_threshold: f32,
    /// Range written for textureless pixels above the horizon (mostly sky).
    pub far_range: f32,
}

impl Default for StereoParams {
    fn default() -> Self {
        Self {
            work_width: 256,
            num_hypotheses: 48,
            min_range: 1.0,
            max_range: 150.0,
            window_radius: 3,
            p1: 0.03,
            p2: 0.25,
            num_paths: 8,
            max_neighbours: 2,
            ground_weight: 0.05,
            beyond_ground_penalty: 0.5,
            lr_tolerance: 0.1,
            min_parallax_px: 14.0,
            slanted_planes: true,
            min_texture_std: 0.01,
            sky_texture_std: 0.03,
            outlier_ratio: 0.15,
            uniqueness_margin: 0.05,
            peak_ratio: 0.0,
            history_frames: 0,
            facade_bound: false,
            confidence_threshold: 0.3,
            far_range: 200.0,
        }
    }
}

/// Confidence written for filled pixels: ground plane, column propagation, far range.
pub const FILL_CONFIDENCE_GROUND: f32 = 0.25;
pub const FILL_CONFIDENCE_PROPAGATED: f32 = 0.1;
pub const FILL_CONFIDENCE_FAR: f32 = 0.05;

/// Whether a depth confidence marks the column propagation's fill
/// ([`FILL_CONFIDENCE_PROPAGATED`], within the rounding of the bilinear upsampling to the
/// input size): the range of the nearest confident pixel in the column, extended as a
/// vertical surface. A guess that keeps warps finite, not a measurement — near the
/// baseline's epipoles (looking along the street, where range is unobservable) it puts a
/// "wall" in mid-air between the cameras.
pub fn is_propagated_fill(confidence: f32) -> bool {
    (confidence - FILL_CONFIDENCE_PROPAGATED).abs() < 1e-3
}

/// The default provider (see the module docs).
#[derive(Clone, Debug, Default)]
pub struct SphericalSweepStereo {
    pub params: StereoParams,
}

/// One frame of a camera at working resolution.
struct WorkFrame {
    gray: Vec<f32>,
    dynamic: Vec<bool>,
}

/// One camera at working resolution.
struct WorkCam {
    centre: DVec3,
    rot: glam::DQuat,
    gray: Vec<f32>,
    dynamic: Vec<bool>,
    /// Earlier frames (newest first) for temporal cost aggregation.
    earlier: Vec<WorkFrame>,
    /// World-frame unit directions per pixel.
    dirs: Vec<DVec3>,
    height: Option<f64>,
}

/// Raw per-camera stereo result at working resolution.
struct Raw {
    range: Vec<f32>,
    /// Confidence before the left-right check.
    conf: Vec<f32>,
    /// Grey standard deviation of each matching window.
    window_std: Vec<f32>,
}

/// Area/bilinear resize of a (w×h×c) image to (tw×th): box average when the factor is an
/// integer, otherwise bilinear with wrap-around in x.
fn resize(img: &ImageF32, tw: usize, th: usize) -> ImageF32 {
    if img.width == tw && img.height == th {
        return img.clone();
    }
    let c = img.channels;
    let mut out = ImageF32::new(tw, th, c);
    if img.width.is_multiple_of(tw) && img.height.is_multiple_of(th) {
        let (fx, fy) = (img.width / tw, img.height / th);
        let n = (fx * fy) as f32;
        for y in 0..th {
            for x in 0..tw {
                for k in 0..c {
                    let mut s = 0.0;
                    for yy in 0..fy {
                        for xx in 0..fx {
                            s += img.get(x * fx + xx, y * fy + yy, k);
                        }
                    }
                    out.set(x, y, k, s / n);
                }
            }
        }
    } else {
        let (sx, sy) = (img.width as f64 / tw as f64, img.height as f64 / th as f64);
        let mut px = vec![0.0f32; c];
        for y in 0..th {
            for x in 0..tw {
                img.sample_bilinear((x as f64 + 0.5) * sx, (y as f64 + 0.5) * sy, true, &mut px);
                for (k, p) in px.iter().enumerate() {
                    out.set(x, y, k, *p);
                }
            }
        }
    }
    out
}

/// Box sum over a (2r+1)² window; x wraps, y clamps (edge rows repeat).
fn box_sum(src: &[f32], w: usize, h: usize, r: usize) -> Vec<f32> {
    let r = r.min(w / 2);
    let mut tmp = vec![0.0f32; w * h];
    for y in 0..h {
        let row = &src[y * w..(y + 1) * w];
        let mut s: f32 = row[..=r].iter().sum::<f32>() + row[w - r..].iter().sum::<f32>();
        // add index x + r + 1, remove x − r, both modulo w without divisions
        let mut add = r + 1;
        let mut sub = w - r;
        if add >= w {
            add -= w;
        }
        if sub >= w {
            sub -= w;
        }
        for x in 0..w {
            tmp[y * w + x] = s;
            s += row[add] - row[sub];
            add += 1;
            sub += 1;
            if add == w {
                add = 0;
            }
            if sub == w {
                sub = 0;
            }
        }
    }
    let mut out = vec![0.0f32; w * h];
    let ri = r as i64;
    let clamp = |y: i64| y.clamp(0, h as i64 - 1) as usize;
    let mut s = vec![0.0f32; w];
    for d in -ri..=ri {
        let row = &tmp[clamp(d) * w..(clamp(d) + 1) * w];
        for (a, b) in s.iter_mut().zip(row) {
            *a += b;
        }
    }
    for y in 0..h {
        out[y * w..(y + 1) * w].copy_from_slice(&s);
        let (ya, ys) = (clamp(y as i64 + ri + 1), clamp(y as i64 - ri));
        for x in 0..w {
            s[x] += tmp[ya * w + x] - tmp[ys * w + x];
        }
    }
    out
}

/// One SGM recursion step for a pixel: `out = c + min(prev, prev±1 + p1, min(prev) + p2)
/// − min(prev)`.
#[inline]
fn sgm_step(c: &[f32], prev: &[f32], out: &mut [f32], p1: f32, p2: f32) {
    let d = c.len();
    let mp = prev.iter().copied().fold(f32::INFINITY, f32::min);
    for k in 0..d {
        let mut v = prev[k];
        if k > 0 {
            v = v.min(prev[k - 1] + p1);
        }
        if k + 1 < d {
            v = v.min(prev[k + 1] + p1);
        }
        v = v.min(mp + p2);
        out[k] = c[k] + v - mp;
    }
}

/// Semi-global aggregation of a W×H×D cost volume (pixel-major) over 4 or 8 paths.
fn sgm(cost: &[f32], w: usize, h: usize, d: usize, p1: f32, p2: f32, paths: usize) -> Vec<f32> {
    let mut total = vec![0.0f32; w * h * d];
    // Horizontal paths, each row independent; run 1¼ laps so that the wrap-around seam is
    // aggregated with history from the other side.
    total
        .par_chunks_mut(w * d)
        .enumerate()
        .for_each(|(y, trow)| {
            let crow = &cost[y * w * d..(y + 1) * w * d];
            let laps = w + w / 4;
            for dir in [1i64, -1] {
                let mut l = vec![0.0f32; w * d];
                let mut prev = vec![0.0f32; d];
                let mut cur = vec![0.0f32; d];
                for i in 0..laps {
                    let u = if dir > 0 { i % w } else { w - 1 - (i % w) };
                    let c = &crow[u * d..(u + 1) * d];
                    if i == 0 {
                        cur.copy_from_slice(c);
                    } else {
                        sgm_step(c, &prev, &mut cur, p1, p2);
                    }
                    l[u * d..(u + 1) * d].copy_from_slice(&cur);
                    std::mem::swap(&mut prev, &mut cur);
                }
                for (t, v) in trow.iter_mut().zip(&l) {
                    *t += v;
                }
            }
        });
    // Row-sweep paths: down and up, with dx ∈ {0} (4 paths) or {−1, 0, 1} (8 paths).
    let dxs: &[i64] = if paths >= 8 { &[-1, 0, 1] } else { &[0] };
    for down in [true, false] {
        for &dx in dxs {
            let mut prev: Vec<f32> = vec![0.0; w * d];
            let mut cur: Vec<f32> = vec![0.0; w * d];
            for i in 0..h {
                let y = if down { i } else { h - 1 - i };
                let crow = &cost[y * w * d..(y + 1) * w * d];
                if i == 0 {
                    cur.copy_from_slice(crow);
                } else {
                    cur.par_chunks_mut(d).enumerate().for_each(|(u, out)| {
                        let pu = (u as i64 - dx).rem_euclid(w as i64) as usize;
                        sgm_step(
                            &crow[u * d..(u + 1) * d],
                            &prev[pu * d..(pu + 1) * d],
                            out,
                            p1,
                            p2,
                        );
                    });
                }
                for (t, v) in total[y * w * d..(y + 1) * w * d].iter_mut().zip(&cur) {
                    *t += v;
                }
                std::mem::swap(&mut prev, &mut cur);
            }
        }
    }
    total
}

/// Angle between two vectors (radians).
fn angle(a: DVec3, b: DVec3) -> f64 {
    a.cross(b).length().atan2(a.dot(b))
}

impl SphericalSweepStereo {
    pub fn new(params: StereoParams) -> Self {
        Self { params }
    }

    fn validate_params(&self) -> Result<(), DepthError> {
        let p = &self.params;
        let ok = p.work_width >= 8
            && p.num_hypotheses >= 3
            && p.min_range > 0.0
            && p.max_range > p.min_range
            && p.max_range.is_finite()
            && (p.num_paths == 4 || p.num_paths == 8)
            && p.far_range.is_finite()
            && p.far_range as f64 >= p.min_range
            && p.window_radius >= 1
            && p.max_neighbours >= 1
            && [
                p.p1,
                p.p2,
                p.ground_weight,
                p.beyond_ground_penalty,
                p.uniqueness_margin,
                p.peak_ratio,
            ]
            .iter()
            .all(|v| v.is_finite() && *v >= 0.0)
            && p.peak_ratio < 1.0
            && p.uniqueness_margin > 0.0;
        if ok {
            Ok(())
        } else {
            Err(DepthError::BadInput(format!(
                "invalid stereo parameters {p:?}"
            )))
        }
    }

    /// Parameter s of hypothesis index k (fractional allowed), uniform in 1/s on
    /// [s_min, s_max].
    fn hyp_param(&self, k: f64, s_min: f64, s_max: f64) -> f64 {
        let (i0, i1) = (1.0 / s_min, 1.0 / s_max);
        let t = k / (self.params.num_hypotheses - 1) as f64;
        1.0 / (i0 + (i1 - i0) * t)
    }

    /// Range of hypothesis index k for the plain spherical sweep.
    fn hyp_range(&self, k: f64) -> f64 {
        self.hyp_param(k, self.params.min_range, self.params.max_range)
    }

    /// Matches camera `a` against `nbrs` and returns raw range + pre-LR confidence.
    fn match_camera(&self, a: &WorkCam, nbrs: &[&WorkCam], erp: Erp) -> Raw {
        let p = &self.params;
        let (w, h) = (erp.width, erp.height);
        let n = w * h;
        let r = p.window_radius;
        let win = ((2 * r + 1) * (2 * r + 1)) as f32;
        // A's texture: window standard deviation.
        let sa = box_sum(&a.gray, w, h, r);
        let a2: Vec<f32> = a.gray.iter().map(|v| v * v).collect();
        let saa = box_sum(&a2, w, h, r);
        let window_std: Vec<f32> = (0..n)
            .map(|i| {
                let m = sa[i] / win;
                (saa[i] / win - m * m).max(0.0).sqrt()
            })
            .collect();
        let textured: Vec<bool> = window_std.iter().map(|s| *s >= p.min_texture_std).collect();
        // Parallax over the whole spherical sweep, in B pixels.
        let d = p.num_hypotheses;
        let mut parallax = vec![0.0f64; n];
        let px_per_rad = w as f64 / std::f64::consts::TAU;
        let (r0, r1) = (p.min_range, p.max_range);
        for b in nbrs {
            for (i, pp) in parallax.iter_mut().enumerate() {
                let x0 = a.centre + a.dirs[i] * r0 - b.centre;
                let x1 = a.centre + a.dirs[i] * r1 - b.centre;
                *pp = pp.max(angle(x0, x1) * px_per_rad);
            }
        }
        // Sweep families (Gallup et al. 2007, multiple sweeping directions): spheres, and
        // planes whose normals are world up (road, kerbs) and, for a street along the
        // baseline, the two horizontal directions along and across it (façades).
        let mut families = vec![Family::Sphere];
        if p.slanted_planes {
            if let Some(b) = nbrs.first() {
                let base = b.centre - a.centre;
                let bh = DVec3::new(base.x, base.y, 0.0);
                let h_max = a.height.map_or(10.0, |hg| (1.2 * hg).max(3.0));
                families.push(Family::Plane {
                    normal: -DVec3::Z,
                    s_min: 0.3,
                    s_max: h_max,
                    two_sided: false,
                });
                if bh.length() > 1e-6 {
                    let along = bh.normalize();
                    let side = DVec3::Z.cross(along);
                    for nrm in [side, along] {
                        families.push(Family::Plane {
                            normal: nrm,
                            s_min: p.min_range,
                            s_max: 0.5 * p.max_range,
                            two_sided: true,
                        });
                    }
                }
            }
        }
        let mut best_s = vec![f32::INFINITY; n];
        let mut range = vec![p.far_range; n];
        let mut uniq = vec![0.0f32; n];
        // Lowest local minima of every family's aggregated curve, as (cost, inverse range),
        // for the peak-ratio test across families.
        let mut minima: Vec<Vec<(f32, f32)>> = vec![Vec::new(); n];
        // Inverse range of the winner's (unrefined) hypothesis.
        let mut best_inv = vec![0.0f32; n];
        for fam in &families {
            let ranges_of = |i: usize, k: f64| -> Option<f64> { fam.range(self, a.dirs[i], k) };
            let mut cost = vec![0.0f32; n * d];
            if nbrs.is_empty() {
                cost.fill(0.5);
            }
            for b in nbrs {
                let slices: Vec<Vec<f32>> = (0..d)
                    .into_par_iter()
                    .map(|k| self.temporal_slice(a, b, erp, |i| ranges_of(i, k as f64)))
                    .collect();
                let inv = 1.0 / nbrs.len() as f32;
                cost.par_chunks_mut(d).enumerate().for_each(|(i, c)| {
                    for (k, ck) in c.iter_mut().enumerate() {
                        *ck += slices[k][i] * inv;
                    }
                });
            }
            // Ground prior in the volume.
            if let Some(hg) = a.height {
                cost.par_chunks_mut(d).enumerate().for_each(|(i, c)| {
                    if let Some(g) = super::ground_range(hg, 0.0, a.dirs[i].z, 0.02) {
                        for (k, ck) in c.iter_mut().enumerate() {
                            let Some(rk) = ranges_of(i, k as f64) else {
                                continue;
                            };
                            if rk > g * 1.05 {
                                *ck += p.beyond_ground_penalty;
                            }
                            *ck += p.ground_weight * ((rk / g).ln().abs() / 0.15).min(1.0) as f32;
                        }
                    }
                });
            }
            let agg = sgm(&cost, w, h, d, p.p1, p.p2, p.num_paths);
            let npaths = p.num_paths as f32;
            for i in 0..n {
                let s = &agg[i * d..(i + 1) * d];
                if p.peak_ratio > 0.0 {
                    push_local_minima(s, |k| ranges_of(i, k as f64), &mut minima[i]);
                }
                let (mut kb, mut sb) = (0usize, f32::INFINITY);
                for (k, &v) in s.iter().enumerate() {
                    if v < sb {
                        sb = v;
                        kb = k;
                    }
                }
                if sb >= best_s[i] {
                    continue;
                }
                let Some(_) = ranges_of(i, kb as f64) else {
                    continue;
                };
                let second = s
                    .iter()
                    .enumerate()
                    .filter(|(k, _)| k.abs_diff(kb) > 1)
                    .map(|(_, v)| *v)
                    .fold(f32::INFINITY, f32::min);
                let mut kf = kb as f64;
                if kb > 0 && kb + 1 < d {
                    let (l, c, r) = (s[kb - 1] as f64, s[kb] as f64, s[kb + 1] as f64);
                    let den = l - 2.0 * c + r;
                    if den > 1e-9 {
                        kf += (0.5 * (l - r) / den).clamp(-0.5, 0.5);
                    }
                }
                let rr = ranges_of(i, kf).or_else(|| ranges_of(i, kb as f64));
                if let Some(rr) = rr {
                    best_s[i] = sb;
                    best_inv[i] = ranges_of(i, kb as f64).map_or(0.0, |r| (1.0 / r) as f32);
                    range[i] = rr as f32;
                    uniq[i] = ((second - sb) / (npaths * p.uniqueness_margin)).clamp(0.0, 1.0);
                }
            }
        }
        if p.peak_ratio > 0.0 {
            let sep = 1.5 * (1.0 / p.min_range - 1.0 / p.max_range) / (d - 1) as f64;
            for i in 0..n {
                if best_s[i].is_finite()
                    && !passes_peak_ratio(best_s[i], best_inv[i], &minima[i], sep, p.peak_ratio)
                {
                    uniq[i] = 0.0;
                }
            }
        }
        let conf = (0..n)
            .map(|i| {
                let par = (parallax[i] / p.min_parallax_px).min(1.0) as f32;
                let tex = if textured[i] { 1.0 } else { 0.0 };
                let dynamic = if a.dynamic[i] { 0.0 } else { 1.0 };
                if nbrs.is_empty() || !best_s[i].is_finite() {
                    0.0
                } else {
                    uniq[i] * par * par * tex * dynamic
                }
            })
            .collect();
        Raw {
            range,
            conf,
            window_std,
        }
    }

    /// Cost slice of A against B for one hypothesis: the ZNCC cost of the current frame,
    /// averaged on pixels static in the current frame with that of each earlier frame
    /// (up to `history_frames`) where that frame's cost is defined; neutral 0.5 where no
    /// frame defines it.
    fn temporal_slice(
        &self,
        a: &WorkCam,
        b: &WorkCam,
        erp: Erp,
        range_of: impl Fn(usize) -> Option<f64> + Copy,
    ) -> Vec<f32> {
        let mut sum = self.zncc_slice(
            a,
            (&a.gray, &a.dynamic),
            b,
            (&b.gray, &b.dynamic),
            erp,
            range_of,
        );
        let nt = self
            .params
            .history_frames
            .min(a.earlier.len())
            .min(b.earlier.len());
        if nt > 0 {
            let mut count: Vec<f32> = sum
                .iter()
                .map(|c| f32::from(u8::from(c.is_finite())))
                .collect();
            for v in &mut sum {
                if !v.is_finite() {
                    *v = 0.0;
                }
            }
            for t in 0..nt {
                let (fa, fb) = (&a.earlier[t], &b.earlier[t]);
                let s = self.zncc_slice(
                    a,
                    (&fa.gray, &fa.dynamic),
                    b,
                    (&fb.gray, &fb.dynamic),
                    erp,
                    range_of,
                );
                for (i, c) in s.iter().enumerate() {
                    if c.is_finite() && !a.dynamic[i] {
                        sum[i] += c;
                        count[i] += 1.0;
                    }
                }
            }
            for (v, c) in sum.iter_mut().zip(&count) {
                *v = if *c > 0.0 { *v / c } else { f32::NAN };
            }
        }
        for v in &mut sum {
            if !v.is_finite() {
                *v = 0.5;
            }
        }
        sum
    }

    /// ZNCC cost slice of A's frame `fa` (grey, dynamic mask) against B's frame `fb`
    /// warped with the per-pixel range `range_of(i)`; NaN where the hypothesis is not
    /// defined, a pixel is dynamic, or a window lacks valid samples or texture.
    fn zncc_slice(
        &self,
        a: &WorkCam,
        fa: (&[f32], &[bool]),
        b: &WorkCam,
        fb: (&[f32], &[bool]),
        erp: Erp,
        range_of: impl Fn(usize) -> Option<f64>,
    ) -> Vec<f32> {
        let (a_gray, a_dyn) = fa;
        let (b_gray, b_dyn) = fb;
        let a2: Vec<f32> = a_gray.iter().map(|v| v * v).collect();
        let p = &self.params;
        let (w, h) = (erp.width, erp.height);
        let n = w * h;
        let r = p.window_radius;
        let win = ((2 * r + 1) * (2 * r + 1)) as f32;
        let inv_rot = b.rot.conjugate();
        let mut bv = vec![0.0f32; n];
        let mut valid = vec![0.0f32; n];
        let mut px = [0.0f32];
        for i in 0..n {
            let Some(rk) = range_of(i) else { continue };
            let x = inv_rot * (a.centre + a.dirs[i] * rk - b.centre);
            let q = erp.project(x);
            let (qu, qv) = (q.x.floor() as i64, q.y.floor() as i64);
            let qi = qv.clamp(0, h as i64 - 1) as usize * w + qu.rem_euclid(w as i64) as usize;
            if a_dyn[i] || b_dyn[qi] {
                continue;
            }
            bilinear_gray(b_gray, w, h, q.x, q.y, &mut px);
            bv[i] = px[0];
            valid[i] = 1.0;
        }
        let ma: Vec<f32> = valid.iter().zip(a_gray).map(|(m, g)| m * g).collect();
        let ma2: Vec<f32> = valid.iter().zip(&a2).map(|(m, g)| m * g).collect();
        let mb2: Vec<f32> = bv.iter().map(|v| v * v).collect();
        let mab: Vec<f32> = bv.iter().zip(a_gray).map(|(b, a)| a * b).collect();
        let (s_m, s_a, s_aa) = (
            box_sum(&valid, w, h, r),
            box_sum(&ma, w, h, r),
            box_sum(&ma2, w, h, r),
        );
        let (s_b, s_bb, s_ab) = (
            box_sum(&bv, w, h, r),
            box_sum(&mb2, w, h, r),
            box_sum(&mab, w, h, r),
        );
        let min_var = p.min_texture_std * p.min_texture_std;
        (0..n)
            .map(|i| {
                let m = s_m[i];
                if m < 0.5 * win || valid[i] == 0.0 {
                    return f32::NAN;
                }
                let va = s_aa[i] / m - (s_a[i] / m).powi(2);
                let vb = s_bb[i] / m - (s_b[i] / m).powi(2);
                if va < min_var || vb < min_var {
                    return f32::NAN;
                }
                let cov = s_ab[i] / m - s_a[i] * s_b[i] / (m * m);
                let z = (cov / (va * vb).sqrt()).clamp(-1.0, 1.0);
                0.5 * (1.0 - z)
            })
            .collect()
    }
}

/// How many of the lowest local minima of one family's cost curve a pixel keeps.
const MINIMA_PER_FAMILY: usize = 3;

/// Appends the `MINIMA_PER_FAMILY` lowest local minima of the aggregated curve `s`
/// (plateaus count once, at their first index) as (cost, inverse range); hypotheses
/// without a range are skipped.
fn push_local_minima(
    s: &[f32],
    range_of: impl Fn(usize) -> Option<f64>,
    out: &mut Vec<(f32, f32)>,
) {
    let d = s.len();
    let mut found: Vec<(f32, usize)> = Vec::with_capacity(8);
    for k in 0..d {
        let left_ok = k == 0 || s[k] < s[k - 1];
        let right_ok = k + 1 == d || s[k] <= s[k + 1];
        if left_ok && right_ok && s[k].is_finite() {
            found.push((s[k], k));
        }
    }
    found.sort_by(|a, b| a.0.total_cmp(&b.0));
    for &(c, k) in found.iter().take(MINIMA_PER_FAMILY) {
        if let Some(r) = range_of(k) {
            if r > 0.0 {
                out.push((c, (1.0 / r) as f32));
            }
        }
    }
}

/// Peak-ratio test (`StereoParams::peak_ratio`): true when the best cost `best` at inverse
/// range `best_inv` is below (1 − `ratio`) × every local minimum in `minima` whose inverse
/// range differs by more than `sep` (a distinct surface, not the same valley).
fn passes_peak_ratio(
    best: f32,
    best_inv: f32,
    minima: &[(f32, f32)],
    sep: f64,
    ratio: f32,
) -> bool {
    let inv = best_inv as f64;
    let second = minima
        .iter()
        .filter(|(_, iv)| (*iv as f64 - inv).abs() > sep)
        .map(|(c, _)| *c)
        .fold(f32::INFINITY, f32::min);
    !second.is_finite() || best <= (1.0 - ratio) * second
}

/// A family of sweep surfaces: concentric spheres (range = s) or parallel planes
/// n·(X − c_A) = s (range = s / (n·d), defined where n·d ≥ 0.05; two-sided planes take the
/// side each ray points to).
#[derive(Clone, Copy, Debug)]
enum Family {
    Sphere,
    Plane {
        normal: DVec3,
        s_min: f64,
        s_max: f64,
        two_sided: bool,
    },
}

impl Family {
    fn range(&self, st: &SphericalSweepStereo, d: DVec3, k: f64) -> Option<f64> {
        match *self {
            Family::Sphere => Some(st.hyp_range(k)),
            Family::Plane {
                normal,
                s_min,
                s_max,
                two_sided,
            } => {
                let c = normal.dot(d);
                let c = if two_sided { c.abs() } else { c };
                if c < 0.05 {
                    return None;
                }
                let r = st.hyp_param(k, s_min, s_max) / c;
                (r <= st.params.max_range).then_some(r)
            }
        }
    }
}

/// Bilinear sample of a single-channel W×H buffer (x wraps, y clamps).
fn bilinear_gray(g: &[f32], w: usize, h: usize, x: f64, y: f64, out: &mut [f32; 1]) {
    let fx = x - 0.5;
    let fy = y - 0.5;
    let (x0, y0) = (fx.floor(), fy.floor());
    let (tx, ty) = ((fx - x0) as f32, (fy - y0) as f32);
    let (x0, y0) = (x0 as i64, y0 as i64);
    let c = |xi: i64| xi.rem_euclid(w as i64) as usize;
    let rr = |yi: i64| yi.clamp(0, h as i64 - 1) as usize;
    let (xa, xb, ya, yb) = (c(x0), c(x0 + 1), rr(y0), rr(y0 + 1));
    let top = g[ya * w + xa] * (1.0 - tx) + g[ya * w + xb] * tx;
    let bot = g[yb * w + xa] * (1.0 - tx) + g[yb * w + xb] * tx;
    out[0] = top * (1.0 - ty) + bot * ty;
}

impl DepthProvider for SphericalSweepStereo {
    fn name(&self) -> String {
        "spherical-sweep-stereo+ground".into()
    }

    fn history_frames(&self) -> usize {
        self.params.history_frames
    }

    #[allow(clippy::needless_range_loop)] // per-pixel index over parallel buffers
    fn estimate_with_confidence(&self, inputs: &DepthInputs) -> Result<Vec<DepthMap>, DepthError> {
        self.validate_params()?;
        let full = inputs.validate()?;
        let p = &self.params;
        let ww = p.work_width.min(full.width);
        let wh = ((full.height * ww) as f64 / full.width as f64)
            .round()
            .max(2.0) as usize;
        let erp = Erp::new(ww, wh);
        let n = ww * wh;
        let nt = p.history_frames.min(inputs.earlier.len());
        let cams: Vec<WorkCam> = inputs
            .cameras
            .iter()
            .enumerate()
            .map(|(ci, c)| {
                let WorkFrame { gray, dynamic } =
                    work_frame(&c.image, c.dynamic_mask.as_ref(), ww, wh);
                let earlier = inputs.earlier[..nt]
                    .iter()
                    .map(|e| work_frame(&e.images[ci], e.dynamic_masks[ci].as_ref(), ww, wh))
                    .collect();
                let dirs = (0..n)
                    .map(|i| c.pose.transform_vector(erp.pixel_dir(i % ww, i / ww)))
                    .collect();
                WorkCam {
                    centre: c.pose.translation,
                    rot: c.pose.rotation,
                    gray,
                    dynamic,
                    earlier,
                    dirs,
                    height: c.height_above_ground,
                }
            })
            .collect();
        // Neighbours: the nearest `max_neighbours` other cameras (distinct centres).
        let nbr_idx: Vec<Vec<usize>> = (0..cams.len())
            .map(|a| {
                let mut o: Vec<(f64, usize)> = (0..cams.len())
                    .filter(|&b| b != a)
                    .map(|b| (cams[a].centre.distance(cams[b].centre), b))
                    .filter(|(dist, _)| *dist > 1e-3)
                    .collect();
                o.sort_by(|x, y| x.0.total_cmp(&y.0));
                o.into_iter()
                    .take(p.max_neighbours)
                    .map(|(_, b)| b)
                    .collect()
            })
            .collect();
        let raws: Vec<Raw> = (0..cams.len())
            .map(|a| {
                let nb: Vec<&WorkCam> = nbr_idx[a].iter().map(|&b| &cams[b]).collect();
                self.match_camera(&cams[a], &nb, erp)
            })
            .collect();
        let mut out = Vec::with_capacity(cams.len());
        for (a, raw) in raws.iter().enumerate() {
            let cam = &cams[a];
            // Left-right consistency against the nearest neighbour's own estimate.
            let mut conf = raw.conf.clone();
            if let Some(&b) = nbr_idx[a].first() {
                let (cb, rb) = (&cams[b], &raws[b]);
                let inv_rot = cb.rot.conjugate();
                for i in 0..n {
                    if conf[i] <= 0.0 {
                        continue;
                    }
                    let x = cam.centre + cam.dirs[i] * raw.range[i] as f64;
                    let rel = x - cb.centre;
                    let q = erp.project(inv_rot * rel);
                    let qi = (q.y.floor() as i64).clamp(0, wh as i64 - 1) as usize * ww
                        + (q.x.floor() as i64).rem_euclid(ww as i64) as usize;
                    let expected = rel.length();
                    if (rb.range[qi] as f64 - expected).abs() > p.lr_tolerance * expected {
                        conf[i] = 0.0;
                    }
                }
            }
            let conf = self.reject_outliers(&raw.range, conf, erp);
            let (range, conf) = self.fill(cam, raw, conf, erp);
            // Upsample bilinearly (longitude wraps). Measured on a 1024×512 intersection
            // bridge: bilinear 22.11 dB, nearest 21.58 dB, grey-guided nearest-of-4 21.39 dB
            // (softmax splatting tolerates the few mixed ranges at depth edges better than
            // the 4-pixel blocks of nearest).
            let range_img = ImageF32 {
                width: ww,
                height: wh,
                channels: 1,
                data: range,
            };
            let conf_img = ImageF32 {
                width: ww,
                height: wh,
                channels: 1,
                data: conf,
            };
            let (range_full, conf_full) = if ww == full.width && wh == full.height {
                (range_img, conf_img)
            } else {
                (
                    upsample(&range_img, full, false),
                    upsample(&conf_img, full, false),
                )
            };
            out.push(DepthMap {
                range: range_full,
                confidence: conf_full,
            });
        }
        Ok(out)
    }
}

impl SphericalSweepStereo {
    /// Speckle rejection: a confident pixel whose range differs by more than
    /// `outlier_ratio` from the median of the confident ranges in its (2·3+1)² window
    /// (longitude wraps), or that has fewer than 6 confident neighbours there, loses its
    /// confidence (isolated matches on repetitive façades are the typical culprits).
    fn reject_outliers(&self, range: &[f32], conf: Vec<f32>, erp: Erp) -> Vec<f32> {
        let p = &self.params;
        if p.outlier_ratio <= 0.0 {
            return conf;
        }
        let (w, h) = (erp.width, erp.height);
        let ok = |i: usize| conf[i] >= p.confidence_threshold;
        let mut out = conf.clone();
        let mut buf = Vec::with_capacity(49);
        for v in 0..h {
            for u in 0..w {
                let i = v * w + u;
                if !ok(i) {
                    continue;
                }
                buf.clear();
                for dv in -3i64..=3 {
                    let vv = v as i64 + dv;
                    if vv < 0 || vv >= h as i64 {
                        continue;
                    }
                    for du in -3i64..=3 {
                        let uu = (u as i64 + du).rem_euclid(w as i64) as usize;
                        let j = vv as usize * w + uu;
                        if j != i && ok(j) {
                            buf.push(range[j]);
                        }
                    }
                }
                if buf.len() < 6 {
                    out[i] = 0.0;
                    continue;
                }
                buf.sort_by(f32::total_cmp);
                let med = buf[buf.len() / 2];
                if (range[i] / med).max(med / range[i]) > 1.0 + p.outlier_ratio {
                    out[i] = 0.0;
                }
            }
        }
        out
    }

    /// Replaces unconfident pixels by the priors (module docs, step 7).
    fn fill(&self, cam: &WorkCam, raw: &Raw, conf: Vec<f32>, erp: Erp) -> (Vec<f32>, Vec<f32>) {
        let p = &self.params;
        let (w, h) = (erp.width, erp.height);
        let mut range = raw.range.clone();
        let mut out_conf = conf.clone();
        let ok: Vec<bool> = conf.iter().map(|c| *c >= p.confidence_threshold).collect();
        // Sky: pixels above the horizon connected to the top row through smooth pixels
        // (window std < `sky_texture_std`, which lets soft clouds through; 4-neighbours,
        // longitude wraps). Plain walls are enclosed by contrasty edges (parapets,
        // windows, silhouettes against the sky) and stay out of it.
        let smooth = |i: usize| raw.window_std[i] < p.sky_texture_std;
        let mut sky = vec![false; w * h];
        let mut stack: Vec<usize> = (0..w).filter(|&u| smooth(u)).collect();
        for &i in &stack {
            sky[i] = true;
        }
        while let Some(i) = stack.pop() {
            let (u, v) = (i % w, i / w);
            let mut nb = vec![v * w + (u + 1) % w, v * w + (u + w - 1) % w];
            if v > 0 {
                nb.push(i - w);
            }
            if v + 1 < h {
                nb.push(i + w);
            }
            for j in nb {
                if !sky[j] && smooth(j) && cam.dirs[j].z > 0.0 {
                    sky[j] = true;
                    stack.push(j);
                }
            }
        }
        for u in 0..w {
            for v in 0..h {
                let i = v * w + u;
                if ok[i] {
                    continue;
                }
                let dz = cam.dirs[i].z;
                // Dynamic objects stand on the ground: take the ground range just below
                // the bottom of the pixel's dynamic run in its column (the contact line)
                // and extend it up as a vertical surface (constant horizontal distance).
                if cam.dynamic[i] {
                    if let Some(hg) = cam.height {
                        let vc = (v..h).find(|&vv| !cam.dynamic[vv * w + u]);
                        let cos_el = (1.0 - dz * dz).max(0.0).sqrt();
                        if let Some(vc) = vc {
                            let dzc = cam.dirs[vc * w + u].z;
                            if let Some(g) = super::ground_range(hg, 0.0, dzc, 1e-3) {
                                let horiz = g * (1.0 - dzc * dzc).max(0.0).sqrt();
                                if cos_el > 0.05 {
                                    range[i] = ((horiz / cos_el) as f32)
                                        .clamp(p.min_range as f32, p.far_range);
                                    out_conf[i] = FILL_CONFIDENCE_PROPAGATED;
                                    continue;
                                }
                            }
                        }
                    }
                }
                let cos_el = (1.0 - dz * dz).max(0.0).sqrt();
                if let Some(g) = cam
                    .height
                    .and_then(|hg| super::ground_range(hg, 0.0, dz, 1e-3))
                {
                    let mut r = g;
                    if p.facade_bound && cos_el > 0.05 {
                        if let Some(wall) = self.facade_above(cam, &raw.range, &ok, u, v, erp) {
                            r = r.min((wall / cos_el).max(p.min_range));
                        }
                    }
                    range[i] = (r as f32).min(p.far_range);
                    out_conf[i] = FILL_CONFIDENCE_GROUND;
                    continue;
                }
                // A matched road pixel is no façade: a vertical surface raised from it
                // stood in mid-air over the street (the ground test of `facade_above`).
                let on_ground = |j: usize| {
                    cam.height
                        .and_then(|hg| super::ground_range(hg, 0.0, cam.dirs[j].z, 1e-3))
                        .is_some_and(|g| raw.range[j] as f64 > 0.9 * g)
                };
                let propagated = if !sky[i] && cos_el > 0.05 {
                    // nearest confident non-ground pixel in the column, downward first
                    (v + 1..h)
                        .chain((0..v).rev())
                        .find(|&vv| ok[vv * w + u] && !on_ground(vv * w + u))
                        .map(|vv| {
                            let j = vv * w + u;
                            let dzj = cam.dirs[j].z;
                            let horiz = raw.range[j] as f64 * (1.0 - dzj * dzj).max(0.0).sqrt();
                            (horiz / cos_el) as f32
                        })
                } else {
                    None
                };
                match propagated {
                    Some(r) => {
                        range[i] = r.clamp(p.min_range as f32, p.far_range);
                        out_conf[i] = FILL_CONFIDENCE_PROPAGATED;
                    }
                    None => {
                        range[i] = p.far_range;
                        out_conf[i] = FILL_CONFIDENCE_FAR;
                    }
                }
            }
        }
        (range, out_conf)
    }
}

/// Grey image and dynamic flags of one panorama at working resolution (`ww`×`wh`).
fn work_frame(image: &ImageF32, mask: Option<&ImageF32>, ww: usize, wh: usize) -> WorkFrame {
    let n = ww * wh;
    let small = resize(image, ww, wh);
    let gray = (0..n)
        .map(|i| {
            0.299 * small.data[3 * i]
                + 0.587 * small.data[3 * i + 1]
                + 0.114 * small.data[3 * i + 2]
        })
        .collect();
    let dynamic = match mask {
        Some(m) => {
            // Any dynamic sample inside the working pixel marks it dynamic.
            let mut out = vec![false; n];
            let (sx, sy) = (m.width as f64 / ww as f64, m.height as f64 / wh as f64);
            for y in 0..m.height {
                for x in 0..m.width {
                    if m.get(x, y, 0) > 0.5 {
                        let xs = ((x as f64 / sx) as usize).min(ww - 1);
                        let ys = ((y as f64 / sy) as usize).min(wh - 1);
                        out[ys * ww + xs] = true;
                    }
                }
            }
            out
        }
        None => vec![false; n],
    };
    WorkFrame { gray, dynamic }
}

impl SphericalSweepStereo {
    /// Horizontal distance of the nearest confident pixel above (u, v) in its column if
    /// it is not ground (above the horizon, or nearer than the ground plane by > 10 %).
    fn facade_above(
        &self,
        cam: &WorkCam,
        range: &[f32],
        ok: &[bool],
        u: usize,
        v: usize,
        erp: Erp,
    ) -> Option<f64> {
        let w = erp.width;
        let j = (0..v).rev().map(|vv| vv * w + u).find(|&j| ok[j])?;
        let dz = cam.dirs[j].z;
        let g = cam
            .height
            .and_then(|hg| super::ground_range(hg, 0.0, dz, 1e-3));
        let r = range[j] as f64;
        if g.is_some_and(|g| r > 0.9 * g) {
            return None;
        }
        Some(r * (1.0 - dz * dz).max(0.0).sqrt())
    }
}

fn upsample(img: &ImageF32, full: Erp, nearest: bool) -> ImageF32 {
    let mut out = ImageF32::new(full.width, full.height, 1);
    let (sx, sy) = (
        img.width as f64 / full.width as f64,
        img.height as f64 / full.height as f64,
    );
    let mut px = [0.0f32];
    for y in 0..full.height {
        for x in 0..full.width {
            let (fx, fy) = ((x as f64 + 0.5) * sx, (y as f64 + 0.5) * sy);
            if nearest {
                img.sample_nearest(fx, fy, true, &mut px);
            } else {
                img.sample_bilinear(fx, fy, true, &mut px);
            }
            out.set(x, y, 0, px[0]);
        }
    }
    out
}

#[cfg(test)]
#[path = "stereo_tests.rs"]
mod tests;
