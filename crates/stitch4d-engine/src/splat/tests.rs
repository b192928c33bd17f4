//! Tests of the CPU rasterizer: analytic cases, agreement with a brute-force per-pixel
//! reference (no tiles), f32/f64 agreement, and finite-difference gradient checks in f64
//! for every parameter group.

// Index loops mirror the matrix formulas in the docs; iterators would obscure them.
#![allow(clippy::needless_range_loop)]

use super::consts::*;
use super::project::{project_one, Cam};
use super::*;
use crate::geometry::{Erp, Pinhole, PinholeCamera, Pose};
use crate::util::Rng;
use glam::{DQuat, DVec3};

/// A camera at the origin looking along world +x (optical z = world x).
fn cam_x(w: usize, h: usize, hfov: f64) -> PinholeCamera {
    PinholeCamera {
        intrinsics: Pinhole::from_fov(w, h, hfov),
        pose: Pose::IDENTITY,
    }
}

/// World point seen at continuous pixel (u, v) at optical depth z.
fn point_at(cam: &PinholeCamera, u: f64, v: f64, z: f64) -> [f64; 3] {
    let ray = cam.intrinsics.ray(u, v) * z;
    let p = cam.rot_world_optical() * ray + cam.centre();
    [p.x, p.y, p.z]
}

fn logit(p: f64) -> f64 {
    (p / (1.0 - p)).ln()
}

#[test]
fn single_isotropic_gaussian_centre_pixel_is_opacity_times_colour() {
    let cam = cam_x(32, 24, 60.0);
    let z = 4.0;
    let mut m = Gaussians::<f64>::new(Appearance::Lite, false);
    let mean = point_at(&cam, 10.5, 7.5, z);
    let col = [0.9, 0.5, 0.2];
    let mut g = Gaussian::isotropic(mean, 0.2, logit(0.6), &col);
    g.t_center = 0.3;
    m.push(&g);
    let bg = vec![0.1, 0.2, 0.3];
    let opts = RenderOptions {
        background: bg.clone(),
        detach_dt: false,
        jacobian_clamp_of: None,
    };
    let out = render(&m, &cam, 0.3, &opts).unwrap();
    let p = 7 * 32 + 10;
    for c in 0..3 {
        let e = 0.6 * col[c] + 0.4 * bg[c];
        assert!((out.color[3 * p + c] - e).abs() < 1e-12, "{c}");
    }
    assert!((out.alpha[p] - 0.6).abs() < 1e-12);
    assert!((out.depth[p] - 0.6 * z).abs() < 1e-12);
    // 2D covariance of an isotropic Gaussian on the axis region: (f·s/z)² + 0.3 on the
    // diagonal at the principal point; here slightly off-axis, so check the neighbour
    // pixel ratio instead: α(dx = 1) = o·exp(−a/2).
    let s = project_one(&m, 0, &Cam::from_pinhole(&cam), 0.3).unwrap();
    let e1 = 0.6 * (-0.5 * s.conic[0]).exp();
    assert!((out.alpha[p + 1] - e1).abs() < 1e-12);
    assert_eq!(out.radii[0], s.radius[0].max(s.radius[1]) as u32);
}

/// A splat right at the near plane whose centre projects hundreds of pixels outside a
/// small image, though its footprint covers it (the pair views of the inter-location term
/// sit inside the scene): it is rendered, over the whole image, with its radius reported
/// clamped. The pixel box used to come from the clamped radius, which culled it.
#[test]
fn a_near_splat_centred_far_off_screen_still_covers_the_image() {
    let cam = cam_x(16, 16, 90.0);
    let mut m = Gaussians::<f64>::new(Appearance::Lite, false);
    // optical (0.38, −0.74, 0.011): the centre projects to pixel ≈ (284, −530)
    let ray = glam::DVec3::new(0.38, -0.74, 0.011);
    let p = cam.rot_world_optical() * ray + cam.centre();
    m.push(&Gaussian::isotropic(
        [p.x, p.y, p.z],
        0.23,
        logit(0.1),
        &[1.0, 0.5, 0.2],
    ));
    let s = project_one(&m, 0, &Cam::from_pinhole(&cam), 0.5).expect("projected");
    assert!(s.mean[0] > 200.0 && s.mean[1] < -400.0, "{:?}", s.mean);
    assert!(s.extent[0] > 128.0, "{:?}", s.extent);
    assert_eq!(s.radius, [128, 128], "reported radius clamped to 4·(w + h)");
    let out = render(&m, &cam, 0.5, &RenderOptions::default()).unwrap();
    assert_eq!(out.radii[0], 128);
    let covered = out.alpha.iter().filter(|a| **a > 1.0 / 255.0).count();
    assert!(covered > 0, "the splat reaches the image");
}

#[test]
fn projection_of_isotropic_gaussian_at_principal_point() {
    let cam = cam_x(33, 33, 90.0);
    let f = cam.intrinsics.fx;
    let (z, sc) = (5.0, 0.3);
    let mut m = Gaussians::<f64>::new(Appearance::Lite, false);
    m.push(&Gaussian::isotropic(
        point_at(&cam, 16.5, 16.5, z),
        sc,
        logit(0.9),
        &[1.0; 3],
    ));
    let s = project_one(&m, 0, &Cam::from_pinhole(&cam), 0.5).unwrap();
    let var = (f * sc / z).powi(2) + BLUR_2D;
    assert!((s.conic[0] - 1.0 / var).abs() < 1e-12);
    assert!(s.conic[1].abs() < 1e-12);
    assert!((s.mean[0] - 16.5).abs() < 1e-12 && (s.mean[1] - 16.5).abs() < 1e-12);
    assert!((s.depth - z).abs() < 1e-12);
    let ext = (2.0 * (0.9f64 * 255.0).ln()).sqrt().min(GAUSSIAN_EXTEND);
    assert_eq!(s.radius[0], (ext * var.sqrt()).ceil() as i32);
}

#[test]
fn front_to_back_order_and_transmittance_stop() {
    let cam = cam_x(16, 16, 60.0);
    let mut m = Gaussians::<f64>::new(Appearance::Lite, false);
    // Back (red, z 6) pushed first, front (green, z 3) second.
    m.push(&Gaussian::isotropic(
        point_at(&cam, 8.5, 8.5, 6.0),
        0.3,
        logit(0.5),
        &[1.0, 0.0, 0.0],
    ));
    m.push(&Gaussian::isotropic(
        point_at(&cam, 8.5, 8.5, 3.0),
        0.15,
        logit(0.7),
        &[0.0, 1.0, 0.0],
    ));
    let out = render(&m, &cam, 0.5, &RenderOptions::default()).unwrap();
    let p = 8 * 16 + 8;
    assert!((out.color[3 * p + 1] - 0.7).abs() < 1e-12);
    assert!((out.color[3 * p] - 0.5 * 0.3).abs() < 1e-12);
    assert!((out.alpha[p] - (1.0 - 0.3 * 0.5)).abs() < 1e-12);
    assert!((out.depth[p] - (0.7 * 3.0 + 0.3 * 0.5 * 6.0)).abs() < 1e-12);

    // Five α = 0.95 splats: T = 0.05, 0.0025, 1.25e-4, then 6.25e-6 ≤ 1e-4 stops.
    let mut m = Gaussians::<f64>::new(Appearance::Lite, false);
    for k in 0..5 {
        m.push(&Gaussian::isotropic(
            point_at(&cam, 8.5, 8.5, 2.0 + k as f64),
            0.1 * (2.0 + k as f64),
            logit(0.95),
            &[k as f64; 3],
        ));
    }
    let out = render(&m, &cam, 0.5, &RenderOptions::default()).unwrap();
    assert!(
        (out.alpha[p] - (1.0 - 1.25e-4)).abs() < 1e-12,
        "{}",
        out.alpha[p]
    );
    let e = 0.95 * (0.0 + 1.0 * 0.05 + 2.0 * 0.0025);
    assert!((out.color[3 * p] - e).abs() < 1e-12);
}

#[test]
fn temporal_opacity_motion_and_rotation_follow_the_formulas() {
    let cam = cam_x(40, 40, 60.0);
    let ccam = Cam::<f64>::from_pinhole(&cam);
    let mut m = Gaussians::<f64>::new(Appearance::Lite, false);
    let mut g = Gaussian::isotropic([5.0, 0.0, 0.0], 0.2, logit(0.8), &[1.0; 3]);
    g.t_center = 0.5;
    g.t_scale = (0.2f64).ln();
    g.motion = [0.0, 1.0, 0.0, 0.0, 0.0, 2.0, 0.0, -4.0, 0.0];
    m.push(&g);
    // At t = μ_t + e^s: opacity = sigmoid(o)·e^{−1}.
    let s = project_one(&m, 0, &ccam, 0.7).unwrap();
    assert!((s.opacity - 0.8 * (-1.0f64).exp()).abs() < 1e-12);
    // Position μ + b1Δt + b2Δt² + b3Δt³ with Δt = 0.2: world y = 0.2 + (−4)·0.008.
    let dt: f64 = 0.2;
    let y = dt - 4.0 * dt.powi(3);
    let zz = 2.0 * dt * dt;
    let px = cam
        .intrinsics
        .project(
            cam.world_to_optical()
                .transform_point(DVec3::new(5.0, y, zz)),
        )
        .unwrap();
    assert!((s.mean[0] - px.x).abs() < 1e-10 && (s.mean[1] - px.y).abs() < 1e-10);
    // Far from μ_t the splat is culled (opacity < 1/255).
    assert!(project_one(&m, 0, &ccam, 0.5 + 3.0 * 0.2).is_none());
    // q(t) = normalize(q + Δt ω): a flat (anisotropic) Gaussian rotated by 90° about the
    // view axis swaps its screen-space extent.
    let mut m2 = Gaussians::<f64>::new(Appearance::Lite, false);
    let mut g2 = Gaussian::isotropic([5.0, 0.0, 0.0], 0.05, logit(0.8), &[1.0; 3]);
    g2.log_scale = [(0.05f64).ln(), (0.5f64).ln(), (0.05f64).ln()];
    g2.t_center = 0.0;
    g2.t_scale = 3.0;
    // q(1) ∝ (1, 1, 0, 0)/√2 = 90° about world x (the view axis).
    g2.omega = [0.0, 1.0, 0.0, 0.0];
    m2.push(&g2);
    let s0 = project_one(&m2, 0, &ccam, 0.0).unwrap();
    let s1 = project_one(&m2, 0, &ccam, 1.0).unwrap();
    assert!(s0.radius[0] > 2 * s0.radius[1], "{:?}", s0.radius);
    assert!(s1.radius[1] > 2 * s1.radius[0], "{:?}", s1.radius);
}

#[test]
fn culling_behind_camera_and_transparent() {
    let cam = cam_x(16, 16, 60.0);
    let mut m = Gaussians::<f32>::new(Appearance::Lite, false);
    m.push(&Gaussian::isotropic([-3.0, 0.0, 0.0], 0.3, 2.0, &[1.0; 3]));
    m.push(&Gaussian::isotropic([3.0, 0.0, 0.0], 0.3, -8.0, &[1.0; 3]));
    m.push(&Gaussian::isotropic([3.0, 0.0, 0.0], 0.3, 2.0, &[1.0; 3]));
    m.push(&Gaussian::isotropic([3.0, 30.0, 0.0], 0.3, 2.0, &[1.0; 3]));
    let out = render(&m, &cam, 0.5, &RenderOptions::default()).unwrap();
    assert_eq!(out.radii[0], 0);
    assert_eq!(out.radii[1], 0, "sigmoid(−8) < 1/255 is culled");
    assert!(out.radii[2] > 0);
    assert_eq!(out.radii[3], 0, "off-screen");
    assert_eq!(out.stats.visible, 1);
}

/// A random scene of `n` Gaussians in front of `cam` with the given appearance.
/// `safe` keeps opacities ≤ 0.75 and the splats inside the image so that no clamp
/// (0.99, Jacobian limits) or transmittance stop is hit (for gradient checks).
fn random_scene(
    seed: u64,
    n: usize,
    cam: &PinholeCamera,
    appearance: Appearance,
    origin: bool,
    safe: bool,
) -> Gaussians<f64> {
    let mut rng = Rng::new(seed);
    let mut m = Gaussians::<f64>::new(appearance, origin);
    m.init_mlp(&mut rng);
    if appearance == Appearance::Full {
        for w in m.mlp.iter_mut() {
            *w *= 2.0;
        }
    }
    let (w, h) = (cam.intrinsics.width as f64, cam.intrinsics.height as f64);
    for _ in 0..n {
        let z = rng.range(2.5, 5.0);
        let (u, v) = if safe {
            (rng.range(0.25 * w, 0.75 * w), rng.range(0.25 * h, 0.75 * h))
        } else {
            (rng.range(-0.2 * w, 1.2 * w), rng.range(-0.2 * h, 1.2 * h))
        };
        let mean = point_at(cam, u, v, z);
        let px = rng.range(1.0, 3.0);
        let s = px * z / cam.intrinsics.fx;
        let op = if safe {
            rng.range(0.25, 0.75)
        } else {
            rng.range(0.02, 0.999)
        };
        let feats: Vec<f64> = (0..9)
            .map(|_| match appearance {
                Appearance::Lite => rng.range(0.0, 1.0),
                Appearance::Full => rng.range(-1.0, 1.0),
            })
            .collect();
        let mut g = Gaussian::isotropic(mean, s, logit(op), &feats);
        for k in 0..3 {
            g.log_scale[k] = (s * rng.range(0.5, 2.0)).ln();
        }
        for k in 0..4 {
            g.rotation[k] = rng.normal();
            g.omega[k] = 0.5 * rng.normal();
        }
        for k in 0..9 {
            g.motion[k] = 0.1 * rng.normal() * s / 0.1;
        }
        g.t_center = rng.range(0.25, 0.55);
        g.t_scale = rng.range(-1.0, 0.5);
        m.push(&g);
    }
    m
}

/// Brute-force reference: every Gaussian sorted by depth for every pixel, no tiles, no
/// boxes (gsplat `_torch_impl` semantics). Lite only. Returns (color, alpha, depth).
fn brute_force(m: &Gaussians<f64>, cam: &PinholeCamera, t: f64) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
    let c = Cam::<f64>::from_pinhole(cam);
    let (w, h) = (c.width, c.height);
    let mut sp: Vec<(usize, super::project::Splat2D<f64>)> = (0..m.len())
        .filter_map(|i| project_one(m, i, &c, t).map(|s| (i, s)))
        .collect();
    sp.sort_by(|a, b| a.1.depth.total_cmp(&b.1.depth).then(a.0.cmp(&b.0)));
    let mut col = vec![0.0; w * h * 3];
    let mut al = vec![0.0; w * h];
    let mut de = vec![0.0; w * h];
    for y in 0..h {
        for x in 0..w {
            let mut tr = 1.0;
            let p = y * w + x;
            for (i, s) in &sp {
                let dx = s.mean[0] - (x as f64 + 0.5);
                let dy = s.mean[1] - (y as f64 + 0.5);
                let sig =
                    0.5 * (s.conic[0] * dx * dx + s.conic[2] * dy * dy) + s.conic[1] * dx * dy;
                let a = (s.opacity * (-sig).exp()).min(MAX_ALPHA);
                if sig < 0.0 || a < MIN_ALPHA {
                    continue;
                }
                let tn = tr * (1.0 - a);
                if tn <= TRANSMITTANCE_MIN {
                    break;
                }
                for k in 0..3 {
                    col[3 * p + k] += m.features[3 * i + k] * a * tr;
                }
                de[p] += s.depth * a * tr;
                tr = tn;
            }
            al[p] = 1.0 - tr;
        }
    }
    (col, al, de)
}

#[test]
fn tiled_renderer_matches_brute_force_reference() {
    // 70×50: not a multiple of 16, so partial tiles at the right and bottom edges.
    let cam = PinholeCamera {
        intrinsics: Pinhole::from_fov(70, 50, 70.0),
        pose: Pose::new(
            DQuat::from_euler(glam::EulerRot::ZYX, 0.3, -0.1, 0.05),
            DVec3::new(0.5, -0.2, 0.1),
        ),
    };
    let mut backend = CpuBackend::<f64>::new();
    for seed in 0..6 {
        let mut m = random_scene(100 + seed, 60, &cam, Appearance::Lite, false, false);
        // Make some big splats that span many tiles.
        for i in 0..5 {
            for k in 0..3 {
                m.log_scale[3 * i + k] += 2.0;
            }
        }
        let out = backend
            .forward(&m, &cam, 0.4, &RenderOptions::default())
            .unwrap();
        let (c, a, d) = brute_force(&m, &cam, 0.4);
        let err = |x: &[f64], y: &[f64]| {
            x.iter()
                .zip(y)
                .map(|(p, q)| (p - q).abs())
                .fold(0.0, f64::max)
        };
        assert!(
            err(&out.color, &c) < 1e-12,
            "seed {seed}: {}",
            err(&out.color, &c)
        );
        assert!(err(&out.alpha, &a) < 1e-12);
        assert!(err(&out.depth, &d) < 1e-11);
        assert!(a.iter().any(|&v| v > 0.5), "scene is not empty");
    }
}

#[test]
fn f32_and_f64_renders_agree() {
    let cam = cam_x(48, 40, 70.0);
    for appearance in [Appearance::Lite, Appearance::Full] {
        let m64 = random_scene(7, 40, &cam, appearance, true, false);
        let m32: Gaussians<f32> = m64.cast();
        let o64 = render(&m64, &cam, 0.4, &RenderOptions::default()).unwrap();
        let o32 = render(&m32, &cam, 0.4, &RenderOptions::default()).unwrap();
        let e = o64
            .color
            .iter()
            .zip(&o32.color)
            .map(|(a, b)| (a - *b as f64).abs())
            .fold(0.0, f64::max);
        assert!(e < 1e-4, "{appearance:?}: {e}");
        let ea = o64
            .alpha
            .iter()
            .zip(&o32.alpha)
            .map(|(a, b)| (a - *b as f64).abs())
            .fold(0.0, f64::max);
        assert!(ea < 1e-4, "{ea}");
    }
}

/// Loss used by the gradient checks: L = Σ wc·color + wa·alpha + wd·depth with fixed random
/// weight images (so dL/d* are exactly those images).
struct Weights {
    c: Vec<f64>,
    a: Vec<f64>,
    d: Vec<f64>,
}

impl Weights {
    fn new(seed: u64, np: usize) -> Self {
        let mut r = Rng::new(seed ^ 0xABCD);
        Self {
            c: (0..3 * np).map(|_| r.range(-1.0, 1.0)).collect(),
            a: (0..np).map(|_| r.range(-1.0, 1.0)).collect(),
            d: (0..np).map(|_| r.range(-0.3, 0.3)).collect(),
        }
    }
    fn loss(&self, o: &RenderOutput<f64>) -> f64 {
        let dot = |x: &[f64], y: &[f64]| x.iter().zip(y).map(|(a, b)| a * b).sum::<f64>();
        dot(&self.c, &o.color) + dot(&self.a, &o.alpha) + dot(&self.d, &o.depth)
    }
}

/// Central finite differences vs the analytic backward for every parameter of every
/// group. Tolerance: |an − fd| ≤ 1e-5·|fd| + 1e-6·scale (scale = the group's largest
/// gradient). In f64 with h = 1e-6 the central-difference truncation (~h²) and round-off
/// (~1e-16·|L|/h ≈ 1e-8) errors are far below that, so any real formula error (which is
/// O(gradient)) fails it. A perturbation that crosses the 1/255 alpha cutoff makes the
/// finite difference jump; such a check is recognised by its FD estimate changing when h
/// shrinks 10× and is counted as skipped (at most 0.5% allowed).
fn grad_check(appearance: Appearance, origin: bool, seeds: std::ops::Range<u64>) {
    let (w, h) = (24, 20);
    let mut backend = CpuBackend::<f64>::new();
    let opts = RenderOptions {
        background: match appearance {
            Appearance::Lite => vec![0.2, 0.4, 0.6],
            Appearance::Full => vec![0.1; 9],
        },
        detach_dt: false,
        jacobian_clamp_of: None,
    };
    let t = 0.4;
    let (mut checked, mut skipped) = (0usize, 0usize);
    let mut per_group = std::collections::HashMap::new();
    for seed in seeds {
        let cam = PinholeCamera {
            intrinsics: Pinhole::from_fov(w, h, 60.0),
            pose: Pose::look_along(
                DVec3::new(0.1 * seed as f64, 0.0, 0.0),
                DVec3::new(1.0, 0.05 * (seed % 3) as f64, -0.03),
            ),
        };
        let n = 3 + (seed as usize % 6);
        let m = random_scene(seed, n, &cam, appearance, origin, true);
        let wts = Weights::new(seed, w * h);
        backend.forward(&m, &cam, t, &opts).unwrap();
        let mut grads = m.zeros_like();
        let stats = backend
            .backward(
                &m,
                &PixelGrads {
                    color: &wts.c,
                    alpha: Some(&wts.a),
                    depth: Some(&wts.d),
                },
                &mut grads,
            )
            .unwrap();
        assert_eq!(stats.mean2d_grad_norm.len(), n);
        let mut eval = |mm: &Gaussians<f64>| wts.loss(backend.forward(mm, &cam, t, &opts).unwrap());
        for g in ParamGroup::ALL {
            let len = m.group(g).len();
            let scale = grads.group(g).iter().fold(1e-3f64, |a, b| a.max(b.abs()));
            for k in 0..len {
                let fd_at = |h: f64, eval: &mut dyn FnMut(&Gaussians<f64>) -> f64| {
                    let mut mp = m.clone();
                    mp.group_mut(g)[k] += h;
                    let lp = eval(&mp);
                    mp.group_mut(g)[k] -= 2.0 * h;
                    let lm = eval(&mp);
                    (lp - lm) / (2.0 * h)
                };
                let an = grads.group(g)[k];
                let fd = fd_at(1e-6, &mut eval);
                let tol = 1e-5 * fd.abs() + 1e-6 * scale;
                checked += 1;
                *per_group.entry(g.name()).or_insert(0usize) += 1;
                if (an - fd).abs() > tol {
                    let fd2 = fd_at(1e-7, &mut eval);
                    let unstable = (fd2 - fd).abs() > 10.0 * tol;
                    assert!(
                        unstable,
                        "{appearance:?} seed {seed} {} [{k}]: analytic {an:.9e} vs fd {fd:.9e} (fd h/10 {fd2:.9e})",
                        g.name()
                    );
                    skipped += 1;
                }
            }
        }
    }
    eprintln!("{appearance:?} origin={origin}: {checked} checks, {skipped} skipped");
    assert!(
        skipped * 200 <= checked,
        "{skipped} of {checked} checks hit a discontinuity"
    );
    for g in ParamGroup::ALL {
        let expect = !(g == ParamGroup::Mlp && appearance == Appearance::Lite);
        assert_eq!(per_group.contains_key(g.name()), expect, "{g:?}");
    }
}

#[test]
fn gradients_match_finite_differences_lite() {
    grad_check(Appearance::Lite, false, 0..24);
}

#[test]
fn gradients_match_finite_differences_full() {
    grad_check(Appearance::Full, false, 0..12);
    grad_check(Appearance::Full, true, 100..112);
}

#[test]
fn detached_dt_changes_only_the_temporal_centre_gradient() {
    let cam = cam_x(24, 20, 60.0);
    let m = random_scene(5, 6, &cam, Appearance::Full, false, true);
    let wts = Weights::new(5, 24 * 20);
    let up = PixelGrads {
        color: &wts.c,
        alpha: Some(&wts.a),
        depth: Some(&wts.d),
    };
    let mut b = CpuBackend::<f64>::new();
    let mut run = |m: &Gaussians<f64>, detach: bool| {
        let opts = RenderOptions {
            background: vec![],
            detach_dt: detach,
            jacobian_clamp_of: None,
        };
        b.forward(m, &cam, 0.4, &opts).unwrap();
        let mut g = m.zeros_like();
        b.backward(m, &up, &mut g).unwrap();
        g
    };
    let full = run(&m, false);
    let det = run(&m, true);
    for g in ParamGroup::ALL {
        if g != ParamGroup::TCenter {
            assert_eq!(full.group(g), det.group(g), "{g:?}");
        }
    }
    assert!(full
        .t_center
        .iter()
        .zip(&det.t_center)
        .any(|(a, b)| (a - b).abs() > 1e-6));
    // Without motion, angular velocity and time features, Δt only enters the opacity,
    // so both variants agree.
    let mut still = m.clone();
    still.motion.fill(0.0);
    still.omega.fill(0.0);
    for i in 0..still.len() {
        for k in 6..9 {
            still.features[9 * i + k] = 0.0;
        }
    }
    let a = run(&still, false);
    let d = run(&still, true);
    for (x, y) in a.t_center.iter().zip(&d.t_center) {
        assert!((x - y).abs() < 1e-12 * (1.0 + x.abs()));
    }
}

#[test]
fn backward_is_deterministic_and_reports_mean2d_norms() {
    let cam = cam_x(40, 36, 70.0);
    for appearance in [Appearance::Lite, Appearance::Full] {
        determinism_case(&cam, appearance);
    }
}

fn determinism_case(cam: &PinholeCamera, appearance: Appearance) {
    let cam = *cam;
    let m: Gaussians<f32> = random_scene(11, 30, &cam, appearance, true, false).cast();
    let np = 40 * 36;
    let dc: Vec<f32> = (0..3 * np)
        .map(|k| ((k * 7919) % 13) as f32 / 13.0 - 0.5)
        .collect();
    let mut b = CpuBackend::<f32>::new();
    let mut run = || {
        let out = b.forward(&m, &cam, 0.4, &RenderOptions::default()).unwrap();
        let radii = out.radii.clone();
        let mut g = m.zeros_like();
        let s = b
            .backward(
                &m,
                &PixelGrads {
                    color: &dc,
                    alpha: None,
                    depth: None,
                },
                &mut g,
            )
            .unwrap();
        (g, s, radii)
    };
    let (g1, s1, radii) = run();
    let (g2, s2, _) = run();
    // Different thread counts give bit-identical gradients (fixed-order reductions).
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap();
    let (g3, _, _) = pool.install(&mut run);
    assert_eq!(g1, g3);
    assert_eq!(g1, g2);
    assert_eq!(s1, s2);
    for (r, n) in radii.iter().zip(&s1.mean2d_grad_norm) {
        if *r == 0 {
            assert_eq!(*n, 0.0);
        }
    }
    assert!(s1.mean2d_grad_norm.iter().any(|&v| v > 0.0));
}

#[test]
fn errors_on_bad_input() {
    let cam = cam_x(16, 16, 60.0);
    let mut m = Gaussians::<f32>::new(Appearance::Lite, false);
    m.push(&Gaussian::isotropic([3.0, 0.0, 0.0], 0.3, 1.0, &[1.0; 3]));
    let mut b = CpuBackend::<f32>::new();
    let mut g = m.zeros_like();
    let dc = vec![0.0f32; 16 * 16 * 3];
    let up = PixelGrads {
        color: &dc,
        alpha: None,
        depth: None,
    };
    assert!(matches!(
        b.backward(&m, &up, &mut g),
        Err(SplatError::NoForward(_))
    ));
    b.forward(&m, &cam, 0.5, &RenderOptions::default()).unwrap();
    let short = vec![0.0f32; 10];
    let bad = PixelGrads {
        color: &short,
        alpha: None,
        depth: None,
    };
    assert!(matches!(
        b.backward(&m, &bad, &mut g),
        Err(SplatError::Shape { .. })
    ));
    let mut m2 = m.clone();
    m2.push(&Gaussian::isotropic([3.0, 0.0, 0.0], 0.3, 1.0, &[1.0; 3]));
    let mut g2 = m2.zeros_like();
    assert!(matches!(
        b.backward(&m2, &up, &mut g2),
        Err(SplatError::NoForward(_))
    ));
    let bad_bg = RenderOptions {
        background: vec![0.0; 2],
        detach_dt: true,
        jacobian_clamp_of: None,
    };
    assert!(matches!(
        b.forward(&m, &cam, 0.5, &bad_bg),
        Err(SplatError::Shape { .. })
    ));
    // A NaN Gaussian is culled, the rest still renders; a NaN MLP weight is an error.
    m2.means[0] = f32::NAN;
    let out = b
        .forward(&m2, &cam, 0.5, &RenderOptions::default())
        .unwrap();
    assert_eq!(out.radii[0], 0);
    assert!(out.radii[1] > 0);
    assert!(out.color.iter().all(|v| v.is_finite()));
    m2.means[0] = 3.0;
    m2.features[4] = f32::INFINITY;
    let out = b
        .forward(&m2, &cam, 0.5, &RenderOptions::default())
        .unwrap();
    assert_eq!(out.radii[1], 0, "non-finite features are culled");
    let mut full = Gaussians::<f32>::new(Appearance::Full, false);
    full.push(&Gaussian::isotropic([3.0, 0.0, 0.0], 0.3, 1.0, &[0.5; 9]));
    full.mlp[3] = f32::NAN;
    assert!(matches!(
        b.forward(&full, &cam, 0.5, &RenderOptions::default()),
        Err(SplatError::NonFinite { .. })
    ));
    let mut badcam = cam;
    badcam.intrinsics.fx = 0.0;
    assert!(matches!(
        b.forward(&m, &badcam, 0.5, &RenderOptions::default()),
        Err(SplatError::Camera(_))
    ));
}

#[test]
fn erp_render_places_splats_in_the_right_directions() {
    let mut m = Gaussians::<f32>::new(Appearance::Lite, false);
    // Red ahead (+x), blue straight up (+z), around a panorama at (1, 2, 0).
    m.push(&Gaussian::isotropic(
        [6.0, 2.0, 0.0],
        0.6,
        3.0,
        &[1.0, 0.0, 0.0],
    ));
    m.push(&Gaussian::isotropic(
        [1.0, 2.0, 5.0],
        0.6,
        3.0,
        &[0.0, 0.0, 1.0],
    ));
    let erp = Erp::new(64, 32);
    let mut b = CpuBackend::<f32>::new();
    let pose = Pose::new(DQuat::IDENTITY, DVec3::new(1.0, 2.0, 0.0));
    let r = render_erp(&mut b, &m, &pose, erp, 24, 0.5, &RenderOptions::default()).unwrap();
    let c = r.color.pixel(32, 16);
    assert!(c[0] > 0.8 && c[2] < 0.05, "{c:?}");
    let top = r.color.pixel(10, 0);
    assert!(top[2] > 0.8 && top[0] < 0.05, "{top:?}");
    // Behind (φ = ±π) is empty.
    assert!(r.alpha.get(0, 16, 0) < 0.01);
    assert!(r.alpha.get(32, 16, 0) > 0.8);
    // Range along the ray: both blobs' centres are 5 m away on a face axis, so the
    // pixels towards them read 5 m; nothing behind reads NaN (no surface).
    for (u, v) in [(32, 16), (10, 0)] {
        let d = r.range.get(u, v, 0);
        assert!((d - 5.0).abs() < 0.05, "range at ({u}, {v}): {d}");
    }
    // off the face axis the blob's depth (its centre's z) is stretched by the ray length
    let (u, v) = (32, 16);
    let dir = erp.pixel_dir(u, v);
    let want = 5.0 / dir.x;
    let d = r.range.get(u, v, 0) as f64;
    assert!(r.alpha.get(u, v, 0) >= MIN_SURFACE_ALPHA);
    assert!((d - want).abs() < 0.001 * want, "range {d} vs {want}");
    assert!(want - 5.0 > 0.01, "the stretch is measurable at this pixel");
    assert!(r.range.get(0, 16, 0).is_nan());
}

#[test]
fn empty_model_renders_background_and_has_zero_gradients() {
    let cam = cam_x(20, 18, 60.0);
    let m = Gaussians::<f32>::new(Appearance::Lite, false);
    let mut b = CpuBackend::<f32>::new();
    let opts = RenderOptions {
        background: vec![0.25, 0.5, 0.75],
        detach_dt: true,
        jacobian_clamp_of: None,
    };
    let out = b.forward(&m, &cam, 0.0, &opts).unwrap();
    assert!(out.color.chunks(3).all(|c| c == [0.25, 0.5, 0.75]));
    assert!(out.alpha.iter().all(|&a| a == 0.0));
    assert!(out.depth.iter().all(|&d| d == 0.0));
    let dc = vec![1.0f32; 20 * 18 * 3];
    let mut g = m.zeros_like();
    let s = b
        .backward(
            &m,
            &PixelGrads {
                color: &dc,
                alpha: None,
                depth: None,
            },
            &mut g,
        )
        .unwrap();
    assert!(s.mean2d_grad_norm.is_empty());
    // Full with zero MLP weights and no splats: every pixel is sigmoid(bg albedo).
    let mut f = Gaussians::<f32>::new(Appearance::Full, true);
    f.mlp.fill(0.0);
    let mut bg = vec![0.0f32; 9];
    bg[1] = 2.0;
    let out = render(
        &f,
        &cam,
        0.5,
        &RenderOptions {
            background: bg,
            detach_dt: true,
            jacobian_clamp_of: None,
        },
    )
    .unwrap();
    let e = 1.0 / (1.0 + (-2.0f32).exp());
    assert!(out
        .color
        .chunks(3)
        .all(|c| (c[0] - 0.5).abs() < 1e-6 && (c[1] - e).abs() < 1e-6));
}

/// Gradients through the clamped-Jacobian path: a large splat centred outside the image
/// (x/z beyond gsplat's limit) that still covers the left image edge. The clamped ratio
/// is locally constant, so finite differences of the true function must match.
#[test]
fn gradients_match_finite_differences_with_jacobian_clamp() {
    let cam = cam_x(24, 20, 60.0);
    let mut m = Gaussians::<f64>::new(Appearance::Lite, false);
    let fx = cam.intrinsics.fx;
    // Centre at pixel u = −6: x/z = −18/fx, beyond the limit −(cx/fx + 0.3·tan) = −15.6/fx.
    let mean = point_at(&cam, -6.0, 10.0, 3.0);
    let mut g = Gaussian::isotropic(mean, 6.0 * 3.0 / fx, logit(0.6), &[0.3, 0.6, 0.9]);
    g.log_scale = [(2.0f64).ln(), (1.2f64).ln(), (0.9f64).ln()];
    g.rotation = [0.9, 0.2, -0.3, 0.1];
    m.push(&g);
    let c = Cam::<f64>::from_pinhole(&cam);
    let s = project_one(&m, 0, &c, 0.5).unwrap();
    // x/z is clamped once the centre is more than 0.3·cx left of the image edge.
    assert!(
        s.mean[0] < -0.3 * 12.0,
        "centre beyond the clamp: {:?}",
        s.mean
    );
    let wts = Weights::new(3, 24 * 20);
    let opts = RenderOptions {
        background: vec![],
        detach_dt: false,
        jacobian_clamp_of: None,
    };
    let mut b = CpuBackend::<f64>::new();
    b.forward(&m, &cam, 0.5, &opts).unwrap();
    let mut grads = m.zeros_like();
    let up = PixelGrads {
        color: &wts.c,
        alpha: Some(&wts.a),
        depth: Some(&wts.d),
    };
    b.backward(&m, &up, &mut grads).unwrap();
    for grp in [
        ParamGroup::Means,
        ParamGroup::LogScale,
        ParamGroup::Rotation,
    ] {
        for k in 0..m.group(grp).len() {
            let h = 1e-6;
            let mut mp = m.clone();
            mp.group_mut(grp)[k] += h;
            let lp = wts.loss(b.forward(&mp, &cam, 0.5, &opts).unwrap());
            mp.group_mut(grp)[k] -= 2.0 * h;
            let lm = wts.loss(b.forward(&mp, &cam, 0.5, &opts).unwrap());
            let fd = (lp - lm) / (2.0 * h);
            let an = grads.group(grp)[k];
            assert!(
                (an - fd).abs() <= 1e-5 * fd.abs() + 1e-6,
                "{grp:?}[{k}]: analytic {an} vs fd {fd}"
            );
        }
    }
    assert!(grads.means.iter().any(|v| v.abs() > 1e-3));
}

/// A backend that keeps one forward state (the default `swap_saved_forward`): the
/// L_inter pass must render its first view again.
struct OneSavedForward(CpuBackend<f32>);

impl Backend<f32> for OneSavedForward {
    fn forward(
        &mut self,
        model: &Gaussians<f32>,
        camera: &PinholeCamera,
        t: f64,
        opts: &RenderOptions<f32>,
    ) -> Result<&RenderOutput<f32>, SplatError> {
        self.0.forward(model, camera, t, opts)
    }

    fn backward(
        &mut self,
        model: &Gaussians<f32>,
        upstream: &PixelGrads<f32>,
        grads: &mut Gradients<f32>,
    ) -> Result<ViewStats<f32>, SplatError> {
        self.0.backward(model, upstream, grads)
    }
}

/// The L_inter pass with its first forward set aside (`swap_saved_forward`, two
/// forwards) gives the bit-identical value and gradients of rendering that view again
/// (three forwards), and a view rendered after it still trains correctly.
#[test]
fn inter_pass_with_a_kept_forward_equals_rendering_again() {
    use crate::train::resident::host_inter_step;
    let c1 = cam_x(40, 32, 70.0);
    let mut c2 = c1;
    c2.pose.translation.y += 0.15;
    for appearance in [Appearance::Lite, Appearance::Full] {
        let m: Gaussians<f32> = random_scene(11, 60, &c1, appearance, true, false).cast();
        let opts = RenderOptions::default();
        let mut kept = CpuBackend::<f32>::new();
        let mut again = OneSavedForward(CpuBackend::new());
        let (mut g1, mut g2) = (m.zeros_like(), m.zeros_like());
        let v1 = host_inter_step(&mut kept, &m, &mut g1, &c1, &c2, 0.4, &opts, 0.7).unwrap();
        let v2 = host_inter_step(&mut again, &m, &mut g2, &c1, &c2, 0.4, &opts, 0.7).unwrap();
        assert_eq!(v1.to_bits(), v2.to_bits(), "{appearance:?}");
        assert!(v1 > 0.0, "{appearance:?}: the two views differ");
        assert_eq!(g1, g2, "{appearance:?}");
        assert!(g1.means.iter().any(|g| *g != 0.0));
        let t = kept.stage_totals().unwrap();
        assert_eq!((t.forwards, t.backwards), (2, 2));
        // after the pass, a forward and backward of another view are those of a fresh
        // backend
        let mut fresh = CpuBackend::<f32>::new();
        let up = vec![0.1f32; 40 * 32 * 3];
        let (mut ga, mut gb) = (m.zeros_like(), m.zeros_like());
        kept.forward(&m, &c2, 0.3, &opts).unwrap();
        kept.backward(&m, &PixelGrads::color_only(&up), &mut ga)
            .unwrap();
        fresh.forward(&m, &c2, 0.3, &opts).unwrap();
        fresh
            .backward(&m, &PixelGrads::color_only(&up), &mut gb)
            .unwrap();
        assert_eq!(ga, gb, "{appearance:?}");
    }
}

/// An ERP render is seamless: around a panorama ringed by large anisotropic Gaussians
/// 3–8 m away, the mean column-to-column change at the face edges (±45°, ±135°) is below
/// that of 90 % of the other columns. With faces cut at their edges (no padding) it was
/// 0.016, above every other column (the 1024 × 512 replies: 2–6.5 levels at
/// exactly those columns against a median of 0.25).
#[test]
fn erp_render_has_no_steps_at_the_cube_face_edges() {
    let mut rng = Rng::new(3);
    let mut m64 = Gaussians::<f64>::new(Appearance::Lite, false);
    for k in 0..48 {
        let az = k as f64 / 48.0 * std::f64::consts::TAU + rng.range(-0.05, 0.05);
        let r = rng.range(3.0, 8.0);
        let mut g = Gaussian::isotropic(
            [r * az.cos(), r * az.sin(), rng.range(-0.3, 0.3)],
            0.5,
            1.5,
            &[
                rng.range(0.1, 0.9),
                rng.range(0.1, 0.9),
                rng.range(0.1, 0.9),
            ],
        );
        g.log_scale = [
            rng.range(-1.2, -0.2),
            rng.range(-1.2, -0.2),
            rng.range(-2.0, -0.8),
        ];
        for q in g.rotation.iter_mut() {
            *q = rng.normal();
        }
        m64.push(&g);
    }
    let m: Gaussians<f32> = m64.cast();
    let (w, h) = (256usize, 128usize);
    let erp = Erp::new(w, h);
    let mut b = CpuBackend::<f32>::new();
    let pose = Pose::new(DQuat::IDENTITY, DVec3::ZERO);
    let opts = RenderOptions {
        background: vec![0.0; 3],
        ..RenderOptions::default()
    };
    let r = render_erp(&mut b, &m, &pose, erp, w / 4, 0.5, &opts).unwrap();
    // mean change from one column to the next over all rows, per column
    let step = |u: usize| {
        (0..h)
            .map(|v| {
                let (a, c) = (r.color.pixel(u, v), r.color.pixel((u + 1) % w, v));
                (0..3).map(|k| (a[k] - c[k]).abs()).fold(0.0f32, f32::max)
            })
            .sum::<f32>()
            / h as f32
    };
    // column u..u+1 crosses the edge at azimuth ±45°, ±135° (u = w/8 − 1 + k·w/4)
    let seams: Vec<usize> = (0..4).map(|k| w / 8 - 1 + k * w / 4).collect();
    let at_seams = seams.iter().map(|&u| step(u)).fold(0.0f32, f32::max);
    let mut others: Vec<f32> = (0..w)
        .filter(|u| seams.iter().all(|s| s.abs_diff(*u) > 2))
        .map(step)
        .collect();
    others.sort_by(f32::total_cmp);
    let p90 = others[others.len() * 9 / 10];
    assert!(p90 > 0.001, "the scene has structure: {p90}");
    assert!(
        at_seams <= p90,
        "a mean step of {at_seams} at a face edge; 90 % of the other columns have at most {p90}"
    );
}
