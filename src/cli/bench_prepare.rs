//! `stitch4d bench-prepare`: what one frame set costs the bridge node (depth and bridges),
//! with the rig's static scene and with the stereo and warp of every set, side by side in
//! one run; the "bridge work per set" target of issue 30 is checked here, not by a timed
//! unit test.

use std::path::PathBuf;
use std::sync::Arc;
use std::time::Instant;

use anyhow::Context as _;
use serde::Serialize;

use crate::depth::SphericalSweepStereo;
use crate::method::{read_scene, MethodConfig, MethodKind, Profile};
use crate::metrics::psnr;
use crate::nodes::bridge::{
    BridgeStageConfig, PreparedSet, SetPreparer, SetSync, StageEvent, SyncEvent, SyncedSet,
    Synthesizer, DEFAULT_WARMUP_BYTES,
};
use crate::nodes::ingest::{CameraIngest, IngestConfig};
use crate::nodes::latency::LatencyWindow;
use crate::nodes::static_scene::StaticSceneConfig;
use crate::sync::SyncConfig;

/// Time the bridge node's preparation of each frame set of a bag (depth and the profile's
/// bridges), two ways in one run: from the rig's static scene (the default: background
/// depth and bridge warps once, then per set only the moving things) and from each set
/// alone (--no-static-scene: stereo and warp of every set). Frames go through ingest
/// (masks) and the ApproximateTime sync first, untimed. Prints a table (per-set median and
/// p99, the static scene's build time) or JSON; also how far the static path's depth and
/// bridges are from the per-set ones (PSNR of the bridge panoramas, median relative range
/// difference on pixels both trust).
///
///   stitch4d bench-prepare bags/intersection_s1.mcap
///   stitch4d bench-prepare long.mcap --profile mini --sets 30 --json
#[derive(clap::Args, Debug)]
#[command(verbatim_doc_comment)]
pub struct Args {
    /// A scene bag or recording (its camera topics only are read).
    pub bag: PathBuf,
    /// Size preset of the method (bridges per segment).
    #[arg(long, value_enum, default_value = "mini")]
    pub profile: Profile,
    /// Sets to prepare (default: every set of the bag).
    #[arg(long)]
    pub sets: Option<usize>,
    /// Frames per camera of the static scene's backgrounds.
    #[arg(long, default_value_t = 5)]
    pub static_frames: usize,
    /// Camera height above the ground (m; default: the bag's /scene/info).
    #[arg(long)]
    pub camera_height: Option<f64>,
    /// Print JSON instead of a table.
    #[arg(long)]
    pub json: bool,
}

#[derive(Serialize)]
struct Mode {
    mode: &'static str,
    sets: usize,
    median_ms: f64,
    p99_ms: f64,
    total_s: f64,
}

#[derive(Serialize)]
struct PrepareBench {
    bag: String,
    width: usize,
    height: usize,
    cameras: usize,
    bridges: usize,
    threads: usize,
    static_build_ms: f64,
    modes: Vec<Mode>,
    speedup_median: f64,
    bridge_psnr_static_vs_per_set_db: f64,
    depth_median_rel_diff: f64,
}

/// Every synchronised set of the bag (ingest masks, ApproximateTime), untimed.
fn synced_sets(
    bag: &std::path::Path,
    limit: Option<usize>,
) -> anyhow::Result<(Vec<SyncedSet>, f64)> {
    let scene = read_scene(bag).with_context(|| format!("reading {}", bag.display()))?;
    let ncam = scene.frames.first().map_or(0, |f| f.cameras.len());
    anyhow::ensure!(ncam > 0, "{}: no camera frames", bag.display());
    let names: Vec<String> = (0..ncam).map(|c| format!("cam{c}")).collect();
    let min_gap = scene
        .frames
        .windows(2)
        .map(|w| w[1].stamp_ns.saturating_sub(w[0].stamp_ns))
        .min()
        .unwrap_or(100_000_000);
    let mut sync = SetSync::new(
        names.clone(),
        SyncConfig {
            inter_message_lower_bound_ms: min_gap as f64 * 0.9e-6,
            max_interval_ms: Some((min_gap as f64 * 0.45e-6).max(1.0)),
            ..SyncConfig::default()
        },
    )?;
    let mut ingest: Vec<CameraIngest> = names
        .iter()
        .enumerate()
        .map(|(index, name)| {
            CameraIngest::new(IngestConfig {
                name: name.clone(),
                index,
                fixed_pose: None,
                masks: None,
                mask_max_width: crate::nodes::ingest::DEFAULT_MASK_MAX_WIDTH,
                max_stamp_jump_s: crate::ingest::DEFAULT_MAX_STAMP_JUMP_S,
            })
        })
        .collect();
    let mut sets = Vec::new();
    let height = scene.info.camera_height_m;
    for fs in scene.frames {
        for cam in fs.cameras {
            let Some(ing) = ingest.get_mut(cam.camera) else {
                continue;
            };
            for fr in ing.push(fs.stamp_ns as i64, cam.rgb, Some(cam.pose))? {
                for ev in sync.push(fr) {
                    if let SyncEvent::Set(s) = ev {
                        sets.push(s);
                    }
                }
            }
        }
        if limit.is_some_and(|n| sets.len() >= n) {
            break;
        }
    }
    for ev in sync.finish() {
        if let SyncEvent::Set(s) = ev {
            sets.push(s);
        }
    }
    if let Some(n) = limit {
        sets.truncate(n);
    }
    Ok((sets, height))
}

/// Prepares `sets` one by one; returns the prepared sets and each one's time (ms), and the
/// time the preparer spent before the first set came out (the static scene's build).
fn prepare_all(
    cfg: BridgeStageConfig,
    sets: &[SyncedSet],
) -> anyhow::Result<(Vec<PreparedSet>, Vec<f64>, f64)> {
    let synth = cfg.method.synthesizer();
    let statics = cfg.static_scene.enabled;
    let mut prep = SetPreparer::new(
        cfg,
        Arc::new(SphericalSweepStereo::default()),
        Synthesizer::Warp(synth),
    );
    let (mut out, mut times, mut warmup_ms) = (Vec::new(), Vec::new(), 0.0);
    for s in sets {
        let t = Instant::now();
        let ev = prep.push(s.clone());
        let ms = t.elapsed().as_secs_f64() * 1e3;
        let done: Vec<PreparedSet> = ev
            .into_iter()
            .filter_map(|e| match e {
                StageEvent::Set(p) => Some(*p),
                StageEvent::Lost(m) => {
                    tracing::warn!("{m}");
                    None
                }
            })
            .collect();
        // with the static scene, the set that completes the warm-up pays for its build
        // and for the sets that waited: what comes before the first single set is warm-up
        if done.len() == 1 && (!statics || !out.is_empty()) {
            times.push(ms);
        } else {
            warmup_ms += ms;
        }
        out.extend(done);
    }
    for e in prep.finish() {
        if let StageEvent::Set(p) = e {
            out.push(*p);
        }
    }
    Ok((out, times, warmup_ms))
}

pub fn run(a: Args) -> anyhow::Result<()> {
    anyhow::ensure!(a.static_frames >= 1, "--static-frames must be ≥ 1");
    let (sets, bag_height) = synced_sets(&a.bag, a.sets)?;
    anyhow::ensure!(
        sets.len() > a.static_frames,
        "{} sets: more than --static-frames ({}) are needed to time sets after the warm-up",
        sets.len(),
        a.static_frames
    );
    let first = &sets[0].members[0].rgb;
    let (w, h) = (first.width, first.height);
    let cameras = sets[0].members.len();
    let height = a.camera_height.or((bag_height > 0.0).then_some(bag_height));
    let cfg = |enabled: bool| BridgeStageConfig {
        cameras: (0..cameras).map(|c| format!("cam{c}")).collect(),
        sync: SyncConfig::default(),
        method: MethodConfig::profile(a.profile),
        with_bridges: MethodKind::Stitch4d.uses_bridges(),
        camera_height_m: height,
        static_scene: StaticSceneConfig {
            enabled,
            frames: a.static_frames,
            refresh_s: 0.0,
            background_thread: false,
            ..StaticSceneConfig::default()
        },
        warmup_bytes: DEFAULT_WARMUP_BYTES,
    };
    let t = Instant::now();
    let (fast, fast_ms, build_ms) = prepare_all(cfg(true), &sets)?;
    let fast_total = t.elapsed().as_secs_f64();
    let t = Instant::now();
    let (slow, slow_ms, _) = prepare_all(cfg(false), &sets)?;
    let slow_total = t.elapsed().as_secs_f64();
    let mode = |mode, times: &[f64], total_s| {
        let mut win = LatencyWindow::default();
        times.iter().for_each(|t| win.push(*t));
        Mode {
            mode,
            sets: times.len(),
            median_ms: win.p50(),
            p99_ms: win.p99(),
            total_s,
        }
    };
    // how far the static path is from the per-set one, set by set
    let (mut psnrs, mut rel) = (Vec::new(), Vec::new());
    for (f, s) in fast.iter().zip(&slow) {
        for ((_, a), (_, b)) in f.bridges.iter().zip(&s.bridges) {
            if let Ok(p) = psnr(&a.image, &b.image) {
                psnrs.push(p);
            }
        }
        for (da, db) in f.depth.iter().zip(&s.depth) {
            for i in 0..da.range.data.len() {
                let (x, y) = (da.range.data[i], db.range.data[i]);
                if da.confidence.data[i] > 0.5
                    && db.confidence.data[i] > 0.5
                    && x.is_finite()
                    && y.is_finite()
                    && y > 0.0
                {
                    rel.push(((x - y).abs() / y) as f64);
                }
            }
        }
    }
    rel.sort_by(f64::total_cmp);
    let modes = vec![
        mode("static scene (default)", &fast_ms, fast_total),
        mode("per set (--no-static-scene)", &slow_ms, slow_total),
    ];
    let b = PrepareBench {
        bag: a.bag.display().to_string(),
        width: w,
        height: h,
        cameras,
        bridges: fast.first().map_or(0, |s| s.bridges.len()),
        threads: rayon::current_num_threads(),
        static_build_ms: build_ms,
        speedup_median: modes[1].median_ms / modes[0].median_ms.max(1e-9),
        modes,
        bridge_psnr_static_vs_per_set_db: if psnrs.is_empty() {
            f64::NAN
        } else {
            psnrs.iter().sum::<f64>() / psnrs.len() as f64
        },
        depth_median_rel_diff: rel.get(rel.len() / 2).copied().unwrap_or(f64::NAN),
    };
    if a.json {
        println!("{}", serde_json::to_string(&b)?);
        return Ok(());
    }
    println!(
        "{}: {}x{}, {} cameras, {} bridges per set, {} threads",
        b.bag, b.width, b.height, b.cameras, b.bridges, b.threads
    );
    println!(
        "{:<30} {:>6} {:>11} {:>9} {:>9}",
        "mode", "sets", "median ms", "p99 ms", "total s"
    );
    for m in &b.modes {
        println!(
            "{:<30} {:>6} {:>11.1} {:>9.1} {:>9.1}",
            m.mode, m.sets, m.median_ms, m.p99_ms, m.total_s
        );
    }
    println!(
        "static scene: built once in {:.0} ms (warm-up, then reused); per-set median {:.0}× faster",
        b.static_build_ms, b.speedup_median
    );
    println!(
        "static vs per-set: bridge panoramas {:.2} dB PSNR apart, trusted depth median relative difference {:.3}",
        b.bridge_psnr_static_vs_per_set_db, b.depth_median_rel_diff
    );
    Ok(())
}
