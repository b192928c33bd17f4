//! Seam-aware terms of `method::seam`: β and γ at known δ, boundary distances, and the
//! L_inter gradient against central finite differences (image level and through the
//! rasterizer into Gaussian parameters); the temporal split of `eval::protocol`.
#![allow(clippy::unwrap_used)]

use glam::DVec3;
use stitch4d::eval::protocol::{held_out, split, Setting};
use stitch4d::geometry::{Pinhole, PinholeCamera, Pose};
use stitch4d::img::ImageF32;
use stitch4d::method::{beta, boundaries, boundary_distance, gamma, inter_loss};
use stitch4d::splat::{
    Appearance, Backend, CpuBackend, Gaussian, Gaussians, ParamGroup, PixelGrads, RenderOptions,
};
use stitch4d::util::Rng;

#[test]
fn beta_and_gamma_at_known_delta() {
    // β(0) = 1 + λ; β(τ) = 1 + λ·e^(−1/2); β(2τ) = 1 + λ·e^(−2)
    assert!((beta(0.0, 1.0, 2.0) - 2.0).abs() < 1e-12);
    assert!((beta(2.0, 1.0, 2.0) - (1.0 + (-0.5f64).exp())).abs() < 1e-12);
    assert!((beta(4.0, 0.5, 2.0) - (1.0 + 0.5 * (-2.0f64).exp())).abs() < 1e-12);
    // a real camera 5 m from the boundary of a 10 m segment, τ = 2: 1 + e^(−25/8)
    assert!((beta(5.0, 1.0, 2.0) - 1.043_936).abs() < 1e-6);
    assert_eq!(beta(f64::INFINITY, 1.0, 2.0), 1.0);
    assert_eq!(beta(0.0, 1.0, 0.0), 1.0, "τ = 0 disables β");
    assert!((gamma(0.0, 2.0) - 1.0).abs() < 1e-12);
    assert!((gamma(2.0, 2.0) - (-0.5f64).exp()).abs() < 1e-12);
    assert!((gamma(1.0, 0.5) - (-2.0f64).exp()).abs() < 1e-12);
    assert_eq!(gamma(f64::INFINITY, 2.0), 0.0);
}

#[test]
fn boundary_is_the_bisecting_plane() {
    let locs = [
        DVec3::new(0.0, 0.0, 2.5),
        DVec3::new(10.0, 0.0, 2.5),
        DVec3::new(10.0, 8.0, 2.5),
    ];
    let b = boundaries(&locs);
    assert_eq!(b.len(), 2);
    assert!((b[0].midpoint - DVec3::new(5.0, 0.0, 2.5)).length() < 1e-12);
    // a bridge 4.5 m along segment 0 is 0.5 m from its boundary, whatever its height
    assert!((boundary_distance(DVec3::new(4.5, 0.0, 9.0), &b) - 0.5).abs() < 1e-12);
    // the cameras: camera 1 is 4 m from the second boundary (y = 4), 5 m from the first
    assert!((boundary_distance(locs[0], &b) - 5.0).abs() < 1e-12);
    assert!((boundary_distance(locs[1], &b) - 4.0).abs() < 1e-12);
    assert_eq!(
        boundary_distance(locs[0], &boundaries(&locs[..1])),
        f64::INFINITY
    );
}

fn random_image(w: usize, h: usize, rng: &mut Rng) -> ImageF32 {
    ImageF32 {
        width: w,
        height: h,
        channels: 3,
        data: (0..w * h * 3).map(|_| rng.f64() as f32).collect(),
    }
}

#[test]
fn inter_loss_gradient_matches_finite_differences() {
    let mut rng = Rng::new(7);
    let (a, b) = (random_image(6, 5, &mut rng), random_image(6, 5, &mut rng));
    let wgt = 0.37;
    let l = inter_loss(&a, &b, wgt).unwrap();
    // value by hand: mean over 3·(5·5 + 6·4) = 147 difference terms
    let mut sum = 0.0f64;
    for y in 0..5 {
        for x in 0..6 {
            for c in 0..3 {
                let i = (y * 6 + x) * 3 + c;
                if x < 5 {
                    let j = i + 3;
                    sum += (((a.data[j] - a.data[i]) - (b.data[j] - b.data[i])) as f64).abs();
                }
                if y < 4 {
                    let j = i + 18;
                    sum += (((a.data[j] - a.data[i]) - (b.data[j] - b.data[i])) as f64).abs();
                }
            }
        }
    }
    assert!((l.value - wgt * sum / 147.0).abs() < 1e-6);
    let eps = 1e-3f32;
    for (img_i, grad) in [(0, &l.grad1), (1, &l.grad2)] {
        for k in [0usize, 7, 31, 44, 89] {
            let (mut p, mut m) = ((a.clone(), b.clone()), (a.clone(), b.clone()));
            if img_i == 0 {
                p.0.data[k] += eps;
                m.0.data[k] -= eps;
            } else {
                p.1.data[k] += eps;
                m.1.data[k] -= eps;
            }
            let fd = (inter_loss(&p.0, &p.1, wgt).unwrap().value
                - inter_loss(&m.0, &m.1, wgt).unwrap().value)
                / (2.0 * eps as f64);
            assert!(
                (fd - grad[k] as f64).abs() < 1e-4,
                "image {img_i} pixel {k}: fd {fd} vs analytic {}",
                grad[k]
            );
        }
    }
    // identical renders: zero loss and zero gradient
    let z = inter_loss(&a, &a, 1.0).unwrap();
    assert_eq!(z.value, 0.0);
    assert!(z.grad1.iter().all(|g| *g == 0.0));
    assert!(inter_loss(&a, &random_image(5, 5, &mut rng), 1.0).is_err());
}

/// L_inter of two renders of one model, as a function of the model.
fn pair_loss(
    model: &Gaussians,
    c1: &PinholeCamera,
    c2: &PinholeCamera,
    be: &mut CpuBackend<f32>,
) -> f64 {
    let o = RenderOptions::default();
    let i1 = be.forward(model, c1, 0.5, &o).unwrap().color_image();
    let i2 = be.forward(model, c2, 0.5, &o).unwrap().color_image();
    inter_loss(&i1, &i2, 1.0).unwrap().value
}

#[test]
fn inter_loss_gradient_flows_through_the_rasterizer() {
    let mut model = Gaussians::new(Appearance::Lite, false);
    let mut rng = Rng::new(3);
    for _ in 0..12 {
        let mut g = Gaussian::isotropic(
            [
                rng.range(4.0, 7.0) as f32,
                rng.range(-1.5, 1.5) as f32,
                rng.range(-1.0, 1.0) as f32,
            ],
            rng.range(0.2, 0.5) as f32,
            1.0,
            &[rng.f64() as f32, rng.f64() as f32, rng.f64() as f32],
        );
        g.t_center = 0.5;
        model.push(&g);
    }
    let intr = Pinhole::from_fov(20, 20, 70.0);
    let c1 = PinholeCamera {
        intrinsics: intr,
        pose: Pose::look_along(DVec3::new(0.0, -0.3, 0.0), DVec3::X),
    };
    let c2 = PinholeCamera {
        intrinsics: intr,
        pose: Pose::look_along(DVec3::new(0.0, 0.3, 0.0), DVec3::X),
    };
    let mut be = CpuBackend::<f32>::new();
    let o = RenderOptions::default();
    let i1 = be.forward(&model, &c1, 0.5, &o).unwrap().color_image();
    let i2 = be.forward(&model, &c2, 0.5, &o).unwrap().color_image();
    let l = inter_loss(&i1, &i2, 1.0).unwrap();
    let mut grads = model.zeros_like();
    be.backward(
        &model,
        &PixelGrads {
            color: &l.grad2,
            alpha: None,
            depth: None,
        },
        &mut grads,
    )
    .unwrap();
    be.forward(&model, &c1, 0.5, &o).unwrap();
    be.backward(
        &model,
        &PixelGrads {
            color: &l.grad1,
            alpha: None,
            depth: None,
        },
        &mut grads,
    )
    .unwrap();
    // colour is linear in the render: central differences are exact up to rounding
    let eps = 1e-2f32;
    let mut checked = 0;
    for gi in 0..model.len() {
        for c in 0..3 {
            let k = gi * 3 + c;
            let analytic = grads.group(ParamGroup::Features)[k] as f64;
            let mut p = model.clone();
            p.group_mut(ParamGroup::Features)[k] += eps;
            let mut m = model.clone();
            m.group_mut(ParamGroup::Features)[k] -= eps;
            let fd = (pair_loss(&p, &c1, &c2, &mut be) - pair_loss(&m, &c1, &c2, &mut be))
                / (2.0 * eps as f64);
            assert!(
                (fd - analytic).abs() < 2e-3 + 0.05 * analytic.abs(),
                "Gaussian {gi} channel {c}: fd {fd} vs analytic {analytic}"
            );
            checked += usize::from(analytic.abs() > 1e-4);
        }
    }
    assert!(checked > 5, "too few Gaussians with a gradient ({checked})");
}

#[test]
fn temporal_split_holds_out_frames_3_and_7_of_10() {
    let (train, test) = split(10, Setting::Temporal, 1);
    assert_eq!(test, vec![3, 7]);
    assert_eq!(train, vec![0, 1, 2, 4, 5, 6, 8, 9]);
    assert!(held_out(11) && !held_out(12));
    let (train, test) = split(10, Setting::Full, 1);
    assert_eq!(train, (0..10).collect::<Vec<_>>());
    assert_eq!(test, (0..10).collect::<Vec<_>>());
    assert_eq!(split(10, Setting::Full, 3).1, vec![0, 3, 6, 9]);
}
