//! Engine tests: it learns a toy scene (Lite and Full), resumes bit-identically between
//! densification rounds, applies the L_inter term on schedule, rejects bad frames without
//! changing anything, takes frames while running, keeps memory bounded on a stream 12×
//! its window, and publishes only consistent snapshots.

use super::*;
use crate::geometry::Pinhole;
use crate::img::ImageF32;
use crate::recon::{DrawnViews, LocatedPoints, LossTerm, RecentSampling};
use crate::splat::{CpuBackend, Gaussian};
use crate::train::densify::DensifyConfig;
use crate::train::init::{unproject, InitConfig, InitFrame};
use glam::DVec3;

/// Ground truth: five coloured Gaussians around the origin; six 40×40 cameras on a circle
/// of radius 4 looking at the origin.
fn toy_scene() -> (Gaussians, Vec<PinholeCamera>) {
    let mut gt = Gaussians::new(Appearance::Lite, false);
    let blobs = [
        ([0.0, 0.0, 0.0], [0.9, 0.2, 0.2]),
        ([0.6, 0.3, 0.2], [0.2, 0.9, 0.2]),
        ([-0.5, 0.4, -0.3], [0.2, 0.3, 0.9]),
        ([0.2, -0.6, 0.4], [0.9, 0.9, 0.2]),
        ([-0.3, -0.3, 0.5], [0.8, 0.4, 0.9]),
    ];
    for (p, c) in blobs {
        gt.push(&Gaussian::isotropic(p, 0.35, 3.0, &c));
    }
    let cams = (0..6)
        .map(|k| {
            let a = k as f64 * std::f64::consts::TAU / 6.0;
            let pos = DVec3::new(4.0 * a.cos(), 4.0 * a.sin(), 0.8);
            PinholeCamera {
                intrinsics: Pinhole::from_fov(40, 40, 50.0),
                pose: Pose::look_along(pos, -pos),
            }
        })
        .collect();
    (gt, cams)
}

/// The toy scene's frame at time `t` (views of all six cameras, points from three of
/// them, depth = the ground truth's expected depth where opaque) and an engine config.
fn toy_frame(id: u64, t: f32, appearance: Appearance) -> FrameInput {
    let (gt, cams) = toy_scene();
    let mut backend = CpuBackend::<f32>::new();
    // Full decodes empty pixels to sigmoid(MLP(ray)) ≈ 0.5, so its targets get a grey
    // background (a black one would dominate the first hundreds of steps).
    let bg = match appearance {
        Appearance::Lite => 0.0,
        Appearance::Full => 0.5,
    };
    let opts = RenderOptions {
        background: vec![bg; 3],
        ..Default::default()
    };
    let mut observations = Vec::new();
    let mut points = Vec::new();
    for (k, cam) in cams.iter().enumerate() {
        let out = backend.forward(&gt, cam, 0.5, &opts).unwrap();
        let d: Vec<f32> = out
            .depth
            .iter()
            .zip(&out.alpha)
            .map(|(z, a)| if *a > 0.5 { z / a } else { f32::NAN })
            .collect();
        let depth = ImageF32::from_vec(40, 40, 1, d).unwrap();
        let image = out.color_image();
        if k % 2 == 0 {
            let init = InitConfig {
                pixel_stride: 3,
                ..Default::default()
            };
            let f = InitFrame {
                camera: cam,
                time: t,
                image: &image,
                depth: &depth,
                mask: None,
            };
            points.extend(unproject(std::slice::from_ref(&f), &init).unwrap());
        }
        observations.push(Observation {
            camera: *cam,
            image: Arc::new(image),
            confidence: None,
            beta: 1.0,
            location: 0,
            synthetic: false,
        });
    }
    FrameInput {
        id,
        time: t,
        observations,
        points: vec![LocatedPoints {
            location: 0,
            points,
        }],
    }
}

fn toy_config(appearance: Appearance) -> EngineConfig {
    EngineConfig {
        appearance,
        batch_size: 2,
        densify: DensifyConfig {
            start_iter: 40,
            stop_iter: 120,
            every: 40,
            opacity_reset_every: 0,
            ..Default::default()
        },
        stats_window: 10,
        ..Default::default()
    }
}

fn toy_engine(appearance: Appearance) -> (Engine<CpuBackend<f32>>, FrameInput) {
    let frame = toy_frame(0, 0.5, appearance);
    let mut e = Engine::new(toy_config(appearance), CpuBackend::new()).unwrap();
    e.add_frame(frame.clone()).unwrap();
    e.initialise().unwrap();
    (e, frame)
}

/// Mean PSNR of the engine's current model over the frame's views.
fn psnr(e: &mut Engine<CpuBackend<f32>>, f: &FrameInput) -> f64 {
    let model = e.model().unwrap().expect("initialised");
    let sum: f64 = f
        .observations
        .iter()
        .map(|o| {
            let r = model.render(&mut e.backend, &o.camera, f.time).unwrap();
            crate::metrics::psnr(&r, &o.image).unwrap()
        })
        .sum();
    sum / f.observations.len() as f64
}

fn joint<B: Backend<f32> + crate::train::resident::ResidentStep>(e: &mut Engine<B>) -> Gaussians {
    match e.model().unwrap() {
        Some(TrainedModel::Joint(g)) => g,
        other => panic!("expected a joint model, got {other:?}"),
    }
}

#[test]
fn fits_a_toy_scene() {
    let (mut e, f) = toy_engine(Appearance::Lite);
    let before = psnr(&mut e, &f);
    let n0 = e.num_gaussians();
    for _ in 0..150 {
        e.step().unwrap();
    }
    let after = psnr(&mut e, &f);
    eprintln!(
        "toy fit: PSNR {before:.2} → {after:.2} dB, {n0} → {} Gaussians",
        e.num_gaussians()
    );
    assert!(after > before + 3.0, "{before} → {after}");
    assert!(after > 32.0 && after < 60.0, "PSNR {after}");
    let opt = e.sets[0].opt.as_ref().unwrap();
    opt.adam.check(&opt.model).unwrap();
    let st = e.stats();
    assert_eq!(st.iterations, 150);
    assert!(st.sets[0].loss_end < 0.5 * st.sets[0].loss_start, "{st:?}");
    assert_eq!(st.real_views, 6);
}

/// `memory_bytes` counts parameters, two Adam moments and the gradient buffer (4 × the
/// parameters) plus the pool's images, in f32 bytes.
#[test]
fn memory_bytes_counts_parameters_and_images() {
    let (mut e, _) = toy_engine(Appearance::Lite);
    e.step().unwrap();
    let g = joint(&mut e);
    // Lite: means 3, motion 9, rotation 4, omega 4, log_scale 3, opacity 1, t_center 1,
    // t_scale 1, RGB 3 floats per Gaussian, no MLP
    let params = g.len() * (3 + 9 + 4 + 4 + 3 + 1 + 1 + 1 + 3);
    let images = 6 * 40 * 40 * 3;
    assert_eq!(e.memory_bytes(), 4 * (4 * params + images));
    // a confidence map counts too
    let mut f = toy_frame(1, 0.7, Appearance::Lite);
    f.points.clear();
    f.observations.truncate(1);
    f.observations[0].confidence = Some(Arc::new(ImageF32::new(40, 40, 1)));
    e.add_frame(f).unwrap();
    assert_eq!(
        e.memory_bytes(),
        4 * (4 * params + images + 40 * 40 * 3 + 40 * 40)
    );
}

/// The Full appearance (9 features + MLP decoder) trains through the same engine.
#[test]
fn full_appearance_improves() {
    let (mut e, f) = toy_engine(Appearance::Full);
    let before = psnr(&mut e, &f);
    let mlp0 = joint(&mut e).mlp;
    for _ in 0..60 {
        e.step().unwrap();
    }
    let after = psnr(&mut e, &f);
    eprintln!("toy fit (Full): PSNR {before:.2} → {after:.2} dB");
    assert!(after > before + 2.0 && after > 28.0, "{before} → {after}");
    assert_ne!(joint(&mut e).mlp, mlp0);
}

/// Between densification rounds a resumed run is bit-identical to an uninterrupted one
/// (model, Adam state, random stream and step count are in the checkpoint).
#[test]
fn resume_continues_the_run_bit_identically() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("ck.safetensors");
    let (mut a, frame) = toy_engine(Appearance::Lite);
    for _ in 0..6 {
        a.step().unwrap();
    }
    a.save(&path).unwrap();
    let mut b = Engine::resume(&path, CpuBackend::new()).unwrap();
    assert_eq!(b.steps(), 6);
    assert_eq!(
        b.model().unwrap().map(|m| m.num_gaussians()),
        Some(a.num_gaussians())
    );
    // the feeder re-adds the frame: its points are not used again
    let added = b.add_frame(frame).unwrap();
    assert_eq!(added.gaussians_added, 0);
    for _ in 0..4 {
        a.step().unwrap();
        b.step().unwrap();
    }
    assert_eq!(joint(&mut a), joint(&mut b));
    let (oa, ob) = (
        a.sets[0].opt.as_ref().unwrap(),
        b.sets[0].opt.as_ref().unwrap(),
    );
    assert_eq!(oa.adam, ob.adam);
    assert_eq!(b.steps(), 10);
    assert_eq!(ob.adam.state(crate::splat::ParamGroup::Means).step, 10);
    // a truncated checkpoint is an error naming the file, not a panic
    let bytes = std::fs::read(&path).unwrap();
    std::fs::write(&path, &bytes[..bytes.len() / 2]).unwrap();
    assert!(matches!(
        Engine::<CpuBackend<f32>>::resume(&path, CpuBackend::new()),
        Err(ReconError::CheckpointFile(_))
    ));
}

/// Two cameras 4 m apart on the x axis, the boundary at x = 0.
/// The L_inter term of the toy tests: unit weight, τ 2 m, pairs up to 1 m from the
/// boundary every step, 16 px 90° renders.
fn toy_inter_term() -> InterTerm {
    InterTerm {
        weight: 1.0,
        tau_m: 2.0,
        max_offset_m: 1.0,
        every: 1,
        view_size: 16,
        fov_deg: 90.0,
    }
}

/// Views counted in the joint set's densification statistics.
fn densify_count(e: &Engine<CpuBackend<f32>>) -> u64 {
    let s = &e.sets[0].opt.as_ref().unwrap().densifier.stats;
    s.count.iter().map(|&c| c as u64).sum::<u64>()
}

fn two_camera_rig() -> Rig {
    let (a, b) = (DVec3::new(-2.0, 0.0, 0.0), DVec3::new(2.0, 0.0, 0.0));
    Rig {
        camera_poses: vec![Pose::look_along(a, DVec3::X), Pose::look_along(b, DVec3::X)],
        bounds: crate::train::seam::boundaries(&[a, b]),
    }
}

/// An L_inter pair straddles the boundary symmetrically: centres at m ∓ δ·n̂ with
/// δ < max_offset, one orientation, the term's size; no boundary, no pair.
#[test]
fn inter_pairs_straddle_the_boundary_symmetrically() {
    let mut rig = two_camera_rig();
    // the second camera turned: the pair's orientation is between the two
    let p1 = rig.camera_poses[1].translation;
    rig.camera_poses[1] = Pose::look_along(p1, DVec3::new(1.0, 1.0, 0.0));
    let bound = rig.bounds[0];
    let term = toy_inter_term();
    let mut rng = crate::util::Rng::new(5);
    // the pair looks along one of the 20 centre directions of the view set, turned by the
    // two cameras' mean orientation
    let mid = rig.camera_poses[0]
        .rotation
        .slerp(rig.camera_poses[1].rotation, 0.5)
        .normalize();
    let centres: Vec<glam::DQuat> = view_set(&ViewSetParams::default())
        .iter()
        .filter(|v| v.kind == ViewKind::Centre)
        .map(|v| mid * v.rotation)
        .collect();
    assert_eq!(centres.len(), 20);
    for _ in 0..20 {
        let (c1, c2, d) = inter_pair(&rig, &term, &mut rng).unwrap();
        assert!(
            centres
                .iter()
                .any(|r| r.dot(c1.pose.rotation).abs() > 1.0 - 1e-12),
            "not a centre direction: {:?}",
            c1.pose.rotation
        );
        assert!((0.0..1.0).contains(&d), "δ {d}");
        let (p1, p2) = (c1.centre(), c2.centre());
        assert!(((p1 + p2) * 0.5 - bound.midpoint).length() < 1e-9);
        assert!(((p2 - p1) - bound.normal * (2.0 * d)).length() < 1e-9);
        assert_eq!(c1.pose.rotation, c2.pose.rotation);
        assert_eq!((c1.intrinsics.width, c2.intrinsics.height), (16, 16));
    }
    assert!(inter_pair(&Rig::default(), &term, &mut rng).is_none());
}

/// The L_inter term draws one pair every `every` steps, and with all view weights 0 it
/// is the only thing that moves the model.
#[test]
fn inter_term_runs_on_schedule_and_moves_the_model() {
    let rig = two_camera_rig();
    let run = |weight: f64| {
        let mut cfg = toy_config(Appearance::Lite);
        cfg.losses.push(LossTerm::Inter(InterTerm {
            weight,
            every: 3,
            ..toy_inter_term()
        }));
        let mut f = toy_frame(0, 0.5, Appearance::Lite);
        for o in &mut f.observations {
            o.beta = 0.0;
        }
        let mut e = Engine::new(cfg, CpuBackend::new()).unwrap();
        e.set_rig(rig.clone());
        e.add_frame(f).unwrap();
        e.initialise().unwrap();
        let g0 = joint(&mut e);
        for _ in 0..10 {
            e.step().unwrap();
        }
        (g0, joint(&mut e), e.stats())
    };
    let (g0, g1, st) = run(1.0);
    assert_eq!(st.inter_pairs, 4, "steps 0, 3, 6, 9");
    assert_ne!(g0.means, g1.means, "L_inter alone must move the means");
    let (h0, h1, st0) = run(0.0);
    assert_eq!(st0.inter_pairs, 0);
    assert_eq!(h0.means, h1.means, "β = 0 and no L_inter: nothing moves");
}

#[test]
fn bad_frames_are_rejected_and_change_nothing() {
    let (mut e, good) = toy_engine(Appearance::Lite);
    let n_obs = e.num_observations();
    let mut bad = toy_frame(1, 0.7, Appearance::Lite);
    bad.observations[2].image = Arc::new(ImageF32::new(39, 40, 3));
    let err = e.add_frame(bad).unwrap_err();
    assert!(
        matches!(
            err,
            ReconError::BadObservation {
                frame: 1,
                index: 2,
                ..
            }
        ),
        "{err}"
    );
    let mut nan = toy_frame(2, f32::NAN, Appearance::Lite);
    nan.time = f32::NAN;
    assert!(matches!(
        e.add_frame(nan),
        Err(ReconError::BadFrame { frame: 2, .. })
    ));
    let mut neg = toy_frame(3, 0.7, Appearance::Lite);
    neg.observations[0].beta = -1.0;
    assert!(e.add_frame(neg).is_err());
    let mut conf = toy_frame(4, 0.7, Appearance::Lite);
    conf.observations[1].confidence = Some(Arc::new(ImageF32::new(40, 40, 2)));
    assert!(e.add_frame(conf).is_err());
    assert!(matches!(
        e.add_frame(good),
        Err(ReconError::BadFrame { frame: 0, .. })
    ));
    assert_eq!(e.num_observations(), n_obs);
    let mut empty = Engine::new(toy_config(Appearance::Lite), CpuBackend::new()).unwrap();
    assert!(matches!(empty.step(), Err(ReconError::NoData(_))));
}

/// A frame added after the start extends the time range and adds Gaussians from its own
/// points (under the cap); the steps go on.
#[test]
fn frames_join_while_running() {
    let (mut e, _) = toy_engine(Appearance::Lite);
    for _ in 0..5 {
        e.step().unwrap();
    }
    let n = e.num_gaussians();
    let mut late = toy_frame(1, 1.0, Appearance::Lite);
    // points of the late frame moved away from the set: all far from existing means
    for lp in &mut late.points {
        for p in &mut lp.points {
            p.pos += DVec3::new(0.0, 0.0, 5.0);
        }
    }
    let added = e.add_frame(late).unwrap();
    let expected = {
        let k = toy_frame(1, 1.0, Appearance::Lite).points[0].points.len();
        ((k as f32 * 0.25).round() as usize)
            .min(toy_config(Appearance::Lite).densify.max_gaussians - n)
    };
    assert_eq!(added.gaussians_added, expected);
    assert_eq!(added.observations, 6);
    assert_eq!(e.num_gaussians(), n + expected);
    assert_eq!(e.time_range(), Some((0.5, 1.0)));
    for _ in 0..5 {
        e.step().unwrap();
    }
    let opt = e.sets[0].opt.as_ref().unwrap();
    opt.adam.check(&opt.model).unwrap();
    assert_eq!(opt.densifier.stats.len(), opt.model.len());
}

/// Frame `k` of a stream at 20 fps made from `base`: two views, and points that drift, so
/// every frame has new regions.
fn stream_frame(base: &FrameInput, k: u64) -> FrameInput {
    let t = k as f32 * 0.05;
    let mut f = base.clone();
    f.id = k;
    f.time = t;
    f.observations.truncate(2);
    for lp in &mut f.points {
        for p in &mut lp.points {
            p.time = t;
            p.pos += DVec3::new(0.0, 0.0, 0.3 * k as f64);
        }
    }
    f
}

/// A stream of 120 frames through a window of 10: the pool never holds more than the
/// window's frames, the Gaussians stay under the cap, and Gaussians whose support ended
/// before the window are gone.
#[test]
fn window_bounds_memory_on_a_long_stream() {
    let mut cfg = toy_config(Appearance::Lite);
    cfg.window.span = Some(0.475);
    cfg.densify.max_gaussians = 20_000;
    cfg.init.max_points = 600;
    let mut e = Engine::new(cfg.clone(), CpuBackend::new()).unwrap();
    let base = toy_frame(0, 0.0, Appearance::Lite);
    let (mut max_frames, mut max_obs, mut max_g, mut pruned, mut evicted) = (0, 0, 0, 0, 0);
    let mut counts = Vec::new();
    for k in 0..120u64 {
        let a = e.add_frame(stream_frame(&base, k)).unwrap();
        pruned += a.gaussians_pruned;
        evicted += a.frames_evicted;
        e.step().unwrap();
        max_frames = max_frames.max(e.frames());
        max_obs = max_obs.max(e.num_observations());
        max_g = max_g.max(e.num_gaussians());
        counts.push(e.num_gaussians());
    }
    eprintln!(
        "stream: ≤ {max_frames} frames, ≤ {max_obs} views, ≤ {max_g} Gaussians, {pruned} pruned"
    );
    assert_eq!(
        max_frames, 10,
        "span 0.475 at 0.05 per frame keeps 10 frames"
    );
    assert_eq!(max_obs, 20);
    assert_eq!(
        evicted, 110,
        "every frame but the last 10 left the pool, one at a time"
    );
    // steady state: the last 40 frames hold no more Gaussians than frames 40–80 (+10 %),
    // far below the cap
    let peak = |r: std::ops::Range<usize>| counts[r].iter().copied().max().unwrap_or(0);
    let (mid, late) = (peak(40..80), peak(80..120));
    eprintln!("Gaussians: peak {mid} in frames 40–80, {late} in 80–120");
    assert!(
        late as f64 <= 1.1 * mid as f64,
        "{mid} → {late}: {counts:?}"
    );
    assert!(max_g < 20_000, "{max_g}");
    assert!(pruned > 0);
    let start = 119.0 * 0.05 - 0.475;
    let reach = (1.0f32 / cfg.window.support_opacity).ln().sqrt();
    let g = joint(&mut e);
    assert!((0..g.len()).all(|i| g.t_center[i] + g.t_scale[i].exp() * reach >= start));
    assert!(e.time_range().unwrap().0 >= start - 1e-6);
    // a frame older than the window start is refused
    let mut old = base.clone();
    old.id = 500;
    old.time = 0.0;
    assert!(matches!(
        e.add_frame(old),
        Err(ReconError::BadFrame { frame: 500, .. })
    ));
}

/// A reader thread sees only snapshots equal to the model the engine had right after some
/// step (never a half-updated set), while the engine keeps stepping.
#[test]
fn snapshots_are_consistent_while_training() {
    let (mut e, _) = toy_engine(Appearance::Lite);
    e.config.snapshot_every = 1;
    let cell = e.snapshots();
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let reader = {
        let (cell, stop) = (cell.clone(), stop.clone());
        std::thread::spawn(move || {
            let mut seen = Vec::new();
            while !stop.load(std::sync::atomic::Ordering::Relaxed) {
                let s = cell.load();
                if let Some(TrainedModel::Joint(g)) = &s.model {
                    g.validate().unwrap();
                    seen.push((s.step, g.means.clone()));
                }
                std::thread::yield_now();
            }
            seen
        })
    };
    let mut truth = std::collections::BTreeMap::new();
    for _ in 0..30 {
        let r = e.step().unwrap();
        truth.insert(r.step, joint(&mut e).means);
    }
    stop.store(true, std::sync::atomic::Ordering::Relaxed);
    let seen = reader.join().unwrap();
    assert!(!seen.is_empty());
    for (step, means) in &seen {
        assert_eq!(Some(means), truth.get(step), "snapshot of step {step}");
    }
    assert_eq!(cell.load().step, 30);
}

/// The toy frame with its six views spread over locations 0 and 1 (cameras 0–2 and 3–5),
/// camera 5's view marked as a bridge view of location 0, and points for both locations.
fn two_location_frame() -> FrameInput {
    let mut f = toy_frame(0, 0.5, Appearance::Lite);
    for (k, o) in f.observations.iter_mut().enumerate() {
        o.location = usize::from(k >= 3);
    }
    f.observations[5].synthetic = true;
    f.observations[5].location = 0;
    let pts = f.points[0].points.clone();
    // an uneven split, so the two locations' points differ in number too
    let half = pts.len() / 3;
    f.points = vec![
        LocatedPoints {
            location: 0,
            points: pts[..half].to_vec(),
        },
        LocatedPoints {
            location: 1,
            points: pts[half..].to_vec(),
        },
    ];
    f
}

/// (location, synthetic) of every view in each set's pool, and each set's pending points.
fn pools(e: &Engine<CpuBackend<f32>>) -> Vec<(Vec<(usize, bool)>, usize)> {
    e.sets
        .iter()
        .map(|s| {
            let views = s.views().map(|v| (v.location, v.synthetic)).collect();
            (views, s.pending.len())
        })
        .collect()
}

/// A per-location set takes only its own location's real views and points; the joint
/// set takes every view (bridge views too) and every point.
#[test]
fn per_location_sets_take_only_their_own_real_views_and_points() {
    let f = two_location_frame();
    let (n0, n1) = (f.points[0].points.len(), f.points[1].points.len());
    let mut cfg = toy_config(Appearance::Lite);
    cfg.layout = SetLayout::PerLocation(vec![0, 1]);
    let mut e = Engine::new(cfg.clone(), CpuBackend::new()).unwrap();
    assert_eq!(e.config(), &cfg, "the engine reports the config it runs");
    e.add_frame(f.clone()).unwrap();
    let p = pools(&e);
    assert_eq!(
        p,
        [(vec![(0, false); 3], n0), (vec![(1, false); 2], n1),],
        "set 0: cameras 0–2, set 1: cameras 3–4 (camera 5 is a bridge view)"
    );
    assert_ne!(n0, n1);
    for (set, lp) in e.sets.iter().zip(&f.points) {
        assert_eq!(
            set.pending[0].pos, lp.points[0].pos,
            "its own location's points"
        );
    }
    // a frame with views of location 0 only adds no (empty) frame to set 1's pool
    let mut only0 = two_location_frame();
    only0.id = 1;
    only0.observations.truncate(3);
    only0.points.truncate(1);
    e.add_frame(only0).unwrap();
    let frames: Vec<usize> = e.sets.iter().map(|s| s.pool.len()).collect();
    assert_eq!(frames, [2, 1]);
    let mut joint = Engine::new(toy_config(Appearance::Lite), CpuBackend::new()).unwrap();
    joint.add_frame(f).unwrap();
    let p = pools(&joint);
    assert_eq!(p.len(), 1);
    assert_eq!(
        p[0].0,
        [
            (0, false),
            (0, false),
            (0, false),
            (1, false),
            (1, false),
            (0, true)
        ],
        "real views first, then bridge views"
    );
    assert_eq!(p[0].1, n0 + n1);
}

/// `replace_bridges` swaps a frame's bridge views in the sets that take bridge views and
/// nothing else; unknown frames and real views are refused without a change.
#[test]
fn replacing_bridges_swaps_only_the_bridge_views_of_that_frame() {
    let mut joint = Engine::new(toy_config(Appearance::Lite), CpuBackend::new()).unwrap();
    joint.add_frame(two_location_frame()).unwrap();
    let mut second = two_location_frame();
    second.id = 1;
    joint.add_frame(second).unwrap();
    joint.step().unwrap();
    let before = pools(&joint);
    let g0 = joint.num_gaussians();
    let f = two_location_frame();
    let mut new_bridge = f.observations[5].clone();
    new_bridge.location = 7;
    let mut another = new_bridge.clone();
    another.location = 8;
    let n = joint
        .replace_bridges(1, vec![new_bridge.clone(), another])
        .unwrap();
    assert_eq!(n, 1, "frame 1 had one bridge view");
    let after = pools(&joint);
    let mut want = before[0].0.clone();
    // frame 0's views, then frame 1's real views; bridge views come last, frame by frame
    want.pop();
    want.extend([(7, true), (8, true)]);
    assert_eq!(after[0].0, want);
    assert_eq!(joint.num_gaussians(), g0, "Gaussians untouched");
    joint.step().unwrap();
    // refused: an unknown frame, a real view, an invalid image
    let snapshot = pools(&joint);
    assert!(joint.replace_bridges(9, vec![new_bridge.clone()]).is_err());
    let real = f.observations[0].clone();
    assert!(joint.replace_bridges(0, vec![real]).is_err());
    let mut broken = new_bridge;
    broken.image = std::sync::Arc::new(ImageF32::new(3, 3, 3));
    assert!(joint.replace_bridges(0, vec![broken]).is_err());
    assert_eq!(pools(&joint), snapshot, "nothing changed on error");
    // per-location sets take no bridge views: nothing to replace there
    let mut cfg = toy_config(Appearance::Lite);
    cfg.layout = SetLayout::PerLocation(vec![0, 1]);
    let mut per = Engine::new(cfg, CpuBackend::new()).unwrap();
    per.add_frame(two_location_frame()).unwrap();
    let before = pools(&per);
    assert_eq!(
        per.replace_bridges(0, vec![f.observations[5].clone()])
            .unwrap(),
        0
    );
    assert_eq!(pools(&per), before);
}

/// Steps are counted, and the first step initialises the sets by itself.
#[test]
fn the_first_step_initialises_and_steps_are_counted() {
    let mut e = Engine::new(toy_config(Appearance::Lite), CpuBackend::new()).unwrap();
    e.add_frame(toy_frame(0, 0.5, Appearance::Lite)).unwrap();
    assert!(!e.is_initialised());
    assert_eq!((e.steps(), e.num_gaussians()), (0, 0));
    assert!(
        e.model().unwrap().is_none(),
        "no model before the first step"
    );
    for k in 1..=3 {
        let r = e.step().unwrap();
        assert_eq!((r.step, e.steps()), (k, k));
    }
    assert!(e.is_initialised());
    assert!(e.num_gaussians() > 0);
}

/// `train_to` steps up to the total and no further, tells its caller before and after
/// each step in turn (what a caller changes before a step is what the step trains on),
/// continues a run from where it is, and stops at the caller's first error.
#[test]
fn train_to_steps_to_the_total_around_its_callers_hooks() {
    let (mut e, _) = toy_engine(Appearance::Lite);
    let mut seen = Vec::new();
    e.train_to(3, |e, ev| -> Result<(), ReconError> {
        seen.push(match ev {
            StepEvent::Before { steps } => {
                assert_eq!(steps, e.steps());
                (false, steps)
            }
            StepEvent::After(r) => {
                assert_eq!(r.step, e.steps());
                (true, r.step)
            }
        });
        Ok(())
    })
    .unwrap();
    let want = vec![
        (false, 0),
        (true, 1),
        (false, 1),
        (true, 2),
        (false, 2),
        (true, 3),
    ];
    assert_eq!(seen, want);
    // a second call continues to its own total; a total already reached does nothing
    e.train_to(5, |_, _| -> Result<(), ReconError> { Ok(()) })
        .unwrap();
    assert_eq!(e.steps(), 5);
    let mut called = false;
    e.train_to(4, |_, _| -> Result<(), ReconError> {
        called = true;
        Ok(())
    })
    .unwrap();
    assert!(!called && e.steps() == 5);
    // an error of the caller's hook ends the loop before the step it was told about
    let r = e.train_to(9, |e, ev| match ev {
        StepEvent::Before { steps: 7 } => Err(ReconError::NoData(format!("stop at {}", e.steps()))),
        _ => Ok(()),
    });
    assert!(matches!(r, Err(ReconError::NoData(m)) if m == "stop at 7"));
    assert_eq!(e.steps(), 7);
}

/// The pool's frame ids, ascending, and the window's start: a frame exactly at the start
/// joins, one before it is refused, and frames before the start leave.
#[test]
fn frame_ids_follow_the_pool_and_the_window_start_is_inclusive() {
    let mut cfg = toy_config(Appearance::Lite);
    cfg.window.span = Some(0.5);
    let mut e = Engine::new(cfg, CpuBackend::new()).unwrap();
    assert_eq!(e.frame_ids(), [] as [u64; 0]);
    e.add_frame(toy_frame(7, 1.0, Appearance::Lite)).unwrap();
    e.add_frame(toy_frame(3, 0.75, Appearance::Lite)).unwrap();
    assert_eq!(e.frame_ids(), [3, 7]);
    e.add_frame(toy_frame(5, 0.9, Appearance::Lite)).unwrap();
    // the pool stays in time order: a late frame slots in
    let times: Vec<f32> = e.sets[0].pool.iter().map(|f| f.time).collect();
    assert_eq!(times, [0.75, 0.9, 1.0]);
    assert_eq!(e.frame_ids(), [3, 5, 7]);
    // newest 1.0, span 0.5: 0.5 is the window's first instant
    e.add_frame(toy_frame(2, 0.5, Appearance::Lite)).unwrap();
    assert_eq!(e.frame_ids(), [2, 3, 5, 7]);
    let late = e.add_frame(toy_frame(1, 0.49, Appearance::Lite));
    assert!(
        matches!(late, Err(ReconError::BadFrame { frame: 1, .. })),
        "{late:?}"
    );
    // a newer frame moves the start past frames 2 and 3
    let added = e.add_frame(toy_frame(9, 1.3, Appearance::Lite)).unwrap();
    assert_eq!(added.frames_evicted, 2);
    assert_eq!(e.frame_ids(), [5, 7, 9]);
    assert_eq!(e.time_range(), Some((0.9, 1.3)));
}

/// A batch slot draws a bridge view with probability 1 − `real_fraction` when the frame
/// has both kinds; the draws are recorded per (location, kind) with their β range, and the
/// loss at the start and end of the run are the means over `stats_window` steps.
#[test]
fn draws_follow_the_real_fraction_and_are_recorded_with_their_beta() {
    let mut f = toy_frame(0, 0.5, Appearance::Lite);
    for (k, beta) in [(4, 0.25), (5, 0.5)] {
        f.observations[k].synthetic = true;
        f.observations[k].location = 2;
        f.observations[k].beta = beta;
    }
    let run = |real_fraction: f64| {
        let mut cfg = toy_config(Appearance::Lite);
        cfg.real_fraction = real_fraction;
        cfg.stats_window = 1;
        let mut e = Engine::new(cfg, CpuBackend::new()).unwrap();
        e.add_frame(f.clone()).unwrap();
        let losses: Vec<f64> = (0..6).map(|_| e.step().unwrap().loss).collect();
        (e.stats(), losses)
    };
    let (bridges, losses) = run(0.0);
    let set = &bridges.sets[0];
    assert_eq!(
        set.drawn,
        [DrawnViews {
            location: 2,
            bridge: true,
            count: 12,
            beta_min: 0.25,
            beta_max: 0.5
        }],
        "6 steps × batch 2, all bridge views"
    );
    assert_eq!((bridges.iterations, set.steps), (6, 6));
    assert_eq!((bridges.real_views, bridges.bridge_views), (4, 2));
    assert_eq!((set.loss_start, set.loss_end), (losses[0], losses[5]));
    let (real, _) = run(1.0);
    let d = &real.sets[0].drawn;
    assert_eq!(d.len(), 1);
    assert_eq!((d[0].location, d[0].bridge, d[0].count), (0, false, 12));
    assert_eq!((d[0].beta_min, d[0].beta_max), (1.0, 1.0));
    // half and half: both kinds drawn
    let (mixed, _) = run(0.5);
    assert_eq!(mixed.sets[0].drawn.len(), 2, "{:?}", mixed.sets[0].drawn);
    // a ramp from all bridges to all real views over steps 2 → 4: steps 0–2 draw bridge
    // views only, step 3 either, steps 4 and 5 real views only
    let mut cfg = toy_config(Appearance::Lite);
    cfg.real_fraction = 0.0;
    cfg.real_fraction_ramp = Some(crate::recon::RealFractionRamp {
        start: 2,
        stop: 4,
        end: 1.0,
    });
    let mut e = Engine::new(cfg, CpuBackend::new()).unwrap();
    e.add_frame(f.clone()).unwrap();
    let bridge_draws = |e: &Engine<CpuBackend<f32>>| -> u64 {
        e.stats().sets[0]
            .drawn
            .iter()
            .filter(|d| d.bridge)
            .map(|d| d.count)
            .sum()
    };
    for _ in 0..3 {
        e.step().unwrap();
    }
    assert_eq!(bridge_draws(&e), 6);
    e.step().unwrap();
    let after_ramp = bridge_draws(&e);
    assert!((6..=8).contains(&after_ramp), "{after_ramp}");
    e.step().unwrap();
    e.step().unwrap();
    assert_eq!(
        bridge_draws(&e),
        after_ramp,
        "no bridge draws after the ramp"
    );
}

/// Checkpoints hold the joint set only and need an initialised engine; the model needs
/// one too, and a per-location model needs every location's camera pose.
#[test]
fn saving_and_assembling_refuse_what_they_cannot_hold() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("e.ckpt");
    let mut e = Engine::new(toy_config(Appearance::Lite), CpuBackend::new()).unwrap();
    e.add_frame(toy_frame(0, 0.5, Appearance::Lite)).unwrap();
    let err = e.save(&path).unwrap_err();
    assert!(err.to_string().contains("before the first step"), "{err}");
    assert!(!path.exists());
    let mut cfg = toy_config(Appearance::Lite);
    cfg.layout = SetLayout::PerLocation(vec![0, 1]);
    let mut p = Engine::new(cfg, CpuBackend::new()).unwrap();
    p.add_frame(two_location_frame()).unwrap();
    p.step().unwrap();
    let err = p.save(&path).unwrap_err();
    assert!(err.to_string().contains("per-location layout"), "{err}");
    // no rig: the per-location sets cannot be placed
    let err = p.model().unwrap_err();
    assert!(
        err.to_string().contains("location 0 has no camera pose"),
        "{err}"
    );
    p.set_rig(Rig {
        camera_poses: vec![Pose::default(), Pose::new(glam::DQuat::IDENTITY, DVec3::X)],
        bounds: Vec::new(),
    });
    assert!(matches!(
        p.model().unwrap(),
        Some(TrainedModel::PerLocation(_))
    ));
    let unstarted = Engine::new(toy_config(Appearance::Lite), CpuBackend::new()).unwrap();
    assert!(matches!(unstarted.into_model(), Err(ReconError::NoData(_))));
    // a checkpoint that is not an engine's is refused by name
    std::fs::write(&path, b"not a checkpoint").unwrap();
    let err = Engine::resume(&path, CpuBackend::<f32>::new())
        .err()
        .unwrap();
    assert!(
        matches!(
            err,
            ReconError::CheckpointFile(_) | ReconError::Checkpoint(_)
        ),
        "{err}"
    );
}

/// The prune rule exactly: a Gaussian goes when its support's end μ_t + e^{s_t}·√ln(1/o)
/// lies before the window start; one ending exactly at the start stays, and so do the
/// Gaussians whose support reaches into the window.
#[test]
fn gaussians_are_pruned_when_their_support_ends_before_the_window() {
    let mut cfg = toy_config(Appearance::Lite);
    cfg.window.span = Some(0.5);
    let mut e = Engine::new(cfg.clone(), CpuBackend::new()).unwrap();
    e.add_frame(toy_frame(0, 1.0, Appearance::Lite)).unwrap();
    e.initialise().unwrap();
    let start = 1.0f32 - 0.5;
    let reach = (1.0f32 / cfg.window.support_opacity).ln().sqrt();
    // a centre whose support (σ = 1) ends exactly at the start, in f32 as the engine adds
    let mut at = start - reach;
    while at + reach < start {
        at = at.next_up();
    }
    while at + reach > start {
        at = at.next_down();
    }
    assert_eq!(at + reach, start);
    let ln_tenth = 0.1f32.ln();
    let opt = e.sets[0].opt.as_mut().unwrap();
    let m = &mut opt.model;
    let n = m.len();
    assert!(n > 4);
    for i in 0..n {
        m.t_center[i] = 1.0;
        m.t_scale[i] = 0.0;
    }
    m.t_center[0] = at - 0.001; // ends before the start: pruned
    m.t_center[1] = at; // ends at the start: kept
    m.t_scale[2] = ln_tenth; // σ = 0.1, ends 0.01 before the start: pruned
    m.t_center[2] = start - m.t_scale[2].exp() * reach - 0.01;
    m.t_scale[3] = ln_tenth; // σ = 0.1, centre 0.1 before the start: reaches into it
    m.t_center[3] = start - 0.1;
    let (c1, c3) = (m.t_center[1], m.t_center[3]);
    assert_eq!(e.prune_expired().unwrap(), 2);
    let opt = e.sets[0].opt.as_ref().unwrap();
    assert_eq!(opt.model.len(), n - 2);
    assert_eq!(&opt.model.t_center[..2], &[c1, c3]);
    opt.adam.check(&opt.model).unwrap();
    assert_eq!(opt.densifier.stats.len(), n - 2);
    // when every Gaussian has expired, none is pruned: the set stays renderable
    let opt = e.sets[0].opt.as_mut().unwrap();
    opt.model.t_center.iter_mut().for_each(|t| *t = -10.0);
    assert_eq!(e.prune_expired().unwrap(), 0);
    assert_eq!(e.num_gaussians(), n - 2);
}

/// A step reports the mean loss over the sets and the L_inter value of its pair (which
/// is part of the step loss).
#[test]
fn a_step_reports_the_mean_loss_over_sets_and_its_inter_value() {
    let mut cfg = toy_config(Appearance::Lite);
    cfg.layout = SetLayout::PerLocation(vec![0, 1]);
    cfg.stats_window = 1;
    let mut p = Engine::new(cfg, CpuBackend::new()).unwrap();
    p.add_frame(two_location_frame()).unwrap();
    for _ in 0..3 {
        let r = p.step().unwrap();
        let st = p.stats();
        let mean = (st.sets[0].loss_end + st.sets[1].loss_end) / 2.0;
        assert!(st.sets[0].loss_end != st.sets[1].loss_end);
        assert!(
            (r.loss - mean).abs() <= 1e-12 * mean,
            "{} vs {mean}",
            r.loss
        );
        assert_eq!(r.inter, 0.0, "no L_inter term");
    }
    let mut cfg = toy_config(Appearance::Lite);
    cfg.stats_window = 1;
    cfg.losses.push(LossTerm::Inter(InterTerm {
        every: 2,
        ..toy_inter_term()
    }));
    let mut e = Engine::new(cfg, CpuBackend::new()).unwrap();
    e.set_rig(two_camera_rig());
    e.add_frame(toy_frame(0, 0.5, Appearance::Lite)).unwrap();
    for k in 0..4 {
        let r = e.step().unwrap();
        if k % 2 == 0 {
            assert!(r.inter > 0.0 && r.inter < r.loss, "step {k}: {r:?}");
        } else {
            assert_eq!(r.inter, 0.0, "step {k}: no pair");
        }
        assert_eq!(r.loss, e.stats().sets[0].loss_end);
    }
}

/// Snapshots are published every `snapshot_every` steps, not in between (0: never).
#[test]
fn snapshots_are_published_on_their_cadence() {
    let (mut e, _) = toy_engine(Appearance::Lite);
    e.config.snapshot_every = 3;
    let cell = e.snapshots();
    let mut seen = Vec::new();
    for _ in 0..7 {
        e.step().unwrap();
        seen.push(cell.load().step);
    }
    assert_eq!(seen, [0, 0, 3, 3, 3, 6, 6]);
    let (mut never, _) = toy_engine(Appearance::Lite);
    never.config.snapshot_every = 0;
    let cell = never.snapshots();
    for _ in 0..3 {
        never.step().unwrap();
    }
    assert_eq!(cell.load().step, 0);
    assert!(cell.load().model.is_none());
}

/// A later frame adds the `later_frames_keep` fraction of its points farthest from the
/// current means (SpacetimeGS's rule): of points lying exactly on existing means and the
/// same points moved 5 cm along x, only moved ones become Gaussians.
#[test]
fn later_frames_add_their_points_farthest_from_the_means() {
    let (mut e, _) = toy_engine(Appearance::Lite);
    let opt = e.sets[0].opt.as_ref().unwrap();
    let n = opt.model.len();
    let means: Vec<DVec3> = opt
        .model
        .means
        .chunks_exact(3)
        .map(|m| DVec3::new(m[0] as f64, m[1] as f64, m[2] as f64))
        .collect();
    let point = |pos: DVec3| crate::train::init::TimedPoint {
        pos,
        rgb: [0.5; 3],
        time: 1.0,
    };
    let shift = DVec3::new(0.05, 0.0, 0.0);
    let on: Vec<_> = means.iter().map(|&m| point(m)).collect();
    let moved: Vec<_> = means.iter().map(|&m| point(m + shift)).collect();
    let mut late = toy_frame(1, 1.0, Appearance::Lite);
    late.points[0].points = on.iter().chain(&moved).copied().collect();
    let added = e.add_frame(late).unwrap().gaussians_added;
    let keep = toy_config(Appearance::Lite).init.later_frames_keep;
    assert_eq!(added, ((2 * n) as f32 * keep).round() as usize);
    assert!(added > 0 && added <= n);
    let opt = e.sets[0].opt.as_ref().unwrap();
    for g in n..n + added {
        let m = &opt.model.means[3 * g..3 * g + 3];
        let p = DVec3::new(m[0] as f64, m[1] as f64, m[2] as f64);
        let from_moved = moved.iter().any(|q| q.pos.distance(p) < 1e-6);
        assert!(from_moved, "Gaussian {g} at {p} is not a moved point");
    }
}

/// A batch is a mean over its draws: with one view in the pool every draw is that view,
/// so the step loss is the same for batches of 1, 2 and 4, and the densification
/// statistics see b views with the same per-view gradient norm (the batch's 1/b on the
/// upstream gradient undone for the norms).
#[test]
fn a_batch_is_a_mean_over_its_draws() {
    let mut frame = toy_frame(0, 0.5, Appearance::Lite);
    frame.observations.truncate(1);
    let run = |b: usize| {
        let mut cfg = toy_config(Appearance::Lite);
        cfg.batch_size = b;
        let mut e = Engine::new(cfg, CpuBackend::new()).unwrap();
        e.add_frame(frame.clone()).unwrap();
        let r = e.step().unwrap();
        let s = &e.sets[0].opt.as_ref().unwrap().densifier.stats;
        (r.loss, s.grad_accum.clone(), s.count.clone())
    };
    let (l1, g1, c1) = run(1);
    assert!(l1 > 0.0 && c1.contains(&1));
    for b in [2usize, 4] {
        let (l, g, c) = run(b);
        assert!((l - l1).abs() <= 1e-12 * l1, "batch {b}: loss {l} vs {l1}");
        for i in 0..g1.len() {
            assert_eq!(c[i], b as u32 * c1[i], "batch {b}, Gaussian {i}");
            let want = b as f32 * g1[i];
            assert!(
                (g[i] - want).abs() <= 1e-5 * want.abs().max(1e-12),
                "batch {b}, Gaussian {i}: {} vs {want}",
                g[i]
            );
        }
    }
}

/// The L_inter term enters the step with weight w·γ(δ) and adds to the step loss: halving
/// w halves it exactly, τ → 0 (γ = 0 at any δ > 0) silences it, and the step loss is the
/// reconstruction loss plus it (the same first draw without the term).
#[test]
fn the_inter_term_is_weighted_by_gamma_and_added_to_the_loss() {
    let first_step = |weight: f64, tau_m: f64| {
        let mut cfg = toy_config(Appearance::Lite);
        cfg.losses.push(LossTerm::Inter(InterTerm {
            weight,
            tau_m,
            ..toy_inter_term()
        }));
        let mut e = Engine::new(cfg, CpuBackend::new()).unwrap();
        e.set_rig(two_camera_rig());
        e.add_frame(toy_frame(0, 0.5, Appearance::Lite)).unwrap();
        e.step().unwrap()
    };
    let full = first_step(1.0, 1.0);
    let half = first_step(0.5, 1.0);
    let none = first_step(0.0, 1.0);
    let silent = first_step(1.0, 1e-6);
    assert!(full.inter > 0.0, "{full:?}");
    assert!(
        (half.inter - 0.5 * full.inter).abs() <= 1e-12 * full.inter,
        "{} vs {}",
        half.inter,
        full.inter
    );
    assert_eq!(silent.inter, 0.0, "γ(δ, τ → 0) = 0: {silent:?}");
    assert_eq!(none.inter, 0.0);
    assert!(
        (full.loss - (none.loss + full.inter)).abs() <= 1e-12 * full.loss,
        "{} vs {} + {}",
        full.loss,
        none.loss,
        full.inter
    );
}

/// The densifier is stepped with the engine's step count after the step: the first
/// refinement (every 40 after start 40) happens in step 80, which resets the statistics,
/// not in step 79 or 81.
#[test]
fn densification_runs_on_the_engines_step_count() {
    let (mut e, _) = toy_engine(Appearance::Lite);
    for _ in 0..79 {
        e.step().unwrap();
    }
    assert!(
        densify_count(&e) > 0,
        "statistics accumulate before the round"
    );
    e.step().unwrap();
    assert_eq!(e.steps(), 80);
    assert_eq!(densify_count(&e), 0, "the round in step 80 reset them");
    e.step().unwrap();
    assert!(densify_count(&e) > 0);
}

/// A per-location model of Lite sets renders their union and can render the nearest set
/// alone; Full sets (one decoder each) have no union.
#[test]
fn per_location_models_have_a_union_only_for_lite_sets() {
    use crate::recon::{PerLocationModel, PerLocationRender, TrainedModel};
    let (gt, cams) = toy_scene();
    let far = DVec3::new(50.0, 0.0, 0.0);
    let lite = PerLocationModel::new(vec![(DVec3::ZERO, gt.clone()), (far, gt.clone())]).unwrap();
    assert!(lite.has_union());
    let m = TrainedModel::PerLocation(lite);
    let mut backend = CpuBackend::<f32>::new();
    let near = m
        .render_as(&mut backend, &cams[0], 0.5, PerLocationRender::Nearest)
        .unwrap();
    let mut alone = CpuBackend::<f32>::new();
    let opts = RenderOptions::default();
    let want = alone
        .forward(&gt, &cams[0], 0.5, &opts)
        .unwrap()
        .color_image();
    assert_eq!(near.data, want.data, "the nearest set alone");
    let size = |mode| m.model_for(&cams[0], mode).map(|g| g.len());
    assert_eq!(size(PerLocationRender::Union), Some(2 * gt.len()));
    assert_eq!(size(PerLocationRender::Nearest), Some(gt.len()));
    let full = |n: usize| {
        let mut g = Gaussians::new(Appearance::Full, false);
        for _ in 0..n {
            g.push(&Gaussian::isotropic([0.0; 3], 0.3, 1.0, &[0.5; 3]));
        }
        g
    };
    let f = PerLocationModel::new(vec![(DVec3::ZERO, full(2)), (far, full(3))]).unwrap();
    assert!(!f.has_union());
    let f = TrainedModel::PerLocation(f);
    assert_eq!(
        f.model_for(&cams[0], PerLocationRender::Union)
            .map(|g| g.len()),
        Some(2),
        "without a union: the nearest set"
    );
}

/// `loss_start` / `loss_end` average a tenth of the run, at least 1 and at most 50 steps.
#[test]
fn the_loss_window_is_a_tenth_of_the_run_within_1_to_50() {
    use crate::recon::stats::loss_window;
    let got: Vec<u64> = [0, 9, 10, 25, 100, 499, 500, 501, 10_000]
        .iter()
        .map(|&s| loss_window(s))
        .collect();
    assert_eq!(got, [1, 1, 1, 2, 10, 49, 50, 50, 50]);
}

/// Every check of `FrameInput::validate`, one corruption at a time, fails with a message
/// naming what is wrong, and the values at the edge of each range pass.
#[test]
fn every_check_of_a_frame_names_what_is_wrong() {
    type Corrupt = fn(&mut FrameInput);
    let bad: Vec<(&str, Corrupt, &str)> = vec![
        ("time NaN", |f| f.time = f32::NAN, "time NaN is not finite"),
        (
            "time ∞",
            |f| f.time = f32::INFINITY,
            "time inf is not finite",
        ),
        (
            "fx 0",
            |f| f.observations[1].camera.intrinsics.fx = 0.0,
            "camera: ",
        ),
        (
            "translation NaN",
            |f| f.observations[1].camera.pose.translation.y = f64::NAN,
            "camera pose is not finite",
        ),
        (
            "rotation NaN",
            |f| f.observations[1].camera.pose.rotation.w = f64::NAN,
            "camera pose is not finite",
        ),
        (
            "image too wide",
            |f| f.observations[1].image = Arc::new(ImageF32::new(41, 40, 3)),
            "image 41x40x3 for a 40x40 camera",
        ),
        (
            "image too tall",
            |f| f.observations[1].image = Arc::new(ImageF32::new(40, 39, 3)),
            "image 40x39x3 for a 40x40 camera",
        ),
        (
            "image grey",
            |f| f.observations[1].image = Arc::new(ImageF32::new(40, 40, 1)),
            "image 40x40x1 for a 40x40 camera",
        ),
        (
            "image NaN",
            |f| {
                let mut i = (*f.observations[1].image).clone();
                i.data[7] = f32::NAN;
                f.observations[1].image = Arc::new(i);
            },
            "image has non-finite values",
        ),
        (
            "confidence too wide",
            |f| f.observations[1].confidence = Some(Arc::new(ImageF32::new(41, 40, 1))),
            "confidence 41x40x1",
        ),
        (
            "confidence too tall",
            |f| f.observations[1].confidence = Some(Arc::new(ImageF32::new(40, 41, 1))),
            "confidence 40x41x1",
        ),
        (
            "confidence of 2 channels",
            |f| f.observations[1].confidence = Some(Arc::new(ImageF32::new(40, 40, 2))),
            "confidence 40x40x2",
        ),
        (
            "confidence negative",
            |f| {
                let mut c = ImageF32::new(40, 40, 1);
                c.data[3] = -0.01;
                f.observations[1].confidence = Some(Arc::new(c));
            },
            "confidence has negative or non-finite values",
        ),
        (
            "confidence ∞",
            |f| {
                let mut c = ImageF32::new(40, 40, 3);
                c.data[3] = f32::INFINITY;
                f.observations[1].confidence = Some(Arc::new(c));
            },
            "confidence has negative or non-finite values",
        ),
        (
            "beta NaN",
            |f| f.observations[1].beta = f32::NAN,
            "beta NaN must be finite and ≥ 0",
        ),
        (
            "beta negative",
            |f| f.observations[1].beta = -0.5,
            "beta -0.5 must be finite and ≥ 0",
        ),
        (
            "point position NaN",
            |f| f.points[0].points[0].pos.x = f64::NAN,
            "location 0: non-finite initial point",
        ),
        (
            "point time NaN",
            |f| f.points[0].points[0].time = f32::NAN,
            "location 0: non-finite initial point",
        ),
    ];
    let good = toy_frame(5, 0.25, Appearance::Lite);
    good.validate().unwrap();
    assert!(!good.points[0].points.is_empty());
    for (what, corrupt, needle) in bad {
        let mut f = good.clone();
        corrupt(&mut f);
        let err = f.validate().expect_err(what).to_string();
        assert!(err.contains(needle), "{what}: {err}");
        let whose = if what.starts_with("time") || what.starts_with("point") {
            "frame 5: "
        } else {
            "frame 5, observation 1: "
        };
        assert!(err.contains(whose), "{what}: {err}");
    }
    // the edges of the ranges pass: zero confidence and β, 1 and 3 confidence channels
    let edges: Vec<Corrupt> = vec![
        |f| f.observations[1].beta = 0.0,
        |f| f.observations[1].confidence = None,
        |f| f.observations[1].confidence = Some(Arc::new(ImageF32::new(40, 40, 1))),
        |f| f.observations[1].confidence = Some(Arc::new(ImageF32::new(40, 40, 3))),
    ];
    for (i, edge) in edges.into_iter().enumerate() {
        let mut f = good.clone();
        edge(&mut f);
        f.validate().unwrap_or_else(|e| panic!("edge {i}: {e}"));
    }
}

/// Training on the GPU backend ends where the CPU reference does: the same toy fit,
/// stepped on each, scored by the same CPU renderer, within 0.2 dB on the mean over four
/// seeds. The runs differ only by f32 rounding (the GPU's exp and summation orders), but
/// densification thresholds turn that into a different Gaussian now and then: with the
/// loss on the device, seed 0 (Lite) clones one more Gaussian on the GPU and ends 0.22 dB
/// higher, seeds 1–4 end 0.01–0.02 dB apart with equal counts, while the CPU alone spans
/// 36.8–38.1 dB over seeds 0–4. One seed is a coin toss; four are a measurement.
/// (Two tests, one per appearance, so that the two run side by side.)
#[test]
fn training_on_the_gpu_backend_reaches_the_cpu_psnr_lite() {
    gpu_training_reaches_the_cpu_psnr(Appearance::Lite);
}

#[test]
fn training_on_the_gpu_backend_reaches_the_cpu_psnr_full() {
    gpu_training_reaches_the_cpu_psnr(Appearance::Full);
}

fn gpu_training_reaches_the_cpu_psnr(appearance: Appearance) {
    let Some(ctx) = crate::gpu::shared_test_context() else {
        return;
    };
    let steps = 150;
    {
        let frame = toy_frame(0, 0.5, appearance);
        let seeds = 0..4u64;
        let (mut pc, mut pg) = (0.0, 0.0);
        for seed in seeds.clone() {
            let cfg = EngineConfig {
                seed,
                ..toy_config(appearance)
            };
            let mut cpu = Engine::new(cfg.clone(), CpuBackend::new()).unwrap();
            let mut gpu = Engine::new(cfg, crate::gpu::GpuBackend::new(ctx.clone())).unwrap();
            cpu.add_frame(frame.clone()).unwrap();
            gpu.add_frame(frame.clone()).unwrap();
            cpu.initialise().unwrap();
            gpu.initialise().unwrap();
            for _ in 0..steps {
                cpu.step().unwrap();
                gpu.step().unwrap();
            }
            let mut judge = CpuBackend::<f32>::new();
            let mut score = |m: TrainedModel| {
                frame
                    .observations
                    .iter()
                    .map(|o| {
                        let r = m.render(&mut judge, &o.camera, frame.time).unwrap();
                        crate::metrics::psnr(&r, &o.image).unwrap()
                    })
                    .sum::<f64>()
                    / frame.observations.len() as f64
            };
            let (c, g) = (
                score(cpu.model().unwrap().unwrap()),
                score(gpu.model().unwrap().unwrap()),
            );
            eprintln!(
                "{appearance:?} seed {seed}: CPU {c:.3} dB ({} Gaussians), GPU {g:.3} dB ({} Gaussians)",
                cpu.num_gaussians(),
                gpu.num_gaussians()
            );
            pc += c / seeds.clone().count() as f64;
            pg += g / seeds.clone().count() as f64;
        }
        eprintln!("{appearance:?} mean: CPU {pc:.3} dB, GPU {pg:.3} dB");
        assert!(
            (pg - pc).abs() <= 0.2,
            "{appearance:?}: GPU {pg:.3} vs CPU {pc:.3} dB (mean of four seeds)"
        );
        assert!(
            pc > 25.0,
            "{appearance:?}: the CPU fit itself failed ({pc:.2} dB)"
        );
    }
}

/// The sliding window on the GPU backend's resident steps: every frame appends Gaussians
/// (host edit → pull and release), every step prunes by temporal support (host read →
/// pull), densification pulls and releases; the stream runs through and ends where the
/// CPU reference does (same pool, Gaussian counts within 5 %, close loss).
#[test]
fn a_windowed_stream_runs_resident_on_the_gpu() {
    let Some(ctx) = crate::gpu::shared_test_context() else {
        return;
    };
    let mut cfg = toy_config(Appearance::Lite);
    cfg.window.span = Some(0.475);
    cfg.init.max_points = 300;
    let mut cpu = Engine::new(cfg.clone(), CpuBackend::new()).unwrap();
    let mut gpu = Engine::new(cfg, crate::gpu::GpuBackend::new(ctx)).unwrap();
    let base = toy_frame(0, 0.0, Appearance::Lite);
    let (mut lc, mut lg) = (0.0, 0.0);
    for k in 0..30u64 {
        let f = stream_frame(&base, k);
        let (ac, ag) = (cpu.add_frame(f.clone()).unwrap(), gpu.add_frame(f).unwrap());
        assert_eq!(ac.frames_evicted, ag.frames_evicted, "frame {k}");
        lc = cpu.step().unwrap().loss;
        lg = gpu.step().unwrap().loss;
        assert_eq!(cpu.frames(), gpu.frames(), "frame {k}");
    }
    let (nc, ng) = (cpu.num_gaussians(), gpu.num_gaussians());
    eprintln!("window stream: CPU {nc} Gaussians, loss {lc:.4}; GPU {ng}, loss {lg:.4}");
    assert!(
        (nc as f64 - ng as f64).abs() <= 0.05 * nc as f64,
        "{nc} vs {ng}"
    );
    assert!((lc - lg).abs() <= 0.1 * lc.abs().max(1e-3), "{lc} vs {lg}");
    let m = joint(&mut gpu);
    assert!(m.means.iter().all(|v| v.is_finite()));
    m.validate().unwrap();
}

/// With L_inter every step, training on the GPU's resident steps (the term on the device:
/// its renders and gradients stay there, its value comes back with the step's losses)
/// reports what the CPU reference does: the same pairs, the first step's L_inter and loss
/// within 1e-4 relative, the next ones within 1e-3 (measured ≤ 2e-5). The pair cameras sit inside the toy's
/// cloud, where splats right at the near plane project far off-screen yet cover the view:
/// this test found the CPU culling them (its pixel box used the clamped radius; L_inter
/// was 3–14 % apart), fixed in `splat::project` (`Splat2D::extent`).
#[test]
fn the_inter_term_on_the_gpu_matches_the_cpu() {
    let Some(ctx) = crate::gpu::shared_test_context() else {
        return;
    };
    let rig = two_camera_rig();
    let mut cfg = toy_config(Appearance::Lite);
    cfg.losses.push(LossTerm::Inter(toy_inter_term()));
    let frame = toy_frame(0, 0.5, Appearance::Lite);
    let mut cpu = Engine::new(cfg.clone(), CpuBackend::new()).unwrap();
    let mut gpu = Engine::new(cfg, crate::gpu::GpuBackend::new(ctx)).unwrap();
    cpu.set_rig(rig.clone());
    gpu.set_rig(rig);
    cpu.add_frame(frame.clone()).unwrap();
    gpu.add_frame(frame).unwrap();
    cpu.initialise().unwrap();
    gpu.initialise().unwrap();
    for k in 0..6 {
        let (rc, rg) = (cpu.step().unwrap(), gpu.step().unwrap());
        eprintln!(
            "step {k}: L_inter CPU {:.6} GPU {:.6}, loss CPU {:.6} GPU {:.6}",
            rc.inter, rg.inter, rc.loss, rg.loss
        );
        assert!(
            rc.inter > 0.0 && rg.inter > 0.0,
            "step {k}: a pair every step"
        );
        let tol = if k == 0 { 1e-4 } else { 1e-3 };
        for (what, c, g) in [("L_inter", rc.inter, rg.inter), ("loss", rc.loss, rg.loss)] {
            assert!(
                (c - g).abs() <= tol * c.abs(),
                "step {k} {what}: CPU {c} GPU {g}"
            );
        }
    }
    assert_eq!(cpu.stats().inter_pairs, gpu.stats().inter_pairs);
}

/// With `densify_from_bridges` off only real views feed the densification statistics:
/// an engine that draws nothing but bridge views counts nothing, one that may draw real
/// views does.
#[test]
fn bridge_views_can_be_kept_out_of_the_densification_statistics() {
    let run = |real_fraction: f64, densify_from_bridges: bool| {
        let mut cfg = toy_config(Appearance::Lite);
        cfg.real_fraction = real_fraction;
        cfg.densify_from_bridges = densify_from_bridges;
        let mut e = Engine::new(cfg, CpuBackend::new()).unwrap();
        e.add_frame(two_location_frame()).unwrap();
        for _ in 0..5 {
            e.step().unwrap();
        }
        let bridges: u64 = e.sets[0]
            .stats
            .drawn
            .iter()
            .filter(|d| d.bridge)
            .map(|d| d.count)
            .sum();
        (densify_count(&e), bridges)
    };
    let (n, bridges) = run(0.0, false);
    assert_eq!((n, bridges), (0, 5 * 2), "bridge views only, none counted");
    let (n, _) = run(0.0, true);
    assert!(n > 0, "the same draws counted when bridges densify");
    let (n, _) = run(1.0, false);
    assert!(n > 0, "real views always count");
}

/// Offline (`fraction` 0) a step's frame is exactly one `below(n)` draw, untrained
/// frames or not; on a stream the newest untrained frame comes first, then the
/// least-trained of the newest `frames`.
#[test]
fn a_stream_trains_each_new_frame_first_and_offline_draws_stay_uniform() {
    let pool = |draws: &[u64]| -> Vec<PoolFrame> {
        draws
            .iter()
            .enumerate()
            .map(|(i, &d)| {
                let mut f = PoolFrame::new(i as u64, i as f32);
                f.draws = d;
                f
            })
            .collect()
    };
    let offline = RecentSampling {
        fraction: 0.0,
        frames: 10,
    };
    let p = pool(&[3, 0, 2, 0, 1]);
    for seed in 0..20 {
        let (mut a, mut b) = (Rng::new(seed), Rng::new(seed));
        assert_eq!(pick_frame(&p, &offline, &mut a), b.below(p.len()));
        assert_eq!(a.f64(), b.f64(), "one draw of the generator, no more");
    }
    let live = RecentSampling {
        fraction: 0.5,
        frames: 2,
    };
    let mut rng = Rng::new(1);
    assert_eq!(pick_frame(&p, &live, &mut rng), 3, "the newest untrained");
    assert_eq!(pick_frame(&pool(&[0, 5, 5, 5]), &live, &mut rng), 0);
    // all trained: the recent branch picks the least-trained of the newest 2
    let p = pool(&[1, 1, 4, 2]);
    let picks: Vec<usize> = (0..200).map(|_| pick_frame(&p, &live, &mut rng)).collect();
    let recent = picks.iter().filter(|&&i| i == 3).count();
    assert!(
        (70..=160).contains(&recent),
        "about half the steps (+ a quarter of the uniform ones) on frame 3: {recent}"
    );
}

/// The latency bound that makes a stream live: frames arriving at 5/s into a 50-frame
/// window while steps run at 10/s, 8/s, 6/s (each step's time jittered ±50 %): every
/// frame is trained within a second of its arrival. Before the untrained-first rule a
/// frame could drop out of the newest `frames` untrained at 8 steps/s and wait seconds.
/// Closer to the arrival rate (5.5 steps/s) the newest-first order leaves an older frame
/// waiting behind short bursts (p99 ≈ 2.5 s): the admission rate has to stay below the
/// step rate.
#[test]
fn every_new_frame_is_trained_soon_whenever_steps_outpace_arrivals() {
    let live = RecentSampling {
        fraction: 0.5,
        frames: 10,
    };
    for steps_per_s in [10.0f64, 8.0, 6.0] {
        let mut rng = Rng::new(7);
        let mut jitter = Rng::new(11);
        let mut pool: Vec<PoolFrame> = Vec::new();
        let mut arrived: Vec<f64> = Vec::new();
        let mut waits: Vec<f64> = Vec::new();
        let (mut t, mut next) = (0.0f64, 0.0f64);
        while t < 120.0 {
            while next <= t {
                pool.push(PoolFrame::new(arrived.len() as u64, next as f32));
                arrived.push(next);
                next += 0.2;
                if pool.len() > 50 {
                    pool.remove(0);
                }
            }
            t += (0.5 + jitter.f64()) / steps_per_s;
            let i = pick_frame(&pool, &live, &mut rng);
            if pool[i].draws == 0 {
                waits.push(t - arrived[pool[i].id as usize]);
            }
            pool[i].draws += 1;
        }
        let trained = waits.len();
        waits.sort_by(f64::total_cmp);
        let p99 = waits[(0.99 * trained as f64) as usize];
        assert!(
            trained + 2 >= arrived.len(),
            "{steps_per_s} steps/s: {trained} of {} frames trained",
            arrived.len()
        );
        assert!(
            p99 < 1.0,
            "{steps_per_s} steps/s: p99 {p99:.2} s from arrival to the first step"
        );
    }
}
