//! `stitch4d record -o OUT TOPIC…`: topics of the ROS 2 graph into a rosbag2 directory
//! (MCAP + metadata.yaml), as `ros2 bag record` does.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use anyhow::Context as _;
use ros2_client::qos::Durability;
use ros2_client::ros2::policy as dds_policy;

use crate::bag::{BagWriter, Durability as BagDurability, Qos, Reliability as BagReliability};
use crate::nodes::runtime::{Every, Flow, Runtime};
use crate::ros::{self, wire::RawSeed, wire::CDR_LE_HEADER};

/// Records topics of the graph into a rosbag2 directory OUT (OUT/OUT_0.mcap plus the
/// metadata.yaml that `ros2 bag play` on Humble needs), like `ros2 bag record -o OUT`.
/// Each message is stored with its original CDR bytes and its receive time as log time.
///
/// A topic's type and QoS come from its publishers, as rosbag2 adapts them: the first
/// publisher discovered gives the type; the subscription is reliable only when every
/// discovered publisher is (best-effort camera drivers are still heard) and
/// transient-local when every one is (/tf_static). Give `TOPIC:TYPE` (e.g.
/// `/cam0/image_raw:sensor_msgs/msg/Image`) to skip the wait for a publisher. Types must
/// be ones stitch4d knows (their definitions go into the bag): sensor_msgs Image,
/// CompressedImage, CameraInfo, PointCloud2; geometry_msgs PoseStamped; tf2_msgs
/// TFMessage; diagnostic_msgs DiagnosticArray; the stitch4d/msg types.
///
/// Stops on SIGINT/SIGTERM or after --duration, then writes metadata.yaml.
///
///   stitch4d record -o street_rec /front/image_raw /front/pose \
///     /back/image_raw/compressed /tf_static --duration 60
#[derive(clap::Args, Debug)]
#[command(verbatim_doc_comment)]
pub struct Args {
    /// Output rosbag2 directory (must not exist or be empty).
    #[arg(short, long)]
    pub out: PathBuf,
    /// Topics to record (`/name` or `/name:pkg/msg/Type`).
    #[arg(required = true)]
    pub topics: Vec<String>,
    /// Stop after this many seconds of recording (default: until SIGINT/SIGTERM).
    #[arg(long)]
    pub duration: Option<f64>,
    /// Seconds to wait for each topic's first publisher (to learn its type and QoS).
    #[arg(long, default_value_t = 10.0)]
    pub discovery_timeout: f64,
    #[command(flatten)]
    pub dds: crate::ros::DdsConfig,
}

/// `pkg::msg::dds_::Type_` (the DDS type name of a ROS type) → `pkg/msg/Type`.
pub fn ros_type_of_dds(dds: &str) -> Option<String> {
    let mut parts = dds.split("::");
    let (pkg, kind, dds_, ty) = (parts.next()?, parts.next()?, parts.next()?, parts.next()?);
    if parts.next().is_some() || dds_ != "dds_" || kind != "msg" {
        return None;
    }
    Some(format!("{pkg}/msg/{}", ty.strip_suffix('_')?))
}

/// One recorded topic.
struct Recorded {
    name: String,
    sub: ros2_client::Subscription<crate::ros::wire::RawBody>,
    count: u64,
}

pub fn run(a: Args) -> anyhow::Result<()> {
    if let Some(d) = a.duration {
        if !(d.is_finite() && d > 0.0) {
            anyhow::bail!("--duration {d} must be > 0");
        }
    }
    if !(a.discovery_timeout.is_finite() && a.discovery_timeout >= 0.0) {
        anyhow::bail!("--discovery-timeout must be ≥ 0");
    }
    let mut wanted: Vec<(String, Option<String>)> = Vec::new();
    for t in &a.topics {
        let (name, ty) = match t.split_once(':') {
            Some((n, ty)) => (n.to_string(), Some(ty.to_string())),
            None => (t.clone(), None),
        };
        if !name.starts_with('/') {
            anyhow::bail!("topic {name:?} must be absolute (start with /)");
        }
        wanted.push((name, ty));
    }
    let ctx = ros::context(&a.dds)?;
    let mut node = ros::node(&ctx, "record")?;
    // the loop's duration counts from the first turn, after the topics are discovered
    let rt = Runtime::new(Duration::from_millis(2), a.duration).with_signals();
    let stop = rt.stop_flag();
    let mut writer = BagWriter::create_rosbag2_dir(&a.out, &Default::default())
        .with_context(|| format!("creating {}", a.out.display()))?;
    let dp = ctx.domain_participant();
    let mut recorded = Vec::new();
    for (name, given) in wanted {
        let dds_topic = format!("rt{name}");
        let t0 = Instant::now();
        // the topic's publishers: their type and offered QoS
        let writers = loop {
            let w: Vec<_> = dp
                .discovered_writers()
                .into_iter()
                .filter(|w| w.publication_topic_data.topic_name == dds_topic)
                .collect();
            if !w.is_empty()
                || given.is_some() && t0.elapsed() > Duration::from_millis(500)
                || t0.elapsed().as_secs_f64() > a.discovery_timeout
                || stop.load(Ordering::Relaxed)
            {
                break w;
            }
            std::thread::sleep(Duration::from_millis(50));
        };
        let ty = match (&given, writers.first()) {
            (Some(t), _) => t.clone(),
            (None, Some(w)) => {
                ros_type_of_dds(&w.publication_topic_data.type_name).ok_or_else(|| {
                    anyhow::anyhow!(
                        "{name}: publisher type {:?} is not a ROS message type",
                        w.publication_topic_data.type_name
                    )
                })?
            }
            (None, None) => anyhow::bail!(
                "{name}: no publisher within {} s to learn its type from; give {name}:pkg/msg/Type",
                a.discovery_timeout
            ),
        };
        let all_reliable = !writers.is_empty()
            && writers.iter().all(|w| {
                matches!(
                    w.publication_topic_data.reliability,
                    Some(dds_policy::Reliability::Reliable { .. })
                )
            });
        let all_latched = !writers.is_empty()
            && writers.iter().all(|w| {
                matches!(
                    w.publication_topic_data.durability,
                    Some(dds_policy::Durability::TransientLocal)
                )
            });
        let mut qos = if all_reliable {
            ros::reliable_qos(64)
        } else {
            ros::best_effort_qos(64)
        };
        if all_latched {
            qos = qos.durability(Durability::TransientLocal);
        }
        let bag_qos = Qos {
            reliability: if all_reliable {
                BagReliability::Reliable
            } else {
                BagReliability::BestEffort
            },
            durability: if all_latched {
                BagDurability::TransientLocal
            } else {
                BagDurability::Volatile
            },
            depth: if all_latched { 1 } else { 10 },
        };
        writer.add_topic_of(&name, &ty, &bag_qos)?;
        let topic = node
            .create_topic(&ros::topic_name(&name)?, ros::type_name(&ty)?, &qos)
            .map_err(|e| anyhow::anyhow!("creating {name}: {e:?}"))?;
        let sub = node
            .create_subscription::<crate::ros::wire::RawBody>(&topic, None)
            .map_err(|e| anyhow::anyhow!("subscribing {name}: {e:?}"))?;
        tracing::info!(
            "recording {name} ({ty}; {} publisher(s), {}{})",
            writers.len(),
            if all_reliable {
                "reliable"
            } else {
                "best effort"
            },
            if all_latched { ", transient-local" } else { "" }
        );
        recorded.push(Recorded {
            name,
            sub,
            count: 0,
        });
    }
    let mut log = Every::after(Duration::from_secs(5), Instant::now());
    let mut failed = BTreeMap::<String, u64>::new();
    rt.run(|turn| {
        let mut any = false;
        for r in &mut recorded {
            loop {
                match r.sub.take_seed(RawSeed) {
                    Ok(Some((raw, _))) => {
                        any = true;
                        // the receipt time, as rosbag2 records it
                        let now = crate::nodes::runtime::wall_ns().max(0) as u64;
                        let mut cdr = Vec::with_capacity(raw.0.len() + 4);
                        cdr.extend_from_slice(&CDR_LE_HEADER);
                        cdr.extend_from_slice(&raw.0);
                        writer.write_raw(&r.name, now, &cdr)?;
                        r.count += 1;
                    }
                    Ok(None) => break,
                    Err(e) => {
                        *failed.entry(r.name.clone()).or_insert(0) += 1;
                        tracing::warn!("{}: sample not read: {e:?}", r.name);
                        break;
                    }
                }
            }
        }
        if log.due(turn.now) {
            let counts: Vec<String> = recorded
                .iter()
                .map(|r| format!("{} {}", r.name, r.count))
                .collect();
            tracing::info!("recorded: {}", counts.join(", "));
        }
        Ok::<_, anyhow::Error>(if any { Flow::Busy } else { Flow::Idle })
    })?;
    let dir = writer.finish()?;
    for r in &recorded {
        println!("{:<40} {:>8} messages", r.name, r.count);
    }
    for (t, n) in &failed {
        println!("{t}: {n} samples could not be read");
    }
    println!("wrote {}", dir.display());
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dds_type_names_map_to_ros_types() {
        assert_eq!(
            ros_type_of_dds("sensor_msgs::msg::dds_::Image_").as_deref(),
            Some("sensor_msgs/msg/Image")
        );
        assert_eq!(
            ros_type_of_dds("tf2_msgs::msg::dds_::TFMessage_").as_deref(),
            Some("tf2_msgs/msg/TFMessage")
        );
        assert_eq!(
            ros_type_of_dds("stitch4d::srv::dds_::Render_Request_"),
            None
        );
        assert_eq!(ros_type_of_dds("Image"), None);
        assert_eq!(ros_type_of_dds("a::msg::dds_::B_::c"), None);
    }
}
