//! Static work once: what depends only on the static scene of a fixed rig — each
//! camera's background, its depth (the stereo over the backgrounds) and each bridge's
//! warp of the backgrounds — computed once, reused for every frame set, and refreshed
//! on a schedule and when the background changes, off the hot path.
//!
//! Per set, the bridge stage then does only what moving things need
//! ([`prepare_with`]): the dynamic pixels' ranges (`depth::background::with_dynamic_ranges`)
//! and their part of each bridge (`DepthWarpSynthesizer::overlay_dynamic`). The cameras
//! are fixed (`nodes::bridge::RIG_TOLERANCE_M`); a camera that is bumped or a change of
//! light shows as a lasting difference between its frames and its background
//! (`depth::background::background_difference`), which triggers a refresh.
//!
//! Refreshes run on a thread of their own at a lowered priority (`nice`), and the set
//! preparation keeps using the previous static scene until the new one is ready; the first
//! one is awaited (sets wait in the stage's bounded warm-up buffer, `nodes::bridge`).

use std::collections::VecDeque;
use std::sync::mpsc;
use std::sync::Arc;
use std::time::Instant;

use rayon::prelude::*;

use crate::bridge::{
    BridgeRequest, BridgeSource, BridgeView, DepthWarpSynthesizer, DynamicSource, StaticBridge,
};
use crate::depth::background::{background_difference, median_background, with_dynamic_ranges};
use crate::depth::DepthMap;
use crate::depth::DepthProvider;
use crate::img::ImageF32;
use crate::method::{set_depth, RigPlan, SetImages};

/// Settings of the static-scene cache (defaults documented on each field).
#[derive(Clone, Debug, PartialEq)]
pub struct StaticSceneConfig {
    /// Use the cache (default true). Off: every set's depth is the stereo of that set and
    /// its bridges the warp of that set (what the offline builder does; 3–6 s per
    /// 256×128 set on two cores).
    pub enabled: bool,
    /// Frames per camera whose per-pixel median is the background (default 5).
    pub frames: usize,
    /// Seconds of stream between scheduled refreshes (default 60; 0: only on change).
    pub refresh_s: f64,
    /// Mean absolute colour difference (0–1) between a frame's static pixels and its
    /// background above which the frame counts as changed (default 0.08; sensor noise
    /// and compression stay well below it, a lighting change or a bumped camera above).
    pub change_threshold: f32,
    /// Consecutive changed frames of one camera that trigger a refresh (default 10).
    pub change_sets: usize,
    /// Build on a thread of its own (nodes: true) or in the caller (tests, offline: false).
    pub background_thread: bool,
    /// Niceness added to the build thread (default 19: below training's 10, so a refresh
    /// takes the cores only when training leaves them).
    pub nice: u8,
}

impl Default for StaticSceneConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            frames: 5,
            refresh_s: 60.0,
            change_threshold: 0.08,
            change_sets: 10,
            background_thread: true,
            nice: 19,
        }
    }
}

/// The static scene of a rig at one time.
#[derive(Debug)]
pub struct StaticScene {
    /// 1 for the first build, +1 per refresh.
    pub generation: u64,
    /// Stamps (ns) of the oldest and newest frame its backgrounds came from.
    pub from_stamp_ns: i64,
    pub to_stamp_ns: i64,
    /// Why it was built ("first frames", "scheduled", "background changed: cam1").
    pub reason: String,
    /// Per rig camera: its background and the background's depth.
    pub backgrounds: Vec<ImageF32>,
    pub depth: Vec<DepthMap>,
    /// Per planned bridge: the warp of the endpoints' backgrounds (`None` without a warp
    /// synthesizer, e.g. a remote view model that is asked per set).
    pub bridges: Vec<Option<StaticBridge>>,
    /// Wall time of the build (depth + bridges), milliseconds.
    pub build_ms: f64,
}

type BuildResult = Result<StaticScene, String>;

/// The static scene of one rig, kept up to date from the frame sets it observes.
pub struct StaticCache {
    cfg: StaticSceneConfig,
    /// Per rig camera: its newest `cfg.frames` (panorama, mask, stamp).
    recent: Vec<VecDeque<(ImageF32, ImageF32, i64)>>,
    current: Option<Arc<StaticScene>>,
    building: Option<mpsc::Receiver<BuildResult>>,
    /// Consecutive changed frames per camera.
    changed: Vec<usize>,
    generation: u64,
    failures: u64,
    /// Sets observed.
    observed: u64,
}

impl StaticCache {
    pub fn new(cfg: StaticSceneConfig, cameras: usize) -> Self {
        Self {
            recent: vec![VecDeque::new(); cameras],
            changed: vec![0; cameras],
            cfg,
            current: None,
            building: None,
            generation: 0,
            failures: 0,
            observed: 0,
        }
    }

    pub fn config(&self) -> &StaticSceneConfig {
        &self.cfg
    }

    /// Builds that failed (each logged with its reason).
    pub fn failures(&self) -> u64 {
        self.failures
    }

    /// Whether a build is running.
    pub fn building(&self) -> bool {
        self.building.is_some()
    }

    /// Takes one set's frames into the background stacks and starts a build when one is
    /// due: the first once every camera has `frames` frames, then on schedule or on a
    /// lasting background change. `set` holds the cameras present (rig indices).
    pub fn observe(
        &mut self,
        plan: &Arc<RigPlan>,
        set: &SetImages,
        stamp_ns: i64,
        depth: &Arc<dyn DepthProvider>,
        warp: Option<&DepthWarpSynthesizer>,
    ) {
        let k = self.cfg.frames.max(1);
        let mut changed_camera = None;
        for (i, &c) in set.cameras.iter().enumerate() {
            let Some(stack) = self.recent.get_mut(c) else {
                continue;
            };
            stack.push_back((set.rgb[i].clone(), set.masks[i].clone(), stamp_ns));
            while stack.len() > k {
                stack.pop_front();
            }
            if let Some(scene) = &self.current {
                let d = background_difference(
                    &set.rgb[i],
                    Some(&set.masks[i]),
                    &scene.backgrounds[c],
                    7,
                );
                if d.is_some_and(|d| d > self.cfg.change_threshold) {
                    self.changed[c] += 1;
                    if self.changed[c] >= self.cfg.change_sets.max(1) {
                        changed_camera = Some(c);
                    }
                } else {
                    self.changed[c] = 0;
                }
            }
        }
        self.observed += 1;
        // the first build waits for `frames` frames of every camera, or, when a camera is
        // silent during the warm-up, for 2 × `frames` sets with at least one of each
        let enough = self.recent.iter().all(|s| s.len() >= k)
            || (self.current.is_none()
                && self.observed >= 2 * k as u64
                && self.recent.iter().all(|s| !s.is_empty()));
        if self.building.is_some() || !enough {
            return;
        }
        let reason = match &self.current {
            None => "first frames".to_string(),
            Some(_) if changed_camera.is_some() => {
                format!("background changed: camera {}", changed_camera.unwrap_or(0))
            }
            Some(s)
                if self.cfg.refresh_s > 0.0
                    && (stamp_ns.saturating_sub(s.to_stamp_ns)) as f64 * 1e-9
                        >= self.cfg.refresh_s =>
            {
                "scheduled".to_string()
            }
            Some(_) => return,
        };
        self.changed.iter_mut().for_each(|c| *c = 0);
        self.start_build(plan.clone(), reason, depth.clone(), warp.cloned());
    }

    fn start_build(
        &mut self,
        plan: Arc<RigPlan>,
        reason: String,
        depth: Arc<dyn DepthProvider>,
        warp: Option<DepthWarpSynthesizer>,
    ) {
        self.generation += 1;
        let generation = self.generation;
        let stacks: Vec<Vec<(ImageF32, ImageF32, i64)>> = self
            .recent
            .iter()
            .map(|s| s.iter().cloned().collect())
            .collect();
        let (tx, rx) = mpsc::channel();
        let nice = self.cfg.nice;
        let job = move || {
            crate::util::lower_thread_priority(nice);
            let r = build(
                &plan,
                &stacks,
                generation,
                reason,
                depth.as_ref(),
                warp.as_ref(),
            );
            let _ = tx.send(r);
        };
        if self.cfg.background_thread {
            let spawned = std::thread::Builder::new()
                .name("static-scene".into())
                .spawn(job);
            if let Err(e) = spawned {
                self.failures += 1;
                tracing::warn!("static scene not built: cannot start its thread: {e}");
                return;
            }
        } else {
            job();
        }
        self.building = Some(rx);
    }

    /// The newest static scene ready (`None` before the first build finished).
    pub fn current(&mut self) -> Option<Arc<StaticScene>> {
        if let Some(rx) = &self.building {
            match rx.try_recv() {
                Ok(Ok(scene)) => {
                    tracing::info!(
                        "static scene {} ready ({}): backgrounds from {} frames per camera, depth and {} bridges in {:.0} ms",
                        scene.generation,
                        scene.reason,
                        self.cfg.frames,
                        scene.bridges.iter().flatten().count(),
                        scene.build_ms
                    );
                    self.current = Some(Arc::new(scene));
                    self.building = None;
                }
                Ok(Err(e)) => {
                    self.failures += 1;
                    tracing::warn!("static scene not built: {e}");
                    self.building = None;
                }
                Err(mpsc::TryRecvError::Empty) => {}
                Err(mpsc::TryRecvError::Disconnected) => {
                    self.failures += 1;
                    self.building = None;
                }
            }
        }
        self.current.clone()
    }

    /// Waits for a running build (offline use at the end of a stream).
    pub fn wait(&mut self) -> Option<Arc<StaticScene>> {
        if let Some(rx) = self.building.take() {
            match rx.recv() {
                Ok(Ok(scene)) => self.current = Some(Arc::new(scene)),
                Ok(Err(e)) => {
                    self.failures += 1;
                    tracing::warn!("static scene not built: {e}");
                }
                Err(_) => self.failures += 1,
            }
        }
        self.current.clone()
    }

    /// Starts the first build with what the stacks hold, even if fewer than `frames`
    /// frames per camera (a stream that ends during warm-up); false when some camera has
    /// no frame at all or a build runs.
    pub fn build_now(
        &mut self,
        plan: &Arc<RigPlan>,
        depth: &Arc<dyn DepthProvider>,
        warp: Option<&DepthWarpSynthesizer>,
    ) -> bool {
        if self.building.is_some() || self.recent.iter().any(|s| s.is_empty()) {
            return false;
        }
        self.start_build(
            plan.clone(),
            "end of a short stream".into(),
            depth.clone(),
            warp.cloned(),
        );
        true
    }
}

fn build(
    plan: &RigPlan,
    stacks: &[Vec<(ImageF32, ImageF32, i64)>],
    generation: u64,
    reason: String,
    depth: &dyn DepthProvider,
    warp: Option<&DepthWarpSynthesizer>,
) -> BuildResult {
    let t = Instant::now();
    let mut backgrounds = Vec::with_capacity(stacks.len());
    for (c, s) in stacks.iter().enumerate() {
        let frames: Vec<&ImageF32> = s.iter().map(|f| &f.0).collect();
        let masks: Vec<Option<&ImageF32>> = s.iter().map(|f| Some(&f.1)).collect();
        backgrounds.push(
            median_background(&frames, &masks)
                .ok_or_else(|| format!("camera {c}: no background frames of one size"))?,
        );
    }
    let (w, h) = (plan.erp.width, plan.erp.height);
    let images = SetImages {
        cameras: (0..stacks.len()).collect(),
        rgb: backgrounds.clone(),
        masks: vec![ImageF32::new(w, h, 1); stacks.len()],
        time: 0.0,
    };
    let maps = set_depth(plan, &images, 0, depth).map_err(|e| format!("background depth: {e}"))?;
    let bridges = match warp {
        None => vec![None; plan.bridges.len()],
        Some(warp) => plan
            .bridges
            .par_iter()
            .map(|b| {
                let src = |c: usize| BridgeSource {
                    pose: plan.poses[c],
                    image: backgrounds[c].clone(),
                    range: maps[c].range.clone(),
                    dynamic_mask: None,
                    depth_confidence: Some(maps[c].confidence.clone()),
                };
                let req = BridgeRequest {
                    target: b.pose,
                    time: 0.0,
                    erp: plan.erp,
                    sources: vec![src(b.endpoints[0]), src(b.endpoints[1])],
                };
                warp.warp(&req).map(Some).map_err(|e| e.to_string())
            })
            .collect::<Result<Vec<_>, String>>()
            .map_err(|e| format!("static bridges: {e}"))?,
    };
    let stamps = stacks.iter().flatten().map(|f| f.2);
    Ok(StaticScene {
        generation,
        from_stamp_ns: stamps.clone().min().unwrap_or(0),
        to_stamp_ns: stamps.max().unwrap_or(0),
        reason,
        backgrounds,
        depth: maps,
        bridges,
        build_ms: t.elapsed().as_secs_f64() * 1e3,
    })
}

/// One set's depth (one map per present camera) from the static scene: the background
/// depth with the set's dynamic pixels given ranges of their own.
pub fn set_depth_from_static(
    plan: &RigPlan,
    scene: &StaticScene,
    set: &SetImages,
) -> Vec<DepthMap> {
    set.cameras
        .par_iter()
        .enumerate()
        .map(|(i, &c)| with_dynamic_ranges(&scene.depth[c], &set.masks[i], &plan.poses[c]))
        .collect()
}

/// One set's bridges from the static scene's warps: every planned bridge whose two
/// endpoints are present, its static warp with the set's moving things composited over
/// it. `None` for a bridge the static scene has no warp for.
pub fn set_bridges_from_static(
    plan: &RigPlan,
    scene: &StaticScene,
    set: &SetImages,
    depth: &[DepthMap],
    warp: &DepthWarpSynthesizer,
) -> Result<Vec<(usize, BridgeView)>, String> {
    let slot = |c: usize| set.cameras.iter().position(|&x| x == c);
    plan.bridges
        .par_iter()
        .enumerate()
        .filter_map(|(bi, b)| Some((bi, b, slot(b.endpoints[0])?, slot(b.endpoints[1])?)))
        .map(|(bi, b, a, z)| {
            let base = scene
                .bridges
                .get(bi)
                .and_then(|x| x.as_ref())
                .ok_or_else(|| format!("bridge {bi}: no static warp"))?;
            let src = |i: usize| DynamicSource {
                pose: plan.poses[set.cameras[i]],
                image: &set.rgb[i],
                range: &depth[i].range,
                dynamic_mask: Some(&set.masks[i]),
                depth_confidence: Some(&depth[i].confidence),
            };
            warp.overlay_sources(base, &b.pose, plan.erp, &[src(a), src(z)])
                .map(|v| (bi, v))
                .map_err(|e| format!("bridge {bi}: {e}"))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use crate::depth::DepthInputs;
    use crate::geometry::{Erp, Pose};
    use crate::method::{MethodConfig, Profile};
    use glam::DVec3;

    /// A depth provider that says 10 m everywhere and counts its calls.
    struct Flat(std::sync::atomic::AtomicUsize);

    impl DepthProvider for Flat {
        fn name(&self) -> String {
            "flat".into()
        }
        fn estimate_with_confidence(
            &self,
            inputs: &DepthInputs,
        ) -> Result<Vec<DepthMap>, crate::depth::DepthError> {
            self.0.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
            Ok(inputs
                .cameras
                .iter()
                .map(|c| {
                    let (w, h) = (c.image.width, c.image.height);
                    let mut range = ImageF32::new(w, h, 1);
                    range.data.iter_mut().for_each(|r| *r = 10.0);
                    let mut confidence = ImageF32::new(w, h, 1);
                    confidence.data.iter_mut().for_each(|r| *r = 1.0);
                    DepthMap { range, confidence }
                })
                .collect())
        }
    }

    fn plan() -> Arc<RigPlan> {
        let mut m = MethodConfig::profile(Profile::Ci);
        m.view_size = 8;
        let poses = vec![
            Pose::look_along(DVec3::new(0.0, 0.0, 2.0), DVec3::X),
            Pose::look_along(DVec3::new(10.0, 0.0, 2.0), DVec3::X),
        ];
        Arc::new(RigPlan::new(poses, Erp::new(32, 16), Some(2.0), &m, true).unwrap())
    }

    fn set(level: f32) -> SetImages {
        let mut rgb = ImageF32::new(32, 16, 3);
        for (i, v) in rgb.data.iter_mut().enumerate() {
            *v = (level + 0.1 * ((i % 7) as f32 / 7.0)).min(1.0);
        }
        SetImages {
            cameras: vec![0, 1],
            rgb: vec![rgb.clone(), rgb],
            masks: vec![ImageF32::new(32, 16, 1); 2],
            time: 0.0,
        }
    }

    /// A cache of 3 background frames and 4 changed sets to a rebuild, refreshed every
    /// `refresh_s`, with a counting flat depth.
    fn cache_every(refresh_s: f64) -> (StaticCache, Arc<Flat>, Arc<dyn DepthProvider>) {
        let flat = Arc::new(Flat(Default::default()));
        let cfg = StaticSceneConfig {
            frames: 3,
            refresh_s,
            change_threshold: 0.08,
            change_sets: 4,
            background_thread: false,
            ..StaticSceneConfig::default()
        };
        (StaticCache::new(cfg, 2), flat.clone(), flat)
    }

    #[test]
    fn a_refresh_period_of_zero_rebuilds_only_on_change() {
        // `static_refresh_s: 0`: no scheduled rebuild however long the stream, one on a
        // lasting change of the background
        let plan = plan();
        let (mut cache, flat, depth) = cache_every(0.0);
        let warp = DepthWarpSynthesizer::default();
        let ms = 1_000_000i64;
        // 10 minutes of an unchanged background at 10 fps
        for k in 0..6000 {
            cache.observe(&plan, &set(0.3), k * 100 * ms, &depth, Some(&warp));
        }
        assert_eq!(cache.current().unwrap().generation, 1);
        assert_eq!(flat.0.load(std::sync::atomic::Ordering::Relaxed), 1);
        for k in 6000..6004 {
            cache.observe(&plan, &set(0.6), k * 100 * ms, &depth, Some(&warp));
        }
        let changed = cache.current().unwrap();
        assert_eq!(changed.generation, 2);
        assert!(
            changed.reason.starts_with("background changed"),
            "{}",
            changed.reason
        );
    }

    #[test]
    fn the_static_scene_is_built_once_and_again_only_when_due() {
        let plan = plan();
        let (mut cache, flat, depth) = cache_every(10.0);
        let warp = DepthWarpSynthesizer::default();
        let calls = || flat.0.load(std::sync::atomic::Ordering::Relaxed);
        let ms = 1_000_000i64;
        // warm-up: nothing before 3 frames per camera
        for k in 0..2 {
            cache.observe(&plan, &set(0.3), k * 100 * ms, &depth, Some(&warp));
            assert!(cache.current().is_none());
        }
        cache.observe(&plan, &set(0.3), 200 * ms, &depth, Some(&warp));
        let first = cache.current().unwrap();
        assert_eq!((first.generation, calls()), (1, 1));
        assert_eq!(first.reason, "first frames");
        assert_eq!((first.from_stamp_ns, first.to_stamp_ns), (0, 200 * ms));
        assert_eq!(first.bridges.iter().flatten().count(), plan.bridges.len());
        // the same background: reused, however many sets
        for k in 3..40 {
            cache.observe(&plan, &set(0.3), k * 100 * ms, &depth, Some(&warp));
        }
        assert_eq!(cache.current().unwrap().generation, 1);
        assert_eq!(calls(), 1, "no depth per set");
        // a lasting change of light: rebuilt after `change_sets` changed sets, not before
        for k in 40..43 {
            cache.observe(&plan, &set(0.6), k * 100 * ms, &depth, Some(&warp));
            assert_eq!(cache.current().unwrap().generation, 1, "set {k}");
        }
        cache.observe(&plan, &set(0.6), 4300 * ms, &depth, Some(&warp));
        let second = cache.current().unwrap();
        assert_eq!(second.generation, 2);
        assert!(
            second.reason.starts_with("background changed"),
            "{}",
            second.reason
        );
        assert!(
            (second.backgrounds[0].data[0] - 0.6).abs() < 1e-6,
            "the new light"
        );
        // the schedule: 10 s of stream after the newest background frame
        for k in 44..143 {
            cache.observe(&plan, &set(0.6), k * 100 * ms, &depth, Some(&warp));
        }
        assert_eq!(cache.current().unwrap().generation, 2);
        cache.observe(&plan, &set(0.6), 14_300 * ms, &depth, Some(&warp));
        let third = cache.current().unwrap();
        assert_eq!((third.generation, third.reason.as_str()), (3, "scheduled"));
        assert_eq!(calls(), 3);
    }

    #[test]
    fn a_set_from_the_static_scene_has_its_moving_things_only() {
        let plan = plan();
        let depth: Arc<dyn DepthProvider> = Arc::new(Flat(Default::default()));
        let warp = DepthWarpSynthesizer::default();
        let cfg = StaticSceneConfig {
            frames: 1,
            background_thread: false,
            ..StaticSceneConfig::default()
        };
        let mut cache = StaticCache::new(cfg, 2);
        cache.observe(&plan, &set(0.3), 0, &depth, Some(&warp));
        let scene = cache.current().unwrap();
        // a red agent in camera 0 over rows 6..9 of columns 14..18
        let mut s = set(0.3);
        for v in 6..9 {
            for u in 14..18 {
                s.masks[0].data[v * 32 + u] = 1.0;
                s.rgb[0].data[3 * (v * 32 + u)..3 * (v * 32 + u) + 3]
                    .copy_from_slice(&[1.0, 0.0, 0.0]);
            }
        }
        let d = set_depth_from_static(&plan, &scene, &s);
        assert_eq!(d.len(), 2);
        assert_eq!(
            d[1].range.data, scene.depth[1].range.data,
            "camera 1 is static"
        );
        assert_eq!(
            d[0].confidence.data[7 * 32 + 15],
            0.0,
            "the agent is not matched"
        );
        let bridges = set_bridges_from_static(&plan, &scene, &s, &d, &warp).unwrap();
        assert_eq!(bridges.len(), plan.bridges.len());
        // the agent is in some bridge, the background elsewhere unchanged
        let reddest = bridges
            .iter()
            .map(|(_, b)| {
                (0..32 * 16)
                    .map(|i| b.image.data[3 * i] - b.image.data[3 * i + 1])
                    .fold(f32::MIN, f32::max)
            })
            .fold(f32::MIN, f32::max);
        assert!(reddest > 0.3, "the agent appears in a bridge ({reddest})");
        // a set of one camera: only the bridges with both endpoints (none)
        let one = SetImages {
            cameras: vec![1],
            rgb: vec![s.rgb[1].clone()],
            masks: vec![s.masks[1].clone()],
            time: 0.0,
        };
        let d1 = set_depth_from_static(&plan, &scene, &one);
        assert!(set_bridges_from_static(&plan, &scene, &one, &d1, &warp)
            .unwrap()
            .is_empty());
    }
}
