//! `stitch4d bench-ingest`: what one frame costs the ingest node, stage by stage, and the
//! headroom over a camera network's frame rate; checked here, not by a timed unit test.

use std::time::Instant;

use serde::Serialize;

use crate::msgs::convert::rgb8_image;
use crate::msgs::std_msgs::Header;
use crate::msgs::stitch4d::CameraFrame as CameraFrameMsg;
use crate::msgs::RosMessage;
use crate::nodes::frame_msgs::{camera_frame_from_msg, camera_frame_msg};
use crate::nodes::ingest::{CameraIngest, IngestConfig};
use crate::scene::{Scene, SceneParams};

/// Time the ingest node's work on one camera's frames of a generated scene.
///
/// Per frame: decoding the camera's sensor_msgs/Image (rgb8), validation and the causal
/// dynamic mask (CameraIngest), encoding the outgoing stitch4d/msg/CameraFrame to CDR, and
/// decoding it again as the bridge node does. DDS transfer is not included. Prints a table
/// (median and fastest over the frames after the first three, whose masks wait) or JSON.
/// The headroom is the frames per second this host ingests (one frame at a time), over
/// --cameras × --fps (all ingest nodes on this host); the target is ≥ 2.
///
///   stitch4d bench-ingest                       # 1024×512, 2 cameras at 10 fps
///   stitch4d bench-ingest --erp-width 256 --json
#[derive(clap::Args, Debug)]
#[command(verbatim_doc_comment)]
pub struct Args {
    /// Panorama width (height = width / 2).
    #[arg(long, default_value_t = 1024)]
    pub erp_width: usize,
    /// Frames to push (≥ 4; the first three are not timed).
    #[arg(long, default_value_t = 12)]
    pub frames: usize,
    /// Cameras of the network (all ingested on this host).
    #[arg(long, default_value_t = 2)]
    pub cameras: usize,
    /// Frame rate of each camera.
    #[arg(long, default_value_t = 10.0)]
    pub fps: f64,
    /// Widest panorama the masks are estimated at (`stitch4d ingest --mask-max-width`;
    /// 0: full resolution).
    #[arg(long, default_value_t = crate::nodes::ingest::DEFAULT_MASK_MAX_WIDTH)]
    pub mask_max_width: usize,
    /// Print JSON instead of a table.
    #[arg(long)]
    pub json: bool,
}

#[derive(Serialize)]
struct Stage {
    stage: &'static str,
    median_ms: f64,
    min_ms: f64,
}

#[derive(Serialize)]
struct IngestBench {
    width: usize,
    height: usize,
    /// Width the masks were estimated at.
    mask_width: usize,
    threads: usize,
    frames_timed: usize,
    stages: Vec<Stage>,
    frame_ms: f64,
    capacity_fps: f64,
    demand_fps: f64,
    headroom: f64,
    camera_frame_bytes: usize,
}

fn stats(stage: &'static str, mut v: Vec<f64>) -> Stage {
    v.sort_by(f64::total_cmp);
    Stage {
        stage,
        median_ms: v[v.len() / 2] * 1e3,
        min_ms: v[0] * 1e3,
    }
}

pub fn run(a: Args) -> anyhow::Result<()> {
    if a.erp_width < 16 || a.frames < 4 || a.cameras == 0 || !(a.fps.is_finite() && a.fps > 0.0) {
        anyhow::bail!("--erp-width ≥ 16, --frames ≥ 4, --cameras ≥ 1 and --fps > 0 are required");
    }
    let params = SceneParams {
        erp_width: a.erp_width,
        erp_height: a.erp_width / 2,
        supersample: 1,
        frames: a.frames,
        ..SceneParams::default()
    };
    params.validate()?;
    let scene = Scene::new(&params);
    let pose = scene.camera_poses()[0];
    let msgs: Vec<_> = (0..a.frames)
        .map(|f| {
            let r = scene.render_erp(&pose, scene.frame_time(f), params.erp(), 1);
            rgb8_image(Header::new(f as u64 * 100_000_000, "cam0"), &r.rgb)
        })
        .collect::<Result<_, _>>()?;
    let mut ingest = CameraIngest::new(IngestConfig {
        name: "cam0".into(),
        index: 0,
        fixed_pose: Some(pose),
        masks: None,
        mask_max_width: a.mask_max_width,
        max_stamp_jump_s: crate::ingest::DEFAULT_MAX_STAMP_JUMP_S,
    });
    let (mut t_ingest, mut t_enc, mut t_dec) = (vec![], vec![], vec![]);
    let mut bytes = 0;
    for (f, m) in msgs.iter().enumerate() {
        let t0 = Instant::now();
        let ready = ingest.push_image(m.header.stamp.to_nanos() as i64, m, None)?;
        let dt = t0.elapsed().as_secs_f64();
        let timed = f >= 3;
        if timed {
            t_ingest.push(dt);
        }
        for fr in ready {
            let t0 = Instant::now();
            let enc = camera_frame_msg(&fr, "cam0")
                .map_err(anyhow::Error::msg)?
                .encode();
            let de = t0.elapsed().as_secs_f64();
            let t0 = Instant::now();
            let back = CameraFrameMsg::decode(&enc)?;
            let frame = camera_frame_from_msg(&back).map_err(anyhow::Error::msg)?;
            std::hint::black_box(&frame);
            let dd = t0.elapsed().as_secs_f64();
            if timed {
                t_enc.push(de);
                t_dec.push(dd);
            }
            bytes = enc.len();
        }
    }
    let stages = vec![
        stats("decode + validate + mask", t_ingest),
        stats("encode CameraFrame", t_enc),
        stats("decode CameraFrame (bridge)", t_dec),
    ];
    let frame_ms: f64 = stages.iter().map(|s| s.median_ms).sum();
    let capacity_fps = 1e3 / frame_ms;
    let demand_fps = a.cameras as f64 * a.fps;
    let b = IngestBench {
        width: params.erp_width,
        height: params.erp_height,
        mask_width: params.erp_width
            / crate::nodes::ingest::mask_factor(
                params.erp_width,
                params.erp_height,
                a.mask_max_width,
            ),
        threads: rayon::current_num_threads(),
        frames_timed: a.frames - 3,
        stages,
        frame_ms,
        capacity_fps,
        demand_fps,
        headroom: capacity_fps / demand_fps,
        camera_frame_bytes: bytes,
    };
    if a.json {
        println!("{}", serde_json::to_string(&b)?);
        return Ok(());
    }
    println!(
        "ingest, {}x{} rgb8 (masks at {} wide), {} threads, {} timed frames; CameraFrame {} KB",
        b.width,
        b.height,
        b.mask_width,
        b.threads,
        b.frames_timed,
        b.camera_frame_bytes / 1024
    );
    println!("{:<30} {:>10} {:>10}", "stage", "median ms", "min ms");
    for s in &b.stages {
        println!("{:<30} {:>10.1} {:>10.1}", s.stage, s.median_ms, s.min_ms);
    }
    println!(
        "{:.1} ms a frame → {:.1} frames/s on this host; {} cameras × {} fps = {:.0} frames/s: headroom {:.2}× ({})",
        b.frame_ms,
        b.capacity_fps,
        a.cameras,
        a.fps,
        b.demand_fps,
        b.headroom,
        if b.headroom >= 2.0 { "target ≥ 2× met" } else { "target ≥ 2× MISSED" }
    );
    Ok(())
}
