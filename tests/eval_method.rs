//! Method configuration: pose noise (magnitude, seeding), profile presets, validation.
#![allow(clippy::unwrap_used)]

use glam::DVec3;
use stitch4d::geometry::Pose;
use stitch4d::method::dataset::noised_poses;
use stitch4d::method::{MethodConfig, MethodKind, Profile};

#[test]
fn pose_noise_moves_each_camera_by_exactly_the_fraction_of_the_spacing() {
    let poses = vec![
        Pose::look_along(DVec3::new(0.0, 0.0, 2.5), DVec3::X),
        Pose::look_along(DVec3::new(10.0, 0.0, 2.5), DVec3::X),
    ];
    for noise in [0.05, 0.10] {
        let a = noised_poses(&poses, 10.0, noise, 42);
        let b = noised_poses(&poses, 10.0, noise, 42);
        let c = noised_poses(&poses, 10.0, noise, 43);
        for i in 0..2 {
            let d = a[i].translation.distance(poses[i].translation);
            assert!((d - noise * 10.0).abs() < 1e-9, "camera {i}: moved {d} m");
            assert_eq!(a[i], b[i], "same seed, same noise");
            assert_ne!(
                a[i].translation, c[i].translation,
                "other seed, other noise"
            );
            assert_eq!(a[i].rotation, poses[i].rotation, "position noise only");
        }
        assert_ne!(
            a[0].translation - poses[0].translation,
            a[1].translation - poses[1].translation,
            "independent per camera"
        );
    }
    assert_eq!(noised_poses(&poses, 10.0, 0.0, 1), poses);
    // every seed bit matters: seeds differing in any one low bit give other noise (an OR
    // instead of an XOR in the seed mix would merge seeds whose bits the constant has set)
    let base = noised_poses(&poses, 10.0, 0.1, 0);
    for bit in 0..8 {
        let other = noised_poses(&poses, 10.0, 0.1, 1 << bit);
        assert_ne!(base[0].translation, other[0].translation, "seed bit {bit}");
    }
}

#[test]
fn profiles_validate_and_scale() {
    let ci = MethodConfig::profile(Profile::Ci);
    let mini = MethodConfig::profile(Profile::Mini);
    let paper = MethodConfig::profile(Profile::Paper);
    for c in [&ci, &mini, &paper] {
        c.validate().unwrap();
    }
    assert!(ci.iterations < mini.iterations && mini.iterations < paper.iterations);
    assert_eq!(paper.iterations, 60_000);
    assert_eq!(paper.view_size, 512);
    assert_eq!(paper.batch_size, 4);
    let mut bad = mini.clone();
    bad.pose_noise = -0.1;
    assert!(bad.validate().is_err());
    // the smallest sizes accepted, and one below them refused
    for (view, inter, ok) in [(4, 2, true), (3, 2, false), (4, 1, false), (64, 16, true)] {
        let mut c = mini.clone();
        c.view_size = view;
        c.inter_view_size = inter;
        assert_eq!(
            c.validate().is_ok(),
            ok,
            "view_size {view}, inter_view_size {inter}"
        );
    }
    // bridge weighting: a weight ≥ 0 (0 allowed), a confidence power > 0, a valid ramp
    type Edit = fn(&mut MethodConfig);
    let cases: [(Edit, Option<&str>); 8] = [
        (|c| c.bridge_weight = 0.0, None),
        (
            |c| c.bridge_weight = -0.1,
            Some("bridge_weight -0.1 must be ≥ 0"),
        ),
        (
            |c| c.bridge_weight = f64::INFINITY,
            Some("bridge_weight inf"),
        ),
        (
            |c| c.bridge_confidence_power = 0.0,
            Some("bridge_confidence_power 0 must be > 0"),
        ),
        (
            |c| c.bridge_confidence_power = f64::NAN,
            Some("bridge_confidence_power NaN"),
        ),
        (
            |c| {
                c.real_fraction_ramp = Some(stitch4d::recon::RealFractionRamp {
                    start: 0,
                    stop: 1,
                    end: 1.0,
                })
            },
            None,
        ),
        (
            |c| {
                c.real_fraction_ramp = Some(stitch4d::recon::RealFractionRamp {
                    start: 5,
                    stop: 5,
                    end: 1.0,
                })
            },
            Some("real_fraction_ramp.start 5 must be < stop 5"),
        ),
        (
            |c| {
                c.real_fraction_ramp = Some(stitch4d::recon::RealFractionRamp {
                    start: 0,
                    stop: 5,
                    end: -0.5,
                })
            },
            Some("real_fraction_ramp.end -0.5 not in [0, 1]"),
        ),
    ];
    for (edit, want) in cases {
        let mut c = mini.clone();
        edit(&mut c);
        match want {
            None => c.validate().unwrap(),
            Some(w) => {
                let e = c.validate().unwrap_err().to_string();
                assert!(e.contains(w), "{e} (want {w})");
            }
        }
    }
    let mut bad = mini;
    bad.seam.tau_inter = f64::NAN;
    assert!(bad.validate().is_err());
    assert!(MethodKind::Stitch4d.uses_inter() && !MethodKind::NoInter.uses_inter());
    assert!(!MethodKind::NoBridge.uses_bridges() && MethodKind::NoInter.uses_bridges());
    assert_eq!(MethodKind::PerLocation.name(), "per-location");
}

#[test]
fn with_steps_scales_the_schedules_for_the_per_location_split() {
    let mini = MethodConfig::profile(Profile::Mini);
    assert_eq!(mini.iterations, 600);
    assert_eq!(
        (mini.densify.start_iter, mini.densify.stop_iter),
        (200, 400)
    );
    let half = mini.with_steps(300);
    assert_eq!(half.iterations, 300);
    assert_eq!(half.adam.lr_means_max_steps, 300);
    assert_eq!(half.densify.start_iter, 100);
    assert_eq!(half.densify.stop_iter, 200);
    assert_eq!(half.densify.every, 100);
    assert_eq!(half.densify.prune_stop_iter, 200);
    // a disabled period stays disabled
    assert_eq!(half.densify.opacity_reset_every, 0);
    // unrelated fields untouched, and the scaled config still validates
    assert_eq!(half.densify.max_gaussians, mini.densify.max_gaussians);
    assert_eq!(half.real_fraction, mini.real_fraction);
    half.validate().unwrap();
    // scaled values are rounded to the nearest step (7/600 of 400 is 4.67 → 5, of 200
    // is 2.33 → 2), not truncated
    let seven = mini.with_steps(7);
    assert_eq!(seven.densify.stop_iter, 5);
    assert_eq!(seven.densify.start_iter, 2);
    assert_eq!(seven.adam.lr_means_max_steps, 7);
    // tiny budgets keep every enabled period ≥ 1 step
    let one = mini.with_steps(1);
    assert_eq!(one.iterations, 1);
    assert!(one.densify.every >= 1 && one.densify.start_iter >= 1);
    // the real-fraction ramp's steps scale too, and stay a valid ramp
    let ramp = |start, stop| stitch4d::recon::RealFractionRamp {
        start,
        stop,
        end: 1.0,
    };
    let ramped = MethodConfig {
        real_fraction_ramp: Some(ramp(300, 500)),
        ..mini.clone()
    };
    assert_eq!(
        ramped.with_steps(300).real_fraction_ramp,
        Some(ramp(150, 250))
    );
    assert_eq!(ramped.with_steps(1).real_fraction_ramp, Some(ramp(1, 2)));
    ramped.with_steps(1).validate().unwrap();
    assert_eq!(mini.with_steps(300).real_fraction_ramp, None);
}

/// A one-Gaussian lite set: an opaque isotropic splat of colour `rgb` at `mean`.
fn one_splat(mean: [f32; 3], rgb: [f32; 3]) -> stitch4d::splat::Gaussians {
    use stitch4d::splat::{Appearance, Gaussian, Gaussians};
    let mut g = Gaussians::new(Appearance::Lite, false);
    g.push(&Gaussian::isotropic(mean, 0.5, 4.0, &rgb));
    g
}

#[test]
fn per_location_renders_the_union_of_sets_and_nearest_only_as_reference() {
    use stitch4d::geometry::{Pinhole, PinholeCamera};
    use stitch4d::method::{PerLocationModel, PerLocationRender, TrainedModel};
    use stitch4d::splat::CpuBackend;
    // Camera at location A (origin) looking along +x; location B 10 m ahead.
    let cam = PinholeCamera {
        intrinsics: Pinhole::from_fov(16, 16, 60.0),
        pose: Pose::IDENTITY,
    };
    let (a, b) = (DVec3::ZERO, DVec3::new(10.0, 0.0, 0.0));
    let red = one_splat([5.0, 0.0, 0.0], [1.0, 0.0, 0.0]);
    // B's set holds a blue splat between A and A's red one: invisible to B's own cameras'
    // supervision of A's views, it occludes A's surface once the sets are placed together.
    let blue_front = one_splat([2.0, 0.0, 0.0], [0.0, 0.0, 1.0]);
    let blue_behind = one_splat([-3.0, 0.0, 0.0], [0.0, 0.0, 1.0]);
    let centre = |m: &TrainedModel, mode| {
        let mut backend = CpuBackend::<f32>::new();
        let img = m.render_as(&mut backend, &cam, 0.5, mode).unwrap();
        img.pixel(8, 8).to_vec()
    };
    let front = TrainedModel::PerLocation(
        PerLocationModel::new(vec![(a, red.clone()), (b, blue_front)]).unwrap(),
    );
    assert_eq!(front.num_gaussians(), 2);
    let near = centre(&front, PerLocationRender::Nearest);
    let uni = centre(&front, PerLocationRender::Union);
    assert!(
        near[0] > 0.8 && near[2] < 0.05,
        "nearest sees A's red: {near:?}"
    );
    assert!(
        uni[2] > 0.8 && uni[0] < 0.1,
        "union: B's splat occludes: {uni:?}"
    );
    // `render` is the union (the baseline's definition).
    let img = front
        .render(&mut CpuBackend::<f32>::new(), &cam, 0.5)
        .unwrap();
    assert_eq!(img.pixel(8, 8), uni.as_slice());
    // A set entirely behind the camera changes nothing: union == nearest.
    let behind =
        TrainedModel::PerLocation(PerLocationModel::new(vec![(a, red), (b, blue_behind)]).unwrap());
    let n2 = centre(&behind, PerLocationRender::Nearest);
    let u2 = centre(&behind, PerLocationRender::Union);
    for (x, y) in n2.iter().zip(&u2) {
        assert!((x - y).abs() < 1e-6, "{n2:?} vs {u2:?}");
    }
}

/// Every field of the three presets is pinned to `tests/profiles/<profile>.json`: the
/// README's results are measured with these values, so a change must be deliberate
/// (rewrite the files with `STITCH4D_BLESS_PROFILES=1 cargo test --test eval_method`, and
/// re-measure what the README reports). The documented headline values are asserted
/// here by hand as well, so blessing a wrong preset still fails.
#[test]
fn profiles_are_pinned_to_their_published_values() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/profiles");
    for (p, name) in [
        (Profile::Ci, "ci"),
        (Profile::Mini, "mini"),
        (Profile::Paper, "paper"),
    ] {
        let mut v = serde_json::to_value(MethodConfig::profile(p)).unwrap();
        v["full_eval_stride"] = MethodConfig::full_eval_stride(p).into();
        let path = dir.join(format!("{name}.json"));
        if std::env::var_os("STITCH4D_BLESS_PROFILES").is_some() {
            std::fs::write(&path, serde_json::to_string_pretty(&v).unwrap() + "\n").unwrap();
        }
        let want: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
        assert_eq!(v, want, "profile {name} differs from {}", path.display());
    }
    // the values the README and `eval --help` state
    let mini = MethodConfig::profile(Profile::Mini);
    assert_eq!(
        (mini.view_size, mini.iterations, mini.batch_size),
        (64, 600, 2)
    );
    assert_eq!(mini.init_max_points, 15_000);
    assert_eq!(mini.densify.max_gaussians, 30_000);
    assert_eq!(mini.bridges_per_segment, 9);
    assert_eq!(
        [Profile::Ci, Profile::Mini, Profile::Paper].map(MethodConfig::full_eval_stride),
        [3, 2, 1]
    );
    let ci = MethodConfig::profile(Profile::Ci);
    assert_eq!((ci.view_size, ci.iterations), (24, 12));
    assert_eq!(ci.init_max_points, 3_000);
}

#[test]
fn view_selections_keep_their_views_and_the_depth_names_itself() {
    use stitch4d::depth::{DepthProvider, SphericalSweepStereo};
    use stitch4d::geometry::{Erp, ViewKind};
    use stitch4d::method::dataset::ViewSelection;
    use stitch4d::method::RigPlan;
    let poses = vec![
        Pose::look_along(DVec3::new(0.0, 0.0, 2.5), DVec3::X),
        Pose::look_along(DVec3::new(10.0, 0.0, 2.5), DVec3::X),
    ];
    let mut cfg = MethodConfig::profile(Profile::Ci);
    for (sel, n) in [
        (ViewSelection::All, 120),
        (ViewSelection::Centres, 20),
        (ViewSelection::CentresWide, 40),
    ] {
        cfg.views = sel;
        let plan = RigPlan::new(poses.clone(), Erp::new(64, 32), Some(2.5), &cfg, false).unwrap();
        assert_eq!(plan.specs.len(), n, "{sel:?}");
        if sel == ViewSelection::Centres {
            assert!(plan.specs.iter().all(|v| v.kind == ViewKind::Centre));
        }
    }
    // the report names the depth that fed training
    let name = SphericalSweepStereo::default().name();
    assert!(name.starts_with("spherical-sweep-stereo"), "{name}");
    // seam weights must be finite and ≥ 0 (a negative finite one is refused too)
    let mut bad = MethodConfig::profile(Profile::Mini);
    bad.seam.lambda_seam = -1.0;
    assert!(bad.validate().is_err());
}

/// The method's initialisation settings reach the engine (the joint budget is per
/// location: L× the cap).
#[test]
fn engine_config_carries_the_initialisation_settings() {
    use stitch4d::method::engine_config;
    let mini = MethodConfig::profile(Profile::Mini);
    let e = engine_config(MethodKind::Stitch4d, &mini, 2);
    assert_eq!(e.init.init_opacity, mini.init_opacity);
    assert_ne!(
        e.init.init_opacity, 0.1,
        "mini's 0.5, not the engine default"
    );
    assert_eq!(e.init.later_frames_keep, mini.init_later_keep);
    assert_eq!(e.init.max_points, 2 * mini.init_max_points);
    let p = engine_config(MethodKind::PerLocation, &mini, 2);
    assert_eq!(p.init.max_points, mini.init_max_points);
}
