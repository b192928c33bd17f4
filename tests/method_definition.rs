//! The compared methods are what the paper's Table 1 says they are, checked on what each
//! optimised set was actually trained on (`TrainStats::sets`, recorded by the training
//! loop at every batch draw):
//! - `per-location`: one set per location, each drawing only its own location's real
//!   views, with no β and no L_inter;
//! - `no-bridge`: one joint set over every location's real views, no bridge views, no β,
//!   no L_inter;
//! - `no-inter`: joint, real and bridge views, β(δ) of each view's distance from the
//!   boundary, no L_inter;
//! - `stitch4d`: as `no-inter` plus one L_inter pair per step;
//! - bridges are never within ε of a trajectory evaluation viewpoint: the protocol refuses
//!   such a plan (failing case below).
#![allow(clippy::unwrap_used)]

mod eval_common;
use eval_common::{ci_config, tiny_bag};
use stitch4d::eval::protocol::{evaluate_scene, ProtocolError};
use stitch4d::method::{
    beta, build_training_set, read_scene, train_method, MethodKind, TrainStats, TrainingSet,
};

fn train_all() -> (
    TrainingSet,
    Vec<(MethodKind, TrainStats)>,
    stitch4d::method::MethodConfig,
) {
    let dir = tempfile::tempdir().unwrap();
    let bag = tiny_bag(dir.path(), "tiny.mcap", false);
    let cfg = ci_config().method;
    let frames: Vec<usize> = (0..10).collect();
    let set = build_training_set(
        &read_scene(&bag).unwrap(),
        &frames,
        &cfg,
        &stitch4d::depth::SphericalSweepStereo::default(),
        true,
    )
    .unwrap();
    let runs = MethodKind::ALL
        .iter()
        .map(|&k| {
            (
                k,
                train_method(k, &set, &cfg, &stitch4d::gpu::BackendFactory::cpu())
                    .unwrap()
                    .1,
            )
        })
        .collect();
    (set, runs, cfg)
}

/// β of the views of `location` in `set` (all views of one location share δ).
fn beta_of(set: &TrainingSet, location: usize, cfg: &stitch4d::method::MethodConfig) -> f64 {
    let v = set
        .real
        .iter()
        .chain(&set.bridge_views)
        .find(|v| v.location == location)
        .unwrap();
    beta(v.delta, cfg.seam.lambda_seam, cfg.seam.tau_seam)
}

#[test]
fn each_method_trains_on_exactly_its_definition() {
    let (set, runs, cfg) = train_all();
    let ncam = set.num_cameras;
    assert_eq!(ncam, 2);
    assert!(!set.bridge_views.is_empty());
    let steps = cfg.iterations;
    let batch = cfg.batch_size as u64;
    for (kind, stats) in &runs {
        let name = kind.name();
        let drawn: u64 = stats
            .sets
            .iter()
            .flat_map(|s| &s.drawn)
            .map(|d| d.count)
            .sum();
        assert_eq!(stats.iterations, steps, "{name}: the fair step budget");
        assert_eq!(drawn, steps * batch, "{name}: one draw per batch slot");
        match kind {
            MethodKind::PerLocation => {
                assert_eq!(stats.sets.len(), ncam, "one set per location");
                for (loc, s) in stats.sets.iter().enumerate() {
                    assert_eq!(s.location, Some(loc));
                    assert_eq!(s.steps, steps / ncam as u64);
                    assert!(!s.drawn.is_empty());
                    for d in &s.drawn {
                        assert_eq!(
                            d.location, loc,
                            "per-location set {loc} drew a view of location {}",
                            d.location
                        );
                        assert!(!d.bridge, "per-location set {loc} drew a bridge view");
                        assert_eq!((d.beta_min, d.beta_max), (1.0, 1.0), "no β: {d:?}");
                    }
                    assert_eq!(s.inter_pairs, 0);
                }
                assert_eq!(stats.bridge_views, 0);
            }
            _ => {
                assert_eq!(stats.sets.len(), 1, "{name}: one joint set");
                let s = &stats.sets[0];
                assert_eq!(s.location, None);
                let real_locs: Vec<usize> = s
                    .drawn
                    .iter()
                    .filter(|d| !d.bridge)
                    .map(|d| d.location)
                    .collect();
                assert_eq!(
                    real_locs,
                    vec![0, 1],
                    "{name}: real views of every location"
                );
                let bridges: Vec<_> = s.drawn.iter().filter(|d| d.bridge).collect();
                if kind.uses_bridges() {
                    assert!(!bridges.is_empty(), "{name}: no bridge view drawn");
                    assert!(bridges.iter().all(|d| d.location >= ncam));
                    assert_eq!(stats.bridge_views, set.bridge_views.len());
                    // β(δ) of each view's own distance from the boundary, and > 1
                    for d in &s.drawn {
                        let b = beta_of(&set, d.location, &cfg);
                        assert!(b > 1.0);
                        assert!(
                            (d.beta_min - b).abs() < 1e-6 && (d.beta_max - b).abs() < 1e-6,
                            "{name}: location {} β {}..{} vs β(δ) {b}",
                            d.location,
                            d.beta_min,
                            d.beta_max
                        );
                    }
                } else {
                    assert!(bridges.is_empty(), "{name} drew bridge views");
                    assert_eq!(stats.bridge_views, 0);
                    for d in &s.drawn {
                        assert_eq!((d.beta_min, d.beta_max), (1.0, 1.0), "{name}: β {d:?}");
                    }
                }
                if kind.uses_inter() {
                    assert_eq!(s.inter_pairs, steps, "{name}: one L_inter pair per step");
                } else {
                    assert_eq!(s.inter_pairs, 0, "{name}: L_inter ran");
                }
            }
        }
        let pairs: u64 = stats.sets.iter().map(|s| s.inter_pairs).sum();
        assert_eq!(stats.inter_pairs, pairs);
    }
    assert!(MethodKind::ALL.iter().filter(|k| k.uses_inter()).count() == 1);
}

#[test]
fn bridges_on_evaluation_viewpoints_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let bag = tiny_bag(dir.path(), "tiny.mcap", true);
    let mut cfg = ci_config();
    cfg.methods = vec![MethodKind::NoInter];
    cfg.settings = vec![stitch4d::eval::protocol::Setting::Full];
    // 9 bridges at j/10 of the 10 m segment with no shift: exactly the trajectory
    // viewpoints of the 1 m evaluation grid
    cfg.method.bridges_per_segment = 9;
    cfg.method.bridge_offset_m = 0.0;
    let err = evaluate_scene(&bag, &cfg, None, &dir.path().join("out")).unwrap_err();
    assert!(
        matches!(err, ProtocolError::BridgeNearEval { .. }),
        "expected BridgeNearEval, got {err}"
    );
    let msg = err.to_string();
    assert!(
        msg.contains("bridge") && msg.contains("bridge_offset_m"),
        "{msg}"
    );
    // the default plan (shifted by 0.5 m) is accepted and reported as disjoint
    cfg.method.bridge_offset_m = 0.5;
    let rep = evaluate_scene(&bag, &cfg, None, &dir.path().join("out")).unwrap();
    let d = &rep.diagnostics["full"];
    assert!(d.bridges_disjoint_from_eval);
    assert!(d.bridge_min_eval_distance_m >= 0.25, "{d:?}");
}
