use super::*;
use crate::geometry::{erp_range_to_pinhole_z, erp_to_pinhole, PinholeCamera, Pose};

fn params(area: Area, seed: u64) -> SceneParams {
    SceneParams {
        area,
        seed,
        erp_width: 96,
        erp_height: 48,
        supersample: 1,
        ..Default::default()
    }
}

/// FNV-1a over the bit patterns of all three images.
fn hash_render(r: &Render) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for v in r
        .rgb
        .data
        .iter()
        .chain(&r.depth.data)
        .chain(&r.dynamic_mask.data)
    {
        for b in v.to_bits().to_le_bytes() {
            h ^= b as u64;
            h = h.wrapping_mul(0x100_0000_01b3);
        }
    }
    h
}

fn render0(s: &Scene, t: f64, w: usize, ss: usize) -> Render {
    s.render_erp(&s.camera_poses()[0], t, Erp::new(w, w / 2), ss)
}

#[test]
fn renders_are_deterministic_and_seeds_differ() {
    let p = params(Area::Intersection, 3);
    let a = render0(&Scene::new(&p), 0.3, 64, 4);
    let b = render0(&Scene::new(&p), 0.3, 64, 4);
    assert_eq!(hash_render(&a), hash_render(&b));
    assert_eq!(a, b);
    // thread count must not matter
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap();
    let c = pool.install(|| render0(&Scene::new(&p), 0.3, 64, 4));
    assert_eq!(hash_render(&a), hash_render(&c));
    let d = render0(&Scene::new(&params(Area::Intersection, 4)), 0.3, 64, 4);
    assert_ne!(hash_render(&a), hash_render(&d));
    let diff: f32 = a
        .rgb
        .data
        .iter()
        .zip(&d.rgb.data)
        .map(|(x, y)| (x - y).abs())
        .sum::<f32>()
        / a.rgb.data.len() as f32;
    assert!(diff > 0.02, "seeds 3 and 4 look alike: mean |diff| {diff}");
}

#[test]
fn every_area_renders_sky_above_and_ground_below() {
    for area in Area::ALL {
        for seed in [0, 1] {
            let p = params(area, seed);
            let s = Scene::new(&p);
            let r = render0(&s, 0.0, 96, 1);
            let (w, h) = (96, 48);
            // colour variance well above a flat image
            let n = (w * h) as f64;
            let mut var = 0.0;
            for c in 0..3 {
                let vals: Vec<f64> = (0..w * h).map(|i| r.rgb.data[i * 3 + c] as f64).collect();
                let m = vals.iter().sum::<f64>() / n;
                var += vals.iter().map(|v| (v - m) * (v - m)).sum::<f64>() / n;
            }
            assert!(var > 0.01, "{area:?}/{seed}: colour variance {var}");
            assert!(r.depth.data.iter().all(|d| d.is_finite() && *d > 0.0));
            // top row: mostly sky
            let sky_top = (0..w)
                .filter(|&u| r.depth.get(u, 0, 0) == SKY_DEPTH as f32)
                .count();
            assert!(
                sky_top * 2 > w,
                "{area:?}/{seed}: sky in top row {sky_top}/{w}"
            );
            // bottom rows: the ground plane, depth = h / sin(angle below the horizon)
            let erp = Erp::new(w, h);
            let pose = s.camera_poses()[0];
            let snap = s.snapshot(0.0);
            let mut ground = 0;
            let mut total = 0;
            for v in (h - 6)..h {
                for u in 0..w {
                    let d = erp.pixel_dir(u, v);
                    let below = -d.z;
                    total += 1;
                    let hit = snap.trace(pose.translation, pose.rotation * d);
                    if hit.surface == Surface::Ground {
                        ground += 1;
                        let expect = p.camera_height_m / below;
                        let got = r.depth.get(u, v, 0) as f64;
                        assert!(
                            (got - expect).abs() < 1e-4 * expect,
                            "{area:?} ({u},{v}): depth {got} vs {expect}"
                        );
                    }
                }
            }
            assert!(
                ground * 10 >= total * 9,
                "{area:?}/{seed}: ground {ground}/{total}"
            );
            // bottom row is entirely ground, straight down ≈ camera height
            for u in 0..w {
                let got = r.depth.get(u, h - 1, 0) as f64;
                let expect = p.camera_height_m / -erp.pixel_dir(u, h - 1).z;
                assert!(
                    (got - expect).abs() < 1e-4,
                    "{area:?} bottom ({u}): {got} vs {expect}"
                );
            }
        }
    }
}

#[test]
fn agents_move_and_the_mask_follows_them() {
    let p = params(Area::Intersection, 0);
    let s = Scene::new(&p);
    let masks: Vec<Render> = (0..p.frames)
        .step_by(3)
        .map(|f| render0(&s, s.frame_time(f), 128, 1))
        .collect();
    let count = |r: &Render| r.dynamic_mask.data.iter().filter(|&&m| m > 0.5).count();
    assert!(masks.iter().all(|r| count(r) > 0), "no agent visible");
    assert!(masks
        .iter()
        .all(|r| r.dynamic_mask.data.iter().all(|&m| m == 0.0 || m == 1.0)));
    let first = &masks[0].dynamic_mask.data;
    let last = &masks[masks.len() - 1].dynamic_mask.data;
    let changed = first.iter().zip(last).filter(|(a, b)| a != b).count();
    assert!(changed > 5, "mask barely changes: {changed} pixels");
    // speeds: vehicles 5–12 m/s (or waiting), walkers ≈ 1.4 m/s
    for a in &s.layout.agents {
        let v = a.path.speed;
        match a.kind {
            agents::AgentKind::Vehicle { .. } => assert!(v == 0.0 || (5.0..=12.0).contains(&v)),
            agents::AgentKind::Pedestrian { height, .. } => {
                assert!((1.1..=1.6).contains(&v));
                assert!((1.55..=1.9).contains(&height));
            }
        }
    }
    // agent positions are a function of t: the same t gives the same place
    let a0 = s.snapshot(0.5).frame.dyn_prims.clone();
    let a1 = s.snapshot(0.5).frame.dyn_prims.clone();
    assert_eq!(a0, a1);
    assert_ne!(a0, s.snapshot(0.6).frame.dyn_prims);
    // the intersection is busy, the residential street has some, the arterial is fast
    let n_int = s.layout.agents.len();
    let res = Scene::new(&params(Area::Residential, 0));
    let art = Scene::new(&params(Area::Arterial, 0));
    assert!(n_int > res.layout.agents.len());
    let max_art = art
        .layout
        .agents
        .iter()
        .map(|a| a.path.speed)
        .fold(0.0, f64::max);
    assert!(max_art > 10.0);
}

#[test]
fn static_points_reproject_consistently_from_another_camera() {
    for area in Area::ALL {
        let s = Scene::new(&params(area, 2));
        let poses = s.camera_poses();
        let (a, b) = (poses[0], poses[1]);
        let snap = s.snapshot(0.0);
        let erp = Erp::new(48, 24);
        let depth = s.render_erp(&a, 0.0, erp, 1).depth;
        let mut checked = 0;
        for v in 0..erp.height {
            for u in 0..erp.width {
                let d = a.rotation * erp.pixel_dir(u, v);
                let hit = snap.trace(a.translation, d);
                if !matches!(hit.surface, Surface::Static | Surface::Ground) {
                    continue;
                }
                // unproject the depth image, then look at that point from camera B
                let p = a.translation + d * depth.get(u, v, 0) as f64;
                assert!((p - hit.point).length() < 1e-3);
                let to = p - b.translation;
                let hb = snap.trace(b.translation, to);
                if hb.distance < to.length() - 0.01 {
                    continue; // occluded from B
                }
                assert!(
                    (hb.point - p).length() < 0.01,
                    "{area:?}: {p} seen from B at {}",
                    hb.point
                );
                checked += 1;
            }
        }
        assert!(checked > 100, "{area:?}: only {checked} co-visible points");
    }
}

#[test]
fn eval_viewpoints_lie_between_the_cameras() {
    for locations in [2usize, 3, 5] {
        let p = SceneParams {
            locations,
            ..params(Area::Residential, 0)
        };
        let s = Scene::new(&p);
        let ep = EvalParams::default();
        let vps = s.eval_viewpoints(&ep);
        let traj: Vec<_> = vps
            .iter()
            .filter(|v| v.condition == EvalCondition::Trajectory)
            .collect();
        let seen: Vec<_> = vps
            .iter()
            .filter(|v| v.condition == EvalCondition::Seen)
            .collect();
        assert_eq!(traj.len(), (locations - 1) * 9 * ep.headings);
        assert_eq!(seen.len(), locations * ep.headings);
        let cams = s.camera_poses();
        assert_eq!(cams.len(), locations);
        for w in cams.windows(2) {
            let gap = (w[1].translation - w[0].translation).length();
            assert!((gap - 10.0).abs() < 1e-9);
        }
        for v in &traj {
            let c = v.camera.centre();
            let (a, b) = (cams[v.segment].translation, cams[v.segment + 1].translation);
            let along = (c - a).dot((b - a).normalize());
            assert!(along > 0.5 && along < 9.5, "offset {along}");
            assert!((along - v.offset_m).abs() < 1e-9);
            // on the segment, at camera height
            let off_line = (c - a - (b - a).normalize() * along).length();
            assert!(off_line < 1e-9);
            assert_eq!(v.camera.intrinsics.width, 128);
            assert!((v.camera.intrinsics.hfov_deg() - 90.0).abs() < 1e-9);
        }
        for v in &seen {
            assert_eq!(v.camera.centre(), cams[v.segment].translation);
        }
        // heading 0 looks along the street, heading 1 to its left
        let f0 = traj[0].camera.pose.rotation * DVec3::X;
        let f1 = traj[1].camera.pose.rotation * DVec3::X;
        assert!((f0 - DVec3::X).length() < 1e-12);
        assert!((f1 - DVec3::Y).length() < 1e-12);
    }
    // non-integer spacing: 1..7 m for 7.5 m
    let p = SceneParams {
        spacing_m: 7.5,
        ..params(Area::Arterial, 0)
    };
    let n = Scene::new(&p)
        .eval_viewpoints(&EvalParams {
            headings: 2,
            ..Default::default()
        })
        .iter()
        .filter(|v| v.condition == EvalCondition::Trajectory)
        .count();
    assert_eq!(n, 7 * 2);
}

#[test]
fn pinhole_render_agrees_with_resampled_erp() {
    let p = params(Area::Intersection, 5);
    let s = Scene::new(&p);
    let pano_pose = s.camera_poses()[1];
    let erp = s.render_erp(&pano_pose, 0.2, Erp::new(512, 256), 1);
    let vps = s.eval_viewpoints(&EvalParams {
        size: 48,
        ..Default::default()
    });
    for v in vps
        .iter()
        .filter(|v| v.condition == EvalCondition::Seen && v.segment == 1)
    {
        let pin = s.render_pinhole(&v.camera, 0.2, 1);
        let rot = pano_pose.rotation.conjugate() * v.camera.pose.rotation;
        let rgb = erp_to_pinhole(&erp.rgb, rot, &v.camera.intrinsics, false);
        let z = erp_range_to_pinhole_z(&erp.depth, rot, &v.camera.intrinsics);
        let (mut err, mut n, mut zgood, mut zn) = (0.0f64, 0, 0, 0);
        for y in 12..36 {
            for x in 12..36 {
                for c in 0..3 {
                    err += (pin.rgb.get(x, y, c) - rgb.get(x, y, c)).abs() as f64;
                    n += 1;
                }
                let (a, b) = (pin.depth.get(x, y, 0) as f64, z.get(x, y, 0) as f64);
                if a < SKY_DEPTH {
                    zn += 1;
                    if (a - b).abs() < 0.05 * a + 0.05 {
                        zgood += 1;
                    }
                }
            }
        }
        let mae = err / n as f64;
        assert!(mae < 0.06, "heading {}: colour MAE {mae}", v.heading);
        assert!(
            zgood * 10 >= zn * 8,
            "heading {}: depth agrees {zgood}/{zn}",
            v.heading
        );
    }
}

#[test]
fn parameters_validate_and_round_trip() {
    let d = SceneParams::default();
    assert!(d.validate().is_ok());
    assert_eq!(
        (d.erp_width, d.erp_height, d.supersample, d.locations),
        (1024, 512, 4, 2)
    );
    let j = serde_json::to_string(&d).unwrap();
    let back: SceneParams = serde_json::from_str(&j).unwrap();
    assert_eq!(back, d);
    let partial: SceneParams = serde_json::from_str(r#"{"area":"arterial","seed":7}"#).unwrap();
    assert_eq!(partial.area, Area::Arterial);
    assert_eq!(partial.spacing_m, 10.0);
    for bad in [
        SceneParams {
            locations: 0,
            ..d.clone()
        },
        SceneParams {
            spacing_m: f64::NAN,
            ..d.clone()
        },
        SceneParams {
            fps: 0.0,
            ..d.clone()
        },
        SceneParams {
            supersample: 0,
            ..d.clone()
        },
        SceneParams {
            erp_width: 0,
            ..d.clone()
        },
    ] {
        assert!(matches!(
            bad.validate(),
            Err(SceneError::InvalidParam { .. })
        ));
        assert!(Scene::try_new(&bad).is_err());
        // `new` clamps instead and still works
        let s = Scene::new(&bad);
        assert!(s.params().validate().is_ok());
    }
    assert_eq!("Residential".parse::<Area>().unwrap(), Area::Residential);
    assert!("suburb".parse::<Area>().is_err());
    let s = Scene::new(&d);
    assert!((s.frame_time(3) - 0.3).abs() < 1e-12);
}

#[test]
fn supersample_pattern_is_a_rotated_grid() {
    assert_eq!(sample_offsets(1), vec![(0.0, 0.0)]);
    let o = sample_offsets(4);
    assert_eq!(o.len(), 4);
    for (i, a) in o.iter().enumerate() {
        assert!(a.0.abs() < 0.5 && a.1.abs() < 0.5);
        for b in &o[i + 1..] {
            assert!((a.0 - b.0).abs() > 0.1 && (a.1 - b.1).abs() > 0.1);
        }
    }
    let m: (f64, f64) = o.iter().fold((0.0, 0.0), |s, v| (s.0 + v.0, s.1 + v.1));
    assert!(m.0.abs() < 1e-12 && m.1.abs() < 1e-12);
    assert_eq!(sample_offsets(9).len(), 9);
    assert_eq!(sample_offsets(5).len(), 4);
}

#[test]
fn sky_and_straight_down() {
    let s = Scene::new(&params(Area::Arterial, 0));
    let o = s.camera_poses()[0].translation;
    let up = s.trace(o, DVec3::Z, 0.0);
    assert_eq!(up.surface, Surface::Sky);
    assert_eq!(up.distance, SKY_DEPTH);
    assert!(!up.dynamic);
    let down = s.trace(o, -DVec3::Z * 3.0, 0.0);
    assert_eq!(down.surface, Surface::Ground);
    assert!((down.distance - 2.5).abs() < 1e-12);
    assert!(down.colour.iter().all(|c| (0.0..=1.0).contains(c)));
    // the horizon ring stops near-horizontal rays before SKY_DEPTH
    let flat = s.trace(o, DVec3::new(0.0, 1.0, -0.001), 0.0);
    assert!(flat.distance < SKY_DEPTH);
}

/// Writes full-size previews to /tmp (run with `--ignored --nocapture`).
#[test]
#[ignore]
fn preview_images() {
    for area in Area::ALL {
        for seed in [0u64, 1] {
            let p = SceneParams {
                area,
                seed,
                ..Default::default()
            };
            let t0 = std::time::Instant::now();
            let s = Scene::new(&p);
            let b = t0.elapsed().as_secs_f64();
            let t1 = std::time::Instant::now();
            let r = s.render_erp(&s.camera_poses()[0], 0.0, p.erp(), p.supersample);
            println!(
                "{} seed {seed}: build {b:.3}s render {:.3}s prims {} agents {}",
                area.name(),
                t1.elapsed().as_secs_f64(),
                s.layout.prims.len(),
                s.layout.agents.len()
            );
            r.rgb
                .save_png(std::path::Path::new(&format!(
                    "/tmp/scene_{}_{seed}.png",
                    area.name()
                )))
                .unwrap();
            if seed == 0 {
                // top-down overview of the layout around the cameras
                let top = PinholeCamera {
                    intrinsics: crate::geometry::Pinhole::from_fov(512, 512, 90.0),
                    pose: Pose::new(
                        crate::geometry::look_rotation(-DVec3::Z, DVec3::X),
                        DVec3::new(10.0, 0.0, 60.0),
                    ),
                };
                s.render_pinhole(&top, 0.0, 1)
                    .rgb
                    .save_png(std::path::Path::new(&format!(
                        "/tmp/scene_{}_top.png",
                        area.name()
                    )))
                    .unwrap();
                let vps = s.eval_viewpoints(&EvalParams {
                    size: 256,
                    ..Default::default()
                });
                let views: Vec<Render> = vps
                    .iter()
                    .filter(|v| v.condition == EvalCondition::Trajectory && v.offset_m == 5.0)
                    .map(|v| s.render_pinhole(&v.camera, 0.0, 4))
                    .collect();
                let refs: Vec<&ImageF32> = views.iter().map(|r| &r.rgb).collect();
                crate::img::contact_sheet(&[refs], 4)
                    .save_png(std::path::Path::new(&format!(
                        "/tmp/scene_{}_views.png",
                        area.name()
                    )))
                    .unwrap();
                r.depth
                    .normalized_for_view(60.0)
                    .save_png(std::path::Path::new(&format!(
                        "/tmp/scene_{}_depth.png",
                        area.name()
                    )))
                    .unwrap();
                r.dynamic_mask
                    .save_png(std::path::Path::new(&format!(
                        "/tmp/scene_{}_mask.png",
                        area.name()
                    )))
                    .unwrap();
            }
        }
    }
}

#[test]
fn bench_reports_consistent_numbers() {
    let p = SceneParams {
        erp_width: 32,
        erp_height: 16,
        ..params(Area::Arterial, 0)
    };
    let b = bench::run_render_bench(&p, 3);
    assert_eq!(b.times_s.len(), 3);
    assert_eq!((b.width, b.height, b.supersample), (32, 16, 1));
    assert!(b.min_s <= b.median_s && b.median_s > 0.0);
    assert!((b.samples_per_s - 512.0 / b.median_s).abs() < 1e-6 * b.samples_per_s);
    assert_eq!(b.area, "arterial");
}
#[test]
fn cameras_stand_in_a_clear_corridor() {
    for area in Area::ALL {
        let p = SceneParams {
            locations: 5,
            ..params(area, 9)
        };
        let s = Scene::new(&p);
        let snap = s.snapshot(0.5);
        let poses = s.camera_poses();
        assert_eq!(poses.len(), 5);
        for pose in &poses {
            let o = pose.translation;
            assert!((o.z - 2.5).abs() < 1e-12);
            let down = snap.trace(o, -DVec3::Z);
            assert_eq!(down.surface, Surface::Ground, "{area:?} at {o}");
            // nothing within a metre around the camera, in any horizontal direction
            for k in 0..16 {
                let a = k as f64 * std::f64::consts::TAU / 16.0;
                let h = snap.trace(o, DVec3::new(a.cos(), a.sin(), 0.0));
                assert!(
                    h.distance > 1.0,
                    "{area:?}: obstacle {} m from camera",
                    h.distance
                );
            }
            // looking along the street, the next metre is clear too
            let fwd = pose.rotation * DVec3::X;
            assert!(snap.trace(o, fwd).distance > 1.0);
        }
    }
}

/// Full-size timing of every area (run with `--ignored --nocapture`; the CLI's
/// `stitch4d bench scene` will report the same `BenchResult`).
#[test]
#[ignore]
fn bench_full_size() {
    for area in Area::ALL {
        let p = SceneParams {
            area,
            ..Default::default()
        };
        let b = bench::run_render_bench(&p, 5);
        assert_eq!((b.width, b.height, b.supersample), (1024, 512, 4));
        println!("{}", serde_json::to_string(&b).unwrap());
    }
}
