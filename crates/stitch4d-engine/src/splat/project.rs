//! Owns per-Gaussian work before and after the tile rasterizer: evaluating the SpacetimeGS
//! time functions at time t, EWA projection to a 2D splat (mean, conic, opacity, depth,
//! opacity-aware radius), and the exact reverse of both (projection backward and the time
//! chain into every parameter group).
//!
//! Forward, for one Gaussian (gsplat `fully_fused_projection`, 3DGS `preprocessCUDA`):
//! - Time: `Δt = t − μ_t`, `α(t) = sigmoid(o)·exp(−(Δt·e^{−s})²)`,
//!   `p = μ + b1Δt + b2Δt² + b3Δt³`, `q = normalize(q0 + Δt·ω)`, `S = diag(exp(ls))`.
//! - View: `p_c = R_cw·p + t_cw` (optical frame); culled unless `0.01 ≤ z ≤ 1e10`.
//! - `Σ = (R(q)S)(R(q)S)ᵀ`, `Σ_c = R_cw Σ R_cwᵀ`, `J = [[fx/z, 0, −fx·u/z], [0, fy/z, −fy·v/z]]`
//!   with `u = clamp(x/z, −cx/fx − 0.3·tanx, (W−cx)/fx + 0.3·tanx)` (v likewise, gsplat
//!   `persp_proj`), `Σ2D = J Σ_c Jᵀ + 0.3·I`, conic `(a, b, c) = Σ2D⁻¹` (entries 00, 01, 11).
//! - Mean: `(fx·x/z + cx, fy·y/z + cy)`; depth `z`.
//! - Radius (gsplat, opacity-aware): `extend = min(3.33, sqrt(2·ln(255·α)))`,
//!   `r_x = ceil(extend·sqrt(Σ2D₀₀))`, `r_y = ceil(extend·sqrt(Σ2D₁₁))`; culled when
//!   `α < 1/255`, `det Σ2D ≤ 0`, any value non-finite, both radii ≤ 0 or the box is
//!   off-screen.
//!
//! Backward: the chain rule through each of these steps; where u or v are clamped the
//! clamped ratio is a constant (no gradient into x or y through J), as in gsplat.

// Index loops mirror the matrix formulas in the docs; iterators would obscure them.
#![allow(clippy::needless_range_loop)]

use super::consts::*;
use super::model::{Appearance, Gaussians};
use super::Real;
use crate::geometry::{Pinhole, PinholeCamera};

pub type M3<F> = [[F; 3]; 3];

#[inline(always)]
fn mat_mul<F: Real>(a: &M3<F>, b: &M3<F>) -> M3<F> {
    let mut o = [[F::zero(); 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            o[i][j] = a[i][0] * b[0][j] + a[i][1] * b[1][j] + a[i][2] * b[2][j];
        }
    }
    o
}

#[inline(always)]
fn transpose<F: Real>(a: &M3<F>) -> M3<F> {
    let mut o = [[F::zero(); 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            o[i][j] = a[j][i];
        }
    }
    o
}

/// Rotation matrix of a unit quaternion (w, x, y, z).
#[inline(always)]
pub fn quat_to_mat<F: Real>(q: [F; 4]) -> M3<F> {
    let [w, x, y, z] = q;
    let one = F::one();
    let two = F::lit(2.0);
    [
        [
            one - two * (y * y + z * z),
            two * (x * y - w * z),
            two * (x * z + w * y),
        ],
        [
            two * (x * y + w * z),
            one - two * (x * x + z * z),
            two * (y * z - w * x),
        ],
        [
            two * (x * z - w * y),
            two * (y * z + w * x),
            one - two * (x * x + y * y),
        ],
    ]
}

/// ∂L/∂q from ∂L/∂R for `quat_to_mat` (q treated as free, no normalisation here).
fn quat_to_mat_vjp<F: Real>(q: [F; 4], g: &M3<F>) -> [F; 4] {
    let [w, x, y, z] = q;
    let two = F::lit(2.0);
    let gw =
        two * (-z * g[0][1] + y * g[0][2] + z * g[1][0] - x * g[1][2] - y * g[2][0] + x * g[2][1]);
    let gx = two
        * (y * g[0][1] + z * g[0][2] + y * g[1][0] - two * x * g[1][1] - w * g[1][2]
            + z * g[2][0]
            + w * g[2][1]
            - two * x * g[2][2]);
    let gy = two
        * (-two * y * g[0][0] + x * g[0][1] + w * g[0][2] + x * g[1][0] + z * g[1][2]
            - w * g[2][0]
            + z * g[2][1]
            - two * y * g[2][2]);
    let gz = two
        * (-two * z * g[0][0] - w * g[0][1] + x * g[0][2] + w * g[1][0] - two * z * g[1][1]
            + y * g[1][2]
            + x * g[2][0]
            + y * g[2][1]);
    [gw, gx, gy, gz]
}

/// A pinhole camera in the rasterizer's float type: world→optical rotation and
/// translation, intrinsics (pixel centres at i + 0.5), and the camera centre.
#[derive(Clone, Copy, Debug)]
pub struct Cam<F> {
    pub r: M3<F>,
    pub t: [F; 3],
    pub fx: F,
    pub fy: F,
    pub cx: F,
    pub cy: F,
    pub width: usize,
    pub height: usize,
    pub centre: [F; 3],
    /// Jacobian clamp limits on x/z (−neg, +pos) and y/z (gsplat `persp_proj`).
    pub lim_x: [F; 2],
    pub lim_y: [F; 2],
}

impl<F: Real> Cam<F> {
    /// The camera of `cam` with the Jacobian clamp of `clamp_of`'s frustum (a crop of a
    /// larger image: `RenderOptions::jacobian_clamp_of`), or its own when `None`.
    pub fn from_pinhole_clamped(cam: &PinholeCamera, clamp_of: Option<&Pinhole>) -> Self {
        let mut c = Self::from_pinhole(cam);
        if let Some(k) = clamp_of {
            let (x, y) = jacobian_limits(k);
            c.lim_x = x;
            c.lim_y = y;
        }
        c
    }

    pub fn from_pinhole(cam: &PinholeCamera) -> Self {
        let w2o = cam.world_to_optical();
        let m = glam::DMat3::from_quat(w2o.rotation);
        let mut r = [[F::zero(); 3]; 3];
        for (i, row) in r.iter_mut().enumerate() {
            for (j, v) in row.iter_mut().enumerate() {
                *v = F::lit(m.col(j)[i]);
            }
        }
        let k = &cam.intrinsics;
        let c = cam.centre();
        let (lim_x, lim_y) = jacobian_limits(k);
        Self {
            lim_x,
            lim_y,
            r,
            t: [
                F::lit(w2o.translation.x),
                F::lit(w2o.translation.y),
                F::lit(w2o.translation.z),
            ],
            fx: F::lit(k.fx),
            fy: F::lit(k.fy),
            cx: F::lit(k.cx),
            cy: F::lit(k.cy),
            width: k.width,
            height: k.height,
            centre: [F::lit(c.x), F::lit(c.y), F::lit(c.z)],
        }
    }

    /// Unit world-space ray direction through the centre of pixel (px, py).
    #[inline]
    pub fn ray_dir(&self, px: usize, py: usize) -> [F; 3] {
        let half = F::lit(0.5);
        let o = [
            (F::lit(px as f64) + half - self.cx) / self.fx,
            (F::lit(py as f64) + half - self.cy) / self.fy,
            F::one(),
        ];
        // world = R_cwᵀ · optical
        let mut d = [F::zero(); 3];
        for (j, dj) in d.iter_mut().enumerate() {
            *dj = self.r[0][j] * o[0] + self.r[1][j] * o[1] + self.r[2][j] * o[2];
        }
        let n = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
        [d[0] / n, d[1] / n, d[2] / n]
    }
}

/// A projected, visible Gaussian: what the tile rasterizer reads.
#[derive(Clone, Copy, Debug, Default)]
pub struct Splat2D<F> {
    /// Pixel coordinates of the centre (continuous; pixel centres at i + 0.5).
    pub mean: [F; 2],
    /// Inverse 2D covariance (a, b, c) = (Σ⁻¹₀₀, Σ⁻¹₀₁, Σ⁻¹₁₁).
    pub conic: [F; 3],
    /// Opacity at time t, α(t) = sigmoid(o)·exp(−(Δt/e^s)²).
    pub opacity: F,
    /// Optical z of the centre (sort key and depth output).
    pub depth: F,
    /// Opacity-aware half-extent in pixels (x, y), clamped to a few image sizes (the
    /// reported radius).
    pub radius: [i32; 2],
    /// The same half-extent unclamped: the pixel box comes from it, so a huge splat whose
    /// centre projects far off-screen still covers the pixels it reaches.
    pub extent: [f64; 2],
    /// `ln(255·opacity) + 1e-3`: where σ exceeds it, α < 1/255 for certain, so the
    /// rasterizer skips the exp (a conservative pre-test; the exact test follows).
    pub sigma_cut: F,
}

/// Upstream gradient of one projected splat (summed over its pixels).
#[derive(Clone, Copy, Debug, Default)]
pub struct Splat2DGrad<F> {
    pub mean: [F; 2],
    pub conic: [F; 3],
    pub opacity: F,
    pub depth: F,
}

#[inline(always)]
fn sigmoid<F: Real>(x: F) -> F {
    F::one() / (F::one() + (-x).exp())
}

/// Intermediate values of one Gaussian's forward, recomputed for the backward pass.
struct Fwd<F> {
    dt: F,
    sig: F,
    opacity: F,
    qnorm: F,
    qn: [F; 4],
    rot: M3<F>,
    scale: [F; 3],
    pc: [F; 3],
    cov_c: M3<F>,
    j: [[F; 3]; 2],
    clamped: [bool; 2],
    cov2d: [F; 3],
}

/// Evaluates the time functions and the EWA projection of Gaussian `i` at time `t`;
/// `None` when it is culled (behind the near plane, degenerate or transparent).
/// `PRECULL`: with the off-screen test before the covariance (`off_screen_for_certain`;
/// `false` only in the test that checks it changes nothing).
fn forward_one<F: Real, const PRECULL: bool>(
    g: &Gaussians<F>,
    i: usize,
    cam: &Cam<F>,
    t: F,
) -> Option<Fwd<F>> {
    let dt = t - g.t_center[i];
    let sig = sigmoid(g.opacity[i]);
    let rr = dt * (-g.t_scale[i]).exp();
    let tfac = (-(rr * rr)).exp();
    let opacity = sig * tfac;
    // NaN opacity (a NaN logit, μ_t or s) must cull: `min` ignores NaN, so the radius and
    // the 0.99 clamp would otherwise make such a splat opaque.
    if !opacity.as_f64().is_finite() || opacity.as_f64() < MIN_ALPHA {
        return None;
    }
    let m = &g.motion[9 * i..9 * i + 9];
    let dt2 = dt * dt;
    let dt3 = dt2 * dt;
    let mut p = [F::zero(); 3];
    for k in 0..3 {
        p[k] = g.means[3 * i + k] + m[k] * dt + m[3 + k] * dt2 + m[6 + k] * dt3;
    }
    let mut pc = cam.t;
    for (a, pca) in pc.iter_mut().enumerate() {
        *pca += cam.r[a][0] * p[0] + cam.r[a][1] * p[1] + cam.r[a][2] * p[2];
    }
    let z = pc[2];
    if z.as_f64() < NEAR_PLANE || z.as_f64() > FAR_PLANE {
        return None;
    }
    // Jacobian clamp of x/z, y/z (gsplat), needed by the cull below and by J.
    let iz = F::one() / z;
    let ux = pc[0] * iz;
    let uy = pc[1] * iz;
    let cux = ux.max(-cam.lim_x[0]).min(cam.lim_x[1]);
    let cuy = uy.max(-cam.lim_y[0]).min(cam.lim_y[1]);
    if PRECULL && off_screen_for_certain(g, i, cam, [ux, uy], [cux, cuy], iz) {
        return None;
    }
    let mut qraw = [F::zero(); 4];
    for k in 0..4 {
        qraw[k] = g.rotation[4 * i + k] + dt * g.omega[4 * i + k];
    }
    let qnorm = qraw.iter().map(|v| *v * *v).sum::<F>().sqrt();
    if qnorm.as_f64() < MIN_QUAT_NORM {
        return None;
    }
    let iq = F::one() / qnorm;
    let qn = [qraw[0] * iq, qraw[1] * iq, qraw[2] * iq, qraw[3] * iq];
    let rot = quat_to_mat(qn);
    let scale = [
        g.log_scale[3 * i].exp(),
        g.log_scale[3 * i + 1].exp(),
        g.log_scale[3 * i + 2].exp(),
    ];
    // M = R S; Σ = M Mᵀ; Σ_c = W Σ Wᵀ = (W M)(W M)ᵀ.
    let mut mm = rot;
    for row in mm.iter_mut() {
        for (c, v) in row.iter_mut().enumerate() {
            *v *= scale[c];
        }
    }
    let wm = mat_mul(&cam.r, &mm);
    let cov_c = mat_mul(&wm, &transpose(&wm));
    // Jacobian with gsplat's clamp of x/z, y/z.
    let clamped = [cux != ux, cuy != uy];
    let j = [
        [cam.fx * iz, F::zero(), -cam.fx * cux * iz],
        [F::zero(), cam.fy * iz, -cam.fy * cuy * iz],
    ];
    // Σ2D = J Σ_c Jᵀ + blur·I.
    let mut js = [[F::zero(); 3]; 2];
    for a in 0..2 {
        for b in 0..3 {
            js[a][b] = j[a][0] * cov_c[0][b] + j[a][1] * cov_c[1][b] + j[a][2] * cov_c[2][b];
        }
    }
    let dot = |a: &[F; 3], b: &[F; 3]| a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
    let blur = F::lit(BLUR_2D);
    let cov2d = [
        dot(&js[0], &j[0]) + blur,
        dot(&js[0], &j[1]),
        dot(&js[1], &j[1]) + blur,
    ];
    Some(Fwd {
        dt,
        sig,
        opacity,
        qnorm,
        qn,
        rot,
        scale,
        pc,
        cov_c,
        j,
        clamped,
        cov2d,
    })
}

/// Whether Gaussian `i`, centred at normalised image coordinates `u` (clamped: `cu`) at
/// inverse depth `iz`, is culled by `project_one`'s off-screen test whatever its
/// rotation: the test before the covariance, so the ~80 % of a training view's Gaussians
/// outside its frustum skip the rotation, the scales and the EWA products. Exact, not an
/// approximation: the 2D variance along x is `J₀ Σ_c J₀ᵀ + blur ≤ ‖J₀‖²·max(scale)² +
/// blur` (Σ_c's largest eigenvalue is the largest squared scale), so the box's
/// half-width is at most `3.33·sqrt(that)`, plus 1 for its ceil; 1 % more covers
/// rounding. Any NaN makes every comparison false and leaves the decision to
/// `project_one`.
#[inline(always)]
fn off_screen_for_certain<F: Real>(
    g: &Gaussians<F>,
    i: usize,
    cam: &Cam<F>,
    u: [F; 2],
    cu: [F; 2],
    iz: F,
) -> bool {
    let ls = &g.log_scale[3 * i..3 * i + 3];
    let smax = ls[0].max(ls[1]).max(ls[2]).as_f64().exp();
    let var = 1.01 * smax * smax;
    let iz = iz.as_f64();
    let (fx, fy) = (cam.fx.as_f64(), cam.fy.as_f64());
    let (cux, cuy) = (cu[0].as_f64(), cu[1].as_f64());
    let jx2 = fx * fx * iz * iz * (1.0 + cux * cux);
    let jy2 = fy * fy * iz * iz * (1.0 + cuy * cuy);
    let rx = GAUSSIAN_EXTEND * (jx2 * var + BLUR_2D).sqrt() + 1.0;
    let ry = GAUSSIAN_EXTEND * (jy2 * var + BLUR_2D).sqrt() + 1.0;
    let mx = fx * u[0].as_f64() + cam.cx.as_f64();
    let my = fy * u[1].as_f64() + cam.cy.as_f64();
    mx + rx <= 0.0 || mx - rx >= cam.width as f64 || my + ry <= 0.0 || my - ry >= cam.height as f64
}

/// Projects Gaussian `i` at normalised time `t`; `None` when culled.
pub fn project_one<F: Real>(g: &Gaussians<F>, i: usize, cam: &Cam<F>, t: F) -> Option<Splat2D<F>> {
    project_one_with::<F, true>(g, i, cam, t)
}

fn project_one_with<F: Real, const PRECULL: bool>(
    g: &Gaussians<F>,
    i: usize,
    cam: &Cam<F>,
    t: F,
) -> Option<Splat2D<F>> {
    let f = forward_one::<F, PRECULL>(g, i, cam, t)?;
    let [s00, s01, s11] = f.cov2d;
    let det = s00 * s11 - s01 * s01;
    if det.as_f64().is_nan() || det.as_f64() <= 0.0 {
        return None;
    }
    let inv = F::one() / det;
    let conic = [s11 * inv, -s01 * inv, s00 * inv];
    let z = f.pc[2];
    let mean = [cam.fx * f.pc[0] / z + cam.cx, cam.fy * f.pc[1] / z + cam.cy];
    let ln_op = (f.opacity.as_f64() / MIN_ALPHA).ln();
    let ext = (2.0 * ln_op).sqrt().min(GAUSSIAN_EXTEND);
    let rx = (ext * s00.as_f64().sqrt()).ceil();
    let ry = (ext * s11.as_f64().sqrt()).ceil();
    if !(rx.is_finite() && ry.is_finite()) || (rx <= 0.0 && ry <= 0.0) {
        return None;
    }
    let (mx, my) = (mean[0].as_f64(), mean[1].as_f64());
    if mx + rx <= 0.0
        || mx - rx >= cam.width as f64
        || my + ry <= 0.0
        || my - ry >= cam.height as f64
    {
        return None;
    }
    // The reported radius is clamped for integer safety; the pixel box uses the exact
    // extent (clamping it culled near-camera splats whose centres project far outside the
    // image though their footprint covers it — the GPU kernels never clamped it).
    let lim = 4.0 * (cam.width + cam.height) as f64;
    Some(Splat2D {
        mean,
        conic,
        opacity: f.opacity,
        depth: z,
        radius: [rx.min(lim) as i32, ry.min(lim) as i32],
        extent: [rx, ry],
        sigma_cut: F::lit(ln_op + 1e-3),
    })
}

/// Splatted features of Gaussian `i` at time t (Lite: RGB; Full: `[albedo, spec, Δt·f_t]`).
#[inline]
pub fn features_at<F: Real>(g: &Gaussians<F>, i: usize, t: F, out: &mut [F]) {
    let fd = g.appearance.feature_dim();
    let src = &g.features[i * fd..(i + 1) * fd];
    out[..fd].copy_from_slice(src);
    if g.appearance == Appearance::Full {
        let dt = t - g.t_center[i];
        for v in &mut out[6..9] {
            *v *= dt;
        }
    }
}

/// Gradient of one Gaussian's parameters (all groups except the shared MLP).
#[derive(Clone, Copy, Debug, Default)]
pub struct GaussGrad<F> {
    pub means: [F; 3],
    pub motion: [F; 9],
    pub rotation: [F; 4],
    pub omega: [F; 4],
    pub log_scale: [F; 3],
    pub opacity: F,
    pub t_center: F,
    pub t_scale: F,
    pub features: [F; 9],
}

impl<F: Real> GaussGrad<F> {
    /// Adds this row into Gaussian `i` of `grads`.
    pub fn add_to(&self, grads: &mut Gaussians<F>, i: usize) {
        let fd = grads.appearance.feature_dim();
        let add = |dst: &mut [F], src: &[F]| {
            for (d, s) in dst.iter_mut().zip(src) {
                *d += *s;
            }
        };
        add(&mut grads.means[3 * i..3 * i + 3], &self.means);
        add(&mut grads.motion[9 * i..9 * i + 9], &self.motion);
        add(&mut grads.rotation[4 * i..4 * i + 4], &self.rotation);
        add(&mut grads.omega[4 * i..4 * i + 4], &self.omega);
        add(&mut grads.log_scale[3 * i..3 * i + 3], &self.log_scale);
        grads.opacity[i] += self.opacity;
        grads.t_center[i] += self.t_center;
        grads.t_scale[i] += self.t_scale;
        add(
            &mut grads.features[fd * i..fd * (i + 1)],
            &self.features[..fd],
        );
    }
}

/// Reverse of `project_one` and `features_at` for Gaussian `i`: writes ∂L/∂(every
/// parameter of i) into `out` (overwriting it), given the splat's upstream gradient `v` and ∂L/∂(splatted features)
/// `v_feat`. With `detach_dt` the motion, rotation and time-feature paths do not reach
/// μ_t (SpacetimeGS's `Δt.detach()`).
#[allow(clippy::too_many_arguments)]
pub fn backward_one<F: Real>(
    g: &Gaussians<F>,
    i: usize,
    cam: &Cam<F>,
    t: F,
    v: &Splat2DGrad<F>,
    v_feat: &[F],
    detach_dt: bool,
    out: &mut GaussGrad<F>,
) {
    *out = GaussGrad::default();
    let Some(f) = forward_one::<F, true>(g, i, cam, t) else {
        return;
    };
    let zero = F::zero();
    let two = F::lit(2.0);
    let fd = g.appearance.feature_dim();
    // Features.
    let mut v_dt_other = zero;
    for k in 0..fd {
        let vf = v_feat[k];
        if g.appearance == Appearance::Full && k >= 6 {
            out.features[k] += f.dt * vf;
            v_dt_other += g.features[i * fd + k] * vf;
        } else {
            out.features[k] += vf;
        }
    }
    // Opacity α = sig·tfac.
    out.opacity = v.opacity * f.opacity * (F::one() - f.sig);
    let es = (-g.t_scale[i]).exp();
    let rr = f.dt * es;
    let v_dt_opa = v.opacity * f.opacity * (-two * rr * es);
    out.t_scale = v.opacity * f.opacity * two * rr * rr;

    // Conic → Σ2D: v_Σ = −C G C with G the symmetric gradient (G01 = G10 = v_b / 2).
    let [s00, s01, s11] = f.cov2d;
    let inv = F::one() / (s00 * s11 - s01 * s01);
    let c = [[s11 * inv, -s01 * inv], [-s01 * inv, s00 * inv]];
    let half = F::lit(0.5);
    let gm = [
        [v.conic[0], half * v.conic[1]],
        [half * v.conic[1], v.conic[2]],
    ];
    let mut cg = [[zero; 2]; 2];
    for a in 0..2 {
        for b in 0..2 {
            cg[a][b] = c[a][0] * gm[0][b] + c[a][1] * gm[1][b];
        }
    }
    let mut vs = [[zero; 2]; 2];
    for a in 0..2 {
        for b in 0..2 {
            vs[a][b] = -(cg[a][0] * c[0][b] + cg[a][1] * c[1][b]);
        }
    }
    // Σ2D = J Σc Jᵀ: v_Σc = Jᵀ vs J; v_J = 2 vs J Σc (vs, Σc symmetric).
    let j = &f.j;
    let mut v_cov_c = [[zero; 3]; 3];
    for a in 0..3 {
        for b in 0..3 {
            let mut s = zero;
            for p in 0..2 {
                for q in 0..2 {
                    s += j[p][a] * vs[p][q] * j[q][b];
                }
            }
            v_cov_c[a][b] = s;
        }
    }
    let mut jsc = [[zero; 3]; 2];
    for p in 0..2 {
        for b in 0..3 {
            jsc[p][b] = j[p][0] * f.cov_c[0][b] + j[p][1] * f.cov_c[1][b] + j[p][2] * f.cov_c[2][b];
        }
    }
    let mut v_j = [[zero; 3]; 2];
    for a in 0..2 {
        for b in 0..3 {
            v_j[a][b] = two * (vs[a][0] * jsc[0][b] + vs[a][1] * jsc[1][b]);
        }
    }
    // J and mean2d → p_c.
    let [x, y, z] = f.pc;
    let iz = F::one() / z;
    let iz2 = iz * iz;
    let mut v_pc = [zero; 3];
    v_pc[0] += cam.fx * iz * v.mean[0];
    v_pc[1] += cam.fy * iz * v.mean[1];
    v_pc[2] += -cam.fx * x * iz2 * v.mean[0] - cam.fy * y * iz2 * v.mean[1] + v.depth;
    // J00 = fx/z, J11 = fy/z, J02 = −fx·u/z, J12 = −fy·w/z with u = x/z (unless clamped).
    v_pc[2] += -cam.fx * iz2 * v_j[0][0] - cam.fy * iz2 * v_j[1][1];
    let u = -j[0][2] * z / cam.fx;
    let w = -j[1][2] * z / cam.fy;
    // ∂J02/∂z at fixed u = fx·u/z²; through u = x/z: ∂u/∂x = 1/z, ∂u/∂z = −x/z².
    v_pc[2] += cam.fx * u * iz2 * v_j[0][2] + cam.fy * w * iz2 * v_j[1][2];
    if !f.clamped[0] {
        let dj_du = -cam.fx * iz * v_j[0][2];
        v_pc[0] += dj_du * iz;
        v_pc[2] += dj_du * (-x * iz2);
    }
    if !f.clamped[1] {
        let dj_dw = -cam.fy * iz * v_j[1][2];
        v_pc[1] += dj_dw * iz;
        v_pc[2] += dj_dw * (-y * iz2);
    }
    // p_c = W p + t → v_p = Wᵀ v_pc.
    let mut v_p = [zero; 3];
    for (b, vpb) in v_p.iter_mut().enumerate() {
        *vpb = cam.r[0][b] * v_pc[0] + cam.r[1][b] * v_pc[1] + cam.r[2][b] * v_pc[2];
    }
    // Σc = W Σ Wᵀ → v_Σ = Wᵀ v_Σc W; Σ = M Mᵀ → v_M = 2 v_Σ M (v_Σ symmetric).
    let v_sigma = mat_mul(&transpose(&cam.r), &mat_mul(&v_cov_c, &cam.r));
    let mut mm = f.rot;
    for row in mm.iter_mut() {
        for (cc, val) in row.iter_mut().enumerate() {
            *val *= f.scale[cc];
        }
    }
    let vsm = mat_mul(&v_sigma, &mm);
    let mut v_rot = [[zero; 3]; 3];
    let mut v_scale = [zero; 3];
    for a in 0..3 {
        for b in 0..3 {
            let vm = two * vsm[a][b];
            v_rot[a][b] = vm * f.scale[b];
            v_scale[b] += vm * f.rot[a][b];
        }
    }
    for k in 0..3 {
        out.log_scale[k] = v_scale[k] * f.scale[k];
    }
    // R(qn), qn = qraw/|qraw|, qraw = q + Δt ω.
    let v_qn = quat_to_mat_vjp(f.qn, &v_rot);
    let d = f.qn.iter().zip(&v_qn).map(|(a, b)| *a * *b).sum::<F>();
    let mut v_qraw = [zero; 4];
    for k in 0..4 {
        v_qraw[k] = (v_qn[k] - f.qn[k] * d) / f.qnorm;
        out.rotation[k] = v_qraw[k];
        out.omega[k] = f.dt * v_qraw[k];
        v_dt_other += g.omega[4 * i + k] * v_qraw[k];
    }
    // Motion: p = μ + b1Δt + b2Δt² + b3Δt³.
    let dt = f.dt;
    let m = &g.motion[9 * i..9 * i + 9];
    for k in 0..3 {
        out.means[k] = v_p[k];
        out.motion[k] = dt * v_p[k];
        out.motion[3 + k] = dt * dt * v_p[k];
        out.motion[6 + k] = dt * dt * dt * v_p[k];
        v_dt_other += v_p[k] * (m[k] + two * m[3 + k] * dt + F::lit(3.0) * m[6 + k] * dt * dt);
    }
    // μ_t: Δt = t − μ_t.
    let v_dt = if detach_dt {
        v_dt_opa
    } else {
        v_dt_opa + v_dt_other
    };
    out.t_center = -v_dt;
}

/// gsplat's clamp of the projection Jacobian for the image `k`: x/z and y/z limited to the
/// image's extent plus `JACOBIAN_CLAMP_MARGIN` × its half field of view on each side.
fn jacobian_limits<F: Real>(k: &Pinhole) -> ([F; 2], [F; 2]) {
    let tanx = 0.5 * k.width as f64 / k.fx;
    let tany = 0.5 * k.height as f64 / k.fy;
    let m = JACOBIAN_CLAMP_MARGIN;
    (
        [
            F::lit(k.cx / k.fx + m * tanx),
            F::lit((k.width as f64 - k.cx) / k.fx + m * tanx),
        ],
        [
            F::lit(k.cy / k.fy + m * tany),
            F::lit((k.height as f64 - k.cy) / k.fy + m * tany),
        ],
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quat_matrix_is_rotation_and_vjp_matches_fd() {
        let q = [0.8f64, 0.2, -0.3, 0.4];
        let n = q.iter().map(|v| v * v).sum::<f64>().sqrt();
        let qn = q.map(|v| v / n);
        let r = quat_to_mat(qn);
        let rrt = mat_mul(&r, &transpose(&r));
        for a in 0..3 {
            for b in 0..3 {
                let e = if a == b { 1.0 } else { 0.0 };
                assert!((rrt[a][b] - e).abs() < 1e-12);
            }
        }
        // L = Σ G ⊙ R(q) for a fixed G: compare vjp with central differences.
        let gm = [[0.3, -1.0, 0.5], [0.2, 0.7, -0.4], [1.1, -0.6, 0.9]];
        let lf = |q: [f64; 4]| {
            let r = quat_to_mat(q);
            (0..9)
                .map(|k| gm[k / 3][k % 3] * r[k / 3][k % 3])
                .sum::<f64>()
        };
        let an = quat_to_mat_vjp(q, &gm);
        for k in 0..4 {
            let mut qp = q;
            let mut qm = q;
            qp[k] += 1e-6;
            qm[k] -= 1e-6;
            let fd = (lf(qp) - lf(qm)) / 2e-6;
            assert!((fd - an[k]).abs() < 1e-7, "{k}: {fd} vs {}", an[k]);
        }
    }

    /// The off-screen test before the covariance changes no projection: on Gaussians
    /// scattered around and behind pinhole cameras (wide, narrow, cropped with another
    /// frustum's Jacobian clamp), of every size up to larger than the view, each is culled
    /// with it exactly when without it, and a kept one is bit-identical; and the test does
    /// cull most of those outside the frustum.
    #[test]
    fn the_early_off_screen_cull_changes_no_projection() {
        use crate::geometry::{PinholeCamera, Pose};
        use crate::splat::Gaussian;
        use crate::util::Rng;
        let mut rng = Rng::new(5);
        let mut m = Gaussians::<f64>::new(Appearance::Lite, false);
        for _ in 0..20_000 {
            let mean = [
                rng.range(-12.0, 12.0),
                rng.range(-12.0, 12.0),
                rng.range(-4.0, 4.0),
            ];
            let mut g = Gaussian::isotropic(mean, 0.1, rng.range(-5.0, 5.0), &[0.5; 3]);
            for k in 0..3 {
                g.log_scale[k] = rng.range(-6.0, 1.5);
            }
            for k in 0..4 {
                g.rotation[k] = rng.normal();
                g.omega[k] = 0.3 * rng.normal();
            }
            for k in 0..9 {
                g.motion[k] = 0.5 * rng.normal();
            }
            g.t_center = rng.range(0.0, 1.0);
            g.t_scale = rng.range(-1.0, 1.0);
            m.push(&g);
        }
        let m32: Gaussians<f32> = m.cast();
        let pose = Pose::new(
            glam::DQuat::from_euler(glam::EulerRot::ZYX, 0.4, -0.2, 0.1),
            glam::DVec3::new(0.3, -0.5, 0.2),
        );
        let cams = [
            (Pinhole::from_fov(64, 64, 90.0), None),
            (Pinhole::from_fov(48, 32, 30.0), None),
            (Pinhole::from_fov(96, 96, 120.0), None),
            (
                Pinhole::from_fov(32, 32, 40.0),
                Some(Pinhole::from_fov(128, 128, 120.0)),
            ),
        ];
        let same = |a: &Option<Splat2D<f64>>, b: &Option<Splat2D<f64>>| match (a, b) {
            (None, None) => true,
            (Some(a), Some(b)) => {
                a.mean == b.mean
                    && a.conic == b.conic
                    && a.opacity == b.opacity
                    && a.depth == b.depth
                    && a.radius == b.radius
                    && a.extent == b.extent
            }
            _ => false,
        };
        for (k, clamp) in cams {
            let pc = PinholeCamera {
                intrinsics: k,
                pose,
            };
            let cam = Cam::<f64>::from_pinhole_clamped(&pc, clamp.as_ref());
            let cam32 = Cam::<f32>::from_pinhole_clamped(&pc, clamp.as_ref());
            let (mut kept, mut early) = (0, 0);
            for t in [0.2, 0.7] {
                for i in 0..m.len() {
                    let with = project_one_with::<f64, true>(&m, i, &cam, t);
                    let without = project_one_with::<f64, false>(&m, i, &cam, t);
                    assert!(same(&with, &without), "{k:?} Gaussian {i} t {t}");
                    let w32 = project_one_with::<f32, true>(&m32, i, &cam32, t as f32);
                    let o32 = project_one_with::<f32, false>(&m32, i, &cam32, t as f32);
                    assert_eq!(w32.is_some(), o32.is_some(), "f32 {k:?} {i}");
                    if let (Some(a), Some(b)) = (w32, o32) {
                        assert_eq!((a.mean, a.conic, a.extent), (b.mean, b.conic, b.extent));
                    }
                    kept += usize::from(with.is_some());
                    early += usize::from(
                        without.is_none()
                            && forward_one::<f64, false>(&m, i, &cam, t).is_some()
                            && forward_one::<f64, true>(&m, i, &cam, t).is_none(),
                    );
                }
            }
            assert!(kept > 200, "{k:?}: {kept} kept");
            assert!(early > 1_000, "{k:?}: {early} culled before the covariance");
        }
    }
}
