//! Tests of `depth::stereo` (kept apart: the provider itself is long enough).

use super::super::{depth_errors, ground_prior_map, DepthCamera, EarlierFrame};
use super::*;
use crate::geometry::Pose;
use crate::ingest::test_scene::TestScene;

#[test]
fn box_sum_wraps_and_clamps() {
    let w = 5;
    let h = 3;
    let src: Vec<f32> = (0..15).map(|i| i as f32).collect();
    let s = box_sum(&src, w, h, 1);
    // pixel (0, 1): columns 4, 0, 1 of rows 0..=2
    let want: f32 = [0usize, 1, 2]
        .iter()
        .flat_map(|y| [4usize, 0, 1].map(|x| src[y * w + x]))
        .sum();
    assert_eq!(s[w], want);
    // pixel (2, 0): row −1 clamps to row 0
    let want0: f32 = [0usize, 0, 1]
        .iter()
        .flat_map(|y| [1usize, 2, 3].map(|x| src[y * w + x]))
        .sum();
    assert_eq!(s[2], want0);
}

#[test]
fn stereo_on_analytic_street() {
    let scene = TestScene::street(false);
    let erp = Erp::new(256, 128);
    let poses = [
        Pose::look_along(DVec3::new(0.0, 0.0, 2.0), DVec3::X),
        Pose::look_along(DVec3::new(10.0, 0.0, 2.0), DVec3::X),
    ];
    let renders: Vec<_> = poses
        .iter()
        .map(|p| scene.render_erp(p, 0.0, erp, 2))
        .collect();
    let inputs = DepthInputs {
        frame_index: None,
        earlier: Vec::new(),
        cameras: poses
            .iter()
            .zip(&renders)
            .map(|(p, r)| DepthCamera {
                pose: *p,
                image: r.rgb.clone(),
                dynamic_mask: None,
                height_above_ground: Some(2.0),
            })
            .collect(),
    };
    let t0 = std::time::Instant::now();
    let est = SphericalSweepStereo::default()
        .estimate_with_confidence(&inputs)
        .unwrap();
    let secs = t0.elapsed().as_secs_f64();
    let e0 = depth_errors(&est[0].range, &renders[0].range, None, 150.0).unwrap();
    // Baseline: the ground plane below the horizon, far range above.
    let mut ground_only = ground_prior_map(&poses[0], erp, 2.0);
    for v in &mut ground_only.data {
        if !v.is_finite() {
            *v = 200.0;
        }
    }
    let eg = depth_errors(&ground_only, &renders[0].range, None, 150.0).unwrap();
    let below = ImageF32 {
        width: 256,
        height: 128,
        channels: 1,
        data: (0..256 * 128).map(|i| f32::from(i / 256 >= 64)).collect(),
    };
    let eb = depth_errors(&est[0].range, &renders[0].range, Some(&below), 150.0).unwrap();
    let ebg = depth_errors(&ground_only, &renders[0].range, Some(&below), 150.0).unwrap();
    // Confident stereo pixels alone.
    let confident = ImageF32 {
        width: 256,
        height: 128,
        channels: 1,
        data: est[0]
            .confidence
            .data
            .iter()
            .map(|c| f32::from(*c >= 0.3))
            .collect(),
    };
    let ec = depth_errors(&est[0].range, &renders[0].range, Some(&confident), 150.0).unwrap();
    eprintln!(
        "stereo 256x128 D=48: {secs:.2}s; overall AbsRel {:.3} δ1 {:.3} (n {}); \
         confident AbsRel {:.3} δ1 {:.3} (n {}); below horizon AbsRel {:.3}; \
         ground-prior-only baseline AbsRel {:.3} (below horizon {:.3})",
        e0.abs_rel,
        e0.delta1,
        e0.count,
        ec.abs_rel,
        ec.delta1,
        ec.count,
        eb.abs_rel,
        eg.abs_rel,
        ebg.abs_rel
    );
    if std::env::var_os("STITCH4D_DUMP").is_some() {
        let sheet = crate::img::contact_sheet(
            &[
                vec![
                    &renders[0].range.normalized_for_view(60.0),
                    &est[0].range.normalized_for_view(60.0),
                ],
                vec![&est[0].confidence, &confident],
            ],
            2,
        );
        sheet
            .save_png(std::path::Path::new("/tmp/stereo_street.png"))
            .unwrap();
    }
    // Measured (analytic street, 256×128): overall AbsRel 0.214 / δ1 0.887, confident
    // 0.058 / 0.989 on 9833 px; bounds a little looser.
    assert!(e0.abs_rel < 0.26 && e0.delta1 > 0.85, "{e0:?}");
    assert!(
        ec.abs_rel < 0.09 && ec.delta1 > 0.96 && ec.count > 7000,
        "{ec:?}"
    );
    assert!(
        eb.abs_rel < ebg.abs_rel,
        "stereo must beat the bare ground prior below the horizon"
    );
    assert!(e0.abs_rel < 0.7 * eg.abs_rel, "and overall");
}

#[test]
fn peak_ratio_needs_a_distinct_second_minimum() {
    // Two equally deep valleys 20 hypotheses apart (a repeating pattern): ambiguous.
    let d = 48;
    let range_of = |k: usize| Some(1.0 / (1.0 - k as f64 * 0.99 / 47.0));
    let mut twin = vec![4.0f32; d];
    twin[10] = 1.0;
    twin[9] = 1.5;
    twin[30] = 1.02;
    let mut m = Vec::new();
    push_local_minima(&twin, range_of, &mut m);
    let sep = 1.5 * 0.99 / 47.0;
    let inv = |k: usize| (1.0 / range_of(k).unwrap_or(1.0)) as f32;
    assert!(!passes_peak_ratio(1.0, inv(10), &m, sep, 0.1));
    // One valley, its shoulder and a shallow far dip: unique.
    let mut single = vec![4.0f32; d];
    single[10] = 1.0;
    single[11] = 1.05; // same valley (no local minimum)
    single[12] = 1.6;
    single[30] = 3.0;
    let mut m = Vec::new();
    push_local_minima(&single, range_of, &mut m);
    assert!(passes_peak_ratio(1.0, inv(10), &m, sep, 0.1));
    // A minimum of another family at the same surface is not a competitor.
    m.push((1.01, inv(10) + 0.5 * sep as f32));
    assert!(passes_peak_ratio(1.0, inv(10), &m, sep, 0.1));
    m.push((1.05, inv(30)));
    assert!(!passes_peak_ratio(1.0, inv(10), &m, sep, 0.1));
    assert!(passes_peak_ratio(1.0, inv(10), &m, sep, 0.04));
}

/// Ground (textured noise) plus two long walls at y = ±8 whose albedo is `wall(x, z)`;
/// returns (rgb, range, wall-hit mask).
fn render_walls(
    pose: &Pose,
    erp: Erp,
    wall: &dyn Fn(f64, f64) -> f32,
) -> (ImageF32, ImageF32, Vec<bool>) {
    use crate::ingest::test_scene::{sky, texture};
    let mut rgb = ImageF32::new(erp.width, erp.height, 3);
    let mut range = ImageF32::new(erp.width, erp.height, 1);
    let mut is_wall = vec![false; erp.width * erp.height];
    let o = pose.translation;
    let hit = |d: DVec3| -> Option<(f64, [f32; 3], bool)> {
        let mut best: Option<(f64, [f32; 3], bool)> = None;
        if d.z < -1e-9 {
            let t = -o.z / d.z;
            best = Some((t, texture(o + d * t, 5), false));
        }
        if d.y.abs() > 1e-9 {
            let t = (8.0 * d.y.signum() - o.y) / d.y;
            let p = o + d * t;
            if t > 0.0 && p.z >= 0.0 && p.z <= 12.0 && best.is_none_or(|b| t < b.0) {
                let g = wall(p.x, p.z);
                best = Some((t, [g, 0.9 * g, 0.8 * g], d.y > 0.0));
            }
        }
        best
    };
    let ss = 3;
    for v in 0..erp.height {
        for u in 0..erp.width {
            let mut acc = [0.0f32; 3];
            for sy in 0..ss {
                for sx in 0..ss {
                    let x = u as f64 + (sx as f64 + 0.5) / ss as f64;
                    let y = v as f64 + (sy as f64 + 0.5) / ss as f64;
                    let d = pose.transform_vector(erp.dir_at(x, y));
                    let c = hit(d).map_or(sky(d), |h| h.1);
                    for k in 0..3 {
                        acc[k] += c[k] / (ss * ss) as f32;
                    }
                }
            }
            for (k, a) in acc.iter().enumerate() {
                rgb.set(u, v, k, *a);
            }
            let d = pose.transform_vector(erp.pixel_dir(u, v));
            let h = hit(d);
            range.set(u, v, 0, h.map_or(f32::INFINITY, |h| h.0 as f32));
            is_wall[v * erp.width + u] = h.is_some_and(|h| h.2);
        }
    }
    (rgb, range, is_wall)
}

/// Confident wall pixels of camera 0: (count, count with relative error > 25 %).
fn confident_wall_matches(wall: &dyn Fn(f64, f64) -> f32, peak_ratio: f32) -> (usize, usize) {
    let erp = Erp::new(256, 128);
    let poses = [
        Pose::look_along(DVec3::new(0.0, 0.0, 2.0), DVec3::X),
        Pose::look_along(DVec3::new(10.0, 0.0, 2.0), DVec3::X),
    ];
    let renders: Vec<_> = poses.iter().map(|p| render_walls(p, erp, wall)).collect();
    let inputs = DepthInputs {
        frame_index: None,
        cameras: poses
            .iter()
            .zip(&renders)
            .map(|(p, r)| DepthCamera {
                pose: *p,
                image: r.0.clone(),
                dynamic_mask: None,
                height_above_ground: Some(2.0),
            })
            .collect(),
        earlier: Vec::new(),
    };
    let st = SphericalSweepStereo::new(StereoParams {
        peak_ratio,
        ..Default::default()
    });
    let est = st.estimate_with_confidence(&inputs).unwrap();
    let (mut n, mut bad) = (0, 0);
    for i in 0..erp.width * erp.height {
        if renders[0].2[i] && est[0].confidence.data[i] >= st.params.confidence_threshold {
            let (p, g) = (est[0].range.data[i], renders[0].1.data[i]);
            n += 1;
            bad += usize::from((p - g).abs() / g > 0.25);
        }
    }
    (n, bad)
}

/// The failure of issue 11 item 1 in miniature, and why `peak_ratio` stays off: on a
/// window grid repeating along the baseline SGM settles whole façades on one wrong
/// period, so the aggregated cost shows no second minimum to test. Measured (256×128):
/// grid 1385 confident wall pixels, 1117 wrong (> 25 %), with peak_ratio 0.1 1349 /
/// 1102; value-noise wall 1524 / 32 → 1446 / 22.
#[test]
fn window_grid_fools_sgm_and_peak_ratio_keeps_unique_texture() {
    // Window grid: 2 m period along the street (the baseline), 3 m floors.
    let grid = |x: f64, z: f64| {
        let (fx, fz) = (x / 2.0 - (x / 2.0).floor(), z / 3.0 - (z / 3.0).floor());
        if (0.25..0.75).contains(&fx) && (0.3..0.8).contains(&fz) {
            0.15
        } else {
            0.7
        }
    };
    let noise = |x: f64, z: f64| crate::ingest::test_scene::texture(DVec3::new(x, 8.0, z), 11)[0];
    let ratio = 0.1;
    let (g_off, g_bad_off) = confident_wall_matches(&grid, 0.0);
    let (g_on, g_bad_on) = confident_wall_matches(&grid, ratio);
    let (u_off, u_bad_off) = confident_wall_matches(&noise, 0.0);
    let (u_on, u_bad_on) = confident_wall_matches(&noise, ratio);
    eprintln!(
        "grid: off {g_off} confident ({g_bad_off} wrong), on {g_on} ({g_bad_on}); \
         noise: off {u_off} ({u_bad_off}), on {u_on} ({u_bad_on})"
    );
    assert!(
        2 * g_bad_off > g_off,
        "the grid fools the matcher: {g_bad_off} of {g_off}"
    );
    assert!(
        10 * u_bad_off < u_off,
        "unique texture matches: {u_bad_off} of {u_off}"
    );
    assert!(
        g_bad_on <= g_bad_off && g_on <= g_off,
        "the test only removes matches"
    );
    assert!(
        10 * u_on > 8 * u_off,
        "unique texture kept: {u_on} of {u_off}"
    );
    assert!(u_bad_on <= u_bad_off);
}

/// Street with a moving car, two cameras, frames at `times` (first = current): inputs
/// with the earlier frames as history, and the current renders.
fn car_street_inputs(times: &[f64]) -> (DepthInputs, Vec<crate::ingest::test_scene::TestRender>) {
    let scene = TestScene::street(true);
    let erp = Erp::new(256, 128);
    let poses = [
        Pose::look_along(DVec3::new(0.0, 0.0, 2.0), DVec3::X),
        Pose::look_along(DVec3::new(10.0, 0.0, 2.0), DVec3::X),
    ];
    let frames: Vec<Vec<_>> = times
        .iter()
        .map(|&t| {
            poses
                .iter()
                .map(|p| scene.render_erp(p, t, erp, 2))
                .collect()
        })
        .collect();
    let mut it = frames.into_iter();
    let current = it.next().unwrap_or_default();
    let earlier = it
        .map(
            |f: Vec<crate::ingest::test_scene::TestRender>| EarlierFrame {
                images: f.iter().map(|r| r.rgb.clone()).collect(),
                dynamic_masks: f.iter().map(|r| Some(r.mask.clone())).collect(),
            },
        )
        .collect();
    let inputs = DepthInputs {
        frame_index: None,
        cameras: poses
            .iter()
            .zip(&current)
            .map(|(p, r)| DepthCamera {
                pose: *p,
                image: r.rgb.clone(),
                dynamic_mask: Some(r.mask.clone()),
                height_above_ground: Some(2.0),
            })
            .collect(),
        earlier,
    };
    (inputs, current)
}

#[test]
fn history_frames_aggregate_static_pixels_only() {
    let (inputs, renders) = car_street_inputs(&[0.3, 0.2, 0.1]);
    let plain = SphericalSweepStereo::default();
    let hist = SphericalSweepStereo::new(StereoParams {
        history_frames: 2,
        ..Default::default()
    });
    let e0 = plain.estimate_with_confidence(&inputs).unwrap();
    let e1 = hist.estimate_with_confidence(&inputs).unwrap();
    // An earlier frame that is all dynamic contributes nothing: bit-identical.
    let mut masked = inputs.clone();
    for e in &mut masked.earlier {
        for (img, m) in e.images.iter_mut().zip(&mut e.dynamic_masks) {
            img.data.iter_mut().for_each(|v| *v = 1.0 - *v);
            *m = Some(ImageF32 {
                width: img.width,
                height: img.height,
                channels: 1,
                data: vec![1.0; img.width * img.height],
            });
        }
    }
    let e2 = hist.estimate_with_confidence(&masked).unwrap();
    assert_eq!(e2[0].range.data, e0[0].range.data);
    // A static earlier frame whose image is wrong (inverted) does change the result:
    // its costs are used.
    let mut wrong = masked.clone();
    for e in &mut wrong.earlier {
        e.dynamic_masks.iter_mut().for_each(|m| *m = None);
    }
    let e3 = hist.estimate_with_confidence(&wrong).unwrap();
    assert_ne!(e3[0].range.data, e0[0].range.data);
    let thr = plain.params.confidence_threshold;
    let region = |f: &dyn Fn(usize) -> bool| ImageF32 {
        width: 256,
        height: 128,
        channels: 1,
        data: (0..256 * 128).map(|i| f32::from(u8::from(f(i)))).collect(),
    };
    let gt = &renders[0].range;
    let car_now = region(&|i| renders[0].mask.data[i] > 0.5);
    let static_confident =
        region(&|i| renders[0].mask.data[i] < 0.5 && e0[0].confidence.data[i] >= thr);
    let s0 = depth_errors(&e0[0].range, gt, Some(&static_confident), 150.0).unwrap();
    let s1 = depth_errors(&e1[0].range, gt, Some(&static_confident), 150.0).unwrap();
    let c0 = depth_errors(&e0[0].range, gt, Some(&car_now), 150.0).unwrap();
    let c1 = depth_errors(&e1[0].range, gt, Some(&car_now), 150.0).unwrap();
    // Background revealed since the earlier frames: their car must not leak in.
    let was_car = region(&|i| {
        renders[0].mask.data[i] < 0.5
            && inputs
                .earlier
                .iter()
                .any(|e| e.dynamic_masks[0].as_ref().is_some_and(|m| m.data[i] > 0.5))
    });
    let r0 = depth_errors(&e0[0].range, gt, Some(&was_car), 150.0).unwrap();
    let r1 = depth_errors(&e1[0].range, gt, Some(&was_car), 150.0).unwrap();
    assert!(
        r1.abs_rel <= r0.abs_rel + 0.02,
        "revealed background: {r0:?} → {r1:?}"
    );
    let n = |e: &[DepthMap]| e[0].confidence.data.iter().filter(|c| **c >= thr).count();
    eprintln!(
        "static confident AbsRel {:.4} → {:.4}; car AbsRel {:.4} → {:.4}; \
         confident {} → {}",
        s0.abs_rel,
        s1.abs_rel,
        c0.abs_rel,
        c1.abs_rel,
        n(&e0),
        n(&e1)
    );
    assert!(s1.abs_rel <= s0.abs_rel + 0.005, "static depth kept");
    assert!(c1.abs_rel <= c0.abs_rel + 0.02, "the car is not smeared");
}

/// The column propagation raises a façade only from a matched non-ground pixel: with only
/// a road pixel matched in a column, an unmatched textured pixel above the horizon gets
/// the far range (it used to get a "wall" at the road pixel's horizontal distance, in
/// mid-air over the street); with a matched façade pixel above, that façade's distance.
#[test]
fn the_column_fill_raises_no_facade_from_the_road() {
    let (w, h, hg) = (16usize, 8usize, 2.5f64);
    let erp = Erp::new(w, h);
    let dirs: Vec<DVec3> = (0..h)
        .flat_map(|v| (0..w).map(move |u| (u, v)))
        .map(|(u, v)| erp.pixel_dir(u, v))
        .collect();
    let cam = WorkCam {
        centre: DVec3::new(0.0, 0.0, hg),
        rot: glam::DQuat::IDENTITY,
        gray: vec![0.5; w * h],
        dynamic: vec![false; w * h],
        earlier: Vec::new(),
        dirs: dirs.clone(),
        height: Some(hg),
    };
    let (u, road, above, facade) = (5usize, 6usize, 3usize, 1usize);
    let at = |v: usize| v * w + u;
    let g = super::super::ground_range(hg, 0.0, dirs[at(road)].z, 1e-3).unwrap();
    let mut range = vec![1.0f32; w * h];
    let mut conf = vec![0.0f32; w * h];
    range[at(road)] = g as f32;
    conf[at(road)] = 1.0;
    let raw = |range: &[f32], conf: &[f32]| Raw {
        range: range.to_vec(),
        conf: conf.to_vec(),
        window_std: vec![1.0; w * h],
    };
    let stereo = SphericalSweepStereo::default();
    let (r, c) = stereo.fill(&cam, &raw(&range, &conf), conf.clone(), erp);
    assert_eq!(c[at(above)], FILL_CONFIDENCE_FAR, "no façade to propagate");
    assert_eq!(r[at(above)], stereo.params.far_range);
    assert_eq!(r[at(road)], g as f32, "the match itself stays");
    // a matched façade pixel above the horizon, 8 m away: the fill takes its distance
    range[at(facade)] = 8.0;
    conf[at(facade)] = 1.0;
    let (r, c) = stereo.fill(&cam, &raw(&range, &conf), conf.clone(), erp);
    assert_eq!(c[at(above)], FILL_CONFIDENCE_PROPAGATED);
    let horiz = |v: usize| (1.0 - dirs[at(v)].z.powi(2)).sqrt();
    let want = 8.0 * horiz(facade) / horiz(above);
    assert!(
        (r[at(above)] as f64 - want).abs() < 1e-4,
        "{} vs {want}",
        r[at(above)]
    );
}
