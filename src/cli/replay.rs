//! `stitch4d replay BAG`: a bag's messages onto the ROS 2 graph, as `ros2 bag play` does.

use std::collections::HashMap;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::Context as _;

use crate::bag::reader::BagReader;
use crate::bag::{Durability, Qos, Reliability};
use crate::msgs::builtin_interfaces::Time;
use crate::msgs::rosgraph_msgs::Clock;
use crate::msgs::RosMessage;
use crate::nodes::runtime::install_stop_signals;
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
    /// Start over at the end, until SIGINT/SIGTERM (or --passes).
    #[arg(long = "loop")]
    pub repeat: bool,
    /// With --loop: shift the header stamps of every pass after the first by the bag's
    /// span plus one frame period (pass k: + k × period), so a short bag becomes one long
    /// stream whose stamps keep increasing, as cameras' do (sensor_msgs/Image,
    /// CompressedImage and geometry_msgs/PoseStamped; other topics keep their bytes).
    #[arg(long)]
    pub restamp: bool,
    /// With --loop: stop after this many passes.
    #[arg(long)]
    pub passes: Option<u64>,
    /// Seconds to wait before the first message (lets subscribers discover the topics).
    #[arg(long, default_value_t = 2.0)]
    pub delay: f64,
    /// Publish the bag's time on /clock at this rate (Hz; e.g. 100).
    #[arg(long)]
    pub clock: Option<f64>,
    #[command(flatten)]
    pub dds: crate::ros::DdsConfig,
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
    let ctx = ros::context(&a.dds)?;
    let mut node = ros::node(&ctx, "replay")?;
    let stop = Arc::new(AtomicBool::new(false));
    install_stop_signals(&stop);
    let mut publishers: HashMap<String, ros2_client::Publisher<WireBytes>> = HashMap::new();
    let mut first_pass = true;
    let mut clock: Option<ros2_client::Publisher<Wire<Clock>>> = None;
    let clock_period = a.clock.map(|hz| Duration::from_secs_f64(1.0 / hz));
    let mut clock_sent = 0u64;
    let mut sent = 0u64;
    let restamp = a.repeat && a.restamp;
    let period_ns = if restamp {
        let p = restamp_period_ns(&a.bag, &a.topics)?;
        tracing::info!(
            "looping with restamped headers: pass k is shifted by k × {:.3} s",
            p as f64 * 1e-9
        );
        p
    } else {
        0
    };
    let mut pass = 0u64;
    let mut stream_start: Option<Instant> = None;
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
            // a suite on another domain or interface hears nothing: say so before playing
            let unheard = unmatched(&publishers, &node);
            if !unheard.is_empty() {
                tracing::warn!(
                    "{}",
                    ros::unheard_message(&unheard.join(", "), a.delay, &a.dds)
                );
            }
        }
        // restamped passes follow each other at the stream's own rate
        let origin = *stream_start.get_or_insert_with(Instant::now);
        let t0 = if restamp {
            let start =
                origin + Duration::from_secs_f64(pass as f64 * period_ns as f64 * 1e-9 / a.rate);
            while Instant::now() < start && !stop.load(Ordering::Relaxed) {
                std::thread::sleep(Duration::from_millis(2));
            }
            start
        } else {
            Instant::now()
        };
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
                let mut nap = due
                    .saturating_sub(t0.elapsed())
                    .min(Duration::from_millis(20));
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
            let mut body = body.to_vec();
            if restamp && pass > 0 && has_leading_header(&m.type_name) {
                if let Err(e) = shift_header_stamp(&mut body, pass * period_ns) {
                    tracing::warn!("{} message {}: {e}; skipped", m.topic, m.index);
                    continue;
                }
            }
            match p.publish(WireBytes(body)) {
                Ok(()) => sent += 1,
                Err(e) => tracing::warn!("{} message {} not published: {e}", m.topic, m.index),
            }
        }
        pass += 1;
        if !a.repeat || stop.load(Ordering::Relaxed) || a.passes.is_some_and(|n| pass >= n) {
            break;
        }
    }
    let unheard = unmatched(&publishers, &node);
    if unheard.is_empty() {
        tracing::info!("replay done: {sent} messages published, {clock_sent} /clock messages");
    } else {
        tracing::warn!(
            "replay done: {sent} messages published, {clock_sent} /clock messages; no \
             subscriber ever matched {}",
            unheard.join(", ")
        );
    }
    // let reliable delivery finish before the participant goes away
    std::thread::sleep(Duration::from_secs(2));
    Ok(())
}

/// Types whose CDR body starts with a `std_msgs/Header` (its stamp: i32 sec, u32 nanosec).
fn has_leading_header(type_name: &str) -> bool {
    matches!(
        type_name,
        "sensor_msgs/msg/Image"
            | "sensor_msgs/msg/CompressedImage"
            | "geometry_msgs/msg/PoseStamped"
    )
}

/// Adds `shift_ns` to the header stamp at the start of a CDR body (little-endian).
fn shift_header_stamp(body: &mut [u8], shift_ns: u64) -> anyhow::Result<()> {
    let (Some(sec), Some(nsec)) = (body.get(0..4), body.get(4..8)) else {
        anyhow::bail!("body too short for a header stamp");
    };
    let sec = i32::from_le_bytes([sec[0], sec[1], sec[2], sec[3]]);
    let nsec = u32::from_le_bytes([nsec[0], nsec[1], nsec[2], nsec[3]]);
    if sec < 0 || nsec >= 1_000_000_000 {
        anyhow::bail!("header stamp {sec} s {nsec} ns is not a valid time");
    }
    let ns = (sec as u64 * 1_000_000_000 + nsec as u64)
        .checked_add(shift_ns)
        .ok_or_else(|| anyhow::anyhow!("shifted stamp overflows"))?;
    let new_sec = i32::try_from(ns / 1_000_000_000)
        .map_err(|_| anyhow::anyhow!("shifted stamp beyond 2038"))?;
    body[0..4].copy_from_slice(&new_sec.to_le_bytes());
    body[4..8].copy_from_slice(&((ns % 1_000_000_000) as u32).to_le_bytes());
    Ok(())
}

/// The restamp period of a bag: the span of its header stamps (restamped types, chosen
/// topics) plus the smallest gap between two stamps of one topic (one frame period).
fn restamp_period_ns(bag: &std::path::Path, topics: &[String]) -> anyhow::Result<u64> {
    let mut per_topic: HashMap<String, Vec<u64>> = HashMap::new();
    for m in BagReader::open(bag)?.flatten() {
        if !(topics.is_empty() || topics.iter().any(|t| *t == *m.topic))
            || !has_leading_header(&m.type_name)
        {
            continue;
        }
        let Some(body) = m.data.strip_prefix(&CDR_LE_HEADER[..]) else {
            continue;
        };
        if let (Some(s), Some(n)) = (body.get(0..4), body.get(4..8)) {
            let sec = i32::from_le_bytes([s[0], s[1], s[2], s[3]]);
            let nsec = u32::from_le_bytes([n[0], n[1], n[2], n[3]]);
            if sec >= 0 && nsec < 1_000_000_000 {
                per_topic
                    .entry(m.topic.to_string())
                    .or_default()
                    .push(sec as u64 * 1_000_000_000 + nsec as u64);
            }
        }
    }
    let all: Vec<u64> = per_topic.values().flatten().copied().collect();
    let (Some(lo), Some(hi)) = (all.iter().min(), all.iter().max()) else {
        anyhow::bail!("{}: no stamped camera messages to restamp", bag.display());
    };
    let gap = per_topic
        .values_mut()
        .filter_map(|v| {
            v.sort_unstable();
            v.windows(2).map(|w| w[1] - w[0]).filter(|d| *d > 0).min()
        })
        .min()
        .unwrap_or(100_000_000);
    Ok(hi - lo + gap)
}

/// The topics whose publisher has no matched subscriber now (sorted).
fn unmatched(
    publishers: &HashMap<String, ros2_client::Publisher<WireBytes>>,
    node: &ros2_client::Node,
) -> Vec<String> {
    let mut out: Vec<String> = publishers
        .iter()
        .filter(|(_, p)| p.get_subscription_count(node) == 0)
        .map(|(t, _)| t.clone())
        .collect();
    out.sort();
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_header_stamp_is_shifted_with_its_carry() {
        let mut body = Vec::new();
        body.extend_from_slice(&5i32.to_le_bytes());
        body.extend_from_slice(&900_000_000u32.to_le_bytes());
        body.extend_from_slice(b"rest");
        shift_header_stamp(&mut body, 1_200_000_000).unwrap();
        assert_eq!(&body[0..4], &7i32.to_le_bytes());
        assert_eq!(&body[4..8], &100_000_000u32.to_le_bytes());
        assert_eq!(&body[8..], b"rest");
        let mut bad = 3i32.to_le_bytes().to_vec();
        bad.extend_from_slice(&1_000_000_000u32.to_le_bytes());
        assert!(shift_header_stamp(&mut bad, 1).is_err());
        assert!(shift_header_stamp(&mut [0u8; 6], 1).is_err());
        assert!(has_leading_header("sensor_msgs/msg/Image"));
        assert!(!has_leading_header("tf2_msgs/msg/TFMessage"));
    }
}
