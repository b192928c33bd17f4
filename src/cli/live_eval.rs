//! `stitch4d live-eval BAG`: the demo's render client. It scores a running reconstruction
//! node over DDS at clock checkpoints (`eval::live` says what is asked and how it is
//! scored) and writes the anytime report.

use std::collections::{BTreeMap, HashMap};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::Context as _;
use serde::Serialize;

use crate::eval::live::{
    anytime_points, score_checkpoint, CheckpointRequests, LiveViews, NodeState,
};
use crate::eval::online::{AnytimePoint, OnlineReport};
use crate::eval::protocol::{flat_mean_colour, load_lpips, Condition, FLAT_MEAN_COLOUR};
use crate::img::ImageF32;
use crate::method::{MethodKind, Profile};
use crate::msgs::convert::image_to_rgb;
use crate::msgs::stitch4d::{ReconStatus, RenderRequest, RenderResult};
use crate::nodes::runtime::install_stop_signals;
use crate::ros::{self, wire::Wire};

/// Scores a running reconstruction node from outside, as a user on the ROS graph sees
/// it: at each --checkpoints second (after this client starts) it reads the node's last
/// /stitch4d/status, asks /stitch4d/render_request for every evaluation view of the bag's
/// frames inside the node's window, scores the answers on /stitch4d/render_result against
/// the bag's ground truth (PSNR, SSIM, LPIPS with --lpips-weights), and after the last
/// checkpoint writes the anytime report to --out and exits: live.md (tables), live.json,
/// anytime.png (PSNR against time) and sheets/live_{trajectory,seen}.png (render | truth |
/// error of the last checkpoint). The bag's evaluation views are ground truth: read here,
/// by the observer; the nodes never see them.
///
/// `stitch4d launch` starts it with the replay for a config with a `demo:` section
/// (launch_configs/demo.yaml). By hand, next to a running suite:
///
///   stitch4d live-eval bags/intersection_s1.mcap --checkpoints 30,60,120 --out out/live
#[derive(clap::Args, Debug)]
#[command(verbatim_doc_comment)]
pub struct Args {
    /// Scene bag being replayed into the suite (its evaluation views are the ground truth).
    pub bag: PathBuf,
    /// Seconds after the start at which the node is scored (comma-separated).
    #[arg(long, value_delimiter = ',', default_values_t = [20.0, 40.0, 80.0, 120.0, 160.0])]
    pub checkpoints: Vec<f64>,
    /// Report directory.
    #[arg(long, default_value = "out/demo")]
    pub out: PathBuf,
    /// LPIPS weights (safetensors; default: $STITCH4D_LPIPS_WEIGHTS, else the copy shipped
    /// in the repository, weights/lpips_alex_v0.1.safetensors).
    #[arg(long)]
    pub lpips_weights: Option<PathBuf>,
    /// The node's method and settings preset (for the report's labels only).
    #[arg(long, value_enum, default_value = "stitch4d")]
    pub method: MethodKind,
    #[arg(long, value_enum, default_value = "ci")]
    pub profile: Profile,
    /// The replay's speed factor (for the report's labels only).
    #[arg(long, default_value_t = 1.0)]
    pub rate: f64,
    /// Requests in flight at most (keep it below the node's render queue).
    #[arg(long, default_value_t = 8)]
    pub in_flight: usize,
    /// Seconds to wait for one answer before counting it lost.
    #[arg(long, default_value_t = 10.0)]
    pub request_timeout: f64,
    /// Seconds a checkpoint waits for the node's first status when none was heard yet
    /// (the node publishes it at 1 Hz).
    #[arg(long, default_value_t = 10.0)]
    pub status_timeout: f64,
    /// Contact-sheet rows per condition.
    #[arg(long, default_value_t = 6)]
    pub sheet_views: usize,
    #[command(flatten)]
    pub dds: crate::ros::DdsConfig,
}

/// live.json.
#[derive(Serialize)]
struct LiveReport {
    bag: String,
    method: String,
    profile: String,
    replay_rate: f64,
    checkpoints_s: Vec<f64>,
    lpips: bool,
    anytime: Vec<AnytimePoint>,
    requests: Vec<CheckpointRequests>,
}

fn node_state(s: &ReconStatus) -> NodeState {
    NodeState {
        step: s.step,
        gaussians: s.gaussians,
        frames_received: s.frames_received,
        frames_trained: s.frames_trained,
        frames_dropped: s.frames_dropped,
        frames_in_window: s.frames_in_window,
        window_start_ns: s.window_start.to_nanos(),
        window_end_ns: s.window_end.to_nanos(),
        latency_ms: s.latency_ms,
        model_latency_ms: [s.model_p50_ms, s.model_p99_ms],
        render_latency_ms: [s.render_p50_ms, s.render_p99_ms],
        step_ms: s.step_ms,
    }
}

/// The DDS side: requests out, results and status in.
struct Client {
    requests: ros2_client::Publisher<Wire<RenderRequest>>,
    results: ros2_client::Subscription<ros::wire::RawBody>,
    status: ros2_client::Subscription<ros::wire::RawBody>,
    malformed: AtomicU64,
    last_status: Option<NodeState>,
}

impl Client {
    fn poll_status(&mut self) {
        let all = ros::take_all::<ReconStatus>(&self.status, ros::STATUS_TOPIC, &self.malformed);
        if let Some(s) = all.last() {
            self.last_status = Some(node_state(s));
        }
    }

    /// Asks for `wanted` views (at most `in_flight` outstanding) and collects the answers.
    fn ask(
        &mut self,
        views: &LiveViews,
        wanted: &[usize],
        id_base: u64,
        a: &Args,
        stop: &AtomicBool,
    ) -> anyhow::Result<(BTreeMap<usize, ImageF32>, CheckpointRequests)> {
        let mut req = CheckpointRequests {
            asked: wanted.len(),
            model_steps: (u64::MAX, 0),
            ..CheckpointRequests::default()
        };
        let mut renders = BTreeMap::new();
        let mut pending: HashMap<u64, (usize, Instant)> = HashMap::new();
        let timeout = Duration::from_secs_f64(a.request_timeout);
        let t0 = Instant::now();
        let mut next = 0usize;
        while (next < wanted.len() || !pending.is_empty()) && !stop.load(Ordering::Relaxed) {
            while next < wanted.len() && pending.len() < a.in_flight.max(1) {
                let id = id_base + next as u64;
                self.requests
                    .publish(Wire(views.request(wanted[next], id)))
                    .map_err(|e| anyhow::anyhow!("publishing a render request: {e}"))?;
                pending.insert(id, (wanted[next], Instant::now()));
                next += 1;
            }
            let answers = ros::take_all::<RenderResult>(
                &self.results,
                ros::RENDER_RESULT_TOPIC,
                &self.malformed,
            );
            for r in answers {
                let Some((view, _)) = pending.remove(&r.id) else {
                    continue; // an earlier checkpoint's late answer
                };
                if r.status != RenderResult::STATUS_OK {
                    req.refuse(r.status, r.message.clone());
                    continue;
                }
                match image_to_rgb(&r.image) {
                    Ok(img) => {
                        req.answered_ok += 1;
                        req.model_steps.0 = req.model_steps.0.min(r.model_step);
                        req.model_steps.1 = req.model_steps.1.max(r.model_step);
                        renders.insert(view, img);
                    }
                    Err(e) => {
                        req.refused_count += 1;
                        if req.refused.len() < 5 {
                            req.refused
                                .push((r.status, format!("undecodable image: {e}")));
                        }
                    }
                }
            }
            pending.retain(|_, (_, sent)| {
                let keep = sent.elapsed() < timeout;
                if !keep {
                    req.lost += 1;
                }
                keep
            });
            self.poll_status();
            std::thread::sleep(Duration::from_millis(2));
        }
        if req.answered_ok == 0 {
            req.model_steps = (0, 0);
        }
        req.duration_s = t0.elapsed().as_secs_f64();
        Ok((renders, req))
    }
}

pub fn run(a: Args) -> anyhow::Result<()> {
    let mut checkpoints = a.checkpoints.clone();
    if checkpoints.is_empty() || checkpoints.iter().any(|c| !(c.is_finite() && *c >= 0.0)) {
        anyhow::bail!("--checkpoints must be ≥ 0 s each, at least one");
    }
    checkpoints.sort_by(f64::total_cmp);
    checkpoints.dedup();
    for (name, v) in [
        ("--request-timeout", a.request_timeout),
        ("--status-timeout", a.status_timeout),
    ] {
        if !(v.is_finite() && v > 0.0) {
            anyhow::bail!("{name} {v} must be > 0");
        }
    }
    let t0 = Instant::now();
    let views = LiveViews::read(&a.bag)
        .with_context(|| format!("reading the evaluation views of {}", a.bag.display()))?;
    let (lpips, _) = load_lpips(a.lpips_weights.as_deref());
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;

    let ctx = ros::context(&a.dds)?;
    let mut node = ros::node(&ctx, "live_eval")?;
    let qos = ros::reliable_qos(16);
    let mut client = Client {
        requests: ros::publisher::<RenderRequest>(&mut node, ros::RENDER_REQUEST_TOPIC, &qos)?,
        results: ros::subscription::<RenderResult>(&mut node, ros::RENDER_RESULT_TOPIC, &qos)?,
        status: ros::subscription::<ReconStatus>(
            &mut node,
            ros::STATUS_TOPIC,
            &ros::reliable_qos(4),
        )?,
        malformed: AtomicU64::new(0),
        last_status: None,
    };
    // the scores, for viewers (`stitch4d view`'s status panel) and `ros2 topic echo`
    let diag_pub = ros::publisher::<crate::msgs::diagnostic_msgs::DiagnosticArray>(
        &mut node,
        ros::DIAGNOSTICS_TOPIC,
        &ros::reliable_qos(4),
    )?;
    let stop = Arc::new(AtomicBool::new(false));
    install_stop_signals(&stop);
    let method = crate::launch::value_name(&a.method);
    tracing::info!(
        "live evaluation of {} ({} evaluation views over {} frames) at {:?} s",
        a.bag.display(),
        views.evals.len(),
        views.stamps_ns.len(),
        checkpoints
    );
    let mut anytime = Vec::new();
    let mut requests = Vec::new();
    let mut last_renders = BTreeMap::new();
    for (ci, &c) in checkpoints.iter().enumerate() {
        while t0.elapsed().as_secs_f64() < c {
            if stop.load(Ordering::Relaxed) {
                anyhow::bail!("stopped before the checkpoint at {c} s; no report written");
            }
            client.poll_status();
            // answers of an earlier checkpoint arriving late are dropped here
            let _ = ros::take_all::<RenderResult>(
                &client.results,
                ros::RENDER_RESULT_TOPIC,
                &client.malformed,
            );
            std::thread::sleep(Duration::from_millis(50));
        }
        client.poll_status();
        let waited = Instant::now();
        while client.last_status.is_none()
            && waited.elapsed().as_secs_f64() < a.status_timeout
            && !stop.load(Ordering::Relaxed)
        {
            std::thread::sleep(Duration::from_millis(20));
            client.poll_status();
        }
        if client.last_status.is_none() {
            tracing::warn!(
                "{c} s: no status from the reconstruction node ({} on this domain) within {} s",
                ros::STATUS_TOPIC,
                a.status_timeout
            );
        }
        let node = client.last_status;
        let frames = match node {
            Some(s) if s.frames_in_window > 0 => {
                views.frames_within(s.window_start_ns, s.window_end_ns)
            }
            _ => Vec::new(),
        };
        let wanted = views.views_of(&frames);
        let (renders, mut req) = client.ask(&views, &wanted, (ci as u64 + 1) << 32, &a, &stop)?;
        req.seconds = c;
        req.node = node;
        req.frames = frames.clone();
        let cells = score_checkpoint(&views, &frames, &renders, lpips.as_ref())?;
        let mut points = anytime_points(&views, &method, &req, &cells);
        // The floor on the same answered views: each view's own mean colour.
        let flat: BTreeMap<usize, ImageF32> = renders
            .keys()
            .map(|&v| (v, flat_mean_colour(&views.evals[v].image)))
            .collect();
        let flat_cells = score_checkpoint(&views, &frames, &flat, None)?;
        points.extend(anytime_points(&views, FLAT_MEAN_COLOUR, &req, &flat_cells));
        let psnr = |m: &Option<crate::eval::protocol::CellMetrics>| {
            m.as_ref()
                .map_or("-".into(), |m| format!("{:.2} dB", m.psnr))
        };
        tracing::info!(
            "{c:.0} s: {} frames in the window's span asked for ({} trained), step {}, {}/{} views answered ({} refused, {} lost); trajectory {}, seen {}",
            frames.len(),
            node.map_or(0, |n| n.frames_trained),
            req.model_steps.1,
            req.answered_ok,
            req.asked,
            req.refused_count,
            req.lost,
            psnr(&cells[0][0].whole),
            psnr(&cells[0][1].whole)
        );
        if let (Some(t), Some(v)) = (&cells[0][0].whole, &cells[0][1].whole) {
            let diag = scores_diagnostic(t.psnr, v.psnr, c);
            if let Err(e) = diag_pub.publish(crate::ros::wire::Wire(diag)) {
                tracing::debug!("scores not published: {e}");
            }
        }
        anytime.extend(points);
        requests.push(req);
        last_renders = renders;
    }

    // the report
    let bag_fps = if views.stamps_ns.len() > 1 {
        let span = (views.stamps_ns[views.stamps_ns.len() - 1] - views.stamps_ns[0]) as f64 / 1e9;
        (views.stamps_ns.len() - 1) as f64 / span.max(1e-9)
    } else {
        0.0
    };
    let table = OnlineReport {
        bag: a.bag.display().to_string(),
        profile: crate::launch::value_name(&a.profile),
        rate_fps: (bag_fps * a.rate * 100.0).round() / 100.0,
        window_s: None,
        checkpoints_s: checkpoints.clone(),
        preprocessing_s: None,
        anytime: anytime.clone(),
    };
    let plot = a.out.join("anytime.png");
    table.plot().render().save_png(&plot)?;
    let mut sheets = Vec::new();
    for cond in Condition::ALL {
        // the views with the most dynamic pixels, then the first (`regions::sheet_picks`)
        let answered: Vec<(&usize, &ImageF32)> = last_renders
            .iter()
            .filter(|(&v, _)| views.evals[v].condition == cond)
            .collect();
        let masks: Vec<Option<&ImageF32>> = answered
            .iter()
            .map(|(&v, _)| views.evals[v].dynamic_mask.as_ref())
            .collect();
        let rows: Vec<(ImageF32, ImageF32)> =
            crate::eval::regions::sheet_picks(&masks, a.sheet_views)
                .into_iter()
                .map(|k| {
                    let (&v, r) = answered[k];
                    (r.clone(), views.evals[v].image.clone())
                })
                .collect();
        if rows.is_empty() {
            continue;
        }
        let rel = format!("sheets/live_{}.png", cond.name());
        crate::eval::report::write_contact_sheet(&a.out.join(&rel), &rows)?;
        sheets.push(rel);
    }
    let report = LiveReport {
        bag: a.bag.display().to_string(),
        method: method.clone(),
        profile: crate::launch::value_name(&a.profile),
        replay_rate: a.rate,
        checkpoints_s: checkpoints,
        lpips: lpips.is_some(),
        anytime,
        requests,
    };
    std::fs::write(
        a.out.join("live.json"),
        serde_json::to_string_pretty(&report)?,
    )?;
    std::fs::write(
        a.out.join("live.md"),
        markdown(&report, &table.to_table(), &sheets),
    )?;
    print!("{}", table.to_table());
    tracing::info!(
        "live report in {} (live.md, live.json, anytime.png, {} sheets)",
        a.out.display(),
        sheets.len()
    );
    Ok(())
}

fn markdown(r: &LiveReport, table: &str, sheets: &[String]) -> String {
    use std::fmt::Write;
    let mut s = String::new();
    let _ = writeln!(s, "# Live evaluation of the node suite\n");
    let _ = writeln!(
        s,
        "`{}` replayed into the suite at {}× (method {}, profile {}); at each checkpoint \
         (seconds after the client started) every evaluation view of the frames in the \
         node's window was requested over DDS and scored against the bag's ground truth. \
         `window`: all frames in the model; `now`: its newest frame with views of the \
         condition. LPIPS {}. Rows `{FLAT_MEAN_COLOUR}`: the same answered views, each \
         replaced by its own mean colour (a floor, not a method; no LPIPS).\n",
        r.bag,
        r.replay_rate,
        r.method,
        r.profile,
        if r.lpips {
            "with the given weights"
        } else {
            "not reported (no weights)"
        }
    );
    let _ = writeln!(s, "```\n{table}```\n");
    let _ = writeln!(
        s,
        "| seconds | frames in the window's span | frames trained | node step | receipt → model p50 / p99 (ms) | receipt → render p50 / p99 (ms) | asked | answered | refused | lost | request time (s) |\n|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"
    );
    for q in &r.requests {
        let _ = writeln!(
            s,
            "| {:.0} | {} | {} | {} | {} | {} | {} | {} | {} | {} | {:.1} |",
            q.seconds,
            q.frames.len(),
            q.node.map_or(0, |n| n.frames_trained),
            q.node.map_or(0, |n| n.step),
            q.node.map_or("-".into(), |n| format!(
                "{:.0} / {:.0}",
                n.model_latency_ms[0], n.model_latency_ms[1]
            )),
            q.node.map_or("-".into(), |n| format!(
                "{:.0} / {:.0}",
                n.render_latency_ms[0], n.render_latency_ms[1]
            )),
            q.asked,
            q.answered_ok,
            q.refused_count,
            q.lost,
            q.duration_s
        );
    }
    let _ = writeln!(s, "\n![anytime PSNR](anytime.png)\n");
    for p in sheets {
        let _ = writeln!(s, "![{p}]({p})\n");
    }
    s
}

/// A checkpoint's scores as `diagnostic_msgs/DiagnosticArray` (read by the viewer:
/// `nodes::viewer::live_psnr`).
fn scores_diagnostic(
    trajectory_db: f64,
    seen_db: f64,
    checkpoint_s: f64,
) -> crate::msgs::diagnostic_msgs::DiagnosticArray {
    use crate::msgs::diagnostic_msgs::{DiagnosticArray, DiagnosticStatus, KeyValue};
    use crate::nodes::viewer::{LIVE_EVAL_DIAGNOSTIC, LIVE_EVAL_KEYS};
    let values = [trajectory_db, seen_db, checkpoint_s]
        .iter()
        .zip(LIVE_EVAL_KEYS)
        .map(|(v, k)| KeyValue {
            key: k.into(),
            value: format!("{v:.4}"),
        })
        .collect();
    DiagnosticArray {
        header: crate::msgs::std_msgs::Header::new(
            crate::nodes::runtime::wall_ns().max(0) as u64,
            "",
        ),
        status: vec![DiagnosticStatus {
            level: DiagnosticStatus::OK,
            name: LIVE_EVAL_DIAGNOSTIC.into(),
            message: format!(
                "trajectory {trajectory_db:.2} dB, seen {seen_db:.2} dB at {checkpoint_s:.0} s"
            ),
            hardware_id: String::new(),
            values,
        }],
    }
}

#[cfg(test)]
mod scores_tests {
    /// What the client publishes is what the viewer reads back.
    #[test]
    fn the_viewer_reads_the_scores_the_client_publishes() {
        let d = super::scores_diagnostic(21.25, 23.5, 80.0);
        let p = crate::nodes::viewer::live_psnr(&d).unwrap();
        assert_eq!((p.trajectory_db, p.seen_db, p.at_s), (21.25, 23.5, 80.0));
        let mut other = d.clone();
        other.status[0].name = "another node".into();
        assert_eq!(crate::nodes::viewer::live_psnr(&other), None);
    }
}
