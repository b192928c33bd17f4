//! Owns the settings of the three nodes: one type per node, the single source of its
//! settings for the command line (clap derives its flags and their defaults), the launch
//! YAML and the node's config file (serde reads and writes the same type), and its ROS
//! parameters (`ros::params` turns `-p` into the flags and declares the resolved value of
//! every field).
//!
//! Defaults are written once, as the flags' clap defaults; `Default` of every type is
//! "the command line with no flags" (`ros::params::clap_defaults`), and serde fills a field a file
//! leaves out from that `Default`. Field names are the flag names (`_` for `-`), the YAML
//! keys and the parameter names; a few flags keep their old spelling as an alias.
//!
//! A node started with `--config FILE` takes its settings from the file (every key
//! optional, an unknown key refused by name), then the flags given on the command line on
//! top ([`resolve`]): `stitch4d launch` writes one such file per node, so nothing turns a
//! config back into flags.

use std::path::{Path, PathBuf};

use clap::parser::ValueSource;
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

use crate::method::{MethodKind, Profile};
use crate::ros::params::defaults_from_clap;
use crate::ros::shm::FramesArgs;
use crate::ros::DdsConfig;

/// What went wrong reading a node's settings.
#[derive(Debug, thiserror::Error)]
pub enum SettingsError {
    #[error("config {path}: {detail}")]
    File { path: PathBuf, detail: String },
    #[error("{0}")]
    Invalid(String),
}

/// A node's settings: those of `file` (when given), with every flag given on the command
/// line (`matches`, the command's parse; `flags`, its value) on top. Keys are matched to
/// flags by name; nested settings (`dds`, `frames`, `bridge`, …) are merged key by key.
pub fn resolve<T: Serialize + DeserializeOwned + Clone>(
    flags: &T,
    matches: &clap::ArgMatches,
    file: Option<&Path>,
) -> Result<T, SettingsError> {
    let Some(path) = file else {
        return Ok(flags.clone());
    };
    let file_err = |detail: String| SettingsError::File {
        path: path.to_path_buf(),
        detail,
    };
    let text = std::fs::read_to_string(path).map_err(|e| file_err(e.to_string()))?;
    let from_file: T = serde_yaml::from_str(&text).map_err(|e| file_err(e.to_string()))?;
    let mut base = serde_json::to_value(&from_file).map_err(|e| file_err(e.to_string()))?;
    let over = serde_json::to_value(flags).map_err(|e| file_err(e.to_string()))?;
    overlay(&mut base, &over, matches);
    serde_json::from_value(base).map_err(|e| file_err(e.to_string()))
}

/// Puts into `base` the values of `over` whose flag was given on the command line.
fn overlay(base: &mut serde_json::Value, over: &serde_json::Value, m: &clap::ArgMatches) {
    let (serde_json::Value::Object(b), serde_json::Value::Object(o)) = (base, over) else {
        return;
    };
    for (k, v) in o {
        if v.is_object() {
            if let Some(bv) = b.get_mut(k) {
                overlay(bv, v, m);
            }
            continue;
        }
        let given = m.ids().any(|id| id.as_str() == k)
            && m.value_source(k) == Some(ValueSource::CommandLine);
        if given {
            b.insert(k.clone(), v.clone());
        }
    }
}

/// `x,y,z,qx,qy,qz,qw` → the seven numbers of a valid camera-to-world pose.
pub fn parse_pose(s: &str) -> Result<[f64; 7], String> {
    let v: Vec<f64> = s
        .split(',')
        .map(|x| x.trim().parse::<f64>().map_err(|e| format!("{x:?}: {e}")))
        .collect::<Result<_, _>>()?;
    let p: [f64; 7] = v[..]
        .try_into()
        .map_err(|_| format!("{} numbers, expected x,y,z,qx,qy,qz,qw", v.len()))?;
    pose_of(&p).map(|_| p)
}

/// The pose of `[x, y, z, qx, qy, qz, qw]`, checked (finite, a unit quaternion).
pub fn pose_of(p: &[f64; 7]) -> Result<crate::geometry::Pose, String> {
    crate::geometry::Pose::try_from_parts([p[3], p[4], p[5], p[6]], [p[0], p[1], p[2]])
        .map_err(|e| e.to_string())
}

/// A rig's camera list as the nodes would refuse it (each camera's settings at
/// `cameras[i].`, names unique, at least one): the launch and the recording import check
/// the same list the same way.
pub fn validate_cameras(cameras: &[CameraSettings]) -> Result<(), String> {
    if cameras.is_empty() {
        return Err("cameras: at least one camera is needed".into());
    }
    for (i, c) in cameras.iter().enumerate() {
        c.validate(&format!("cameras[{i}]."))
            .map_err(|e| e.to_string())?;
        if cameras[..i].iter().any(|o| o.name == c.name) {
            return Err(format!("cameras[{i}].name {:?} appears twice", c.name));
        }
    }
    Ok(())
}

fn positive(what: &str, v: f64) -> Result<(), SettingsError> {
    if v.is_finite() && v > 0.0 && v < 1e9 {
        Ok(())
    } else {
        Err(SettingsError::Invalid(format!(
            "{what} must be > 0, got {v}"
        )))
    }
}

fn at_least_zero(what: &str, v: f64) -> Result<(), SettingsError> {
    if v.is_finite() && v >= 0.0 {
        Ok(())
    } else {
        Err(SettingsError::Invalid(format!(
            "{what} must be ≥ 0, got {v}"
        )))
    }
}

fn absolute_topic(what: &str, t: &str) -> Result<(), SettingsError> {
    if t.starts_with('/') {
        Ok(())
    } else {
        Err(SettingsError::Invalid(format!(
            "{what} {t:?} must be absolute (start with /)"
        )))
    }
}

/// One camera: its streams and pose (a launch config's `cameras:` entry; the ingest
/// node's camera settings).
#[derive(clap::Args, Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CameraSettings {
    /// Camera name (the frames' frame_id; letters, digits and `_`; `stitch4d bridge
    /// --cameras` lists the names in rig order).
    #[arg(long, default_value = "")]
    pub name: String,
    /// Image topic: sensor_msgs/msg/Image (rgb8, bgr8, rgba8, bgra8, mono8), or with
    /// --compressed sensor_msgs/msg/CompressedImage (png, jpeg).
    #[arg(long, default_value = "")]
    pub image_topic: String,
    /// The image topic carries CompressedImage.
    #[arg(long)]
    pub compressed: bool,
    /// geometry_msgs/msg/PoseStamped topic with the camera body's pose, camera-to-world
    /// (the newest one received is used; its frame_id is not transformed).
    #[arg(long)]
    pub pose_topic: Option<String>,
    /// A /tf_static frame (tf2_msgs/msg/TFMessage, transient-local) whose pose in
    /// --world-frame is the camera's (used when there is no pose topic, or until its
    /// first message).
    #[arg(long)]
    pub tf_frame: Option<String>,
    /// Fixed camera-to-world pose `x,y,z,qx,qy,qz,qw` (YAML: a list of the seven), used
    /// while no pose message has arrived.
    #[arg(long, value_parser = parse_pose, allow_hyphen_values = true)]
    pub pose: Option<[f64; 7]>,
    /// Widest panorama the dynamic masks are estimated at: wider frames are box averaged
    /// by an integer factor for the mask, which is repeated back to full size (0: full
    /// resolution). 256 makes a 1024×512 camera's mask ~10× cheaper, at a higher IoU
    /// on the generated scenes (`nodes::ingest::DEFAULT_MASK_MAX_WIDTH`).
    #[arg(long, default_value_t = crate::nodes::ingest::DEFAULT_MASK_MAX_WIDTH)]
    pub mask_max_width: usize,
    /// Largest step (s) a frame's stamp may take ahead of the camera's newest frame or
    /// of this host's clock: a frame stamped years ahead is refused, counted, and does not
    /// move the stream; a camera that really resumed later is followed after 3 frames in
    /// a row from the new time.
    #[arg(long, default_value_t = crate::ingest::DEFAULT_MAX_STAMP_JUMP_S)]
    pub max_stamp_jump_s: f64,
}

impl CameraSettings {
    /// What the ingest node would refuse at start (`at`: where the settings came from,
    /// e.g. `cameras[1]`, for the message).
    pub fn validate(&self, at: &str) -> Result<(), SettingsError> {
        let bad = |m: String| Err(SettingsError::Invalid(format!("{at}{m}")));
        let ok = !self.name.is_empty()
            && self
                .name
                .chars()
                .all(|ch| ch.is_ascii_alphanumeric() || ch == '_')
            && !self.name.starts_with(|ch: char| ch.is_ascii_digit());
        if !ok {
            return bad(format!(
                "name {:?}: letters, digits and _ only, not starting with a digit",
                self.name
            ));
        }
        absolute_topic(&format!("{at}image_topic"), &self.image_topic)?;
        if self.pose_topic.is_none() && self.pose.is_none() && self.tf_frame.is_none() {
            return bad(format!(
                "pose: none for camera {}: give pose_topic, tf_frame or pose (a camera \
                 without a pose cannot be used)",
                self.name
            ));
        }
        if let Some(t) = &self.pose_topic {
            absolute_topic(&format!("{at}pose_topic"), t)?;
        }
        if self
            .tf_frame
            .as_deref()
            .is_some_and(|f| f.trim_start_matches('/').is_empty())
        {
            return bad("tf_frame must name a frame".into());
        }
        if let Some(p) = &self.pose {
            pose_of(p).map_err(|e| SettingsError::Invalid(format!("{at}pose: {e}")))?;
        }
        if !(self.max_stamp_jump_s.is_finite() && self.max_stamp_jump_s > 0.0) {
            return bad(format!(
                "max_stamp_jump_s {} must be a positive number of seconds",
                self.max_stamp_jump_s
            ));
        }
        Ok(())
    }
}

/// The ingest node's settings: one camera, its place in the rig, and the transport.
#[derive(clap::Args, Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct IngestNodeSettings {
    #[command(flatten)]
    pub camera: CameraSettings,
    /// Index of the camera in the rig (its position in the bridge node's --cameras).
    #[arg(long)]
    pub index: Option<usize>,
    /// The world frame of --tf-frame lookups.
    #[arg(long, default_value = "world")]
    pub world_frame: String,
    /// Stop after this many seconds (default: run until SIGINT/SIGTERM).
    #[arg(long)]
    pub duration: Option<f64>,
    #[command(flatten)]
    pub dds: DdsConfig,
    #[command(flatten)]
    pub frames: FramesArgs,
}

impl IngestNodeSettings {
    pub fn validate(&self) -> Result<usize, SettingsError> {
        self.camera.validate("")?;
        if let Some(d) = self.duration {
            positive("duration", d)?;
        }
        self.dds
            .addresses()
            .map_err(|e| SettingsError::Invalid(e.to_string()))?;
        self.index.ok_or_else(|| {
            SettingsError::Invalid("index: give the camera's index in the rig (--index)".into())
        })
    }
}

/// Where a bridge node's bridge panoramas come from.
#[derive(
    clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize,
)]
#[serde(rename_all = "lowercase")]
pub enum SynthesizerKind {
    /// The depth warp (`bridge::DepthWarpSynthesizer`) on this host.
    Warp,
    /// A `stitch4d/srv/SynthesizeView` service, with the depth warp as fallback.
    Remote,
}

/// The bridge node's own settings (a launch config's `bridge:` section).
#[derive(clap::Args, Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BridgeSettings {
    /// Camera height above the ground (m), for the depth's ground prior (default: none).
    #[arg(long, alias = "camera-height")]
    pub camera_height_m: Option<f64>,
    /// Largest spread of stamps within one set (ms).
    #[arg(long, default_value_t = 50.0)]
    pub max_interval_ms: f64,
    /// Smallest gap between two frames of one camera (ms; 0: unknown): lets a set go out
    /// without waiting for the next frame.
    #[arg(long, default_value_t = 0.0)]
    pub lower_bound_ms: f64,
    /// A camera this far behind the newest frame (ms) is taken out of the sets.
    #[arg(long, default_value_t = 2000.0)]
    pub silence_timeout_ms: f64,
    /// Where bridge panoramas come from: `warp` (the depth warp, here) or `remote` (the
    /// service --synth-service, e.g. a generative model on a GPU host, with the depth
    /// warp making what it does not deliver).
    #[arg(long, value_enum, default_value = "warp")]
    pub synthesizer: SynthesizerKind,
    /// The SynthesizeView service asked by `--synthesizer remote`.
    #[arg(long, default_value = crate::ros::synth_client::SYNTHESIZE_VIEW_SERVICE)]
    pub synth_service: String,
    /// Longest wait for one bridge from the service (s).
    #[arg(long, default_value_t = 30.0)]
    pub synth_timeout_s: f64,
    /// After a bridge timed out, how long the depth warp makes every bridge before the
    /// service is asked again (s).
    #[arg(long, default_value_t = 10.0)]
    pub synth_retry_s: f64,
    /// Reuse the rig's static scene (background depth and bridge warps, computed once and
    /// refreshed); false: each set's depth and bridges from the set alone (the stereo of
    /// every set, 3–6 s per 256×128 set on two cores).
    #[arg(long, default_value_t = true, action = clap::ArgAction::Set)]
    pub static_scene: bool,
    /// Frames per camera whose per-pixel median is its background.
    #[arg(long, default_value_t = 5)]
    pub static_frames: usize,
    /// Seconds of stream between scheduled refreshes of the static scene (0: only when
    /// the background changes).
    #[arg(long, default_value_t = 60.0)]
    pub static_refresh_s: f64,
    /// Sets held while the first static scene is computed, in MiB of images (oldest out,
    /// counted).
    #[arg(long, default_value_t = 128)]
    pub warmup_mb: usize,
}

impl BridgeSettings {
    /// What the bridge node would refuse at start (`at`: a prefix for the message, e.g.
    /// `bridge.`).
    pub fn validate(&self, at: &str) -> Result<(), SettingsError> {
        positive(&format!("{at}max_interval_ms"), self.max_interval_ms)?;
        positive(&format!("{at}silence_timeout_ms"), self.silence_timeout_ms)?;
        at_least_zero(&format!("{at}lower_bound_ms"), self.lower_bound_ms)?;
        positive(&format!("{at}synth_timeout_s"), self.synth_timeout_s)?;
        positive(&format!("{at}synth_retry_s"), self.synth_retry_s)?;
        if let Some(h) = self.camera_height_m {
            positive(&format!("{at}camera_height_m"), h)?;
        }
        if self.static_frames == 0 {
            return Err(SettingsError::Invalid(format!(
                "{at}static_frames must be at least 1"
            )));
        }
        at_least_zero(&format!("{at}static_refresh_s"), self.static_refresh_s)?;
        crate::ros::cyclone_service::ServiceTopics::new(
            &self.synth_service,
            crate::ros::synth_client::SYNTHESIZE_VIEW_TYPE,
        )
        .map_err(|e| SettingsError::Invalid(format!("{at}synth_service: {e}")))?;
        Ok(())
    }
}

/// The bridge node's settings: the rig, the method, its own settings and the transport.
#[derive(clap::Args, Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BridgeNodeSettings {
    /// Camera names in rig order (comma-separated; each ingest node's --name / --index).
    #[arg(long, value_delimiter = ',')]
    pub cameras: Vec<String>,
    /// Size preset of the method's settings (bridges per segment, offsets).
    #[arg(long, value_enum, default_value = "ci")]
    pub profile: Profile,
    /// Method: bridges are synthesized only for methods that train on them.
    #[arg(long, value_enum, default_value = "stitch4d")]
    pub method: MethodKind,
    #[command(flatten)]
    pub bridge: BridgeSettings,
    /// Stop after this many seconds (default: run until SIGINT/SIGTERM).
    #[arg(long)]
    pub duration: Option<f64>,
    #[command(flatten)]
    pub dds: DdsConfig,
    #[command(flatten)]
    pub frames: FramesArgs,
}

impl BridgeNodeSettings {
    pub fn validate(&self) -> Result<(), SettingsError> {
        if self.cameras.is_empty() {
            return Err(SettingsError::Invalid(
                "cameras: name the rig's cameras in order (--cameras cam0,cam1)".into(),
            ));
        }
        self.bridge.validate("")?;
        if let Some(d) = self.duration {
            positive("duration", d)?;
        }
        self.dds
            .addresses()
            .map_err(|e| SettingsError::Invalid(e.to_string()))?;
        Ok(())
    }
}

/// The reconstruction node's own settings (a launch config's `recon:` section).
#[derive(clap::Args, Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ReconSettings {
    /// Seconds of stream per model time unit, from the first frame set's stamp (graph
    /// input only; a bag maps its clip to [0, 1]).
    #[arg(long, alias = "time-unit", default_value_t = 1.0)]
    pub time_unit_s: f64,
    /// Sliding window in seconds of scene time (default: keep every frame).
    #[arg(long, alias = "window")]
    pub window_s: Option<f64>,
    /// Checkpoint file: resumed from when it exists (its engine settings win), written
    /// every --checkpoint-every-s seconds and on stop. A file that does not load is an
    /// error, never overwritten.
    #[arg(long)]
    pub checkpoint: Option<PathBuf>,
    /// Seconds between checkpoints.
    #[arg(long, alias = "checkpoint-every", default_value_t = 30.0)]
    pub checkpoint_every_s: f64,
    /// Publish a snapshot for rendering after this many steps.
    #[arg(long, default_value_t = 1)]
    pub snapshot_every: u64,
    /// Render requests waiting at most (more are answered STATUS_BUSY).
    #[arg(long, default_value_t = 16)]
    pub render_queue: usize,
    /// The node's memory for rendering, MB: a render's estimated peak (reply copies and
    /// rasterizer state) plus the replies its writers still hold must fit, else the
    /// request is refused (INVALID when it alone needs more, BUSY while held replies
    /// leave too little). A 2048² render with depth needs ≈ 114 MB.
    #[arg(long, default_value_t = 320)]
    pub render_budget_mb: u64,
    /// Rasterizer for render requests: cpu (the reference), gpu (wgpu on the best adapter,
    /// a CPU adapter such as lavapipe included) or auto (a hardware GPU if present, else
    /// cpu). The chosen adapter is logged.
    #[arg(long, value_enum, default_value = "cpu")]
    pub render_backend: crate::gpu::BackendChoice,
    /// Request mapping of the `/stitch4d/render` service: cyclone for clients on
    /// rmw_cyclonedds_cpp (the request id as a payload prefix), enhanced for clients on
    /// rmw_fastrtps_cpp, the default RMW of Humble and Jazzy (the id in the samples'
    /// identities and inline QoS). A node speaks one: nothing in a request says which its
    /// client uses. The render topics work with every client either way.
    #[arg(long, value_enum, default_value = "cyclone")]
    pub render_service_mapping: crate::ros::service_mapping::ServiceMapping,
    /// Rasterizer for training (same choices as --render-backend).
    #[arg(long, value_enum, default_value = "cpu")]
    pub backend: crate::gpu::BackendChoice,
    /// Niceness added to the training threads (0–19; 0: same priority as renders).
    /// Renders run on threads of their own at normal priority, so a render request takes
    /// the cores from training instead of sharing them; training keeps every idle cycle.
    #[arg(long, default_value_t = 10, value_parser = clap::value_parser!(u8).range(0..=19))]
    pub train_nice: u8,
    /// Admission policy (a token bucket over stream time): frame sets enter the model at
    /// this many per second of stream on average, in bursts of at most --admit-burst (a
    /// short clip enters whole); the others are skipped and counted (/stitch4d/status
    /// `skipped_admission`). 0: every set. Adding a set costs the training loop its views
    /// and new Gaussians (≈ 73 ms at the ci profile on 2 cores), so a 10 fps network
    /// admitted whole leaves little time to train.
    #[arg(long, default_value_t = 5.0)]
    pub admit_hz: f64,
    /// Largest burst of sets admitted at once (see --admit-hz).
    #[arg(long, default_value_t = 20.0)]
    pub admit_burst: f64,
    /// Sets from the graph waiting for the training loop at most; a newer set pushes the
    /// oldest out, and so does one more than 2 s newer (counted, `skipped_recon_busy`), so
    /// the model never falls behind its cameras while a burst gets through whole.
    #[arg(long, default_value_t = 32)]
    pub set_queue: usize,
    /// Frames the model may hold that no training step has trained yet; a set from the
    /// graph beyond that is skipped (counted as training busy), so a loaded host keeps its
    /// latency to the model at a few steps and trains the newest sets; a burst of up to
    /// this many (a short clip, sets repaired after a loss) still enters whole. 0: no bound.
    #[arg(long, default_value_t = 16)]
    pub max_untrained: usize,
    /// Fraction of the steps that train one of the newest --recent-frames frames (the
    /// rest any frame of the window), so a long stream's newest frames are trained as
    /// well as a short stream's; a frame no step trained yet goes before both, so every
    /// admitted set reaches the model within a few steps (graph input; a bag replay
    /// trains uniformly, as offline).
    #[arg(long, default_value_t = 0.5)]
    pub recent_fraction: f64,
    /// How many of the newest frames --recent-fraction draws from.
    #[arg(long, default_value_t = 10)]
    pub recent_frames: usize,
}

impl ReconSettings {
    /// What the reconstruction node would refuse at start (`at`: a prefix, e.g. `recon.`).
    pub fn validate(&self, at: &str) -> Result<(), SettingsError> {
        positive(&format!("{at}time_unit_s"), self.time_unit_s)?;
        positive(&format!("{at}checkpoint_every_s"), self.checkpoint_every_s)?;
        if let Some(w) = self.window_s {
            positive(&format!("{at}window_s"), w)?;
        }
        if self.render_queue == 0 {
            return Err(SettingsError::Invalid(format!(
                "{at}render_queue must be ≥ 1"
            )));
        }
        if self.render_budget_mb == 0 {
            return Err(SettingsError::Invalid(format!(
                "{at}render_budget_mb must be ≥ 1"
            )));
        }
        at_least_zero(&format!("{at}admit_hz"), self.admit_hz)?;
        if !(self.admit_burst.is_finite() && self.admit_burst >= 1.0) {
            return Err(SettingsError::Invalid(format!(
                "{at}admit_burst must be ≥ 1, got {}",
                self.admit_burst
            )));
        }
        if !(self.recent_fraction.is_finite() && (0.0..=1.0).contains(&self.recent_fraction)) {
            return Err(SettingsError::Invalid(format!(
                "{at}recent_fraction must be in [0, 1], got {}",
                self.recent_fraction
            )));
        }
        Ok(())
    }
}

/// The reconstruction node's settings: its input (a bag, or the graph's frame sets from
/// a rig of `cameras`), the method, its own settings and the transport.
#[derive(clap::Args, Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ReconNodeSettings {
    /// Scene bag whose frames are replayed into the engine (none: frame sets from the
    /// graph).
    pub bag: Option<PathBuf>,
    /// Number of cameras of the rig (needed without BAG; the first frame set must agree).
    #[arg(long)]
    pub cameras: Option<usize>,
    /// Size preset of the method's settings.
    #[arg(long, value_enum, default_value = "ci")]
    pub profile: Profile,
    /// Method (its engine configuration).
    #[arg(long, value_enum, default_value = "stitch4d")]
    pub method: MethodKind,
    /// Replay rate of BAG, frame sets per second.
    #[arg(long, default_value_t = 10.0)]
    pub rate: f64,
    #[command(flatten)]
    pub recon: ReconSettings,
    /// Stop after this many seconds (default: run until SIGINT/SIGTERM).
    #[arg(long)]
    pub duration: Option<f64>,
    #[command(flatten)]
    pub dds: DdsConfig,
    #[command(flatten)]
    pub frames: FramesArgs,
}

impl ReconNodeSettings {
    pub fn validate(&self) -> Result<(), SettingsError> {
        positive("rate", self.rate)?;
        if let Some(d) = self.duration {
            positive("duration", d)?;
        }
        if self.bag.is_none() && self.cameras.is_none() {
            return Err(SettingsError::Invalid(
                "without BAG, --cameras N says how many cameras the rig has".into(),
            ));
        }
        self.recon.validate("")?;
        self.dds
            .addresses()
            .map_err(|e| SettingsError::Invalid(e.to_string()))?;
        Ok(())
    }
}

/// The browser viewer's own settings (`stitch4d view`; the `viewer:` section of a launch
/// config): where its page is served, how many pages may be open, the render sizes it
/// asks the reconstruction node for.
#[derive(clap::Args, Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ViewerSettings {
    /// Address the page is served on: loopback by default, so only this machine can open
    /// it; give another address (e.g. 0.0.0.0:8080) to let others in.
    #[arg(long, default_value = "127.0.0.1:8080")]
    pub bind: String,
    /// Pages open at once; another is refused (HTTP 503) until one closes.
    #[arg(long, default_value_t = 4)]
    pub max_clients: usize,
    /// Width of the renders while the view moves (height: half of it).
    #[arg(long, default_value_t = 512)]
    pub draft_width: u32,
    /// Width of the renders once the view rests (height: half of it).
    #[arg(long, default_value_t = 1024)]
    pub full_width: u32,
    /// Page origins besides the viewer's own address that may open its WebSocket (e.g.
    /// `https://viewer.example` behind a proxy); comma-separated.
    #[arg(long, value_delimiter = ',')]
    pub allow_origin: Vec<String>,
}

impl ViewerSettings {
    /// The address to serve on, or what is wrong with the settings.
    pub fn validate(&self, at: &str) -> Result<std::net::SocketAddr, SettingsError> {
        let bad = |m: String| SettingsError::Invalid(format!("{at}{m}"));
        let addr: std::net::SocketAddr = self
            .bind
            .parse()
            .map_err(|e| bad(format!("bind {:?} is not an address:port: {e}", self.bind)))?;
        if self.max_clients == 0 {
            return Err(bad("max_clients must be at least 1".into()));
        }
        for (name, w) in [
            ("draft_width", self.draft_width),
            ("full_width", self.full_width),
        ] {
            if !(16..=4096).contains(&w) || w % 2 != 0 {
                return Err(bad(format!("{name} {w} must be even and in [16, 4096]")));
            }
        }
        for o in &self.allow_origin {
            if !(o.starts_with("http://") || o.starts_with("https://")) {
                return Err(bad(format!(
                    "allow_origin {o:?} is not an http:// or https:// origin"
                )));
            }
        }
        Ok(addr)
    }
}

/// The viewer node's settings: its own, its run time and the transport.
#[derive(clap::Args, Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ViewNodeSettings {
    #[command(flatten)]
    pub viewer: ViewerSettings,
    /// Stop after this many seconds (default: run until SIGINT/SIGTERM).
    #[arg(long)]
    pub duration: Option<f64>,
    #[command(flatten)]
    pub dds: DdsConfig,
}

impl ViewNodeSettings {
    pub fn validate(&self) -> Result<std::net::SocketAddr, SettingsError> {
        let addr = self.viewer.validate("")?;
        if let Some(d) = self.duration {
            positive("duration", d)?;
        }
        self.dds
            .addresses()
            .map_err(|e| SettingsError::Invalid(e.to_string()))?;
        Ok(addr)
    }
}

defaults_from_clap!(
    CameraSettings,
    IngestNodeSettings,
    BridgeSettings,
    BridgeNodeSettings,
    ReconSettings,
    ReconNodeSettings,
    ViewerSettings,
    ViewNodeSettings,
);

#[cfg(test)]
mod tests {
    use super::*;

    fn parse<T: clap::Args + clap::FromArgMatches>(argv: &[&str]) -> (T, clap::ArgMatches) {
        let cmd = T::augment_args(clap::Command::new("t").no_binary_name(true));
        let m = cmd.try_get_matches_from(argv).unwrap();
        (T::from_arg_matches(&m).unwrap(), m)
    }

    /// Every leaf key of `T`'s serialisation is a flag's id, so that [`resolve`] and the
    /// declared parameters find each setting's flag.
    fn keys_are_flags<T: clap::Args + clap::FromArgMatches + Serialize + Default>() {
        let cmd = T::augment_args(clap::Command::new("t"));
        let ids: Vec<String> = cmd
            .get_arguments()
            .map(|a| a.get_id().to_string())
            .collect();
        for (k, _) in crate::ros::params::leaves(&serde_json::to_value(T::default()).unwrap()) {
            assert!(ids.contains(&k), "{k} is not a flag of {ids:?}");
        }
    }

    #[test]
    fn every_settings_type_has_defaults_and_its_keys_are_its_flags() {
        keys_are_flags::<IngestNodeSettings>();
        keys_are_flags::<BridgeNodeSettings>();
        keys_are_flags::<ReconNodeSettings>();
        keys_are_flags::<ViewNodeSettings>();
        let b = BridgeSettings::default();
        assert_eq!((b.max_interval_ms, b.static_scene), (50.0, true));
        assert_eq!(ReconSettings::default().render_queue, 16);
        assert_eq!(DdsConfig::default().interfaces, ["127.0.0.1"]);
    }

    #[test]
    fn a_file_gives_the_settings_and_flags_given_go_on_top() {
        let dir = std::env::temp_dir().join(format!("stitch4d-settings-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let f = dir.join("bridge.yaml");
        std::fs::write(
            &f,
            "cameras: [a, b]\nprofile: mini\nbridge: {max_interval_ms: 80, static_scene: false}\n\
             dds: {domain_id: 7}\n",
        )
        .unwrap();
        let (flags, m) =
            parse::<BridgeNodeSettings>(&["--lower-bound-ms", "90", "--domain-id", "9"]);
        let s = resolve(&flags, &m, Some(&f)).unwrap();
        assert_eq!(s.cameras, ["a", "b"]);
        assert_eq!(s.profile, Profile::Mini);
        assert_eq!(s.bridge.max_interval_ms, 80.0);
        assert!(!s.bridge.static_scene);
        // given on the command line: wins over the file; not given: the file's or the default
        assert_eq!(s.bridge.lower_bound_ms, 90.0);
        assert_eq!(s.dds.domain_id, 9);
        assert_eq!(s.bridge.silence_timeout_ms, 2000.0);
        assert_eq!(s.dds.interfaces, ["127.0.0.1"]);
        // without a file: the flags alone
        assert_eq!(resolve(&flags, &m, None).unwrap(), flags);
        // an unknown key is refused by name
        std::fs::write(&f, "bridge: {max_interval: 80}\n").unwrap();
        let e = resolve(&flags, &m, Some(&f)).unwrap_err().to_string();
        assert!(
            e.contains("max_interval") && e.contains("bridge.yaml"),
            "{e}"
        );
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn old_flag_spellings_still_work() {
        let (s, _) = parse::<ReconNodeSettings>(&[
            "--cameras",
            "2",
            "--time-unit",
            "2",
            "--window",
            "5",
            "--checkpoint-every",
            "3",
        ]);
        assert_eq!(
            (
                s.recon.time_unit_s,
                s.recon.window_s,
                s.recon.checkpoint_every_s
            ),
            (2.0, Some(5.0), 3.0)
        );
        let (s, _) =
            parse::<BridgeNodeSettings>(&["--camera-height", "2.5", "--static-scene", "false"]);
        assert_eq!(s.bridge.camera_height_m, Some(2.5));
        assert!(!s.bridge.static_scene);
    }

    #[test]
    fn bad_settings_are_named() {
        let mut s = IngestNodeSettings::default();
        assert!(s.validate().unwrap_err().to_string().contains("name"));
        s.camera.name = "cam0".into();
        s.camera.image_topic = "/cam0/image_raw".into();
        let e = s.validate().unwrap_err().to_string();
        assert!(e.contains("give pose_topic, tf_frame or pose"), "{e}");
        s.camera.pose = Some([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]);
        assert!(s.validate().unwrap_err().to_string().contains("index"));
        s.index = Some(0);
        assert_eq!(s.validate().unwrap(), 0);
        assert!(parse_pose("1,2,3,0,0,0,2").is_err());
        assert!(parse_pose("1,2,3").unwrap_err().contains("3 numbers"));
        let mut b = BridgeNodeSettings::default();
        assert!(b.validate().unwrap_err().to_string().contains("cameras"));
        b.cameras = vec!["a".into()];
        b.bridge.static_frames = 0;
        assert!(b
            .validate()
            .unwrap_err()
            .to_string()
            .contains("static_frames"));
        let mut r = ReconNodeSettings::default();
        assert!(r.validate().unwrap_err().to_string().contains("--cameras"));
        r.cameras = Some(2);
        r.recon.recent_fraction = 2.0;
        assert!(r
            .validate()
            .unwrap_err()
            .to_string()
            .contains("recent_fraction"));
    }
}
