//! Owns how node frames travel between the suite's processes: DDS topics (default, any
//! host) or iceoryx2 shared memory (same host, when the launch config says
//! `frames: iceoryx2`): [`FramePublisher`] and [`FrameSubscription`] hide which.
//!
//! The bytes are the same either way: a sample is the message's CDR encoding by our codec
//! (encapsulation header included, as in a bag), so one codec serves bags, DDS and shared
//! memory. The publisher writes the encoding once into a loaned shared-memory slice; the
//! subscriber decodes straight from the shared slice (no socket, no fragments, no copy
//! through the kernel).
//!
//! An iceoryx2 service per topic, named `<prefix><topic>` (prefix default `stitch4d`, so
//! two suites on one host can be kept apart), publish-subscribe of byte slices that grow
//! as needed (power-of-two reallocation). Like the DDS QoS it replaces (reliable, keep
//! last N), a subscriber's buffer holds the newest N samples: 64 camera frames, 16 frame
//! sets; a publisher never blocks on a slow or dead subscriber.
//!
//! iceoryx2's ports are not `Send`: create and use them on one thread (the nodes' main
//! loops do).

use std::sync::atomic::{AtomicU64, Ordering};

use iceoryx2::prelude::{ipc, AllocationStrategy, NodeBuilder, ServiceName, SignalHandlingMode};
use ros2_client::{Node, Publisher, Subscription};

use super::wire::{RawBody, Wire};
use super::{reliable_qos, RosError};
use crate::msgs::RosMessage;

/// How node frames (camera frames, frame sets) travel.
#[derive(
    clap::ValueEnum,
    Clone,
    Copy,
    Debug,
    Default,
    PartialEq,
    Eq,
    serde::Serialize,
    serde::Deserialize,
)]
#[serde(rename_all = "lowercase")]
pub enum FramesTransport {
    /// DDS topics (any host).
    #[default]
    Dds,
    /// iceoryx2 shared memory (every node on this host).
    Iceoryx2,
}

/// Settings of the frame transport (every node that sends or takes frames).
#[derive(clap::Args, Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FramesArgs {
    /// How node frames travel between ingest, bridge and reconstruction nodes: `dds`
    /// (topics, any host) or `iceoryx2` (shared memory; all three on this host).
    #[arg(long, value_enum, default_value = "dds")]
    pub frames: FramesTransport,
    /// iceoryx2 service-name prefix: suites on one host with different prefixes do not
    /// see each other's frames.
    #[arg(long, default_value = "stitch4d")]
    pub shm_prefix: String,
}

crate::ros::params::defaults_from_clap!(FramesArgs);

/// The iceoryx2 service of `topic`.
pub fn service_name(prefix: &str, topic: &str) -> Result<ServiceName, RosError> {
    let name = format!("{prefix}{topic}");
    ServiceName::new(&name)
        .map_err(|e| RosError::Config(format!("iceoryx2 service name {name:?}: {e:?}")))
}

fn shm_err(what: &str) -> impl Fn(String) -> RosError + '_ {
    move |detail| RosError::Create {
        what: format!("iceoryx2 {what}"),
        detail,
    }
}

/// Where frames of `topic` travel, for logs.
pub fn describe(args: &FramesArgs, topic: &str) -> String {
    match args.frames {
        FramesTransport::Dds => topic.to_string(),
        FramesTransport::Iceoryx2 => format!("iceoryx2 {}{topic}", args.shm_prefix),
    }
}

/// Samples a subscriber of `topic` keeps, as the DDS depth of that topic.
fn depth_of(topic: &str) -> usize {
    if topic == super::CAMERA_FRAMES_TOPIC {
        64
    } else {
        16
    }
}

type ShmService =
    iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, [u8], ()>;

fn open_service(
    node: &iceoryx2::node::Node<ipc::Service>,
    prefix: &str,
    topic: &str,
) -> Result<ShmService, RosError> {
    node.service_builder(&service_name(prefix, topic)?)
        .publish_subscribe::<[u8]>()
        .max_publishers(32)
        .max_subscribers(8)
        .history_size(0)
        .subscriber_max_buffer_size(depth_of(topic))
        .enable_safe_overflow(true)
        .open_or_create()
        .map_err(|e| shm_err(topic)(format!("{e:?}")))
}

/// An iceoryx2 node that leaves signals alone: the nodes stop on SIGINT/SIGTERM through
/// their own handlers (`nodes::runtime::install_stop_signals`), which iceoryx2's default
/// termination handler would replace.
fn shm_node() -> Result<iceoryx2::node::Node<ipc::Service>, RosError> {
    NodeBuilder::new()
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .map_err(|e| shm_err("node")(format!("{e:?} (iceoryx2 needs a writable /dev/shm)")))
}

/// A publisher of `M` on `topic` over the configured transport (one per node and topic:
/// the variants' size difference costs nothing).
#[allow(clippy::large_enum_variant)]
pub enum FramePublisher<M: RosMessage> {
    Dds(Publisher<Wire<M>>),
    Shm {
        // the node owns the service's resources; kept alive with the port
        _node: iceoryx2::node::Node<ipc::Service>,
        publisher: iceoryx2::port::publisher::Publisher<ipc::Service, [u8], ()>,
        topic: String,
        _m: std::marker::PhantomData<M>,
    },
}

impl<M: RosMessage> FramePublisher<M> {
    pub fn new(
        ros: &mut Node,
        args: &FramesArgs,
        topic: &str,
        depth: usize,
    ) -> Result<Self, RosError> {
        match args.frames {
            FramesTransport::Dds => Ok(Self::Dds(super::publisher::<M>(
                ros,
                topic,
                &reliable_qos(depth),
            )?)),
            FramesTransport::Iceoryx2 => {
                let node = shm_node()?;
                let service = open_service(&node, &args.shm_prefix, topic)?;
                let publisher = service
                    .publisher_builder()
                    .initial_max_slice_len(1 << 16)
                    .allocation_strategy(AllocationStrategy::PowerOfTwo)
                    .create()
                    .map_err(|e| shm_err(topic)(format!("{e:?}")))?;
                Ok(Self::Shm {
                    _node: node,
                    publisher,
                    topic: topic.to_string(),
                    _m: std::marker::PhantomData,
                })
            }
        }
    }

    /// Matched subscribers (DDS); `None` over iceoryx2, which does not say here.
    pub fn subscribers(&self, node: &Node) -> Option<usize> {
        match self {
            Self::Dds(p) => Some(p.get_subscription_count(node)),
            Self::Shm { .. } => None,
        }
    }

    /// Publishes `msg`; an error says what failed.
    pub fn publish(&self, msg: M) -> Result<(), String> {
        match self {
            Self::Dds(p) => p.publish(Wire(msg)).map_err(|e| e.to_string()),
            Self::Shm {
                publisher, topic, ..
            } => {
                let bytes = msg.encode();
                let sample = publisher.loan_slice_uninit(bytes.len()).map_err(|e| {
                    format!(
                        "iceoryx2 {topic}: no shared memory for {} bytes: {e:?}",
                        bytes.len()
                    )
                })?;
                sample
                    .write_from_slice(&bytes)
                    .send()
                    .map(|_| ())
                    .map_err(|e| format!("iceoryx2 {topic}: {e:?}"))
            }
        }
    }
}

/// A subscription to `topic` over the configured transport (one per node and topic).
#[allow(clippy::large_enum_variant)]
pub enum FrameSubscription {
    Dds(Subscription<RawBody>),
    Shm {
        _node: iceoryx2::node::Node<ipc::Service>,
        subscriber: iceoryx2::port::subscriber::Subscriber<ipc::Service, [u8], ()>,
    },
}

impl FrameSubscription {
    pub fn new<M: RosMessage>(
        ros: &mut Node,
        args: &FramesArgs,
        topic: &str,
        depth: usize,
    ) -> Result<Self, RosError> {
        match args.frames {
            FramesTransport::Dds => Ok(Self::Dds(super::subscription::<M>(
                ros,
                topic,
                &reliable_qos(depth),
            )?)),
            FramesTransport::Iceoryx2 => {
                let node = shm_node()?;
                let service = open_service(&node, &args.shm_prefix, topic)?;
                let subscriber = service
                    .subscriber_builder()
                    .create()
                    .map_err(|e| shm_err(topic)(format!("{e:?}")))?;
                Ok(Self::Shm {
                    _node: node,
                    subscriber,
                })
            }
        }
    }

    /// Every sample waiting, decoded as `M`; undecodable ones are logged (naming the
    /// topic) and counted in `malformed`.
    pub fn take_all<M: RosMessage>(&self, topic: &str, malformed: &AtomicU64) -> Vec<M> {
        match self {
            Self::Dds(sub) => super::take_all::<M>(sub, topic, malformed),
            Self::Shm { subscriber, .. } => {
                let mut out = Vec::new();
                loop {
                    match subscriber.receive() {
                        Ok(Some(sample)) => match M::decode(sample.payload()) {
                            Ok(m) => out.push(m),
                            Err(e) => {
                                malformed.fetch_add(1, Ordering::Relaxed);
                                tracing::warn!("malformed {topic} sample ignored (iceoryx2): {e}");
                            }
                        },
                        Ok(None) => return out,
                        Err(e) => {
                            malformed.fetch_add(1, Ordering::Relaxed);
                            tracing::warn!("unreadable {topic} sample ignored (iceoryx2): {e:?}");
                            return out;
                        }
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::msgs::std_msgs::Header;
    use crate::msgs::stitch4d::CameraFrame;

    /// A subscription and a publisher of `topic` under `prefix` in this process (each on an
    /// iceoryx2 node of its own), and the node that opened the service.
    fn shm_pair(
        prefix: &str,
        topic: &str,
        initial_slice: usize,
    ) -> (
        iceoryx2::node::Node<ipc::Service>,
        FrameSubscription,
        FramePublisher<CameraFrame>,
    ) {
        let node = shm_node().unwrap();
        let service = open_service(&node, prefix, topic).unwrap();
        let sub = FrameSubscription::Shm {
            _node: shm_node().unwrap(),
            subscriber: service.subscriber_builder().create().unwrap(),
        };
        let publisher = FramePublisher::<CameraFrame>::Shm {
            _node: shm_node().unwrap(),
            publisher: service
                .publisher_builder()
                .initial_max_slice_len(initial_slice)
                .allocation_strategy(AllocationStrategy::PowerOfTwo)
                .create()
                .unwrap(),
            topic: topic.into(),
            _m: std::marker::PhantomData,
        };
        (node, sub, publisher)
    }

    /// Shared memory within one process (two iceoryx2 nodes): what goes in comes out,
    /// the same bytes as our codec's, in order; a sample that is not CDR is counted.
    #[test]
    fn frames_cross_shared_memory_with_our_codec() {
        let args = FramesArgs {
            frames: FramesTransport::Iceoryx2,
            shm_prefix: format!("stitch4d_test_{}", std::process::id()),
        };
        let topic = super::super::CAMERA_FRAMES_TOPIC;
        let (_node, sub, publisher) = shm_pair(&args.shm_prefix, topic, 16);
        let frames: Vec<CameraFrame> = (0..3)
            .map(|k| CameraFrame {
                header: Header::new(k * 100, "cam0"),
                camera: k as u32,
                image: crate::msgs::sensor_msgs::Image {
                    width: 2 << k,
                    height: 1 << k,
                    encoding: "rgb8".into(),
                    step: 3 * (2 << k),
                    data: vec![k as u8; 3 * (2 << k) * (1 << k) * 1000],
                    ..Default::default()
                },
                ..Default::default()
            })
            .collect();
        for f in &frames {
            publisher.publish(f.clone()).unwrap();
        }
        let malformed = AtomicU64::new(0);
        let got = sub.take_all::<CameraFrame>(topic, &malformed);
        assert_eq!(got, frames, "growing slices, in order");
        assert_eq!(malformed.load(Ordering::Relaxed), 0);
        // raw bytes that are no CameraFrame
        let FramePublisher::Shm { publisher: raw, .. } = &publisher else {
            unreachable!()
        };
        raw.loan_slice_uninit(3)
            .unwrap()
            .write_from_slice(&[1, 2, 3])
            .send()
            .unwrap();
        assert!(sub.take_all::<CameraFrame>(topic, &malformed).is_empty());
        assert_eq!(malformed.load(Ordering::Relaxed), 1);
        assert!(service_name("x", "/a/b").is_ok());
    }

    /// A subscriber that falls behind keeps the newest samples up to its topic's DDS
    /// depth (the bridge's 64 camera frames, recon's 16 frame sets); older ones are
    /// overwritten, not queued without bound.
    #[test]
    fn a_slow_subscriber_keeps_its_topic_s_depth_of_newest_samples() {
        for (topic, depth) in [
            (super::super::CAMERA_FRAMES_TOPIC, 64usize),
            (super::super::FRAME_SETS_TOPIC, 16),
        ] {
            let prefix = format!("stitch4d_depth_{}_{depth}", std::process::id());
            let (_node, sub, publisher) = shm_pair(&prefix, topic, 1 << 10);
            let sent = 80u32;
            for k in 0..sent {
                let frame = CameraFrame {
                    camera: k,
                    ..Default::default()
                };
                publisher.publish(frame).unwrap();
            }
            let malformed = AtomicU64::new(0);
            let got: Vec<u32> = sub
                .take_all::<CameraFrame>(topic, &malformed)
                .iter()
                .map(|f| f.camera)
                .collect();
            let newest: Vec<u32> = (sent - depth as u32..sent).collect();
            assert_eq!(got, newest, "{topic}");
        }
    }

    /// Logs name the transport a topic's frames take.
    #[test]
    fn logs_name_the_frames_transport() {
        let mut args = FramesArgs {
            frames: FramesTransport::Dds,
            shm_prefix: "p_".into(),
        };
        assert_eq!(describe(&args, "/t"), "/t");
        args.frames = FramesTransport::Iceoryx2;
        assert_eq!(describe(&args, "/t"), "iceoryx2 p_/t");
    }
}
