//! Owns each compared method as a configuration of the one engine (`recon::Engine`) and
//! the offline run that feeds it a built training set: MVJOM (Stitch4D's multi-view joint
//! optimisation: one shared set over real and bridge views with β(δ) and L_inter), its
//! ablations, and the per-location baseline (one set per location).
//!
//! | method | layout | observations | β | loss terms |
//! |---|---|---|---|---|
//! | `stitch4d` | joint | real + bridge | β(δ) | photometric + L_inter |
//! | `no-inter` | joint | real + bridge | β(δ) | photometric |
//! | `no-bridge` | joint | real | 1 | photometric |
//! | `per-location` | one set per location | the location's real views | 1 | photometric |
//!
//! Fair budget (see `MethodConfig::iterations`): joint methods run `iterations` steps with
//! L× the per-location Gaussian caps; `per-location` runs `iterations / L` steps per set
//! with the schedules scaled ([`MethodConfig::with_steps`]).

use super::dataset::{RigPlan, SampleView, SetViews, TrainingSet};
use super::{MethodConfig, MethodError, MethodKind};
use crate::recon::{
    loss_window, Engine, EngineConfig, FrameInput, InterTerm, LocatedPoints, LossTerm, Observation,
    ReconError, Rig, SetLayout, StepEvent, TrainStats, TrainedModel,
};
use crate::splat::Backend;
use crate::train::init::InitConfig;
use crate::train::resident::ResidentStep;
use crate::train::seam::beta;
use std::time::Instant;

impl From<ReconError> for MethodError {
    fn from(e: ReconError) -> Self {
        MethodError::Recon(Box::new(e))
    }
}

/// The engine configuration of `kind` under `cfg` (see the module table). `cfg` is the
/// per-scene config; for `per-location` pass the per-set one (`with_steps`).
pub fn engine_config(kind: MethodKind, cfg: &MethodConfig, num_locations: usize) -> EngineConfig {
    let l = num_locations.max(1);
    let joint = kind != MethodKind::PerLocation;
    // The Gaussian budget is per location: a joint model of L locations gets L× the caps,
    // so every method has the same total budget as `per-location`.
    let cap = |v: usize| if joint { v.saturating_mul(l) } else { v };
    let mut densify = cfg.densify.clone();
    densify.max_gaussians = cap(cfg.densify.max_gaussians);
    let mut losses = vec![LossTerm::Photometric {
        lambda_ssim: cfg.lambda_ssim,
    }];
    if kind.uses_inter() {
        losses.push(LossTerm::Inter(InterTerm {
            weight: cfg.seam.lambda_inter,
            tau_m: cfg.seam.tau_inter,
            max_offset_m: cfg.seam.inter_max_offset_m,
            every: cfg.seam.inter_every,
            view_size: cfg.inter_view_size,
            fov_deg: cfg.view_fov_deg,
        }));
    }
    EngineConfig {
        layout: if joint {
            SetLayout::Joint
        } else {
            SetLayout::PerLocation((0..num_locations).collect())
        },
        appearance: cfg.appearance.into(),
        batch_size: cfg.batch_size,
        real_fraction: cfg.real_fraction,
        real_fraction_ramp: cfg.real_fraction_ramp,
        losses,
        background: [0.0; 3],
        detach_dt: true,
        seed: cfg.seed,
        init: InitConfig {
            init_opacity: cfg.init_opacity,
            later_frames_keep: cfg.init_later_keep,
            max_points: cap(cfg.init_max_points),
            ..InitConfig::default()
        },
        adam: cfg.adam.clone(),
        densify,
        extent: None,
        extent_fallback_m: 1.0,
        stats_window: loss_window(cfg.iterations),
        window: Default::default(),
        snapshot_every: 0,
        densify_from_bridges: cfg.densify_from_bridges,
        recent: Default::default(),
    }
}

/// The observation of a built training view under `kind` (β only for seam-aware methods).
fn observation(v: &SampleView, kind: MethodKind, cfg: &MethodConfig) -> Observation {
    let mut w = if kind.uses_beta() {
        beta(v.delta, cfg.seam.lambda_seam, cfg.seam.tau_seam) as f32
    } else {
        1.0
    };
    let mut confidence = v.view.weight_map.clone();
    if v.view.synthetic {
        w *= cfg.bridge_weight as f32;
        let p = cfg.bridge_confidence_power as f32;
        if p != 1.0 {
            confidence = confidence.map(|c| {
                let mut c = (*c).clone();
                c.data.iter_mut().for_each(|x| *x = x.max(0.0).powf(p));
                std::sync::Arc::new(c)
            });
        }
    }
    Observation {
        camera: v.view.camera,
        image: v.view.image.clone(),
        confidence,
        beta: w,
        location: v.location,
        synthetic: v.view.synthetic,
    }
}

/// The rig of a training set (poses and boundaries, for L_inter and per-location centres).
pub fn rig_of(set: &TrainingSet) -> Rig {
    Rig {
        camera_poses: set.camera_poses.clone(),
        bounds: set.bounds.clone(),
    }
}

/// Frame `slot` of `set` as the engine takes it: its real views, its bridge views when
/// the method uses them, each location's initial points of that frame.
pub fn frame_input(
    set: &TrainingSet,
    slot: usize,
    kind: MethodKind,
    cfg: &MethodConfig,
) -> FrameInput {
    let f = set.frames[slot];
    let time = set.frame_times[f];
    let views = set
        .real
        .iter()
        .chain(&set.bridge_views)
        .filter(|v| v.frame_slot == slot);
    let points = set.init_points.iter().enumerate().map(|(location, pts)| {
        // a location's points are frame-major in ascending frame (= time) order
        let lo = pts.partition_point(|p| p.time < time);
        let hi = pts.partition_point(|p| p.time <= time);
        LocatedPoints {
            location,
            points: pts[lo..hi].to_vec(),
        }
    });
    input_of(f as u64, time, views, points, kind, cfg)
}

/// A live frame set ([`SetViews`] of `plan`'s rig) as the engine takes it: the same
/// selection as [`frame_input`] (bridge views only for methods that use them), points for
/// every rig camera in location order (empty for a camera absent from the set).
pub fn set_frame_input(
    plan: &RigPlan,
    views: &SetViews,
    id: u64,
    time: f32,
    kind: MethodKind,
    cfg: &MethodConfig,
) -> FrameInput {
    let points = (0..plan.num_cameras()).map(|location| LocatedPoints {
        location,
        points: views
            .points
            .iter()
            .find(|(c, _)| *c == location)
            .map(|(_, p)| p.clone())
            .unwrap_or_default(),
    });
    input_of(
        id,
        time,
        views.real.iter().chain(&views.bridge_views),
        points,
        kind,
        cfg,
    )
}

/// The one place a method turns views into observations: bridge views dropped for
/// methods without bridges, β(δ) for the seam-aware ones.
fn input_of<'a>(
    id: u64,
    time: f32,
    views: impl Iterator<Item = &'a SampleView>,
    points: impl Iterator<Item = LocatedPoints>,
    kind: MethodKind,
    cfg: &MethodConfig,
) -> FrameInput {
    FrameInput {
        id,
        time,
        observations: views
            .filter(|v| !v.view.synthetic || kind.uses_bridges())
            .map(|v| observation(v, kind, cfg))
            .collect(),
        points: points.collect(),
    }
}

/// Feeds every frame of `set` to `engine`, in frame order (the offline run).
pub fn feed_training_set<B: Backend<f32> + ResidentStep>(
    engine: &mut Engine<B>,
    set: &TrainingSet,
    kind: MethodKind,
    cfg: &MethodConfig,
) -> Result<(), MethodError> {
    engine.set_rig(rig_of(set));
    for slot in 0..set.frames.len() {
        engine.add_frame(frame_input(set, slot, kind, cfg))?;
    }
    Ok(())
}

/// The per-set config and step count of `kind`'s offline run under the per-scene `cfg`
/// (fair budget: `per-location` splits the steps over its L sets, schedules scaled).
pub fn run_config(
    kind: MethodKind,
    cfg: &MethodConfig,
    num_locations: usize,
) -> (MethodConfig, u64) {
    match kind {
        MethodKind::PerLocation => {
            let l = num_locations.max(1) as u64;
            let c = cfg.with_steps((cfg.iterations / l).max(1));
            let n = c.iterations;
            (c, n)
        }
        _ => (cfg.clone(), cfg.iterations),
    }
}

/// The engine of `kind`'s offline run on `set` (configured for the method, fed the whole
/// set, initialised) and the step budget it trains for: what `train_method` trains, and
/// what `stitch4d bench-step` times.
pub fn initialised_engine<B: Backend<f32> + ResidentStep>(
    kind: MethodKind,
    set: &TrainingSet,
    cfg: &MethodConfig,
    backend: B,
) -> Result<(Engine<B>, u64), MethodError> {
    let (run_cfg, steps) = run_config(kind, cfg, set.num_cameras);
    let mut ecfg = engine_config(kind, &run_cfg, set.num_cameras);
    ecfg.extent_fallback_m = set.spacing_m.max(1.0);
    let mut engine = Engine::new(ecfg, backend)?;
    feed_training_set(&mut engine, set, kind, cfg)?;
    engine.initialise()?;
    Ok((engine, steps))
}

/// Trains `kind` on `set` offline: the engine configured for the method (rasterizing on a
/// backend from `backends`), fed the whole training set, stepped for the method's budget
/// (0 steps: the initial model).
pub fn train_method(
    kind: MethodKind,
    set: &TrainingSet,
    cfg: &MethodConfig,
    backends: &crate::gpu::BackendFactory,
) -> Result<(TrainedModel, TrainStats), MethodError> {
    train_method_with(kind, set, cfg, backends, &mut |_, _, _| {})
}

/// [`train_method`], calling `on_refine(round, step, depth)` with the fused depth
/// `[slot][camera]` of every depth-refinement round (`MethodConfig::depth_refine`; methods
/// with bridges only): after `step` steps the joint model's rendered range fills the
/// stereo's unmatched pixels, the bridge views are synthesized again from that depth and
/// replace the old ones in the engine, and training goes on.
pub fn train_method_with(
    kind: MethodKind,
    set: &TrainingSet,
    cfg: &MethodConfig,
    backends: &crate::gpu::BackendFactory,
    on_refine: &mut super::refine::OnRefine<'_>,
) -> Result<(TrainedModel, TrainStats), MethodError> {
    cfg.validate()?;
    if kind.uses_bridges() && set.bridge_views.is_empty() {
        return Err(MethodError::BadInput(format!(
            "{} needs bridge views; the training set has none",
            kind.name()
        )));
    }
    let start = Instant::now();
    let (mut engine, steps) = initialised_engine(kind, set, cfg, backends.make())?;
    let rounds: Vec<u64> = match (&cfg.depth_refine, kind.uses_bridges()) {
        (Some(r), true) => r.at_steps.clone(),
        _ => Vec::new(),
    };
    engine.train_to(steps, |engine, event| -> Result<(), MethodError> {
        let StepEvent::Before { steps: step } = event else {
            return Ok(());
        };
        if let Some(round) = rounds.iter().position(|&s| s == step) {
            if let (Some(r), Some(TrainedModel::Joint(model))) =
                (&cfg.depth_refine, engine.model()?)
            {
                let t0 = Instant::now();
                let depth = super::refine::fused_depth(&mut backends.make(), &model, set, r)?;
                let views = super::refine::rebuilt_bridges(set, &depth, cfg)?;
                for (slot, bridges) in views.iter().enumerate() {
                    let obs = bridges.iter().map(|v| observation(v, kind, cfg)).collect();
                    engine.replace_bridges(set.frames[slot] as u64, obs)?;
                }
                tracing::info!(
                    "{}: depth refinement round {round} after {step} steps ({:.1} s)",
                    kind.name(),
                    t0.elapsed().as_secs_f64()
                );
                on_refine(round, step, &depth);
            }
        }
        Ok(())
    })?;
    let mut stats = engine.stats();
    stats.seconds = start.elapsed().as_secs_f64();
    let model = engine.into_model()?;
    stats.gaussians = model.num_gaussians();
    Ok((model, stats))
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use crate::depth::SphericalSweepStereo;
    use crate::method::dataset::build_training_set;
    use crate::method::test_scene::tiny_scene;

    use crate::method::test_scene::{tiny_config as cfg, tiny_training_set as training_set};

    /// A frame's input holds that frame's views (bridge views only for methods with
    /// bridges) and each location's points of that frame's time, nothing else.
    #[test]
    fn a_frame_input_holds_its_own_views_and_points() {
        let ts = training_set();
        let c = cfg();
        for slot in 0..3 {
            let f = ts.frames[slot];
            let time = ts.frame_times[f];
            let real = ts.real.iter().filter(|v| v.frame_slot == slot).count();
            let bridges = ts
                .bridge_views
                .iter()
                .filter(|v| v.frame_slot == slot)
                .count();
            assert!(
                real > 0 && bridges > 0,
                "slot {slot}: {real} real, {bridges} bridge views"
            );
            for kind in [MethodKind::Stitch4d, MethodKind::NoBridge] {
                let fi = frame_input(&ts, slot, kind, &c);
                assert_eq!((fi.id, fi.time), (f as u64, time));
                let want = real + if kind.uses_bridges() { bridges } else { 0 };
                assert_eq!(fi.observations.len(), want, "{kind:?} slot {slot}");
                let synthetic = fi.observations.iter().filter(|o| o.synthetic).count();
                assert_eq!(synthetic, want - real);
                assert_eq!(fi.points.len(), ts.init_points.len());
                for (loc, lp) in fi.points.iter().enumerate() {
                    assert_eq!(lp.location, loc);
                    let n = ts.init_points[loc]
                        .iter()
                        .filter(|p| p.time == time)
                        .count();
                    assert!(n > 0, "location {loc} has points at {time}");
                    assert_eq!(lp.points.len(), n, "location {loc}, slot {slot}");
                    assert!(lp.points.iter().all(|p| p.time == time));
                }
            }
        }
        // the offline run feeds every frame, and the rig is the set's
        let rig = rig_of(&ts);
        assert_eq!(rig.camera_poses, ts.camera_poses);
        assert_eq!(rig.bounds.len(), ts.bounds.len());
        let mut engine = Engine::new(
            engine_config(MethodKind::Stitch4d, &c, 2),
            crate::splat::CpuBackend::<f32>::new(),
        )
        .unwrap();
        feed_training_set(&mut engine, &ts, MethodKind::Stitch4d, &c).unwrap();
        assert_eq!(engine.frames(), 3);
    }

    /// `bridge_weight` scales a bridge view's loss weight and `bridge_confidence_power`
    /// its confidence map; real views keep theirs.
    #[test]
    fn bridge_weight_and_confidence_power_touch_bridge_views_only() {
        let ts = training_set();
        let base = cfg();
        let tuned = MethodConfig {
            bridge_weight: 0.5,
            bridge_confidence_power: 2.0,
            ..cfg()
        };
        let real = &ts.real[0];
        let bridge = &ts.bridge_views[0];
        for kind in [MethodKind::Stitch4d, MethodKind::NoInter] {
            let (a, b) = (
                observation(real, kind, &base),
                observation(real, kind, &tuned),
            );
            assert_eq!(a.beta, b.beta);
            assert_eq!(a.confidence, b.confidence);
            let (a, b) = (
                observation(bridge, kind, &base),
                observation(bridge, kind, &tuned),
            );
            assert_eq!(b.beta, 0.5 * a.beta);
            let (ca, cb) = (a.confidence.unwrap(), b.confidence.unwrap());
            assert!(ca.data.iter().any(|&c| c > 0.0 && c < 1.0), "a graded map");
            for (x, y) in ca.data.iter().zip(&cb.data) {
                assert!((x * x - y).abs() < 1e-6, "{x}² vs {y}");
            }
        }
    }

    /// A live set's points go to their own camera's location; an absent camera has none.
    #[test]
    fn a_live_set_input_puts_points_at_their_cameras() {
        let ts = training_set();
        let c = cfg();
        let plan = RigPlan::new(
            ts.camera_poses.clone(),
            crate::geometry::Erp::new(64, 32),
            None,
            &c,
            true,
        )
        .unwrap();
        let p0: Vec<_> = ts.init_points[0].iter().take(2).cloned().collect();
        let p1: Vec<_> = ts.init_points[1].iter().take(1).cloned().collect();
        let views = SetViews {
            real: ts.real.iter().take(3).cloned().collect(),
            bridge_views: ts.bridge_views.iter().take(2).cloned().collect(),
            points: vec![(1, p1), (0, p0)],
        };
        let fi = set_frame_input(&plan, &views, 9, 0.5, MethodKind::NoBridge, &c);
        assert_eq!((fi.id, fi.time), (9, 0.5));
        assert_eq!(fi.observations.len(), 3, "no bridge views without bridges");
        let counts: Vec<(usize, usize)> = fi
            .points
            .iter()
            .map(|lp| (lp.location, lp.points.len()))
            .collect();
        assert_eq!(counts, [(0, 2), (1, 1)]);
        let only1 = SetViews {
            points: vec![(1, ts.init_points[1][..1].to_vec())],
            ..views
        };
        let fi = set_frame_input(&plan, &only1, 9, 0.5, MethodKind::Stitch4d, &c);
        assert_eq!(fi.observations.len(), 5);
        let counts: Vec<(usize, usize)> = fi
            .points
            .iter()
            .map(|lp| (lp.location, lp.points.len()))
            .collect();
        assert_eq!(counts, [(0, 0), (1, 1)]);
    }

    /// A method with bridges refuses a training set without them; the others train on
    /// one.
    #[test]
    fn only_methods_with_bridges_need_bridge_views() {
        let dir = tempfile::tempdir().unwrap();
        let (_, scene) = tiny_scene(dir.path(), 4);
        let c = cfg().with_steps(2);
        let ts = build_training_set(
            &scene,
            &[0, 1, 3],
            &c,
            &SphericalSweepStereo::default(),
            false,
        )
        .unwrap();
        assert!(ts.bridge_views.is_empty());
        for kind in [MethodKind::NoBridge, MethodKind::PerLocation] {
            let (_, stats) =
                train_method(kind, &ts, &c, &crate::gpu::BackendFactory::cpu()).unwrap();
            assert!(stats.gaussians > 0, "{kind:?}");
        }
        for kind in [MethodKind::Stitch4d, MethodKind::NoInter] {
            match train_method(kind, &ts, &c, &crate::gpu::BackendFactory::cpu()) {
                Err(MethodError::BadInput(m)) => assert!(m.contains("needs bridge views"), "{m}"),
                other => panic!("{kind:?}: {:?}", other.map(|_| ())),
            }
        }
    }

    /// Depth refinement runs its rounds at the configured steps, for methods with bridges
    /// only, and hands over one fused map per slot and camera.
    #[test]
    fn depth_refinement_rounds_run_on_schedule_for_methods_with_bridges() {
        let ts = training_set();
        let refine = |at_steps: Vec<u64>| crate::method::refine::DepthRefine {
            at_steps,
            fill_below: 0.3,
            rendered_confidence: 0.3,
            only_nearer: false,
        };
        let mut c = cfg().with_steps(4);
        c.depth_refine = Some(refine(vec![1, 3]));
        for kind in [MethodKind::Stitch4d, MethodKind::NoBridge] {
            let mut rounds = Vec::new();
            let (_, stats) = train_method_with(
                kind,
                &ts,
                &c,
                &crate::gpu::BackendFactory::cpu(),
                &mut |round, step, depth| {
                    assert_eq!(depth.len(), ts.frames.len());
                    assert!(depth.iter().all(|d| d.len() == ts.num_cameras));
                    rounds.push((round, step));
                },
            )
            .unwrap();
            assert_eq!(stats.iterations, 4);
            let want: &[(usize, u64)] = if kind.uses_bridges() {
                &[(0, 1), (1, 3)]
            } else {
                &[]
            };
            assert_eq!(rounds, want, "{kind:?}");
        }
        c.depth_refine = Some(refine(vec![3, 1]));
        let cpu = crate::gpu::BackendFactory::cpu();
        assert!(matches!(
            train_method(MethodKind::Stitch4d, &ts, &c, &cpu),
            Err(MethodError::Config(_))
        ));
    }

    /// Fair budget: per-location splits the steps over its sets; joint methods get L× the
    /// Gaussian caps; the initialisation settings are the config's.
    #[test]
    fn methods_are_engine_configurations_with_a_fair_budget() {
        let mut c = cfg();
        c.init_opacity = 0.123;
        c.init_later_keep = 0.456;
        c.init_max_points = 777;
        let (pc, pn) = run_config(MethodKind::PerLocation, &c, 2);
        assert_eq!(pn, (c.iterations / 2).max(1));
        assert_eq!(pc.iterations, pn);
        assert!(pn < c.iterations);
        for kind in [
            MethodKind::Stitch4d,
            MethodKind::NoBridge,
            MethodKind::NoInter,
        ] {
            let (jc, jn) = run_config(kind, &c, 2);
            assert_eq!(
                (jn, jc.iterations),
                (c.iterations, c.iterations),
                "{kind:?}"
            );
        }
        let j = engine_config(MethodKind::Stitch4d, &c, 2);
        assert!(matches!(j.layout, SetLayout::Joint));
        assert_eq!(j.init.init_opacity, 0.123);
        assert_eq!(j.init.later_frames_keep, 0.456);
        assert_eq!(j.init.max_points, 2 * 777);
        assert_eq!(j.densify.max_gaussians, 2 * c.densify.max_gaussians);
        assert_eq!(j.seed, c.seed);
        assert_eq!(j.batch_size, c.batch_size);
        let p = engine_config(MethodKind::PerLocation, &c, 2);
        assert!(matches!(&p.layout, SetLayout::PerLocation(v) if v == &vec![0, 1]));
        assert_eq!(p.init.max_points, 777);
        assert_eq!(p.densify.max_gaussians, c.densify.max_gaussians);
    }
}
