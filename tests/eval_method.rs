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
    assert_eq!(mini.iterations, 300);
    let half = mini.with_steps(150);
    assert_eq!(half.iterations, 150);
    assert_eq!(half.adam.lr_means_max_steps, 150);
    assert_eq!(half.densify.start_iter, 50);
    assert_eq!(half.densify.stop_iter, 100);
    assert_eq!(half.densify.every, 50);
    assert_eq!(half.densify.prune_stop_iter, 100);
    // a disabled period stays disabled
    assert_eq!(half.densify.opacity_reset_every, 0);
    // unrelated fields untouched, and the scaled config still validates
    assert_eq!(half.densify.max_gaussians, mini.densify.max_gaussians);
    assert_eq!(half.real_fraction, mini.real_fraction);
    half.validate().unwrap();
    // tiny budgets keep every enabled period ≥ 1 step
    let one = mini.with_steps(1);
    assert_eq!(one.iterations, 1);
    assert!(one.densify.every >= 1 && one.densify.start_iter >= 1);
}
