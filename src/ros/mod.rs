//! Owns the ROS 2 graph glue (ros2-client over RustDDS): DDS participants bound to the
//! interfaces the config names, the topic names and QoS of the suite, the codec adapter
//! ([`wire`]), and the loops that connect transport-free node logic ([`crate::nodes`]) to
//! topics ([`render_topics`]).
//!
//! QoS (as rclcpp users expect): camera streams best effort, depth 2; render requests and
//! results reliable, depth 16; status and diagnostics reliable, depth 4; static info
//! transient-local.
//!
//! Network: a participant only uses the addresses in [`DdsConfig::interfaces`] (default
//! loopback only, so a first run never sends discovery into the user's network).

pub mod cyclone_service;
pub mod params;
pub mod render_topics;
pub mod service_mapping;
pub mod shm;
pub mod synth_client;
pub mod wire;

use std::net::IpAddr;

use ros2_client::{Context, MessageTypeName, Name, Node, NodeName, NodeOptions, QosProfile};
use serde::{Deserialize, Serialize};

/// Render requests (stitch4d/msg/RenderRequest).
pub const RENDER_REQUEST_TOPIC: &str = "/stitch4d/render_request";
/// Render results (stitch4d/msg/RenderResult).
pub const RENDER_RESULT_TOPIC: &str = "/stitch4d/render_result";
/// The colour of every successful render again, as sensor_msgs/Image (for rviz/Foxglove).
pub const RENDER_IMAGE_TOPIC: &str = "/stitch4d/render/image";
/// Standard diagnostics (diagnostic_msgs/msg/DiagnosticArray).
pub const DIAGNOSTICS_TOPIC: &str = "/diagnostics";
/// Node status (stitch4d/msg/ReconStatus).
pub const STATUS_TOPIC: &str = "/stitch4d/status";
/// The model's Gaussian centres (`sensor_msgs/msg/PointCloud2`, frame `world`).
pub const GAUSSIANS_TOPIC: &str = "/stitch4d/gaussians";
/// Ingest nodes → bridge node (`stitch4d/msg/CameraFrame`, reliable).
pub const CAMERA_FRAMES_TOPIC: &str = "/stitch4d/camera_frames";
/// Bridge node → reconstruction node (`stitch4d/msg/FrameSet`, reliable).
pub const FRAME_SETS_TOPIC: &str = "/stitch4d/frame_sets";
/// Bridge node → reconstruction node (`stitch4d/msg/RigPlan`, reliable, latched): the rig
/// the frame sets' bridges were planned in.
pub const RIG_PLAN_TOPIC: &str = "/stitch4d/rig_plan";

/// How long a publisher may go without a matched subscriber before its node says so.
pub const UNHEARD_GRACE: std::time::Duration = std::time::Duration::from_secs(10);

/// The warning of a publisher nobody hears: a suite on another DDS domain or interface
/// receives nothing, and without this the publisher's node would look healthy.
pub fn unheard_message(topics: &str, waited_s: f64, dds: &DdsConfig) -> String {
    format!(
        "no subscriber of {topics} matched after {waited_s:.1} s on DDS domain {} \
         (interfaces {:?}): nothing receives these messages; is the suite on the same \
         --domain-id and interfaces?",
        dds.domain_id, dds.interfaces
    )
}

/// Warns once when a node's output has had no matched subscriber for [`UNHEARD_GRACE`]
/// since the node started (ingest's camera frames, the bridge's frame sets).
#[derive(Debug)]
pub struct Unheard {
    since: std::time::Instant,
    warned: bool,
}

impl Unheard {
    pub fn new(now: std::time::Instant) -> Self {
        Self {
            since: now,
            warned: false,
        }
    }

    /// True the first time the grace has passed and `subscribers()` (matched now; `None`:
    /// the transport cannot tell) says none, when the caller should warn. Asked once: a
    /// subscriber seen after the grace ends the watch.
    pub fn due(
        &mut self,
        now: std::time::Instant,
        subscribers: impl FnOnce() -> Option<usize>,
    ) -> bool {
        if self.warned || now.duration_since(self.since) < UNHEARD_GRACE {
            return false;
        }
        self.warned = true;
        subscribers() == Some(0)
    }
}

/// Errors of the ROS glue.
#[derive(Debug, thiserror::Error)]
pub enum RosError {
    #[error("invalid DDS setting: {0}")]
    Config(String),
    #[error("cannot create {what}: {detail}")]
    Create { what: String, detail: String },
}

/// DDS settings of a node (the flags every node takes; config section `dds`).
#[derive(clap::Args, Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DdsConfig {
    /// DDS domain id (ROS_DOMAIN_ID), 0–232.
    #[arg(long, default_value_t = 0)]
    pub domain_id: u16,
    /// IP address of an interface DDS may use (repeatable; default 127.0.0.1: loopback
    /// only, nothing leaves the machine). Give a host's LAN address to reach other hosts.
    #[arg(long = "interface", default_value = "127.0.0.1")]
    pub interfaces: Vec<String>,
}

crate::ros::params::defaults_from_clap!(DdsConfig);

impl DdsConfig {
    pub fn addresses(&self) -> Result<Vec<IpAddr>, RosError> {
        if self.domain_id > 232 {
            return Err(RosError::Config(format!(
                "domain_id {} is out of range (0–232)",
                self.domain_id
            )));
        }
        if self.interfaces.is_empty() {
            return Err(RosError::Config(
                "dds.interfaces is empty: name at least one address (127.0.0.1 for loopback)"
                    .into(),
            ));
        }
        self.interfaces
            .iter()
            .map(|s| {
                s.parse::<IpAddr>().map_err(|e| {
                    RosError::Config(format!(
                        "dds.interfaces entry {s:?} is not an IP address: {e}"
                    ))
                })
            })
            .collect()
    }
}

fn create_err(what: impl Into<String>) -> impl FnOnce(String) -> RosError {
    let what = what.into();
    move |detail| RosError::Create { what, detail }
}

/// A ROS 2 context whose participant uses only the configured interfaces.
pub fn context(cfg: &DdsConfig) -> Result<Context, RosError> {
    let addrs = cfg.addresses()?;
    let dp = ros2_client::dds::rustdds::DomainParticipantBuilder::new(cfg.domain_id)
        .with_only_networks(addrs)
        .build()
        .map_err(|e| create_err("DDS participant")(format!("{e:?}")))?;
    Context::from_domain_participant(dp).map_err(|e| create_err("ROS context")(format!("{e:?}")))
}

/// A node `/stitch4d/<name>` (or what `--ros-args -r __node:=… -r __ns:=…` say) with
/// rosout enabled, the process's settings declared as its ROS parameters (read-only while
/// it runs; [`params`]) and the parameter services (`ros2 param list|get|describe|set`)
/// served by the node's spinner on a thread of its own, which ends with the node.
pub fn node(ctx: &Context, name: &str) -> Result<Node, RosError> {
    let p = params::get();
    let ns = p.ros.namespace.as_deref().unwrap_or("/stitch4d");
    let base = p.ros.node_name.as_deref().unwrap_or(name);
    let nn = NodeName::new(ns, base)
        .map_err(|e| create_err(format!("node name {ns}/{base}"))(format!("{e:?}")))?;
    let started = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let mut opts = NodeOptions::new()
        .enable_rosout(true)
        .parameter_validator(params::read_only_validator(started.clone()));
    for d in p.declared {
        opts = opts.declare_parameter(&d.name, d.value);
    }
    let mut node = ctx
        .new_node(nn, opts)
        .map_err(|e| create_err(format!("node {base}"))(format!("{e:?}")))?;
    started.store(true, std::sync::atomic::Ordering::SeqCst);
    let spinner = node
        .spinner()
        .map_err(|e| create_err(format!("node {base} spinner"))(format!("{e:?}")))?;
    std::thread::Builder::new()
        .name("ros-spinner".into())
        .spawn(move || {
            if let Err(e) = futures::executor::block_on(spinner.spin()) {
                tracing::warn!("parameter services stopped: {e:?}");
            }
        })
        .map_err(|e| create_err("spinner thread")(e.to_string()))?;
    Ok(node)
}

/// Splits a full topic name `/a/b/c` (after the command line's `-r /from:=/to` remaps)
/// into ros2-client's namespace and base name.
pub fn topic_name(full: &str) -> Result<Name, RosError> {
    let full = params::remapped(full);
    let full = full.as_str();
    let (ns, base) = match full.rsplit_once('/') {
        Some(("", b)) => ("/", b),
        Some((n, b)) => (n, b),
        None => ("/", full),
    };
    Name::new(ns, base).map_err(|e| RosError::Config(format!("topic name {full:?}: {e:?}")))
}

/// The DDS type name parts of a full ROS type `pkg/msg/Type`.
pub fn type_name(full: &str) -> Result<MessageTypeName, RosError> {
    let mut it = full.split('/');
    match (it.next(), it.next(), it.next(), it.next()) {
        (Some(pkg), Some("msg"), Some(ty), None) => Ok(MessageTypeName::new(pkg, ty)),
        _ => Err(RosError::Config(format!(
            "{full:?} is not a pkg/msg/Type name"
        ))),
    }
}

/// Reliable, volatile, keep last `depth` (requests, results, status).
pub fn reliable_qos(depth: usize) -> QosProfile {
    QosProfile::publisher_default().history(ros2_client::qos::History::KeepLast { depth })
}

/// Reliable, transient-local, keep last 1: a latched topic (`/tf_static`'s QoS), whose
/// last sample a subscriber that joins later still gets.
pub fn latched_qos() -> QosProfile {
    reliable_qos(1).durability(ros2_client::qos::Durability::TransientLocal)
}

/// Best effort, volatile, keep last `depth` (camera streams).
pub fn best_effort_qos(depth: usize) -> QosProfile {
    QosProfile::subscription_default().history(ros2_client::qos::History::KeepLast { depth })
}

/// A publisher of `M` on `topic` through the project's codec.
pub fn publisher<M: crate::msgs::RosMessage>(
    node: &mut Node,
    topic: &str,
    qos: &QosProfile,
) -> Result<ros2_client::Publisher<wire::Wire<M>>, RosError> {
    let t = node
        .create_topic(&topic_name(topic)?, type_name(M::TYPE)?, qos)
        .map_err(|e| create_err(topic)(format!("{e:?}")))?;
    node.create_publisher::<wire::Wire<M>>(&t, None)
        .map_err(|e| create_err(topic)(format!("{e:?}")))
}

/// A subscription to `topic` (type `M`) that hands over raw CDR bodies, decoded by
/// [`take_all`] so a malformed sample is reported, not fatal.
pub fn subscription<M: crate::msgs::RosMessage>(
    node: &mut Node,
    topic: &str,
    qos: &QosProfile,
) -> Result<ros2_client::Subscription<wire::RawBody>, RosError> {
    let t = node
        .create_topic(&topic_name(topic)?, type_name(M::TYPE)?, qos)
        .map_err(|e| create_err(topic)(format!("{e:?}")))?;
    node.create_subscription::<wire::RawBody>(&t, None)
        .map_err(|e| create_err(topic)(format!("{e:?}")))
}

/// Follows each writer's sequence numbers on one subscription: a gap is samples the
/// transport lost before this node read them (a reader history that overflowed, a
/// best-effort datagram dropped), counted so that nothing is lost silently.
#[derive(Default)]
pub struct Gaps {
    last: std::collections::HashMap<ros2_client::Gid, i64>,
}

impl Gaps {
    /// How many samples of `info`'s writer were skipped before this one.
    pub fn skipped(&mut self, info: &ros2_client::MessageInfo) -> u64 {
        let seq = info.sequence_number();
        let prev = self.last.insert(info.publisher_gid(), seq);
        match prev {
            Some(p) if seq > p + 1 => (seq - p - 1) as u64,
            _ => 0,
        }
    }
}

/// [`take_all`], also counting in `gaps` the samples the transport lost before them.
pub fn take_all_counting_gaps<M: crate::msgs::RosMessage>(
    sub: &ros2_client::Subscription<wire::RawBody>,
    topic: &str,
    malformed: &std::sync::atomic::AtomicU64,
    gaps: &mut Gaps,
) -> (Vec<M>, u64) {
    let (got, lost) = take_with(sub, topic, malformed, Some(gaps), wire::decode_body::<M>);
    (got.into_iter().map(|(m, _)| m).collect(), lost)
}

/// Every sample waiting on `sub`, decoded as `M`; undecodable ones are logged (naming
/// the topic) and counted in `malformed`.
pub fn take_all<M: crate::msgs::RosMessage>(
    sub: &ros2_client::Subscription<wire::RawBody>,
    topic: &str,
    malformed: &std::sync::atomic::AtomicU64,
) -> Vec<M> {
    let (got, _) = take_with(sub, topic, malformed, None, wire::decode_body::<M>);
    got.into_iter().map(|(m, _)| m).collect()
}

/// The one reading loop of raw subscriptions: every sample waiting on `sub`, decoded by
/// `decode`, with its `MessageInfo`; undecodable and unreadable samples are logged (naming
/// `topic`) and counted in `malformed`; with `gaps`, also returns how many samples the
/// transport lost before these.
pub fn take_with<T, E: std::fmt::Display>(
    sub: &ros2_client::Subscription<wire::RawBody>,
    topic: &str,
    malformed: &std::sync::atomic::AtomicU64,
    mut gaps: Option<&mut Gaps>,
    decode: impl Fn(&[u8]) -> Result<T, E>,
) -> (Vec<(T, ros2_client::MessageInfo)>, u64) {
    let mut out = Vec::new();
    let mut lost = 0;
    loop {
        match sub.take_seed(wire::RawSeed) {
            Ok(Some((raw, info))) => {
                if let Some(g) = gaps.as_deref_mut() {
                    lost += g.skipped(&info);
                }
                match decode(&raw.0) {
                    Ok(m) => out.push((m, info)),
                    Err(e) => {
                        malformed.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                        tracing::warn!("malformed {topic} sample ignored: {e}");
                    }
                }
            }
            Ok(None) => return (out, lost),
            Err(e) => {
                malformed.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                tracing::warn!("unreadable {topic} sample ignored: {e:?}");
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_unheard_publisher_is_reported_once_after_the_grace() {
        let t0 = std::time::Instant::now();
        let mut u = Unheard::new(t0);
        assert!(!u.due(t0, || Some(0)), "within the grace");
        let later = t0 + UNHEARD_GRACE;
        assert!(u.due(later, || Some(0)));
        assert!(!u.due(later, || Some(0)), "once");
        let mut heard = Unheard::new(t0);
        assert!(!heard.due(later, || Some(2)));
        let mut shm = Unheard::new(t0);
        assert!(!shm.due(later, || None), "a transport that cannot tell");
        let m = unheard_message("/a", 10.0, &DdsConfig::default());
        assert!(m.contains("/a") && m.contains("domain 0"), "{m}");
    }

    #[test]
    fn dds_settings_are_checked() {
        assert_eq!(
            DdsConfig::default().addresses().unwrap(),
            vec!["127.0.0.1".parse::<IpAddr>().unwrap()]
        );
        let bad = DdsConfig {
            interfaces: vec!["eth0".into()],
            ..Default::default()
        };
        assert!(bad
            .addresses()
            .unwrap_err()
            .to_string()
            .contains("\"eth0\""));
        let empty = DdsConfig {
            interfaces: vec![],
            ..Default::default()
        };
        assert!(empty.addresses().is_err());
        let dom = DdsConfig {
            domain_id: 300,
            ..Default::default()
        };
        assert!(dom.addresses().unwrap_err().to_string().contains("300"));
    }

    #[test]
    fn names_split_like_ros() {
        let n = topic_name("/stitch4d/render_request").unwrap();
        assert_eq!(
            n.to_dds_name("rt", &NodeName::new("/", "x").unwrap(), ""),
            "rt/stitch4d/render_request"
        );
        let t = type_name("stitch4d/msg/RenderRequest").unwrap();
        assert_eq!(t.dds_msg_type(), "stitch4d::msg::dds_::RenderRequest_");
        assert!(type_name("stitch4d/RenderRequest").is_err());
    }
}
