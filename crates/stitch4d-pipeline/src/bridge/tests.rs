#![allow(clippy::needless_range_loop)] // pixel-index loops over parallel buffers

use super::*;
use crate::depth::{DepthCamera, DepthInputs, DepthProvider, SphericalSweepStereo};
use crate::ingest::test_scene::TestScene;

fn psnr(a: &ImageF32, b: &ImageF32) -> f64 {
    let mse: f64 = a
        .data
        .iter()
        .zip(&b.data)
        .map(|(x, y)| ((x - y) as f64).powi(2))
        .sum::<f64>()
        / a.data.len() as f64;
    -10.0 * mse.max(1e-12).log10()
}

fn street_cameras() -> [Pose; 2] {
    [
        Pose::look_along(DVec3::new(0.0, 0.0, 2.0), DVec3::X),
        Pose::look_along(DVec3::new(10.0, 0.0, 2.0), DVec3::X),
    ]
}

#[test]
fn default_plan_is_disjoint_from_a_1m_eval_grid() {
    let cams = street_cameras();
    let plan = plan_bridges(&cams, &BridgePlanParams::default()).unwrap();
    let xs: Vec<f64> = plan.iter().map(|b| b.pose.translation.x).collect();
    for (x, want) in xs.iter().zip([2.5, 4.5, 6.5, 8.5]) {
        assert!((x - want).abs() < 1e-9, "{xs:?}");
    }
    assert!(plan
        .iter()
        .all(|b| b.endpoints == [0, 1] && (b.pose.translation.z - 2.0).abs() < 1e-12));
    let eval: Vec<DVec3> = (0..=10).map(|i| DVec3::new(i as f64, 0.0, 2.0)).collect();
    check_disjoint(&plan, &eval, DEFAULT_EVAL_EPS).unwrap();
    // Without the offset, K = 3 puts a bridge exactly on the 5 m viewpoint.
    let bad = plan_bridges(
        &cams,
        &BridgePlanParams {
            per_segment: 3,
            offset_m: 0.0,
        },
    )
    .unwrap();
    let e = check_disjoint(&bad, &eval, DEFAULT_EVAL_EPS).unwrap_err();
    assert!(
        matches!(e, BridgeError::TooCloseToEval { eval: 5, .. }),
        "{e}"
    );
    assert!(plan_bridges(&cams[..1], &BridgePlanParams::default()).is_err());
    let off = BridgePlanParams {
        per_segment: 4,
        offset_m: 3.0,
    };
    assert!(
        plan_bridges(&cams, &off).is_err(),
        "a bridge past the segment end"
    );
}

#[test]
fn push_pull_fills_holes_smoothly_and_keeps_known_pixels() {
    let (w, h) = (32, 16);
    let mut img = ImageF32::new(w, h, 1);
    let mut wt = vec![1.0f32; w * h];
    for y in 0..h {
        for x in 0..w {
            img.set(
                x,
                y,
                0,
                0.5 + 0.3 * ((x as f32) * std::f32::consts::TAU / w as f32).cos(),
            );
        }
    }
    let truth = img.clone();
    // A hole that crosses the seam, and a big block.
    for y in 5..9 {
        for x in [30, 31, 0, 1, 2] {
            wt[y * w + x] = 0.0;
            img.set(x, y, 0, 0.0);
        }
        for x in 10..16 {
            wt[y * w + x] = 0.0;
            img.set(x, y, 0, 0.0);
        }
    }
    let out = push_pull(&img, &wt);
    let mut max_err: f32 = 0.0;
    for i in 0..w * h {
        if wt[i] >= 1.0 {
            assert_eq!(out.data[i], truth.data[i]);
        } else {
            max_err = max_err.max((out.data[i] - truth.data[i]).abs());
        }
    }
    assert!(max_err < 0.12, "hole error {max_err}");
}

struct Setup {
    scene: TestScene,
    cams: [Pose; 2],
    erp: Erp,
}

impl Setup {
    fn sources(&self, t: f64, ranges: Option<&[ImageF32]>) -> Vec<BridgeSource> {
        self.cams
            .iter()
            .enumerate()
            .map(|(i, p)| {
                let r = self.scene.render_erp(p, t, self.erp, 2);
                BridgeSource {
                    pose: *p,
                    image: r.rgb,
                    range: ranges.map_or(r.range, |rs| rs[i].clone()),
                    dynamic_mask: Some(r.mask),
                    depth_confidence: None,
                }
            })
            .collect()
    }
}

#[test]
fn gt_depth_bridges_beat_the_nearest_endpoint() {
    let s = Setup {
        scene: TestScene::street(false),
        cams: street_cameras(),
        erp: Erp::new(256, 128),
    };
    let sources = s.sources(0.0, None);
    let plan = plan_bridges(&s.cams, &BridgePlanParams::default()).unwrap();
    let synth = DepthWarpSynthesizer::default();
    let mut rows = Vec::new();
    let (mut sum_w, mut sum_n) = (0.0, 0.0);
    let mut sheet_imgs = Vec::new();
    for b in &plan {
        let req = BridgeRequest {
            target: b.pose,
            time: 0.0,
            erp: s.erp,
            sources: sources.clone(),
        };
        let view = synth.synthesize(&req).unwrap();
        let truth = s.scene.render_erp(&b.pose, 0.0, s.erp, 2).rgb;
        let near = if b.fraction < 0.5 {
            &sources[0].image
        } else {
            &sources[1].image
        };
        let (pw, pn) = (psnr(&view.image, &truth), psnr(near, &truth));
        rows.push(format!(
            "x={:.1}: warp {pw:.2} dB, nearest {pn:.2} dB",
            b.pose.translation.x
        ));
        sum_w += pw;
        sum_n += pn;
        // Confidence is informative: higher where the synthesis is right.
        let (mut e_hi, mut n_hi, mut e_lo, mut n_lo) = (0.0, 0, 0.0, 0);
        for i in 0..256 * 128 {
            let e: f32 = (0..3)
                .map(|k| (view.image.data[3 * i + k] - truth.data[3 * i + k]).abs())
                .sum();
            if view.confidence.data[i] > 0.5 {
                e_hi += e;
                n_hi += 1;
            } else {
                e_lo += e;
                n_lo += 1;
            }
        }
        assert!(n_hi > 0 && n_lo > 0);
        assert!(
            e_hi / n_hi as f32 <= e_lo / n_lo as f32,
            "confident pixels are not better"
        );
        sheet_imgs.push((view, truth));
    }
    let (mw, mn) = (sum_w / plan.len() as f64, sum_n / plan.len() as f64);
    eprintln!("GT-depth bridges (analytic street 256x128): {rows:?}; mean warp {mw:.2} dB vs nearest {mn:.2} dB");
    if std::env::var_os("STITCH4D_DUMP").is_some() {
        let (v, t) = &sheet_imgs[1];
        let conf3 = {
            let mut c = ImageF32::new(256, 128, 3);
            for i in 0..256 * 128 {
                for k in 0..3 {
                    c.data[3 * i + k] = v.confidence.data[i];
                }
            }
            c
        };
        crate::img::contact_sheet(&[vec![&v.image, t], vec![&conf3, &sources[0].image]], 2)
            .save_png(std::path::Path::new("/tmp/bridge_gt.png"))
            .unwrap();
    }
    // Measured 30.36 dB vs 19.98 dB.
    assert!(mw > mn + 8.0, "warp {mw} vs nearest {mn}");
    assert!(mw > 29.0, "{mw}");
}

#[test]
fn estimated_depth_bridges_and_dynamic_objects() {
    let s = Setup {
        scene: TestScene::street(true),
        cams: street_cameras(),
        erp: Erp::new(256, 128),
    };
    let t = 0.5; // the car is at x ≈ −4..0 + 6 = 2 m, between the cameras
    let raw = s.sources(t, None);
    // Stereo depth from the images (with the true masks standing in for estimated ones).
    let inputs = DepthInputs {
        frame_index: None,
        earlier: Vec::new(),
        cameras: raw
            .iter()
            .map(|r| DepthCamera {
                pose: r.pose,
                image: r.image.clone(),
                dynamic_mask: r.dynamic_mask.clone(),
                height_above_ground: Some(2.0),
            })
            .collect(),
    };
    let est = SphericalSweepStereo::default()
        .estimate_with_confidence(&inputs)
        .unwrap();
    let ranges: Vec<ImageF32> = est.iter().map(|d| d.range.clone()).collect();
    for (i, r) in raw.iter().enumerate() {
        let m = r.dynamic_mask.as_ref().unwrap();
        let e = crate::depth::depth_errors(&ranges[i], &r.range, Some(m), 150.0).unwrap();
        eprintln!(
            "camera {i}: stereo+contact-prior depth on car pixels AbsRel {:.3} ({} px)",
            e.abs_rel, e.count
        );
        // Measured 0.058 (940 px) for camera 0; 1.22 without the ground-contact prior.
        if e.count > 500 {
            assert!(e.abs_rel < 0.15, "car depth {e:?}");
        }
    }
    let mut est_sources = s.sources(t, Some(&ranges));
    for (src, d) in est_sources.iter_mut().zip(&est) {
        src.depth_confidence = Some(d.confidence.clone());
    }
    let plan = plan_bridges(&s.cams, &BridgePlanParams::default()).unwrap();
    let mut report = Vec::new();
    let (mut gt_sum, mut est_sum, mut near_sum, mut both_sum, mut static_sum) =
        (0.0, 0.0, 0.0, 0.0, 0.0);
    for b in &plan {
        let truth = s.scene.render_erp(&b.pose, t, s.erp, 2);
        let mk = |srcs: &Vec<BridgeSource>, policy| {
            DepthWarpSynthesizer::new(WarpParams {
                dynamic_policy: policy,
                ..Default::default()
            })
            .synthesize(&BridgeRequest {
                target: b.pose,
                time: t,
                erp: s.erp,
                sources: srcs.clone(),
            })
            .unwrap()
        };
        let gt_view = mk(&raw, DynamicPolicy::NearestSourceOnly);
        let est_view = mk(&est_sources, DynamicPolicy::NearestSourceOnly);
        let both_view = mk(&est_sources, DynamicPolicy::Both);
        let near = if b.fraction < 0.5 {
            &raw[0].image
        } else {
            &raw[1].image
        };
        // PSNR outside the car (its true bridge mask dilated by 3 px) must not suffer from
        // smeared car pixels: compare against the same synthesis with the car removed.
        let static_scene = TestScene::street(false);
        let static_srcs: Vec<BridgeSource> = s
            .cams
            .iter()
            .map(|p| {
                let r = static_scene.render_erp(p, t, s.erp, 2);
                BridgeSource {
                    pose: *p,
                    image: r.rgb,
                    range: r.range,
                    dynamic_mask: None,
                    depth_confidence: None,
                }
            })
            .collect();
        let static_view = mk(&static_srcs, DynamicPolicy::NearestSourceOnly);
        let static_truth = static_scene.render_erp(&b.pose, t, s.erp, 2).rgb;
        let mut outside = vec![true; 256 * 128];
        for y in 0..128usize {
            for x in 0..256usize {
                if truth.mask.get(x, y, 0) > 0.5 {
                    for dy in -3i64..=3 {
                        for dx in -3i64..=3 {
                            let yy = (y as i64 + dy).clamp(0, 127) as usize;
                            let xx = (x as i64 + dx).rem_euclid(256) as usize;
                            outside[yy * 256 + xx] = false;
                        }
                    }
                }
            }
        }
        let masked_psnr = |a: &ImageF32, b: &ImageF32| {
            let (mut se, mut n) = (0.0f64, 0usize);
            for i in 0..256 * 128 {
                if outside[i] {
                    for k in 0..3 {
                        se += ((a.data[3 * i + k] - b.data[3 * i + k]) as f64).powi(2);
                    }
                    n += 3;
                }
            }
            -10.0 * (se / n as f64).max(1e-12).log10()
        };
        let with_car = masked_psnr(&gt_view.image, &truth.rgb);
        let without_car = masked_psnr(&static_view.image, &static_truth);
        assert!(
            with_car > without_car - 1.0,
            "car smears into the static scene at x={}: {with_car:.2} vs {without_car:.2} dB",
            b.pose.translation.x
        );
        let (pg, pe, pn, pb) = (
            psnr(&gt_view.image, &truth.rgb),
            psnr(&est_view.image, &truth.rgb),
            psnr(near, &truth.rgb),
            psnr(&both_view.image, &truth.rgb),
        );
        gt_sum += pg;
        est_sum += pe;
        near_sum += pn;
        both_sum += pb;
        static_sum += with_car - without_car;
        report.push(format!(
            "x={:.1}: GT {pg:.2} est {pe:.2} est+both-dyn {pb:.2} nearest {pn:.2}; outside-car {with_car:.2} vs car-free {without_car:.2}",
            b.pose.translation.x
        ));
        if std::env::var_os("STITCH4D_DUMP").is_some() && b.index == 0 {
            crate::img::contact_sheet(
                &[
                    vec![&est_view.image, &truth.rgb],
                    vec![&gt_view.image, &both_view.image],
                ],
                2,
            )
            .save_png(std::path::Path::new("/tmp/bridge_est.png"))
            .unwrap();
        }
    }
    let k = plan.len() as f64;
    eprintln!(
        "bridges with a car at t={t}: {report:#?}\nmean PSNR GT-depth {:.2}, stereo-depth {:.2}, stereo both-dynamic {:.2}, nearest endpoint {:.2}; mean outside-car delta {:.2} dB",
        gt_sum / k, est_sum / k, both_sum / k, near_sum / k, static_sum / k
    );
    // Measured: GT depth 29.72, stereo 25.64, nearest endpoint 19.47 dB.
    assert!(gt_sum / k > 28.5, "GT-depth bridges {}", gt_sum / k);
    assert!(
        est_sum / k > near_sum / k + 5.0,
        "stereo-depth bridges must beat the nearest endpoint"
    );
}

#[test]
fn bridge_views_become_synthetic_observations() {
    let s = Setup {
        scene: TestScene::street(false),
        cams: street_cameras(),
        erp: Erp::new(64, 32),
    };
    let plan = plan_bridges(
        &s.cams,
        &BridgePlanParams {
            per_segment: 1,
            offset_m: 0.5,
        },
    )
    .unwrap();
    let times = [0.0, 0.1];
    let synth = DepthWarpSynthesizer::default();
    let src = |cam: usize, f: usize| -> Result<BridgeSource, BridgeError> {
        Ok(s.sources(times[f], None).swap_remove(cam))
    };
    let obs = synthesize_bridges(&synth, &plan, &times, s.erp, 2, &src).unwrap();
    assert_eq!(obs.len(), 2);
    assert!(obs
        .iter()
        .all(|o| o.synthetic && o.location == 2 && o.confidence.is_some()));
    assert_eq!((obs[1].frame, obs[1].time), (1, 0.1));
    let views = bridge_perspective_views(
        &obs[0],
        &ViewSetParams {
            size: 8,
            ..Default::default()
        },
    )
    .unwrap();
    assert_eq!(views.len(), 120);
    assert!(views
        .iter()
        .all(|v| v.synthetic && v.confidence.as_ref().is_some_and(|c| c.width == 8)));
    let mut real = obs[0].clone();
    real.synthetic = false;
    assert!(bridge_perspective_views(&real, &ViewSetParams::default()).is_err());
    // Bad requests are errors, not panics.
    let mut bad = s.sources(0.0, None);
    bad[0].range = ImageF32::new(3, 3, 1);
    let e = synth
        .synthesize(&BridgeRequest {
            target: plan[0].pose,
            time: 0.0,
            erp: s.erp,
            sources: bad,
        })
        .unwrap_err();
    assert!(matches!(e, BridgeError::BadRequest(_)));
    let ok = s.sources(0.0, None);
    let bad_params = DepthWarpSynthesizer::new(WarpParams {
        max_footprint: 0.1,
        ..Default::default()
    });
    let req = BridgeRequest {
        target: plan[0].pose,
        time: 0.0,
        erp: s.erp,
        sources: ok,
    };
    assert!(matches!(
        bad_params.synthesize(&req),
        Err(BridgeError::BadRequest(_))
    ));
    let mut nan = req.clone();
    nan.target.translation.x = f64::NAN;
    assert!(synth.synthesize(&nan).is_err());
}

#[test]
fn identity_warp_reproduces_the_source_across_the_seam() {
    let scene = TestScene::street(false);
    let erp = Erp::new(64, 32);
    let pose = Pose::look_along(DVec3::new(1.0, 0.5, 2.0), DVec3::new(1.0, 1.0, 0.0));
    let r = scene.render_erp(&pose, 0.0, erp, 1);
    let src = BridgeSource {
        pose,
        image: r.rgb.clone(),
        range: r.range,
        dynamic_mask: None,
        depth_confidence: None,
    };
    let view = DepthWarpSynthesizer::default()
        .synthesize(&BridgeRequest {
            target: pose,
            time: 0.0,
            erp,
            sources: vec![src],
        })
        .unwrap();
    let max_err = view
        .image
        .data
        .iter()
        .zip(&r.rgb.data)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0f32, f32::max);
    assert!(max_err < 1e-4, "identity warp error {max_err}");
    // A single source gives at most ½ confidence (no second opinion).
    assert!(view.confidence.data.iter().all(|c| *c <= 0.5 + 1e-6));
    // Rotating the target by exactly one pixel of longitude shifts the panorama by one
    // column, including across the seam.
    let turned = Pose::new(
        pose.rotation * glam::DQuat::from_rotation_z(-std::f64::consts::TAU / 64.0),
        pose.translation,
    );
    let src2 = BridgeSource {
        pose,
        image: r.rgb.clone(),
        range: scene.render_erp(&pose, 0.0, erp, 1).range,
        dynamic_mask: None,
        depth_confidence: None,
    };
    let v2 = DepthWarpSynthesizer::default()
        .synthesize(&BridgeRequest {
            target: turned,
            time: 0.0,
            erp,
            sources: vec![src2],
        })
        .unwrap();
    let mut max_err: f32 = 0.0;
    for y in 0..32 {
        for x in 0..64 {
            for k in 0..3 {
                let want = r.rgb.get((x + 1) % 64, y, k);
                max_err = max_err.max((v2.image.get(x, y, k) - want).abs());
            }
        }
    }
    assert!(max_err < 1e-3, "one-column rotation error {max_err}");
}

/// `min_parallax_deg` only scales the confidence, by min(1, θ / θ₀): the ground ahead of
/// the bridge (seen from the nearer camera ~21° apart) keeps it, the street ahead along the
/// camera baseline (θ ≈ 0) loses it; the image is unchanged.
#[test]
fn low_parallax_pixels_lose_confidence() {
    let s = Setup {
        scene: TestScene::street(false),
        cams: street_cameras(),
        erp: Erp::new(128, 64),
    };
    let sources = s.sources(0.0, None);
    let plan = plan_bridges(&s.cams, &BridgePlanParams::default()).unwrap();
    let req = BridgeRequest {
        target: plan[0].pose,
        time: 0.0,
        erp: s.erp,
        sources,
    };
    let plain = DepthWarpSynthesizer::default().synthesize(&req).unwrap();
    let mut synth = DepthWarpSynthesizer::default();
    synth.params.min_parallax_deg = 5.0;
    let low = synth.synthesize(&req).unwrap();
    assert_eq!(low.image.data, plain.image.data);
    let ratio = |u: usize, v: usize| {
        let (a, b) = (low.confidence.get(u, v, 0), plain.confidence.get(u, v, 0));
        assert!(b > 0.05, "pixel ({u}, {v}) has confidence {b}");
        a / b
    };
    for (a, b) in low.confidence.data.iter().zip(&plain.confidence.data) {
        assert!(a <= b, "{a} > {b}");
    }
    // 45° down ahead: the ground 2 m ahead of a bridge 2.5 m from camera 0, which sees it
    // at atan(2 / 4.5) ≈ 24° below the horizon → θ ≈ 21°
    assert!((ratio(64, 48) - 1.0).abs() < 1e-6, "{}", ratio(64, 48));
    // straight ahead on the horizon, along the baseline: θ ≈ 0
    assert!(ratio(64, 31) < 0.2, "{}", ratio(64, 31));
    synth.params.min_parallax_deg = f32::NAN;
    assert!(synth.synthesize(&req).is_err());
}

/// The static scene's path (`nodes::static_scene`): the warp of the car-free background,
/// with the frame's car composited over it (`overlay_dynamic`), against the full warp of
/// the frame, both from ground-truth ranges and the true car mask.
#[test]
fn a_static_bridge_with_its_moving_car_overlaid_matches_the_full_warp() {
    let s = Setup {
        scene: TestScene::street(true),
        cams: street_cameras(),
        erp: Erp::new(256, 128),
    };
    let t = 0.5; // the car stands between the cameras
    let frame = s.sources(t, None);
    let background = Setup {
        scene: TestScene::street(false),
        cams: street_cameras(),
        erp: Erp::new(256, 128),
    }
    .sources(t, None)
    .into_iter()
    .map(|mut b| {
        b.dynamic_mask = None;
        b
    })
    .collect::<Vec<_>>();
    let plan = plan_bridges(&s.cams, &BridgePlanParams::default()).unwrap();
    let synth = DepthWarpSynthesizer::default();
    let (mut full_sum, mut over_sum, mut bg_sum) = (0.0, 0.0, 0.0);
    for b in &plan {
        let req = |sources: &Vec<BridgeSource>| BridgeRequest {
            target: b.pose,
            time: t,
            erp: s.erp,
            sources: sources.clone(),
        };
        let truth = s.scene.render_erp(&b.pose, t, s.erp, 2);
        let full = synth.synthesize(&req(&frame)).unwrap();
        let base = synth.warp(&req(&background)).unwrap();
        let over = synth.overlay_dynamic(&base, &req(&frame)).unwrap();
        // where the car is in the bridge, the overlay shows it; the background alone not
        let car: Vec<usize> = (0..256 * 128)
            .filter(|&i| truth.mask.data[i] > 0.5)
            .collect();
        assert!(car.len() > 50, "the car is in view of bridge {}", b.index);
        let car_err = |img: &ImageF32| {
            car.iter()
                .map(|&i| {
                    (0..3)
                        .map(|k| (img.data[3 * i + k] - truth.rgb.data[3 * i + k]).abs())
                        .sum::<f32>()
                })
                .sum::<f32>()
                / car.len() as f32
        };
        assert!(
            car_err(&over.image) < 0.6 * car_err(&base.view.image),
            "bridge {}: car error {} (overlay) vs {} (background)",
            b.index,
            car_err(&over.image),
            car_err(&base.view.image)
        );
        full_sum += psnr(&full.image, &truth.rgb);
        over_sum += psnr(&over.image, &truth.rgb);
        bg_sum += psnr(&base.view.image, &truth.rgb);
        assert!(over.confidence.data.iter().all(|c| (0.0..=1.0).contains(c)));
    }
    let k = plan.len() as f64;
    eprintln!(
        "bridges with a car, mean PSNR: full warp {:.2}, static + overlay {:.2}, static alone {:.2} dB",
        full_sum / k,
        over_sum / k,
        bg_sum / k
    );
    assert!(
        over_sum / k > full_sum / k - 1.0,
        "{over_sum} vs {full_sum}"
    );
    assert!(over_sum > bg_sum, "the overlay adds the car");
    // no dynamic pixel: the static bridge unchanged, bit for bit
    let b = &plan[0];
    let r = BridgeRequest {
        target: b.pose,
        time: t,
        erp: s.erp,
        sources: background.clone(),
    };
    let base = synth.warp(&r).unwrap();
    let same = synth.overlay_dynamic(&base, &r).unwrap();
    assert_eq!(same.image.data, base.view.image.data);
    assert_eq!(same.confidence.data, base.view.confidence.data);
    // a static bridge of another size is refused
    let small = BridgeRequest {
        erp: Erp::new(64, 32),
        ..r.clone()
    };
    assert!(synth.overlay_dynamic(&base, &small).is_err());
}
