//! Owns `stitch4d launch`: the launch config (YAML, every field documented with its
//! default, unknown fields refused), its translation into one process per node, and the
//! supervision of those processes: SIGINT/SIGTERM to the launcher reach every node (a clean
//! stop); a node that exits on its own is reported by name and the others are stopped, and
//! the launch exits non-zero, so a dead node is never silently lost. A config with a
//! `demo:` section also starts a replay of a bag into the cameras' topics (which may end
//! on its own) and the render client `stitch4d live-eval`, whose successful end (report
//! written) ends the launch with success.

use std::path::{Path, PathBuf};
use std::process::{Child, Command};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};

use crate::method::{MethodKind, Profile};
use crate::ros::shm::FramesArgs;
use crate::ros::DdsConfig;
use crate::settings::{
    BridgeNodeSettings, BridgeSettings, CameraSettings, IngestNodeSettings, ReconNodeSettings,
    ReconSettings, ViewNodeSettings, ViewerSettings,
};

/// A whole suite: the cameras (one ingest node each), the bridge node, the
/// reconstruction node.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LaunchConfig {
    /// DDS domain and interfaces for every node (default: domain 0, 127.0.0.1 only).
    #[serde(default)]
    pub dds: DdsConfig,
    /// How node frames travel between ingest, bridge and reconstruction nodes (default
    /// `dds`; `iceoryx2`: shared memory, every node on this host).
    #[serde(default)]
    pub frames: crate::ros::shm::FramesTransport,
    /// iceoryx2 service-name prefix (default `stitch4d`): suites on one host with
    /// different prefixes keep their frames apart.
    #[serde(default = "default_shm_prefix")]
    pub shm_prefix: String,
    /// Size preset of the method's settings (default: the nodes' default, `ci`, the test
    /// preset; the shipped configs for real cameras say `mini`).
    #[serde(default = "default_profile")]
    pub profile: Profile,
    /// Method (default `stitch4d`).
    #[serde(default = "default_method")]
    pub method: MethodKind,
    /// The world frame of the rig: `/tf_static` chains of cameras with a `tf_frame` must
    /// end here (default `world`).
    #[serde(default = "default_world_frame")]
    pub world_frame: String,
    /// The cameras in rig order (at least one; each entry: the keys of
    /// `stitch4d ingest --help`'s camera settings, `settings::CameraSettings`).
    pub cameras: Vec<CameraSettings>,
    /// The bridge node's settings (the keys of `stitch4d bridge --help`,
    /// `settings::BridgeSettings`; every one optional).
    #[serde(default)]
    pub bridge: BridgeSettings,
    /// The reconstruction node's settings (the keys of `stitch4d recon --help`,
    /// `settings::ReconSettings`; every one optional).
    #[serde(default)]
    pub recon: ReconSettings,
    /// Input limits (a JSON file as for `stitch4d --limits`) given to every node (default:
    /// none, the built-in limits; `stitch4d --limits FILE launch …` passes its file on
    /// when the config names none).
    #[serde(default)]
    pub limits: Option<PathBuf>,
    /// The live demo (default: none): a bag replayed into the suite and scored while the
    /// node trains.
    #[serde(default)]
    pub demo: Option<DemoConfig>,
    /// The browser viewer (default: none; `stitch4d launch --viewer` adds it with its
    /// defaults): `stitch4d view` with these settings (the keys of `stitch4d view --help`,
    /// `settings::ViewerSettings`). With a viewer, the demo's client finishing does not
    /// end the launch: the suite stays up for the page until stopped.
    #[serde(default)]
    pub viewer: Option<ViewerSettings>,
}

/// The live demo: `stitch4d replay` publishes the bag's camera topics (the cameras'
/// `image_topic` / `pose_topic`, and `/tf_static` when a camera has a `tf_frame`) and
/// `stitch4d live-eval` scores the reconstruction node against the bag's ground truth at
/// `checkpoints_s`, writes its report to `out` and ends the launch.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DemoConfig {
    /// The scene bag (relative paths from the working directory).
    pub bag: PathBuf,
    /// Replay speed factor (default 1).
    #[serde(default = "default_rate")]
    pub rate: f64,
    /// Seconds the replay waits before its first message, so the nodes have discovered
    /// each other (default 3).
    #[serde(default = "default_delay")]
    pub delay_s: f64,
    /// Seconds after the start at which the node is scored (default 20, 40, 80, 120, 160).
    #[serde(default = "default_checkpoints")]
    pub checkpoints_s: Vec<f64>,
    /// Report directory (default `out/demo`).
    #[serde(default = "default_demo_out")]
    pub out: PathBuf,
    /// LPIPS weights (default: none; `$STITCH4D_LPIPS_WEIGHTS` when set; a missing file is
    /// a warning and LPIPS is reported as absent).
    #[serde(default)]
    pub lpips_weights: Option<PathBuf>,
    /// Replay the bag this many times as one stream, each pass restamped after the
    /// previous (`stitch4d replay --loop --restamp --passes N`; default: once). For
    /// long-stream runs and soaks from a short bag.
    #[serde(default)]
    pub loop_passes: Option<u64>,
    /// Start the scoring client `stitch4d live-eval` (default true). Off: the suite runs
    /// on the replay until stopped (soak runs, `stitch4d bench-live --soak`); a looped
    /// bag's later passes have no ground truth at their stamps.
    #[serde(default = "default_true")]
    pub score: bool,
}

fn default_true() -> bool {
    true
}

fn default_rate() -> f64 {
    1.0
}
fn default_delay() -> f64 {
    3.0
}
fn default_checkpoints() -> Vec<f64> {
    vec![20.0, 40.0, 80.0, 120.0, 160.0]
}
fn default_demo_out() -> PathBuf {
    PathBuf::from("out/demo")
}

fn default_shm_prefix() -> String {
    "stitch4d".into()
}

// the nodes' own defaults (one source: their settings types)
fn default_profile() -> Profile {
    ReconNodeSettings::default().profile
}
fn default_method() -> MethodKind {
    ReconNodeSettings::default().method
}
fn default_world_frame() -> String {
    "world".into()
}

/// One process of the suite.
#[derive(Debug, Clone, PartialEq)]
pub struct NodeSpec {
    /// For messages (`ingest cam0`, `bridge`, `recon`).
    pub name: String,
    /// Arguments after the `stitch4d` executable (`bridge --config DIR/bridge.yaml`).
    pub args: Vec<String>,
    /// The node's settings file (`--config` in `args`) and its YAML, written by
    /// [`supervise`] before the node starts: a node's settings travel as its settings
    /// type, serialised, never as flags.
    pub settings: Option<(PathBuf, String)>,
    /// What its exit means.
    pub exit: ExitRule,
}

/// What a node's exit means to the launch.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ExitRule {
    /// Nodes run until stopped: any exit is a failure.
    #[default]
    MustRun,
    /// A successful exit is the end of its work (a replay); the others go on.
    MayFinish,
    /// A successful exit ends the launch with success (the demo's client).
    EndsLaunch,
}

impl LaunchConfig {
    /// Reads and checks a config file.
    pub fn load(path: &Path) -> Result<Self, String> {
        let text = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
        let cfg: Self =
            serde_yaml::from_str(&text).map_err(|e| format!("{}: {e}", path.display()))?;
        cfg.validate()
            .map_err(|e| format!("{}: {e}", path.display()))?;
        Ok(cfg)
    }

    /// Everything the nodes would refuse at start, named before anything starts.
    pub fn validate(&self) -> Result<(), String> {
        self.dds.addresses().map_err(|e| e.to_string())?;
        crate::settings::validate_cameras(&self.cameras)?;
        if self.shm_prefix.is_empty()
            || !self
                .shm_prefix
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')
        {
            return Err(format!(
                "shm_prefix {:?}: use letters, digits, '_' and '-'",
                self.shm_prefix
            ));
        }
        self.bridge.validate("bridge.").map_err(|e| e.to_string())?;
        self.recon.validate("recon.").map_err(|e| e.to_string())?;
        if let Some(v) = &self.viewer {
            v.validate("viewer.").map_err(|e| e.to_string())?;
        }
        let pos = |what: &str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(format!("{what} must be > 0, got {v}"))
            }
        };
        if let Some(d) = &self.demo {
            if !d.bag.exists() {
                return Err(format!(
                    "demo.bag {}: no such file or directory",
                    d.bag.display()
                ));
            }
            pos("demo.rate", d.rate)?;
            if !(d.delay_s.is_finite() && d.delay_s >= 0.0) {
                return Err(format!("demo.delay_s must be ≥ 0, got {}", d.delay_s));
            }
            if d.loop_passes == Some(0) {
                return Err("demo.loop_passes must be ≥ 1".into());
            }
            if d.score && d.checkpoints_s.is_empty()
                || d.checkpoints_s
                    .iter()
                    .any(|c| !(c.is_finite() && *c >= 0.0))
            {
                return Err(format!(
                    "demo.checkpoints_s must be at least one time ≥ 0 s, got {:?}",
                    d.checkpoints_s
                ));
            }
        }
        if let Some(p) = &self.limits {
            std::fs::read_to_string(p)
                .map_err(|e| e.to_string())
                .and_then(|t| crate::limits::InputLimits::from_json(&t))
                .map_err(|e| format!("limits {}: {e}", p.display()))?;
        }
        Ok(())
    }

    /// The settings of each node of the suite, in start order: ingest per camera, bridge,
    /// recon (what [`LaunchConfig::nodes`] writes to their `--config` files).
    pub fn node_settings(
        &self,
    ) -> (
        Vec<IngestNodeSettings>,
        BridgeNodeSettings,
        ReconNodeSettings,
    ) {
        let frames = FramesArgs {
            frames: self.frames,
            shm_prefix: self.shm_prefix.clone(),
        };
        let ingest = self
            .cameras
            .iter()
            .enumerate()
            .map(|(i, c)| IngestNodeSettings {
                camera: c.clone(),
                index: Some(i),
                world_frame: self.world_frame.clone(),
                duration: None,
                dds: self.dds.clone(),
                frames: frames.clone(),
            })
            .collect();
        let bridge = BridgeNodeSettings {
            cameras: self.cameras.iter().map(|c| c.name.clone()).collect(),
            profile: self.profile,
            method: self.method,
            bridge: self.bridge.clone(),
            duration: None,
            dds: self.dds.clone(),
            frames: frames.clone(),
        };
        let recon = ReconNodeSettings {
            bag: None,
            cameras: Some(self.cameras.len()),
            profile: self.profile,
            method: self.method,
            recon: self.recon.clone(),
            duration: None,
            dds: self.dds.clone(),
            frames,
            ..ReconNodeSettings::default()
        };
        (ingest, bridge, recon)
    }

    /// One process per node, in start order: ingest per camera, bridge, recon (each with
    /// its settings file in `settings_dir`), then the demo's client and replay.
    pub fn nodes(&self, settings_dir: &Path) -> Result<Vec<NodeSpec>, String> {
        // the process-wide input limits every node takes
        let limits: Vec<String> = match &self.limits {
            Some(p) => vec!["--limits".into(), p.display().to_string()],
            None => Vec::new(),
        };
        let node =
            |name: String, sub: &str, file: &str, yaml: Result<String, serde_yaml::Error>| {
                let path = settings_dir.join(file);
                let yaml = yaml.map_err(|e| format!("{name}: settings not serialised: {e}"))?;
                let mut args = vec![
                    sub.to_string(),
                    "--config".into(),
                    path.display().to_string(),
                ];
                args.extend(limits.iter().cloned());
                Ok::<_, String>(NodeSpec {
                    name,
                    args,
                    settings: Some((path, yaml)),
                    exit: ExitRule::MustRun,
                })
            };
        let (ingest, bridge, recon) = self.node_settings();
        let mut out = Vec::new();
        for s in &ingest {
            let n = &s.camera.name;
            out.push(node(
                format!("ingest {n}"),
                "ingest",
                &format!("ingest_{n}.yaml"),
                serde_yaml::to_string(s),
            )?);
        }
        out.push(node(
            "bridge".into(),
            "bridge",
            "bridge.yaml",
            serde_yaml::to_string(&bridge),
        )?);
        out.push(node(
            "recon".into(),
            "recon",
            "recon.yaml",
            serde_yaml::to_string(&recon),
        )?);
        if let Some(v) = &self.viewer {
            let view = ViewNodeSettings {
                viewer: v.clone(),
                duration: None,
                dds: self.dds.clone(),
            };
            out.push(node(
                "view".into(),
                "view",
                "view.yaml",
                serde_yaml::to_string(&view),
            )?);
        }
        let r = &self.recon;
        // settings every client takes: DDS (the clients are tools with flags of their own)
        let mut dds = vec!["--domain-id".to_string(), self.dds.domain_id.to_string()];
        for i in &self.dds.interfaces {
            dds.extend(["--interface".to_string(), i.clone()]);
        }
        dds.extend(limits.iter().cloned());
        if let Some(d) = self.demo.as_ref().filter(|d| d.score) {
            // the client first: its clock starts before the replay's first message
            let mut args = vec![
                "live-eval".to_string(),
                d.bag.display().to_string(),
                "--out".into(),
                d.out.display().to_string(),
                "--checkpoints".into(),
                d.checkpoints_s
                    .iter()
                    .map(|c| c.to_string())
                    .collect::<Vec<_>>()
                    .join(","),
                "--method".into(),
                value_name(&self.method),
                "--profile".into(),
                value_name(&self.profile),
                "--rate".into(),
                d.rate.to_string(),
                "--in-flight".into(),
                (r.render_queue / 2).max(1).to_string(),
            ];
            if let Some(w) = &d.lpips_weights {
                args.extend(["--lpips-weights".to_string(), w.display().to_string()]);
            }
            args.extend(dds.iter().cloned());
            out.push(NodeSpec {
                name: "live-eval".into(),
                args,
                settings: None,
                // with a viewer the suite stays up for the page once the report is written
                exit: if self.viewer.is_some() {
                    ExitRule::MayFinish
                } else {
                    ExitRule::EndsLaunch
                },
            });
        }
        if let Some(d) = &self.demo {
            let mut topics: Vec<String> = Vec::new();
            for c in &self.cameras {
                topics.push(c.image_topic.clone());
                topics.extend(c.pose_topic.clone());
            }
            if self.cameras.iter().any(|c| c.tf_frame.is_some()) {
                topics.push("/tf_static".into());
            }
            let mut args = vec![
                "replay".to_string(),
                d.bag.display().to_string(),
                "--rate".into(),
                d.rate.to_string(),
                "--delay".into(),
                d.delay_s.to_string(),
                "--topics".into(),
                topics.join(","),
            ];
            if let Some(n) = d.loop_passes {
                args.extend([
                    "--loop".to_string(),
                    "--restamp".into(),
                    "--passes".into(),
                    n.to_string(),
                ]);
            }
            args.extend(dds);
            out.push(NodeSpec {
                name: "replay".into(),
                args,
                settings: None,
                exit: ExitRule::MayFinish,
            });
        }
        Ok(out)
    }
}

/// The command-line spelling of a value enum (`ci`, `no-bridge`).
pub fn value_name<V: clap::ValueEnum>(v: &V) -> String {
    v.to_possible_value()
        .map(|p| p.get_name().to_string())
        .unwrap_or_default()
}

/// The glibc malloc settings the launch gives a node (see [`supervise`]): the threshold
/// above which glibc mmaps a block (and gives it back when it is freed), fixed so that a
/// node's memory reaches its steady state at once. 32 MiB, glibc's own maximum, for the
/// nodes without a better value (replay, record).
pub const NODE_GLIBC_TUNABLES: &str = "glibc.malloc.mmap_threshold=33554432";

/// The reconstruction node's: blocks of 4 MiB or more, so that a render reply's 12–29 MB
/// buffers go back to the OS when the reply is sent (issue 32: back within 1 % of the RSS
/// before a 2048² render with depth, against +76 MB kept).
pub const RECON_GLIBC_TUNABLES: &str = "glibc.malloc.mmap_threshold=4194304";

/// An ingest node's: blocks of 64 KiB or more, so that its camera frames (a 256×128 rgb8
/// frame is 98 KB) are given back after a burst (issue 32: 21 → 34 MB after two bursts of
/// 1000 frames, against 21 → 55–70 MB at 4 MiB). Its per-frame allocations are few and
/// large; the training node keeps the larger threshold (its many mid-sized step buffers
/// would each cost an mmap).
pub const INGEST_GLIBC_TUNABLES: &str = "glibc.malloc.mmap_threshold=65536";

/// The bridge node's: blocks of 256 KiB or more. Each static-scene build runs on a thread
/// of its own whose stereo buffers (hundreds of KB to MBs each) landed in malloc's heaps
/// under the 32 MiB threshold and stayed there or not depending on what was allocated
/// after them: its RSS wandered between 156 and 396 MB across one soak, and the soak's
/// flat-memory check failed at −16 % and −22 % (issue 32).
pub const BRIDGE_GLIBC_TUNABLES: &str = "glibc.malloc.mmap_threshold=262144";

/// The malloc settings of the node a launch starts with `args` (its subcommand first).
pub fn node_glibc_tunables(args: &[String]) -> &'static str {
    match args.first().map(String::as_str) {
        Some("ingest") => INGEST_GLIBC_TUNABLES,
        Some("recon") => RECON_GLIBC_TUNABLES,
        Some("bridge") => BRIDGE_GLIBC_TUNABLES,
        _ => NODE_GLIBC_TUNABLES,
    }
}

/// How a supervised suite ended.
#[derive(Debug, PartialEq, Eq)]
pub enum LaunchOutcome {
    /// Stopped on request; every node exited cleanly.
    Stopped,
    /// A node exited on its own (or failed to stop cleanly): its name and status.
    NodeFailed { node: String, status: String },
    /// The node whose exit ends the launch ([`ExitRule::EndsLaunch`]) finished, and every
    /// other node stopped cleanly.
    Finished { node: String },
}

/// Starts every node (`exe` + its args) and supervises them until `stop` is set, a node
/// exits (other than a [`ExitRule::MayFinish`] node succeeding), or `duration` passes;
/// then stops the rest ([`stop_all`]: SIGINT, SIGTERM after `grace`, SIGKILL after another)
/// and reports.
pub fn supervise(
    exe: &Path,
    nodes: &[NodeSpec],
    stop: &AtomicBool,
    duration: Option<Duration>,
    grace: Duration,
) -> Result<LaunchOutcome, String> {
    let mut running: Vec<(String, Child)> = Vec::new();
    let mut rules: Vec<ExitRule> = Vec::new();
    for n in nodes {
        if let Some((path, yaml)) = &n.settings {
            if let Err(e) = std::fs::write(path, yaml) {
                stop_all(&mut running, grace);
                return Err(format!(
                    "cannot write the settings of {} to {}: {e}",
                    n.name,
                    path.display()
                ));
            }
        }
        let mut cmd = Command::new(exe);
        cmd.args(&n.args);
        // glibc raises its mmap threshold (up to 32 MiB) after a large block is freed, so
        // the same buffers are mmapped in a node's first static-scene build and come from
        // the heap in its second, where they stay resident: memory jumps once, long after
        // the start. A threshold fixed from the start gives the steady state at once, at
        // a value per node (`node_glibc_tunables`: render replies and camera frames given
        // back; a documented glibc tunable; a GLIBC_TUNABLES of the user's own is left as
        // it is)
        if std::env::var_os("GLIBC_TUNABLES").is_none() {
            cmd.env("GLIBC_TUNABLES", node_glibc_tunables(&n.args));
        }
        match cmd.spawn() {
            Ok(c) => {
                tracing::info!("started {} (pid {})", n.name, c.id());
                running.push((n.name.clone(), c));
                rules.push(n.exit);
            }
            Err(e) => {
                stop_all(&mut running, grace);
                return Err(format!("cannot start {}: {e}", n.name));
            }
        }
    }
    let t0 = Instant::now();
    let mut outcome = LaunchOutcome::Stopped;
    'watch: while !stop.load(Ordering::Relaxed) && duration.is_none_or(|d| t0.elapsed() < d) {
        for i in 0..running.len() {
            let (name, child) = &mut running[i];
            let Ok(Some(st)) = child.try_wait() else {
                continue;
            };
            match (rules[i], st.success()) {
                (ExitRule::MayFinish, true) => {
                    tracing::info!("{name} finished");
                    running.remove(i);
                    rules.remove(i);
                    continue 'watch;
                }
                (ExitRule::EndsLaunch, true) => {
                    tracing::info!("{name} finished; stopping the suite");
                    outcome = LaunchOutcome::Finished { node: name.clone() };
                    running.remove(i);
                    break 'watch;
                }
                _ => {
                    tracing::error!("{name} exited on its own ({st}); stopping the suite");
                    outcome = LaunchOutcome::NodeFailed {
                        node: name.clone(),
                        status: st.to_string(),
                    };
                    break 'watch;
                }
            }
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    let failed = stop_all(&mut running, grace);
    if matches!(
        outcome,
        LaunchOutcome::Stopped | LaunchOutcome::Finished { .. }
    ) {
        if let Some((node, status)) = failed.into_iter().next() {
            outcome = LaunchOutcome::NodeFailed { node, status };
        }
    }
    Ok(outcome)
}

/// SIGINT to every node still running, then waits up to `grace`; those still running get
/// SIGTERM and another `grace`, then SIGKILL (the escalation of `ros2 launch`: a process
/// that inherited an ignored SIGINT, which a shell cannot even trap, still stops
/// cleanly on SIGTERM). Returns the nodes that did not exit cleanly.
pub fn stop_all(running: &mut [(String, Child)], grace: Duration) -> Vec<(String, String)> {
    for sig in ["-INT", "-TERM"] {
        let mut waiting = false;
        for (name, child) in running.iter_mut() {
            if let Ok(None) = child.try_wait() {
                if sig == "-TERM" {
                    tracing::warn!(
                        "{name} did not stop within {grace:?} of SIGINT; sending SIGTERM"
                    );
                }
                waiting = true;
                // a child we spawned and have not reaped: its pid cannot have been reused
                let sent = Command::new("kill")
                    .args([sig, &child.id().to_string()])
                    .status();
                if !sent.is_ok_and(|s| s.success()) {
                    let _ = child.kill();
                }
            }
        }
        if !waiting {
            break;
        }
        let t0 = Instant::now();
        while t0.elapsed() < grace
            && running
                .iter_mut()
                .any(|(_, c)| matches!(c.try_wait(), Ok(None)))
        {
            std::thread::sleep(Duration::from_millis(50));
        }
    }
    let mut failed = Vec::new();
    for (name, child) in running.iter_mut() {
        let status = match child.try_wait() {
            Ok(Some(st)) => Some(st),
            Ok(None) => {
                tracing::warn!("{name} did not stop on SIGTERM within {grace:?}; killing it");
                let _ = child.kill();
                child.wait().ok()
            }
            Err(_) => None,
        };
        match status {
            Some(st) if st.success() => tracing::info!("{name} stopped"),
            Some(st) => failed.push((name.clone(), st.to_string())),
            None => failed.push((name.clone(), "unknown".into())),
        }
    }
    failed
}

#[cfg(test)]
mod tests {
    use super::*;

    const TWO: &str = "\
cameras:
  - name: cam0
    image_topic: /cam0/image_raw
    pose_topic: /cam0/pose
  - name: cam1
    image_topic: /cam1/image/compressed
    compressed: true
    pose: [10, 0, 2.5, 0, 0, 0, 1]
bridge:
  camera_height_m: 2.5
";

    /// The settings a node started with `args` (one of [`LaunchConfig::nodes`], its
    /// file written) runs with: the command line parsed and resolved as `cli::main` does.
    fn node_settings_of(n: &NodeSpec) -> serde_json::Value {
        use clap::{CommandFactory, FromArgMatches};
        if let Some((path, yaml)) = &n.settings {
            std::fs::write(path, yaml).unwrap();
        }
        let mut argv = vec!["stitch4d".to_string()];
        argv.extend(n.args.iter().cloned());
        let m = crate::cli::Cli::command()
            .try_get_matches_from(&argv)
            .unwrap_or_else(|e| panic!("{}: {e}", n.name));
        let cli = crate::cli::Cli::from_arg_matches(&m).unwrap();
        let (_, sub) = m.subcommand().unwrap();
        use crate::cli::Command as C;
        use crate::settings::resolve;
        match cli.command {
            C::Ingest(a) => {
                serde_json::to_value(resolve(&a.node, sub, a.config.as_deref()).unwrap())
            }
            C::Bridge(a) => {
                serde_json::to_value(resolve(&a.node, sub, a.config.as_deref()).unwrap())
            }
            C::Recon(a) => {
                serde_json::to_value(resolve(&a.node, sub, a.config.as_deref()).unwrap())
            }
            C::View(a) => serde_json::to_value(resolve(&a.node, sub, a.config.as_deref()).unwrap()),
            _ => panic!("{} is not a node", n.name),
        }
        .unwrap()
    }

    #[test]
    fn a_config_becomes_one_process_per_node_with_documented_defaults() {
        let dir = tempfile::tempdir().unwrap();
        let cfg: LaunchConfig = serde_yaml::from_str(TWO).unwrap();
        cfg.validate().unwrap();
        assert_eq!(cfg.dds.interfaces, ["127.0.0.1"], "loopback unless told");
        let nodes = cfg.nodes(dir.path()).unwrap();
        let names: Vec<&str> = nodes.iter().map(|n| n.name.as_str()).collect();
        assert_eq!(names, ["ingest cam0", "ingest cam1", "bridge", "recon"]);
        assert_eq!(
            nodes[2].args,
            [
                "bridge".to_string(),
                "--config".into(),
                dir.path().join("bridge.yaml").display().to_string()
            ]
        );
        // what each node runs with, read back through its own command line
        let s: Vec<serde_json::Value> = nodes.iter().map(node_settings_of).collect();
        assert_eq!(s[0]["camera"]["name"], "cam0");
        assert_eq!(s[0]["index"], 0);
        assert_eq!(s[0]["camera"]["pose_topic"], "/cam0/pose");
        assert_eq!(s[1]["index"], 1);
        assert_eq!(s[1]["camera"]["compressed"], true);
        assert_eq!(
            s[1]["camera"]["pose"],
            serde_json::json!([10.0, 0.0, 2.5, 0.0, 0.0, 0.0, 1.0])
        );
        assert_eq!(s[2]["cameras"], serde_json::json!(["cam0", "cam1"]));
        assert_eq!(
            (&s[2]["profile"], &s[2]["method"]),
            (&"ci".into(), &"stitch4d".into())
        );
        assert_eq!(s[2]["bridge"]["camera_height_m"], 2.5);
        // a setting the config leaves out is the node's own default
        assert_eq!(s[2]["bridge"]["max_interval_ms"], 50.0);
        assert_eq!(s[3]["cameras"], 2);
        assert_eq!(s[3]["recon"]["render_queue"], 16);
        for v in &s {
            assert_eq!(v["dds"]["interfaces"], serde_json::json!(["127.0.0.1"]));
            assert_eq!(v["frames"]["frames"], "dds");
        }
        // the launch's types are the nodes' own: the section is the bridge node's
        // settings, unchanged
        let b: crate::settings::BridgeNodeSettings = serde_json::from_value(s[2].clone()).unwrap();
        assert_eq!(b.bridge, cfg.bridge);
    }

    /// A `viewer:` section starts `stitch4d view` with its settings and the launch's DDS,
    /// and keeps the suite up after the demo's client ends; bad viewer settings are named.
    #[test]
    fn a_viewer_section_adds_the_viewer_node_and_keeps_the_demo_running() {
        let bag = concat!(env!("CARGO_MANIFEST_DIR"), "/bags/intersection_s1.mcap");
        let text = format!(
            "{TWO}dds:\n  domain_id: 3\nviewer:\n  bind: 127.0.0.1:9090\ndemo:\n  bag: {bag}\n"
        );
        let cfg: LaunchConfig = serde_yaml::from_str(&text).unwrap();
        cfg.validate().unwrap();
        let dir = tempfile::tempdir().unwrap();
        let nodes = cfg.nodes(dir.path()).unwrap();
        let names: Vec<&str> = nodes.iter().map(|n| n.name.as_str()).collect();
        assert_eq!(
            names,
            [
                "ingest cam0",
                "ingest cam1",
                "bridge",
                "recon",
                "view",
                "live-eval",
                "replay"
            ]
        );
        let view = node_settings_of(&nodes[4]);
        let v: ViewNodeSettings = serde_json::from_value(view).unwrap();
        assert_eq!(
            (v.viewer.bind.as_str(), v.dds.domain_id),
            ("127.0.0.1:9090", 3)
        );
        assert_eq!(v.viewer.max_clients, ViewerSettings::default().max_clients);
        assert_eq!(nodes[4].exit, ExitRule::MustRun);
        assert_eq!(nodes[5].exit, ExitRule::MayFinish, "the client may finish");
        let bad: LaunchConfig =
            serde_yaml::from_str(&text.replace("127.0.0.1:9090", "nowhere")).unwrap();
        assert!(bad.validate().unwrap_err().contains("viewer.bind"));
    }

    #[test]
    fn a_demo_adds_the_client_and_the_replay_of_the_cameras_topics() {
        let bag = concat!(env!("CARGO_MANIFEST_DIR"), "/bags/intersection_s1.mcap");
        let text = format!("{TWO}demo:\n  bag: {bag}\n  checkpoints_s: [5, 10]\n  out: /tmp/d\n");
        let cfg: LaunchConfig = serde_yaml::from_str(&text).unwrap();
        cfg.validate().unwrap();
        let nodes = cfg.nodes(Path::new("/tmp")).unwrap();
        let names: Vec<&str> = nodes.iter().map(|n| n.name.as_str()).collect();
        assert_eq!(
            names,
            [
                "ingest cam0",
                "ingest cam1",
                "bridge",
                "recon",
                "live-eval",
                "replay"
            ]
        );
        let rules: Vec<ExitRule> = nodes.iter().map(|n| n.exit).collect();
        use ExitRule::*;
        assert_eq!(
            rules,
            [MustRun, MustRun, MustRun, MustRun, EndsLaunch, MayFinish]
        );
        let a = |i: usize| nodes[i].args.join(" ");
        assert!(
            a(4).starts_with(&format!(
                "live-eval {bag} --out /tmp/d --checkpoints 5,10 --method stitch4d --profile ci --rate 1 --in-flight 8"
            )),
            "{}",
            a(4)
        );
        // cam1 has a fixed pose: only its image topic is replayed
        assert!(
            a(5).starts_with(&format!(
                "replay {bag} --rate 1 --delay 3 --topics /cam0/image_raw,/cam0/pose,/cam1/image/compressed --domain-id 0"
            )),
            "{}",
            a(5)
        );
        let bad = |t: &str, field: &str| {
            let cfg: LaunchConfig = serde_yaml::from_str(t).unwrap();
            let e = cfg.validate().unwrap_err();
            assert!(e.contains(field), "{e} should name {field}");
        };
        bad(&text.replace(bag, "/nonexistent.mcap"), "demo.bag");
        bad(&text.replace("[5, 10]", "[]"), "demo.checkpoints_s");
        bad(&text.replace("[5, 10]", "[5, .nan]"), "demo.checkpoints_s");
        bad(&format!("{text}  rate: 0\n"), "demo.rate");
        bad(&format!("{text}  delay_s: -1\n"), "demo.delay_s");
    }

    fn sh(name: &str, script: &str, exit: ExitRule) -> NodeSpec {
        NodeSpec {
            name: name.into(),
            args: vec!["-c".into(), script.into()],
            settings: None,
            exit,
        }
    }

    /// Supervises `sh -c` nodes (20 s at most, 5 s grace).
    fn supervise_sh(nodes: &[NodeSpec]) -> LaunchOutcome {
        let stop = AtomicBool::new(false);
        supervise(
            Path::new("/bin/sh"),
            nodes,
            &stop,
            Some(Duration::from_secs(20)),
            Duration::from_secs(5),
        )
        .unwrap()
    }

    #[test]
    fn a_finishing_replay_goes_on_and_the_client_ends_the_launch_with_success() {
        // a node that stops cleanly on SIGINT
        let node = "trap 'exit 0' INT TERM; while :; do sleep 0.05; done";
        let nodes = [
            sh("node", node, ExitRule::MustRun),
            sh("replay", "exit 0", ExitRule::MayFinish),
            sh("client", "sleep 1; exit 0", ExitRule::EndsLaunch),
        ];
        let out = supervise_sh(&nodes);
        assert_eq!(
            out,
            LaunchOutcome::Finished {
                node: "client".into()
            }
        );
        // a replay that fails is a failure, and so is a client that fails
        for (failing, rule) in [
            ("replay", ExitRule::MayFinish),
            ("client", ExitRule::EndsLaunch),
        ] {
            let nodes = [
                sh("node", node, ExitRule::MustRun),
                sh(failing, "exit 3", rule),
            ];
            let out = supervise_sh(&nodes);
            assert!(
                matches!(&out, LaunchOutcome::NodeFailed { node, status } if node == failing && status.contains('3')),
                "{out:?}"
            );
        }
        // the client finishing while another node cannot stop cleanly is not a success
        let nodes = [
            sh(
                "stubborn",
                "trap 'exit 4' INT; while :; do sleep 0.05; done",
                ExitRule::MustRun,
            ),
            sh("client", "exit 0", ExitRule::EndsLaunch),
        ];
        let out = supervise_sh(&nodes);
        assert!(
            matches!(&out, LaunchOutcome::NodeFailed { node, .. } if node == "stubborn"),
            "{out:?}"
        );
    }

    /// A node that must keep running and exits on its own is a failure even with exit 0
    /// (an ingest, bridge or reconstruction node that quits early leaves the suite dead):
    /// the launch names it with its status and stops the rest, and does not wait for the
    /// client. The same node killed by a signal is named with the signal.
    #[test]
    fn a_node_that_must_run_and_exits_on_its_own_fails_the_launch_even_with_exit_0() {
        let node = "trap 'exit 0' INT TERM; while :; do sleep 0.05; done";
        for (script, want) in [
            ("sleep 0.3; exit 0", "0"),
            ("sleep 0.3; kill -9 $$", "SIGKILL"),
        ] {
            let nodes = [
                sh("node", node, ExitRule::MustRun),
                sh("early", script, ExitRule::MustRun),
                // a client that would end the launch after ~15 s, stopping cleanly on SIGINT
                sh(
                    "client",
                    "trap 'exit 0' INT TERM; i=0; while [ $i -lt 300 ]; do sleep 0.05; i=$((i+1)); done",
                    ExitRule::EndsLaunch,
                ),
            ];
            let t0 = Instant::now();
            let out = supervise_sh(&nodes);
            assert!(
                matches!(&out, LaunchOutcome::NodeFailed { node, status } if node == "early" && status.contains(want)),
                "{script}: {out:?}"
            );
            // the client alone would end it after ~15 s; with SIGINT ignored from the
            // start (a background job of a non-interactive shell) the nodes stop only on
            // the SIGTERM after supervise_sh's 5-s grace
            assert!(
                t0.elapsed() < Duration::from_secs(10),
                "{script}: the launch waited for the client instead of stopping"
            );
        }
    }

    /// A node deaf to SIGINT (as a shell that inherited an ignored SIGINT is) stops
    /// cleanly on the SIGTERM that follows; one deaf to both is killed and reported.
    #[test]
    fn nodes_deaf_to_sigint_get_sigterm_then_sigkill() {
        let stop = AtomicBool::new(false);
        let run = |script: &str| {
            let nodes = [
                sh("deaf", script, ExitRule::MustRun),
                sh("client", "sleep 0.5; exit 0", ExitRule::EndsLaunch),
            ];
            supervise(
                Path::new("/bin/sh"),
                &nodes,
                &stop,
                Some(Duration::from_secs(20)),
                Duration::from_secs(1),
            )
            .unwrap()
        };
        let out = run("trap '' INT; trap 'exit 0' TERM; while :; do sleep 0.05; done");
        assert_eq!(
            out,
            LaunchOutcome::Finished {
                node: "client".into()
            }
        );
        let out = run("trap '' INT TERM; while :; do sleep 0.05; done");
        assert!(
            matches!(&out, LaunchOutcome::NodeFailed { node, status } if node == "deaf" && status.contains("SIGKILL")),
            "{out:?}"
        );
    }

    /// `launch --duration`: nodes that would run forever are stopped once the duration
    /// has passed, not before it, and stopping them cleanly (exit 0 on the stop signal) is
    /// a clean stop. The nodes trap SIGTERM too: a test run started as a background job of
    /// a non-interactive shell inherits SIGINT ignored, and a shell cannot trap a signal
    /// ignored on entry, so there the stop comes by the SIGTERM after the grace.
    #[test]
    fn the_duration_stops_a_suite_that_would_run_forever() {
        let stop = AtomicBool::new(false);
        let nodes = [
            sh(
                "a",
                "trap 'exit 0' INT TERM; while :; do sleep 0.05; done",
                ExitRule::MustRun,
            ),
            sh(
                "b",
                "trap 'exit 0' INT TERM; while :; do sleep 0.05; done",
                ExitRule::MustRun,
            ),
        ];
        let t0 = Instant::now();
        let out = supervise(
            Path::new("/bin/sh"),
            &nodes,
            &stop,
            Some(Duration::from_millis(1500)),
            Duration::from_secs(3),
        )
        .unwrap();
        let took = t0.elapsed();
        assert_eq!(out, LaunchOutcome::Stopped);
        assert!(
            took >= Duration::from_millis(1500) && took < Duration::from_secs(8),
            "stopped after {took:?}"
        );
    }

    #[test]
    fn the_input_limits_reach_every_node() {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("limits.json");
        std::fs::write(&file, r#"{"max_image_width": 4096}"#).unwrap();
        let yaml = format!("{TWO}limits: {}\n", file.display());
        let cfg: LaunchConfig = serde_yaml::from_str(&yaml).unwrap();
        cfg.validate().unwrap();
        for n in cfg.nodes(dir.path()).unwrap() {
            let mut argv = vec!["stitch4d".to_string()];
            argv.extend(n.args.iter().cloned());
            let cli = <crate::cli::Cli as clap::Parser>::try_parse_from(&argv)
                .unwrap_or_else(|e| panic!("{}: {e}", n.name));
            assert_eq!(cli.limits.as_deref(), Some(file.as_path()), "{}", n.name);
        }
        // a limits file that does not load is named before any node starts
        std::fs::write(&file, r#"{"max_image_widht": 4096}"#).unwrap();
        let e = cfg.validate().unwrap_err();
        assert!(
            e.contains("limits.json") && e.contains("max_image_widht"),
            "{e}"
        );
        let missing: LaunchConfig =
            serde_yaml::from_str(&format!("{TWO}limits: /nonexistent/limits.json\n")).unwrap();
        assert!(missing
            .validate()
            .unwrap_err()
            .contains("/nonexistent/limits.json"));
    }

    #[test]
    fn ingest_and_recon_nodes_get_their_own_mmap_thresholds() {
        let dir = tempfile::tempdir().unwrap();
        let cfg: LaunchConfig = serde_yaml::from_str(TWO).unwrap();
        let nodes = cfg.nodes(dir.path()).unwrap();
        let of = |kind: &str| {
            nodes
                .iter()
                .filter(|n| n.args.first().map(String::as_str) == Some(kind))
                .map(|n| node_glibc_tunables(&n.args))
                .collect::<Vec<_>>()
        };
        assert_eq!(of("ingest"), [INGEST_GLIBC_TUNABLES; 2]);
        assert_eq!(of("bridge"), [BRIDGE_GLIBC_TUNABLES]);
        assert_eq!(of("recon"), [RECON_GLIBC_TUNABLES]);
        let all = [
            INGEST_GLIBC_TUNABLES,
            RECON_GLIBC_TUNABLES,
            NODE_GLIBC_TUNABLES,
        ];
        assert!(all
            .iter()
            .all(|t| t.starts_with("glibc.malloc.mmap_threshold=")));
        assert!(all[0] != all[1] && all[1] != all[2] && all[0] != all[2]);
    }

    #[test]
    fn bad_configs_are_refused_naming_the_field() {
        let bad = |yaml: &str, want: &str| {
            let e = match serde_yaml::from_str::<LaunchConfig>(yaml) {
                Err(e) => e.to_string(),
                Ok(c) => c.validate().unwrap_err(),
            };
            assert!(e.contains(want), "{e} (wanted {want})");
        };
        bad(&format!("{TWO}extra: 1\n"), "unknown field `extra`");
        bad("cameras: []\n", "at least one camera");
        bad(&TWO.replace("name: cam1", "name: cam0"), "appears twice");
        bad(&TWO.replace("name: cam1", "name: 1cam"), "cameras[1].name");
        bad(
            &TWO.replace("/cam0/image_raw", "cam0/image_raw"),
            "must be absolute",
        );
        bad(
            &TWO.replace("    pose_topic: /cam0/pose\n", ""),
            "give pose_topic, tf_frame or pose",
        );
        bad(
            &TWO.replace("pose_topic: /cam0/pose", "pose_topic: cam0/pose"),
            "cameras[0].pose_topic",
        );
        bad(
            &TWO.replace("pose_topic: /cam0/pose", "tf_frame: /"),
            "cameras[0].tf_frame",
        );
        bad(
            &TWO.replace("[10, 0, 2.5, 0, 0, 0, 1]", "[10, 0, 2.5, 0, 0, 0, 3]"),
            "cameras[1].pose",
        );
        bad(
            &format!("{TWO}recon:\n  time_unit_s: -1\n"),
            "recon.time_unit_s",
        );
        bad(&format!("{TWO}dds:\n  interfaces: [eth0]\n"), "eth0");
        bad(
            &TWO.replace("camera_height_m: 2.5", "camera_height_m: .nan"),
            "bridge.camera_height_m",
        );
        let synth = |field: &str| {
            TWO.replace(
                "camera_height_m: 2.5",
                &format!("camera_height_m: 2.5\n  synthesizer: remote\n  {field}"),
            )
        };
        bad(&synth("synth_timeout_s: 0"), "bridge.synth_timeout_s");
        bad(&synth("synth_retry_s: -3"), "bridge.synth_retry_s");
        bad(&synth("synth_service: /a//b"), "bridge.synth_service");
        bad(
            &TWO.replace(
                "camera_height_m: 2.5",
                "camera_height_m: 2.5\n  synthesizer: seva",
            ),
            "unknown variant `seva`",
        );
        bad(&format!("{TWO}frames: udp\n"), "unknown variant `udp`");
        bad(
            &format!("{TWO}frames: iceoryx2\nshm_prefix: 'a b'\n"),
            "shm_prefix",
        );
        // the frame transport reaches exactly the nodes that pass frames
        let dir = tempfile::tempdir().unwrap();
        let cfg: LaunchConfig =
            serde_yaml::from_str(&format!("{TWO}frames: iceoryx2\nshm_prefix: suite_b\n")).unwrap();
        cfg.validate().unwrap();
        for n in cfg.nodes(dir.path()).unwrap() {
            let s = node_settings_of(&n);
            assert_eq!(
                s["frames"],
                serde_json::json!({"frames": "iceoryx2", "shm_prefix": "suite_b"}),
                "{}",
                n.name
            );
        }
        // a good remote section reaches the bridge node
        let cfg: LaunchConfig =
            serde_yaml::from_str(&synth("synth_service: /gpu1/synthesize_view")).unwrap();
        cfg.validate().unwrap();
        let nodes = cfg.nodes(dir.path()).unwrap();
        let bridge = node_settings_of(nodes.iter().find(|n| n.name == "bridge").unwrap());
        assert_eq!(bridge["bridge"]["synthesizer"], "remote");
        assert_eq!(bridge["bridge"]["synth_service"], "/gpu1/synthesize_view");
        assert_eq!(bridge["bridge"]["synth_timeout_s"], 30.0);
    }

    #[test]
    fn the_bundled_configs_load() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("launch_configs");
        let mut n = 0;
        for e in std::fs::read_dir(&dir).unwrap() {
            let p = e.unwrap().path();
            // `*.params.yaml` are ROS 2 parameter files (tested in `cli`), not launch configs
            let params = p.to_string_lossy().ends_with(".params.yaml");
            if p.extension().is_some_and(|x| x == "yaml") && !params {
                let cfg = LaunchConfig::load(&p).unwrap();
                assert_eq!(
                    cfg.dds.interfaces,
                    ["127.0.0.1"],
                    "{}: loopback only",
                    p.display()
                );
                // every node reads its settings back through its own command line
                let tmp = tempfile::tempdir().unwrap();
                for node in cfg.nodes(tmp.path()).unwrap() {
                    if node.settings.is_some() {
                        node_settings_of(&node);
                    } else {
                        let mut argv = vec!["stitch4d".to_string()];
                        argv.extend(node.args.iter().cloned());
                        <crate::cli::Cli as clap::Parser>::try_parse_from(&argv)
                            .unwrap_or_else(|e| panic!("{}: {}: {e}", p.display(), node.name));
                    }
                }
                n += 1;
            }
        }
        assert!(n >= 2);
    }
}
