//! `stitch4d replay BAG`: a bag's messages onto the ROS 2 graph, as `ros2 bag play` does.

use std::collections::HashMap;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::Context as _;

use super::recon::{install_stop_signals, DdsArgs};
use crate::bag::reader::BagReader;
use crate::bag::{Durability, Qos, Reliability};
use crate::msgs::builtin_interfaces::Time;
use crate::msgs::rosgraph_msgs::Clock;
use crate::msgs::RosMessage;
use crate::ros::{self, wire::Wire, wire::WireBytes, wire::CDR_LE_HEADER};

/// The simulated-time topic.
pub const CLOCK_TOPIC: &str = "/clock";

/// The QoS a topic is offered with: the bag's recorded profile, else reliable keep-last
/// 16 (transient-local for the latched topics).
fn offered_qos(topic: &str, recorded: &str) -> ros2_client::QosProfile {
    let q = Qos::from_yaml(recorded).unwrap_or(Qos {
        reliability: Reliability::Reliable,
        durability: if topic == "/tf_static" || topic == "/scene/info" {
            Durability::TransientLocal
        } else {
            Durability::Volatile
        },
        depth: 16,
    });
    let depth = q.depth.max(1) as usize;
    let p = match q.reliability {
        Reliability::Reliable => ros::reliable_qos(depth),
        Reliability::BestEffort => ros::best_effort_qos(depth),
    };
    match q.durability {
        Durability::TransientLocal => p.durability(ros2_client::qos::Durability::TransientLocal),
        Durability::Volatile => p,
    }
}

/// Publishes a bag's messages with their original timing (log times, scaled by --rate)
/// and their original bytes (stamps included), like `ros2 bag play`, e.g. to replay a
/// recording into a running suite (`stitch4d launch …`). Each topic is offered with the
/// QoS recorded in the bag (`offered_qos_profiles`: reliability, durability, depth); a
/// topic recorded without one is reliable (keep last 16), `/tf_static` and `/scene/info`
/// transient-local. `--clock HZ` also publishes the bag's time on /clock
/// (rosgraph_msgs/msg/Clock) for nodes on sim time, as `ros2 bag play --clock` does.
///
///   stitch4d replay bags/intersection_s1.mcap \
///     --topics /cam0/image_raw,/cam0/pose,/cam1/image_raw,/cam1/pose
#[derive(clap::Args, Debug)]
#[command(verbatim_doc_comment)]
pub struct Args {
    /// The bag: an .mcap file or a rosbag2 directory.
    pub bag: PathBuf,
    /// Playback speed factor (2 = twice as fast).
    #[arg(long, default_value_t = 1.0)]
    pub rate: f64,
    /// Only these topics (comma-separated; default: every topic).
    #[arg(long, value_delimiter = ',')]
    pub topics: Vec<String>,
    /// Start over at the end, until SIGINT/SIGTERM.
    #[arg(long = "loop")]
    pub repeat: bool,
    /// Seconds to wait before the first message (lets subscribers discover the topics).
    #[arg(long, default_value_t = 2.0)]
    pub delay: f64,
    /// Publish the bag's time on /clock at this rate (Hz; e.g. 100).
    #[arg(long)]
    pub clock: Option<f64>,
    #[command(flatten)]
    pub dds: DdsArgs,
}

pub fn run(a: Args) -> anyhow::Result<()> {
    if !(a.rate.is_finite() && a.rate > 0.0) {
        anyhow::bail!("--rate {} must be > 0", a.rate);
    }
    if !(a.delay.is_finite() && a.delay >= 0.0) {
        anyhow::bail!("--delay {} must be ≥ 0", a.delay);
    }
    if let Some(hz) = a.clock {
        if !(hz.is_finite() && hz > 0.0 && hz <= 10_000.0) {
            anyhow::bail!("--clock {hz} must be in (0, 10000] Hz");
        }
    }
    let ctx = ros::context(&a.dds.config())?;
    let mut node = ros::node(&ctx, "replay")?;
    let stop = Arc::new(AtomicBool::new(false));
    install_stop_signals(&stop);
    let mut publishers: HashMap<String, ros2_client::Publisher<WireBytes>> = HashMap::new();
    let mut first_pass = true;
    let mut clock: Option<ros2_client::Publisher<Wire<Clock>>> = None;
    let clock_period = a.clock.map(|hz| Duration::from_secs_f64(1.0 / hz));
    let mut clock_sent = 0u64;
    let mut sent = 0u64;
    loop {
        let reader =
            BagReader::open(&a.bag).with_context(|| format!("opening {}", a.bag.display()))?;
        if first_pass {
            // publishers first, so subscribers can match before the first message
            let pre = BagReader::open(&a.bag)?;
            for m in pre.flatten() {
                let topic = m.topic.to_string();
                if publishers.contains_key(&topic)
                    || !(a.topics.is_empty() || a.topics.contains(&topic))
                {
                    continue;
                }
                let qos = offered_qos(&topic, &m.offered_qos);
                let t = node
                    .create_topic(
                        &ros::topic_name(&topic)?,
                        ros::type_name(&m.type_name)?,
                        &qos,
                    )
                    .map_err(|e| anyhow::anyhow!("creating {topic}: {e:?}"))?;
                let p = node
                    .create_publisher::<WireBytes>(&t, None)
                    .map_err(|e| anyhow::anyhow!("creating {topic}: {e:?}"))?;
                tracing::info!("{topic} ({})", m.type_name);
                publishers.insert(topic, p);
            }
            for t in &a.topics {
                if !publishers.contains_key(t) {
                    tracing::warn!("topic {t} is not in {}", a.bag.display());
                }
            }
            if a.clock.is_some() {
                let t = node
                    .create_topic(
                        &ros::topic_name(CLOCK_TOPIC)?,
                        ros::type_name(Clock::TYPE)?,
                        &ros::reliable_qos(1),
                    )
                    .map_err(|e| anyhow::anyhow!("creating {CLOCK_TOPIC}: {e:?}"))?;
                clock = Some(
                    node.create_publisher::<Wire<Clock>>(&t, None)
                        .map_err(|e| anyhow::anyhow!("creating {CLOCK_TOPIC}: {e:?}"))?,
                );
            }
            std::thread::sleep(Duration::from_secs_f64(a.delay));
            first_pass = false;
        }
        let t0 = Instant::now();
        let mut first_log: Option<u64> = None;
        for m in reader {
            if stop.load(Ordering::Relaxed) {
                break;
            }
            let m = match m {
                Ok(m) => m,
                Err(e) => {
                    tracing::warn!("{}: {e}; the rest of the bag is skipped", a.bag.display());
                    break;
                }
            };
            let Some(p) = publishers.get(&*m.topic) else {
                continue;
            };
            let l0 = *first_log.get_or_insert(m.log_time);
            let due = Duration::from_secs_f64(m.log_time.saturating_sub(l0) as f64 * 1e-9 / a.rate);
            loop {
                // /clock: the bag time of the playback position, at the requested rate
                if let (Some(p), Some(period)) = (&clock, clock_period) {
                    if t0.elapsed() >= period.mul_f64(clock_sent as f64) {
                        let bag_ns = l0 + (t0.elapsed().as_secs_f64() * a.rate * 1e9) as u64;
                        let msg = Clock {
                            clock: Time::from_nanos(bag_ns.min(m.log_time)),
                        };
                        if let Err(e) = p.publish(Wire(msg)) {
                            tracing::debug!("/clock not published: {e}");
                        }
                        clock_sent += 1;
                    }
                }
                if t0.elapsed() >= due || stop.load(Ordering::Relaxed) {
                    break;
                }
                let mut nap = (due - t0.elapsed()).min(Duration::from_millis(20));
                if let Some(period) = clock_period {
                    nap = nap.min(period);
                }
                std::thread::sleep(nap);
            }
            let Some(body) = m.data.strip_prefix(&CDR_LE_HEADER[..]) else {
                tracing::warn!(
                    "{} message {}: not little-endian CDR (header {:?}); skipped",
                    m.topic,
                    m.index,
                    m.data.get(..4)
                );
                continue;
            };
            match p.publish(WireBytes(body.to_vec())) {
                Ok(()) => sent += 1,
                Err(e) => tracing::warn!("{} message {} not published: {e}", m.topic, m.index),
            }
        }
        if !a.repeat || stop.load(Ordering::Relaxed) {
            break;
        }
    }
    tracing::info!("replay done: {sent} messages published, {clock_sent} /clock messages");
    // let reliable delivery finish before the participant goes away
    std::thread::sleep(Duration::from_secs(2));
    Ok(())
}
