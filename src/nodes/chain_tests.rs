//! The live chain on a tiny generated bag: ingest per camera → bridge stage → feeder →
//! engine, as the reconstruction node runs it (by hand, then with its replay threads).
#![allow(clippy::unwrap_used)]

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use super::bridge::{BridgeStage, BridgeStageConfig, PreparedSet, StageEvent};
use super::ingest::{CameraIngest, IngestConfig};
use super::recon::{
    prepare_bag_feed, run_bag_feed, run_sets, spawn_replay_chain, ReconLive, ReconNodeConfig,
    SetFeeder,
};
use crate::geometry::Erp;
use crate::method::{MethodConfig, MethodKind, Profile, SceneFrames};
use crate::recon::TimeMap;
use crate::sync::SyncConfig;

/// Seed 4, 2 cameras 10 m apart, 10 frames of 64×32, no ground truth.
fn tiny_scene(dir: &std::path::Path) -> (std::path::PathBuf, SceneFrames) {
    crate::method::test_scene::tiny_scene(dir, 10)
}

fn method() -> MethodConfig {
    let mut m = MethodConfig::profile(Profile::Ci);
    m.view_size = 16;
    m
}

/// Frames are 100 ms apart; a camera is silent after `silence_ms`.
fn stage(scene: &SceneFrames, silence_ms: f64) -> BridgeStage {
    stage_with(scene, silence_ms, 50.0)
}

fn stage_with(scene: &SceneFrames, silence_ms: f64, lower_bound_ms: f64) -> BridgeStage {
    BridgeStage::new(stage_config(scene, silence_ms, lower_bound_ms)).unwrap()
}

fn stage_config(scene: &SceneFrames, silence_ms: f64, lower_bound_ms: f64) -> BridgeStageConfig {
    BridgeStageConfig {
        cameras: vec!["cam0".into(), "cam1".into()],
        sync: SyncConfig {
            inter_message_lower_bound_ms: lower_bound_ms,
            silence_timeout_ms: silence_ms,
            ..SyncConfig::default()
        },
        method: method(),
        with_bridges: true,
        camera_height_m: Some(scene.info.camera_height_m),
        // 3 background frames: the bag has 10, and ingest holds each camera's newest two
        // until their masks are out
        static_scene: crate::nodes::static_scene::StaticSceneConfig {
            frames: 3,
            ..Default::default()
        },
        warmup_bytes: super::bridge::DEFAULT_WARMUP_BYTES,
    }
}

/// Runs every frame (camera `skip` absent from frames 4..7; camera c stamped
/// `c × offset_ns` after the frame) through ingest and the stage.
fn run_chain(
    scene: &SceneFrames,
    stage: &mut BridgeStage,
    skip: Option<usize>,
    offset_ns: i64,
) -> Vec<PreparedSet> {
    let mut ingest: Vec<CameraIngest> = (0..2)
        .map(|index| {
            CameraIngest::new(IngestConfig {
                name: format!("cam{index}"),
                index,
                fixed_pose: None,
                masks: None,
                mask_max_width: crate::nodes::ingest::DEFAULT_MASK_MAX_WIDTH,
                max_stamp_jump_s: crate::ingest::DEFAULT_MAX_STAMP_JUMP_S,
            })
        })
        .collect();
    let mut sets = Vec::new();
    for (f, fs) in scene.frames.iter().enumerate() {
        for cam in &fs.cameras {
            if skip == Some(cam.camera) && (4..7).contains(&f) {
                continue;
            }
            let stamp = fs.stamp_ns as i64 + offset_ns * cam.camera as i64;
            let ready = ingest[cam.camera]
                .push(stamp, cam.rgb.clone(), Some(cam.pose))
                .unwrap();
            for fr in ready {
                for ev in stage.push(fr) {
                    if let StageEvent::Set(s) = ev {
                        sets.push(*s);
                    }
                }
            }
        }
    }
    sets
}

#[test]
fn every_frame_becomes_a_prepared_set_and_an_engine_frame() {
    let dir = tempfile::tempdir().unwrap();
    let (_, scene) = tiny_scene(dir.path());
    let n = scene.frames.len();
    let mut st = stage(&scene, 2000.0);
    let sets = run_chain(&scene, &mut st, None, 0);
    assert_eq!(
        sets.len(),
        n,
        "one set per bag frame (the lower bound releases the last)"
    );
    let plan = st.plan().unwrap().clone();
    assert_eq!(plan.num_cameras(), 2);
    let nb = plan.bridges.len();
    assert_eq!(nb, method().bridges_per_segment, "one segment");
    for (i, s) in sets.iter().enumerate() {
        assert_eq!(s.index, i as u64);
        assert_eq!(s.stamp_ns, scene.frames[i].stamp_ns as i64);
        assert_eq!(s.cameras, [0, 1]);
        assert_eq!(s.depth.len(), 2);
        assert_eq!(s.bridges.len(), nb);
        assert!(s.depth[0]
            .range
            .data
            .iter()
            .any(|r| r.is_finite() && *r > 0.0));
    }
    let first = &scene.frames[0];
    let last = &scene.frames[n - 1];
    let map = TimeMap::clip(first.stamp_ns as i64, last.stamp_ns as i64);
    let views_per_pano = plan.specs.len();
    let rig = sets[n - 1].rig.clone();
    assert_eq!(rig.erp, Erp::new(64, 32));
    assert!(
        sets.iter().all(|s| Arc::ptr_eq(&s.rig, &rig)),
        "one plan, shared"
    );
    for (kind, bridged) in [(MethodKind::Stitch4d, true), (MethodKind::NoBridge, false)] {
        let feeder = SetFeeder::new(rig.clone(), kind, &method(), map).unwrap();
        let input = feeder.input(sets[n - 1].clone()).unwrap();
        assert!(
            (input.time - 1.0).abs() < 1e-6,
            "last frame at model time 1"
        );
        let real = input.observations.iter().filter(|o| !o.synthetic).count();
        let synth = input.observations.len() - real;
        assert_eq!(real, 2 * views_per_pano);
        assert_eq!(synth, if bridged { nb * views_per_pano } else { 0 });
        // β(δ) ≠ 1 only for the seam-aware method
        let weighted = input.observations.iter().any(|o| o.beta != 1.0);
        assert_eq!(weighted, bridged, "{kind:?}");
        assert_eq!(input.points.len(), 2);
        assert!(input.points.iter().all(|p| !p.points.is_empty()));
        input.validate().unwrap();
    }
    // The trainer's own method settings do not re-plan the rig: with another bridge count
    // it still cuts exactly the bridges the stage made, in the stage's plan.
    let other = MethodConfig {
        bridges_per_segment: nb + 2,
        ..method()
    };
    let feeder = SetFeeder::new(rig.clone(), MethodKind::Stitch4d, &other, map).unwrap();
    assert_eq!(feeder.plan().bridges.len(), nb);
    let input = feeder.input(sets[n - 1].clone()).unwrap();
    let synth = input.observations.iter().filter(|o| o.synthetic).count();
    assert_eq!(synth, nb * views_per_pano);
    // a set made in another plan (the stage planned again) is refused by name
    let mut moved = sets[n - 1].clone();
    let mut g = (*moved.rig).clone();
    g.bridges.pop();
    moved.rig = Arc::new(g);
    let e = feeder.input(moved).unwrap_err().to_string();
    assert!(e.contains("made in another rig plan"), "{e}");
}

#[test]
fn the_end_of_the_input_releases_the_set_the_sync_holds() {
    let dir = tempfile::tempdir().unwrap();
    let (_, scene) = tiny_scene(dir.path());
    let n = scene.frames.len();
    // cameras 3 ms apart and no inter-message lower bound: the policy cannot know the
    // newest set is optimal until a later frame arrives, so it holds it
    let mut st = stage_with(&scene, 2000.0, 0.0);
    let sets = run_chain(&scene, &mut st, None, 3_000_000);
    assert_eq!(sets.len(), n - 1, "the newest set is held");
    let rest: Vec<PreparedSet> = st
        .finish()
        .into_iter()
        .filter_map(|ev| match ev {
            StageEvent::Set(s) => Some(*s),
            StageEvent::Lost(_) => None,
        })
        .collect();
    assert_eq!(rest.len(), 1, "finish publishes it");
    assert_eq!(
        rest[0].stamp_ns,
        scene.frames[n - 1].stamp_ns as i64 + 1_500_000
    );
    assert!(st.finish().is_empty(), "and nothing twice");
}

#[test]
fn a_silent_camera_leaves_sets_of_the_other_without_bridges() {
    let dir = tempfile::tempdir().unwrap();
    let (_, scene) = tiny_scene(dir.path());
    let mut st = stage(&scene, 150.0);
    let sets = run_chain(&scene, &mut st, Some(1), 0);
    let partial: Vec<_> = sets.iter().filter(|s| s.cameras.len() == 1).collect();
    assert!(
        sets.iter()
            .all(|s| s.cameras.len() == 2 || s.cameras == [0]),
        "{:?}",
        sets.iter().map(|s| s.cameras.clone()).collect::<Vec<_>>()
    );
    // cam1 missing from 3 frames and declared silent after 150 ms: sets go on with cam0
    assert!(
        !partial.is_empty(),
        "sets {}, lost {}",
        sets.len(),
        st.sets_lost()
    );
    assert!(partial
        .iter()
        .all(|s| s.bridges.is_empty() && s.depth.len() == 1));
    assert!(sets.len() >= scene.frames.len() - 3);
    // cam1 is back: the last set is complete again
    assert_eq!(sets.last().unwrap().cameras, [0, 1]);
}

/// The reconstruction node's settings of these tests: every set admitted, a snapshot per
/// step, no checkpoint.
fn node_config(recent: crate::recon::RecentSampling, max_untrained: usize) -> ReconNodeConfig {
    ReconNodeConfig {
        method: method(),
        kind: MethodKind::Stitch4d,
        rate_fps: 50.0,
        window_s: None,
        snapshot_every: 1,
        checkpoint: None,
        checkpoint_every_s: 30.0,
        backends: Default::default(),
        admit_hz: 0.0,
        admit_burst: 1.0,
        recent,
        max_untrained,
    }
}

#[test]
fn the_node_replay_trains_on_every_frame() {
    let dir = tempfile::tempdir().unwrap();
    let (bag, scene) = tiny_scene(dir.path());
    let cfg = node_config(Default::default(), 4);
    let feed = prepare_bag_feed(&bag, &cfg).unwrap();
    let stop = AtomicBool::new(false);
    let live = ReconLive::default();
    let n = scene.frames.len() as u64;
    // stops once every frame is in and trained and 20 steps ran (at most 300 s)
    let engine = std::thread::scope(|sc| {
        sc.spawn(|| {
            let t0 = std::time::Instant::now();
            while !(live.frames_received.load(Ordering::Relaxed) == n
                && live.frames_trained.load(Ordering::Relaxed) == n
                && live.steps.load(Ordering::Relaxed) >= 20)
                && t0.elapsed() < Duration::from_secs(300)
            {
                std::thread::sleep(Duration::from_millis(20));
            }
            stop.store(true, Ordering::Relaxed);
        });
        run_bag_feed(feed, &cfg, &stop, None, &live).unwrap()
    });
    assert_eq!(live.frames_received.load(Ordering::Relaxed), n);
    assert_eq!(live.frames_dropped.load(Ordering::Relaxed), 0);
    assert_eq!(engine.frames() as u64, n);
    assert!(engine.steps() >= 20 && engine.num_gaussians() > 0);
    // every frame was trained, and its receipt → first step latency measured (the replay
    // stamps each set's receipt as the graph's ingest does)
    assert_eq!(live.frames_trained.load(Ordering::Relaxed), n);
    let ms = live.latency_ms();
    assert!(ms > 0.0 && ms < 300_000.0, "latency {ms} ms");
}

/// A source that may skip (the graph's newest-wins queue) holding every set of a scene at
/// once: the loop adds sets only while fewer than `max_untrained` frames wait for their
/// first step, skips the rest as training busy, and trains what it took; a bound of 0
/// takes every set. (A lossless channel is never skipped: the replay test above.)
#[test]
fn a_loop_behind_its_input_skips_sets_instead_of_falling_behind() {
    let dir = tempfile::tempdir().unwrap();
    let (bag, scene) = tiny_scene(dir.path());
    let n = scene.frames.len() as u64;
    assert!(n > 2, "the scene must have more sets than the bound");
    for max_untrained in [2usize, 0] {
        let recent = crate::recon::RecentSampling {
            fraction: 0.5,
            frames: 10,
        };
        let cfg = node_config(recent, max_untrained);
        let feed = prepare_bag_feed(&bag, &cfg).unwrap();
        let dropped = Arc::new(std::sync::atomic::AtomicU64::new(0));
        let chain_stop = Arc::new(AtomicBool::new(false));
        let rx = spawn_replay_chain(feed.scene, &cfg, chain_stop, dropped.clone()).unwrap();
        let queue = super::latest::LatestQueue::new(1000);
        for set in rx.iter() {
            queue.push(set);
        }
        assert_eq!(queue.len() as u64, n);
        let (stop, live) = (AtomicBool::new(false), ReconLive::default());
        let engine = std::thread::scope(|sc| {
            sc.spawn(|| {
                let t0 = std::time::Instant::now();
                while live.steps.load(Ordering::Relaxed) < 10
                    && t0.elapsed() < Duration::from_secs(300)
                {
                    std::thread::sleep(Duration::from_millis(10));
                }
                stop.store(true, Ordering::Relaxed);
            });
            run_sets(
                feed.trainer,
                &queue,
                &|| Vec::new(),
                &dropped,
                &cfg,
                &stop,
                None,
                &live,
            )
            .unwrap()
        });
        let (took, busy) = (
            live.frames_received.load(Ordering::Relaxed),
            live.skipped_recon_busy.load(Ordering::Relaxed),
        );
        if max_untrained == 0 {
            assert_eq!((took, busy), (n, 0), "no bound: every set");
        } else {
            assert_eq!(took, max_untrained as u64, "sets taken");
            assert_eq!(busy, n - took, "every other set counted as training busy");
        }
        assert_eq!(engine.frames() as u64, took);
        assert_eq!(engine.untrained_frames(), 0, "what it took, it trained");
    }
}

/// Per-set stereo (no static scene) with a depth provider that aggregates earlier sets:
/// the bridge stage hands each set's estimate the previous sets, newest first, at most
/// `history_frames` of them (the non-default history path of the bridge node).
#[test]
fn per_set_depth_gets_the_earlier_sets_newest_first_up_to_its_history() {
    use crate::depth::{DepthError, DepthInputs, DepthMap, DepthProvider};
    use std::sync::Mutex;

    /// Per estimate: its frame index and the first pixel of each earlier set's first image.
    type Seen = Vec<(Option<usize>, Vec<[f32; 3]>)>;
    /// Records what each estimate was given, then answers with the default stereo.
    struct Recording {
        inner: crate::depth::SphericalSweepStereo,
        seen: Mutex<Seen>,
    }
    impl DepthProvider for Recording {
        fn name(&self) -> String {
            "recording".into()
        }
        fn history_frames(&self) -> usize {
            2
        }
        fn estimate_with_confidence(
            &self,
            inputs: &DepthInputs,
        ) -> Result<Vec<DepthMap>, DepthError> {
            let firsts = inputs
                .earlier
                .iter()
                .map(|e| {
                    [
                        e.images[0].data[0],
                        e.images[0].data[1],
                        e.images[0].data[2],
                    ]
                })
                .collect();
            self.seen.lock().unwrap().push((inputs.frame_index, firsts));
            self.inner.estimate_with_confidence(inputs)
        }
    }

    let dir = tempfile::tempdir().unwrap();
    let (_, scene) = tiny_scene(dir.path());
    let depth = Arc::new(Recording {
        inner: Default::default(),
        seen: Mutex::new(Vec::new()),
    });
    let mut cfg = stage_config(&scene, 2000.0, 50.0);
    cfg.static_scene.enabled = false;
    let mut st = BridgeStage::with(
        cfg,
        depth.clone(),
        super::bridge::Synthesizer::Warp(method().synthesizer()),
    )
    .unwrap();
    let sets = run_chain(&scene, &mut st, None, 0);
    assert_eq!(sets.len(), scene.frames.len());
    let seen = depth.seen.lock().unwrap().clone();
    assert_eq!(seen.len(), sets.len(), "one estimate per set");
    // camera 0's first pixel of every set, in order
    let first_of = |s: &PreparedSet| {
        let d = &s.rgb[0].data;
        [d[0], d[1], d[2]]
    };
    for (k, (index, earlier)) in seen.iter().enumerate() {
        assert_eq!(*index, Some(k), "frame index of estimate {k}");
        assert_eq!(
            earlier.len(),
            k.min(2),
            "earlier sets given to estimate {k}"
        );
        for (j, e) in earlier.iter().enumerate() {
            assert_eq!(
                *e,
                first_of(&sets[k - 1 - j]),
                "estimate {k}: earlier set {j} must be set {} (newest first)",
                k - 1 - j
            );
        }
    }
}

/// A bridge stage for a method without bridges (`with_bridges: false`, what the bridge
/// node sets for `no-bridge` and `per-location`): the rig is planned without bridges and
/// every set comes out with its depth and no bridge view.
#[test]
fn a_method_without_bridges_plans_and_makes_none() {
    let dir = tempfile::tempdir().unwrap();
    let (_, scene) = tiny_scene(dir.path());
    let mut cfg = stage_config(&scene, 2000.0, 50.0);
    cfg.with_bridges = false;
    let mut st = BridgeStage::new(cfg).unwrap();
    let sets = run_chain(&scene, &mut st, None, 0);
    assert_eq!(sets.len(), scene.frames.len());
    assert!(st.plan().unwrap().bridges.is_empty(), "no bridge planned");
    for s in &sets {
        assert!(s.bridges.is_empty(), "set {} has bridges", s.index);
        assert_eq!(s.depth.len(), 2, "set {} keeps its depth", s.index);
    }
}
