//! `stitch4d view`: the browser viewer node.

use std::net::TcpListener;
use std::path::PathBuf;
use std::sync::atomic::AtomicU64;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::Context as _;

use crate::msgs::diagnostic_msgs::DiagnosticArray;
use crate::msgs::sensor_msgs::PointCloud2;
use crate::msgs::stitch4d::{ReconStatus, RenderRequest, RenderResult, RigPlan as RigPlanMsg};
use crate::nodes::frame_msgs::rig_plan_from_msg;
use crate::nodes::runtime::{Flow, Runtime};
use crate::nodes::viewer::{
    cloud_message, live_psnr, model_window, rig_message, status_message, LivePsnr, ViewerHub,
    ViewerLimits,
};
use crate::ros;
use crate::ros::wire::Wire;
use crate::settings::ViewNodeSettings;
use crate::web::{Access, WebServer};

/// The browser viewer: a web page of the live 4D scene, from any pose and any time,
/// while it is being built.
///
/// Joins the ROS 2 graph beside the suite and serves a page (default
/// http://127.0.0.1:8080/, loopback only; --bind to change) with the live render —
/// rendered by the reconstruction node through its render requests, sent to the page
/// as JPEG, smaller while the view moves and full size once it rests —, pinhole and
/// 360° modes, orbit/fly controls, buttons for each camera and bridge view, a time
/// slider over the model's window with live and play, a top view of the camera network
/// and the Gaussians, a status panel, and PNG snapshots. Everything the page needs is in
/// the binary: no build step, no network access.
///
/// Security: the page's messages are checked like render requests (size, pose, field
/// of view, time, 60 per second); the WebSocket must come from the viewer's own page
/// (Origin) at its own address (Host); at most --max-clients pages.
///
///   stitch4d view                        # then open http://127.0.0.1:8080/
///   stitch4d launch launch_configs/demo.yaml --viewer
#[derive(clap::Args, Debug)]
#[command(verbatim_doc_comment)]
pub struct Args {
    /// Settings file (YAML with the keys of the flags below, nested as `viewer:` and
    /// `dds:`; `stitch4d launch` writes one); flags given as well win.
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    #[command(flatten)]
    pub node: ViewNodeSettings,
}

/// Points of the Gaussian cloud sent to a page.
const CLOUD_POINTS: usize = 6000;
/// The node loop's idle sleep: a page's view waits at most this long for its request.
const IDLE: Duration = Duration::from_millis(5);

pub fn run(a: Args) -> anyhow::Result<()> {
    let n = a.node;
    let addr = n.validate()?;
    let v = &n.viewer;
    let limits = ViewerLimits {
        max_clients: v.max_clients,
        draft_width: v.draft_width,
        full_width: v.full_width,
        ..Default::default()
    };
    let listener =
        TcpListener::bind(addr).with_context(|| format!("serving the viewer on {addr}"))?;
    let addr = listener.local_addr()?;
    let rt = Runtime::new(IDLE, n.duration).with_signals();
    let stop = rt.stop_flag();
    let ctx = ros::context(&n.dds)?;
    let mut node = ros::node(&ctx, "view")?;
    let qos = ros::reliable_qos(16);
    let requests = ros::publisher::<RenderRequest>(&mut node, ros::RENDER_REQUEST_TOPIC, &qos)?;
    let results = ros::subscription::<RenderResult>(&mut node, ros::RENDER_RESULT_TOPIC, &qos)?;
    let status_sub =
        ros::subscription::<ReconStatus>(&mut node, ros::STATUS_TOPIC, &ros::reliable_qos(4))?;
    let cloud_sub =
        ros::subscription::<PointCloud2>(&mut node, ros::GAUSSIANS_TOPIC, &ros::reliable_qos(1))?;
    let rig_sub =
        ros::subscription::<RigPlanMsg>(&mut node, ros::RIG_PLAN_TOPIC, &ros::latched_qos())?;
    let diag_sub = ros::subscription::<DiagnosticArray>(
        &mut node,
        ros::DIAGNOSTICS_TOPIC,
        &ros::reliable_qos(4),
    )?;
    // request ids of this process: a random base apart from other clients' small ids,
    // below 2^53 so that a page's JavaScript reads them exactly
    let id_base = (1u64 << 52) | ((random_u64() & 0xf_ffff) << 32);
    let hub = Arc::new(Mutex::new(ViewerHub::new(limits, id_base)));
    let web = WebServer::spawn(
        listener,
        Access::for_address(addr, &v.allow_origin),
        hub.clone(),
        stop.clone(),
    )?;
    tracing::info!(
        "viewer on http://{addr}/ — open it in a browser (DDS domain {}, interfaces {:?})",
        n.dds.domain_id,
        n.dds.interfaces
    );
    let malformed = AtomicU64::new(0);
    let mut last_status: Option<(u64, i64)> = None;
    let mut steps_per_s = 0.0;
    let mut psnr: Option<LivePsnr> = None;
    rt.run(|_turn| {
        let now = Instant::now();
        let mut work = Flow::Idle;
        let lock = || hub.lock().unwrap_or_else(|e| e.into_inner());
        for res in ros::take_all::<RenderResult>(&results, ros::RENDER_RESULT_TOPIC, &malformed) {
            lock().result(&res, now);
            work = Flow::Busy;
        }
        for d in ros::take_all::<DiagnosticArray>(&diag_sub, ros::DIAGNOSTICS_TOPIC, &malformed) {
            if let Some(p) = live_psnr(&d) {
                psnr = Some(p);
            }
        }
        for s in ros::take_all::<ReconStatus>(&status_sub, ros::STATUS_TOPIC, &malformed) {
            let stamp = s.header.stamp.to_nanos() as i64;
            if let Some((step0, t0)) = last_status {
                let dt = (stamp - t0) as f64 * 1e-9;
                if dt > 0.0 && s.step >= step0 {
                    steps_per_s = (s.step - step0) as f64 / dt;
                }
            }
            last_status = Some((s.step, stamp));
            let mut h = lock();
            let text = status_message(&s, steps_per_s, psnr, h.clients());
            h.set_status(model_window(&s), text);
        }
        for msg in ros::take_all::<RigPlanMsg>(&rig_sub, ros::RIG_PLAN_TOPIC, &malformed) {
            match rig_plan_from_msg(&msg) {
                Ok(g) => {
                    tracing::info!(
                        "rig: {} cameras, {} bridge views",
                        g.poses.len(),
                        g.bridges.len()
                    );
                    lock().set_rig(rig_message(&g));
                }
                Err(e) => tracing::warn!("rig plan refused: {e}"),
            }
        }
        for c in ros::take_all::<PointCloud2>(&cloud_sub, ros::GAUSSIANS_TOPIC, &malformed) {
            match cloud_message(&c, CLOUD_POINTS) {
                Ok(m) => lock().set_cloud(m),
                Err(e) => tracing::debug!("point cloud not shown: {e}"),
            }
        }
        let due = lock().due(now);
        for req in due {
            work = Flow::Busy;
            if let Err(e) = requests.publish(Wire(req)) {
                tracing::warn!("render request not sent: {e}");
            }
        }
        Ok::<_, anyhow::Error>(work)
    })?;
    web.join();
    tracing::info!("viewer stopped");
    Ok(())
}

/// A random number from the OS's hash seed (std's `RandomState`), for request ids.
fn random_u64() -> u64 {
    use std::hash::{BuildHasher, Hasher};
    let mut h = std::collections::hash_map::RandomState::new().build_hasher();
    h.write_u64(crate::nodes::runtime::wall_ns() as u64);
    h.finish()
}
