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
use crate::ros::DdsConfig;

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
    /// Size preset of the method's settings (default `ci`).
    #[serde(default = "default_profile")]
    pub profile: Profile,
    /// Method (default `stitch4d`).
    #[serde(default = "default_method")]
    pub method: MethodKind,
    /// The world frame of the rig: `/tf_static` chains of cameras with a `tf_frame` must
    /// end here (default `world`).
    #[serde(default = "default_world_frame")]
    pub world_frame: String,
    /// The cameras in rig order (at least one).
    pub cameras: Vec<CameraConfig>,
    #[serde(default)]
    pub bridge: BridgeConfig,
    #[serde(default)]
    pub recon: ReconConfig,
    /// Input limits (a JSON file as for `stitch4d --limits`) given to every node (default:
    /// none, the built-in limits; `stitch4d --limits FILE launch …` passes its file on
    /// when the config names none).
    #[serde(default)]
    pub limits: Option<PathBuf>,
    /// The live demo (default: none): a bag replayed into the suite and scored while the
    /// node trains.
    #[serde(default)]
    pub demo: Option<DemoConfig>,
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

fn default_profile() -> Profile {
    Profile::Ci
}
fn default_method() -> MethodKind {
    MethodKind::Stitch4d
}
fn default_world_frame() -> String {
    "world".into()
}

/// One camera.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraConfig {
    /// Name (a ROS name: letters, digits, `_`).
    pub name: String,
    /// Its image topic (`sensor_msgs/msg/Image`, or `CompressedImage` when `compressed`).
    pub image_topic: String,
    #[serde(default)]
    pub compressed: bool,
    /// `geometry_msgs/msg/PoseStamped` topic with its body pose, camera-to-world.
    #[serde(default)]
    pub pose_topic: Option<String>,
    /// A `/tf_static` frame whose transform chain up to `world_frame` is the camera's
    /// pose (used when there is no pose topic, or until its first message).
    #[serde(default)]
    pub tf_frame: Option<String>,
    /// A fixed pose `[x, y, z, qx, qy, qz, qw]` (camera-to-world) instead of, or until, a
    /// pose topic.
    #[serde(default)]
    pub pose: Option<[f64; 7]>,
    /// Widest panorama its dynamic masks are estimated at (default 256; 0: full
    /// resolution; `stitch4d ingest --mask-max-width`).
    #[serde(default = "default_mask_max_width")]
    pub mask_max_width: usize,
}

fn default_mask_max_width() -> usize {
    crate::nodes::ingest::DEFAULT_MASK_MAX_WIDTH
}

/// The bridge node's sync settings (`stitch4d bridge --help`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BridgeConfig {
    /// Camera height above the ground (m) for the depth's ground prior (default: none).
    pub camera_height_m: Option<f64>,
    /// Largest spread of stamps within one set, ms (default 50).
    pub max_interval_ms: f64,
    /// Smallest gap between two frames of one camera, ms (default 0: unknown).
    pub lower_bound_ms: f64,
    /// A camera this far behind (ms) is taken out of the sets (default 2000).
    pub silence_timeout_ms: f64,
    /// Where bridges come from: `warp` (default, the depth warp in the bridge node) or
    /// `remote` (a `stitch4d/srv/SynthesizeView` service, e.g. a generative model on a
    /// GPU host; the depth warp makes what it does not deliver).
    pub synthesizer: crate::cli::bridge::SynthesizerKind,
    /// The service of `remote` (default `/stitch4d/synthesize_view`).
    pub synth_service: String,
    /// Longest wait for one remote bridge, s (default 30).
    pub synth_timeout_s: f64,
    /// After a remote timeout, seconds of depth-warp bridges before asking again (default 10).
    pub synth_retry_s: f64,
    /// Reuse the rig's static scene (background depth and bridge warps, computed once and
    /// refreshed; default true); false: the stereo and warp of every set, 3–6 s per
    /// 256×128 set on two cores.
    pub static_scene: bool,
    /// Frames per camera whose median is its background (default 5).
    pub static_frames: usize,
    /// Seconds of stream between scheduled refreshes of the static scene (default 60).
    pub static_refresh_s: f64,
}

impl Default for BridgeConfig {
    fn default() -> Self {
        Self {
            camera_height_m: None,
            max_interval_ms: 50.0,
            lower_bound_ms: 0.0,
            silence_timeout_ms: 2000.0,
            synthesizer: crate::cli::bridge::SynthesizerKind::Warp,
            synth_service: crate::ros::synth_client::SYNTHESIZE_VIEW_SERVICE.into(),
            synth_timeout_s: 30.0,
            synth_retry_s: 10.0,
            static_scene: true,
            static_frames: 5,
            static_refresh_s: 60.0,
        }
    }
}

/// The reconstruction node's settings (`stitch4d recon --help`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ReconConfig {
    /// Seconds of stream per model time unit (default 1).
    pub time_unit_s: f64,
    /// Sliding window, seconds (default: keep every frame).
    pub window_s: Option<f64>,
    /// Checkpoint file (default: none).
    pub checkpoint: Option<PathBuf>,
    /// Seconds between checkpoints (default 30).
    pub checkpoint_every_s: f64,
    /// Render requests waiting at most (default 16).
    pub render_queue: usize,
    /// Rasterizer for render requests: cpu (default), gpu or auto (`stitch4d recon
    /// --render-backend`).
    pub render_backend: crate::gpu::BackendChoice,
    /// Rasterizer for training: cpu (default), gpu or auto (`stitch4d recon --backend`).
    pub backend: crate::gpu::BackendChoice,
    /// Frame sets per second of stream admitted to the model on average (a token bucket,
    /// default 5; 0: every set), in bursts of at most `admit_burst` (default 20).
    pub admit_hz: f64,
    pub admit_burst: f64,
    /// Sets waiting for the training loop at most (default 32; newer push older out, and
    /// so does one more than 2 s newer).
    pub set_queue: usize,
    /// Fraction of steps on the newest `recent_frames` frames (default 0.5).
    pub recent_fraction: f64,
    /// How many of the newest frames `recent_fraction` draws from (default 10).
    pub recent_frames: usize,
}

impl Default for ReconConfig {
    fn default() -> Self {
        Self {
            time_unit_s: 1.0,
            window_s: None,
            checkpoint: None,
            checkpoint_every_s: 30.0,
            render_queue: 16,
            render_backend: crate::gpu::BackendChoice::Cpu,
            backend: crate::gpu::BackendChoice::Cpu,
            admit_hz: 5.0,
            admit_burst: 20.0,
            set_queue: 32,
            recent_fraction: 0.5,
            recent_frames: 10,
        }
    }
}

/// One process of the suite.
#[derive(Debug, Clone, PartialEq)]
pub struct NodeSpec {
    /// For messages (`ingest cam0`, `bridge`, `recon`).
    pub name: String,
    /// Arguments after the `stitch4d` executable (`ingest --name cam0 …`).
    pub args: Vec<String>,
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
        if self.cameras.is_empty() {
            return Err("cameras: at least one camera is needed".into());
        }
        for (i, c) in self.cameras.iter().enumerate() {
            let ok = !c.name.is_empty()
                && c.name
                    .chars()
                    .all(|ch| ch.is_ascii_alphanumeric() || ch == '_')
                && !c.name.starts_with(|ch: char| ch.is_ascii_digit());
            if !ok {
                return Err(format!(
                    "cameras[{i}].name {:?}: letters, digits and _ only, not starting with a digit",
                    c.name
                ));
            }
            if self.cameras[..i].iter().any(|o| o.name == c.name) {
                return Err(format!("cameras[{i}].name {:?} appears twice", c.name));
            }
            if !c.image_topic.starts_with('/') {
                return Err(format!(
                    "cameras[{i}].image_topic {:?} must be absolute (start with /)",
                    c.image_topic
                ));
            }
            if c.pose_topic.is_none() && c.pose.is_none() && c.tf_frame.is_none() {
                return Err(format!(
                    "cameras[{i}] ({}): give pose_topic, tf_frame or pose",
                    c.name
                ));
            }
            if let Some(t) = &c.pose_topic {
                if !t.starts_with('/') {
                    return Err(format!(
                        "cameras[{i}].pose_topic {t:?} must be absolute (start with /)"
                    ));
                }
            }
            if c.tf_frame
                .as_deref()
                .is_some_and(|f| f.trim_start_matches('/').is_empty())
            {
                return Err(format!("cameras[{i}].tf_frame must name a frame"));
            }
            if let Some(p) = c.pose {
                crate::geometry::Pose::try_from_parts([p[3], p[4], p[5], p[6]], [p[0], p[1], p[2]])
                    .map_err(|e| format!("cameras[{i}].pose: {e}"))?;
            }
        }
        let pos = |what: &str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(format!("{what} must be > 0, got {v}"))
            }
        };
        pos("bridge.max_interval_ms", self.bridge.max_interval_ms)?;
        pos("bridge.silence_timeout_ms", self.bridge.silence_timeout_ms)?;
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
        pos("bridge.synth_timeout_s", self.bridge.synth_timeout_s)?;
        pos("bridge.synth_retry_s", self.bridge.synth_retry_s)?;
        crate::ros::cyclone_service::ServiceTopics::new(
            &self.bridge.synth_service,
            crate::ros::synth_client::SYNTHESIZE_VIEW_TYPE,
        )
        .map_err(|e| format!("bridge.synth_service: {e}"))?;
        if !(self.bridge.lower_bound_ms.is_finite() && self.bridge.lower_bound_ms >= 0.0) {
            return Err(format!(
                "bridge.lower_bound_ms must be ≥ 0, got {}",
                self.bridge.lower_bound_ms
            ));
        }
        if let Some(h) = self.bridge.camera_height_m {
            pos("bridge.camera_height_m", h)?;
        }
        pos("recon.time_unit_s", self.recon.time_unit_s)?;
        pos("recon.checkpoint_every_s", self.recon.checkpoint_every_s)?;
        if let Some(w) = self.recon.window_s {
            pos("recon.window_s", w)?;
        }
        if self.recon.render_queue == 0 {
            return Err("recon.render_queue must be ≥ 1".into());
        }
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

    /// One process per node, in start order: ingest per camera, bridge, recon.
    pub fn nodes(&self) -> Vec<NodeSpec> {
        // settings every node takes: DDS and the input limits
        let mut dds = vec!["--domain-id".to_string(), self.dds.domain_id.to_string()];
        for i in &self.dds.interfaces {
            dds.extend(["--interface".to_string(), i.clone()]);
        }
        if let Some(p) = &self.limits {
            dds.extend(["--limits".to_string(), p.display().to_string()]);
        }
        // settings of the nodes that pass frames
        let frames = [
            "--frames".to_string(),
            value_name(&self.frames),
            "--shm-prefix".into(),
            self.shm_prefix.clone(),
        ];
        let mut out = Vec::new();
        for (i, c) in self.cameras.iter().enumerate() {
            let mut args = vec![
                "ingest".to_string(),
                "--name".into(),
                c.name.clone(),
                "--index".into(),
                i.to_string(),
                "--image-topic".into(),
                c.image_topic.clone(),
            ];
            if c.compressed {
                args.push("--compressed".into());
            }
            if c.mask_max_width != default_mask_max_width() {
                args.extend(["--mask-max-width".to_string(), c.mask_max_width.to_string()]);
            }
            if let Some(t) = &c.pose_topic {
                args.extend(["--pose-topic".to_string(), t.clone()]);
            }
            if let Some(f) = &c.tf_frame {
                args.extend([
                    "--tf-frame".to_string(),
                    f.clone(),
                    "--world-frame".into(),
                    self.world_frame.clone(),
                ]);
            }
            if let Some(p) = c.pose {
                let s: Vec<String> = p.iter().map(|v| v.to_string()).collect();
                args.extend(["--pose".to_string(), s.join(",")]);
            }
            args.extend(dds.iter().cloned());
            args.extend(frames.iter().cloned());
            out.push(NodeSpec {
                name: format!("ingest {}", c.name),
                args,
                exit: ExitRule::MustRun,
            });
        }
        let names: Vec<&str> = self.cameras.iter().map(|c| c.name.as_str()).collect();
        let b = &self.bridge;
        let mut args = vec![
            "bridge".to_string(),
            "--cameras".into(),
            names.join(","),
            "--profile".into(),
            value_name(&self.profile),
            "--method".into(),
            value_name(&self.method),
            "--max-interval-ms".into(),
            b.max_interval_ms.to_string(),
            "--lower-bound-ms".into(),
            b.lower_bound_ms.to_string(),
            "--silence-timeout-ms".into(),
            b.silence_timeout_ms.to_string(),
            "--synthesizer".into(),
            value_name(&b.synthesizer),
            "--synth-service".into(),
            b.synth_service.clone(),
            "--synth-timeout-s".into(),
            b.synth_timeout_s.to_string(),
            "--synth-retry-s".into(),
            b.synth_retry_s.to_string(),
            "--static-frames".into(),
            b.static_frames.to_string(),
            "--static-refresh-s".into(),
            b.static_refresh_s.to_string(),
        ];
        if !b.static_scene {
            args.push("--no-static-scene".into());
        }
        if let Some(h) = b.camera_height_m {
            args.extend(["--camera-height".to_string(), h.to_string()]);
        }
        args.extend(dds.iter().cloned());
        args.extend(frames.iter().cloned());
        out.push(NodeSpec {
            name: "bridge".into(),
            args,
            exit: ExitRule::MustRun,
        });
        let r = &self.recon;
        let mut args = vec![
            "recon".to_string(),
            "--cameras".into(),
            self.cameras.len().to_string(),
            "--profile".into(),
            value_name(&self.profile),
            "--method".into(),
            value_name(&self.method),
            "--time-unit".into(),
            r.time_unit_s.to_string(),
            "--checkpoint-every".into(),
            r.checkpoint_every_s.to_string(),
            "--render-queue".into(),
            r.render_queue.to_string(),
            "--render-backend".into(),
            value_name(&r.render_backend),
            "--backend".into(),
            value_name(&r.backend),
            "--admit-hz".into(),
            r.admit_hz.to_string(),
            "--admit-burst".into(),
            r.admit_burst.to_string(),
            "--set-queue".into(),
            r.set_queue.to_string(),
            "--recent-fraction".into(),
            r.recent_fraction.to_string(),
            "--recent-frames".into(),
            r.recent_frames.to_string(),
        ];
        if let Some(w) = r.window_s {
            args.extend(["--window".to_string(), w.to_string()]);
        }
        if let Some(c) = &r.checkpoint {
            args.extend(["--checkpoint".to_string(), c.display().to_string()]);
        }
        args.extend(dds.iter().cloned());
        args.extend(frames.iter().cloned());
        out.push(NodeSpec {
            name: "recon".into(),
            args,
            exit: ExitRule::MustRun,
        });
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
                exit: ExitRule::EndsLaunch,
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
                exit: ExitRule::MayFinish,
            });
        }
        out
    }
}

/// The command-line spelling of a value enum (`ci`, `no-bridge`).
pub fn value_name<V: clap::ValueEnum>(v: &V) -> String {
    v.to_possible_value()
        .map(|p| p.get_name().to_string())
        .unwrap_or_default()
}

/// The glibc malloc settings the launch gives its nodes (see [`supervise`]).
pub const NODE_GLIBC_TUNABLES: &str = "glibc.malloc.mmap_threshold=33554432";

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
        let mut cmd = Command::new(exe);
        cmd.args(&n.args);
        // glibc raises its mmap threshold (up to 32 MiB) after a large block is freed, so
        // the same buffers are mmapped in a node's first static-scene build and come from
        // the heap in its second, where they stay resident: memory jumps once, long after
        // the start. The threshold fixed at that maximum from the start gives the steady
        // state at once (a documented glibc tunable; a GLIBC_TUNABLES of the user's own is
        // left as it is)
        if std::env::var_os("GLIBC_TUNABLES").is_none() {
            cmd.env("GLIBC_TUNABLES", NODE_GLIBC_TUNABLES);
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

    #[test]
    fn a_config_becomes_one_process_per_node_with_documented_defaults() {
        let cfg: LaunchConfig = serde_yaml::from_str(TWO).unwrap();
        cfg.validate().unwrap();
        assert_eq!(cfg.dds.interfaces, ["127.0.0.1"], "loopback unless told");
        let nodes = cfg.nodes();
        let names: Vec<&str> = nodes.iter().map(|n| n.name.as_str()).collect();
        assert_eq!(names, ["ingest cam0", "ingest cam1", "bridge", "recon"]);
        let a = |i: usize| nodes[i].args.join(" ");
        assert!(a(0).starts_with("ingest --name cam0 --index 0 --image-topic /cam0/image_raw --pose-topic /cam0/pose"), "{}", a(0));
        assert!(
            a(1).contains("--compressed --pose 10,0,2.5,0,0,0,1"),
            "{}",
            a(1)
        );
        assert!(
            a(2).starts_with("bridge --cameras cam0,cam1 --profile ci --method stitch4d"),
            "{}",
            a(2)
        );
        assert!(a(2).contains("--camera-height 2.5"));
        assert!(
            a(3).starts_with("recon --cameras 2 --profile ci"),
            "{}",
            a(3)
        );
        for n in &nodes {
            assert!(n.args.join(" ").ends_with(
                "--domain-id 0 --interface 127.0.0.1 --frames dds --shm-prefix stitch4d"
            ));
        }
        // every args list parses with the subcommand's own parser
        for n in &nodes {
            let mut argv = vec!["stitch4d".to_string()];
            argv.extend(n.args.iter().cloned());
            <crate::cli::Cli as clap::Parser>::try_parse_from(&argv)
                .unwrap_or_else(|e| panic!("{}: {e}", n.name));
        }
    }

    #[test]
    fn a_demo_adds_the_client_and_the_replay_of_the_cameras_topics() {
        let bag = concat!(env!("CARGO_MANIFEST_DIR"), "/bags/intersection_s1.mcap");
        let text = format!("{TWO}demo:\n  bag: {bag}\n  checkpoints_s: [5, 10]\n  out: /tmp/d\n");
        let cfg: LaunchConfig = serde_yaml::from_str(&text).unwrap();
        cfg.validate().unwrap();
        let nodes = cfg.nodes();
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

    #[test]
    fn the_input_limits_reach_every_node() {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("limits.json");
        std::fs::write(&file, r#"{"max_image_width": 4096}"#).unwrap();
        let yaml = format!("{TWO}limits: {}\n", file.display());
        let cfg: LaunchConfig = serde_yaml::from_str(&yaml).unwrap();
        cfg.validate().unwrap();
        for n in cfg.nodes() {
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
        let cfg: LaunchConfig =
            serde_yaml::from_str(&format!("{TWO}frames: iceoryx2\nshm_prefix: suite_b\n")).unwrap();
        cfg.validate().unwrap();
        for n in cfg.nodes() {
            assert!(
                n.args
                    .join(" ")
                    .contains("--frames iceoryx2 --shm-prefix suite_b"),
                "{}: {:?}",
                n.name,
                n.args
            );
        }
        // a good remote section reaches the bridge node's command line
        let cfg: LaunchConfig =
            serde_yaml::from_str(&synth("synth_service: /gpu1/synthesize_view")).unwrap();
        cfg.validate().unwrap();
        let nodes = cfg.nodes();
        let bridge = &nodes.iter().find(|n| n.name == "bridge").unwrap().args;
        let after = |flag: &str| {
            let i = bridge.iter().position(|a| a == flag).unwrap();
            bridge[i + 1].clone()
        };
        assert_eq!(after("--synthesizer"), "remote");
        assert_eq!(after("--synth-service"), "/gpu1/synthesize_view");
        assert_eq!(after("--synth-timeout-s"), "30");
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
                // every node's arguments parse with its subcommand's own parser
                for node in cfg.nodes() {
                    let mut argv = vec!["stitch4d".to_string()];
                    argv.extend(node.args.iter().cloned());
                    <crate::cli::Cli as clap::Parser>::try_parse_from(&argv)
                        .unwrap_or_else(|e| panic!("{}: {}: {e}", p.display(), node.name));
                }
                n += 1;
            }
        }
        assert!(n >= 2);
    }
}
