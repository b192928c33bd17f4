//! Samples are read only in the encoding our codecs decode (issue 32, encapsulation): a
//! sample whose encapsulation header says big-endian CDR (`CDR_BE`) or a parameter list
//! (`PL_CDR_LE`) is refused by name and counted as malformed, where it was read as
//! little-endian CDR before; a plain little-endian one on the same topic is decoded.
//! Every node reads its samples through `ros::take_with`, which this runs. A RustDDS writer
//! with its own serializer adapters writes the same little-endian body under each header.
//!
//! In a network namespace of its own with only loopback (DESIGN.md's network rule; the
//! test re-runs itself under `unshare -n`, so it needs root).
#![allow(clippy::unwrap_used)]

use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use ros2_client::dds::rustdds::{
    self, no_key::SerializerAdapter, RepresentationIdentifier, TopicKind,
};
use stitch4d::msgs::builtin_interfaces::Time;
use stitch4d::msgs::std_msgs::Header;
use stitch4d::msgs::RosMessage;

mod ros_common;
use ros_common::rerun_in_netns;

/// Writes a body as it is under the encapsulation header `ID` names.
struct Under<const ID: u8>;

impl<const ID: u8> SerializerAdapter<Vec<u8>> for Under<ID> {
    type Error = std::io::Error;

    fn output_encoding() -> RepresentationIdentifier {
        match ID {
            0 => RepresentationIdentifier::CDR_BE,
            1 => RepresentationIdentifier::CDR_LE,
            _ => RepresentationIdentifier::PL_CDR_LE,
        }
    }

    fn to_bytes(value: &Vec<u8>) -> Result<bytes::Bytes, Self::Error> {
        Ok(bytes::Bytes::from(value.clone()))
    }
}

#[test]
fn big_endian_and_parameter_list_samples_are_refused_by_name() {
    if let Some(out) = rerun_in_netns("big_endian_and_parameter_list_samples_are_refused_by_name") {
        let text = String::from_utf8_lossy(&out.stdout).to_string()
            + &String::from_utf8_lossy(&out.stderr);
        assert!(
            out.status.success(),
            "the test inside the namespace failed:\n{text}"
        );
        // the refusals are logged naming the encoding
        assert!(text.contains("CDR_BE (big-endian CDR)"), "{text}");
        assert!(text.contains("PL_CDR_LE (a parameter list)"), "{text}");
        return;
    }
    // the node's logging, so the refusals' lines reach the outer test
    let _ = tracing_subscriber::fmt()
        .with_writer(std::io::stderr)
        .try_init();
    let ctx = stitch4d::ros::context(&Default::default()).unwrap();
    let mut node = stitch4d::ros::node(&ctx, "encapsulation_test").unwrap();
    let topic = "/encapsulation_test";
    let sub =
        stitch4d::ros::subscription::<Header>(&mut node, topic, &stitch4d::ros::reliable_qos(16))
            .unwrap();
    // the writer is another participant, as a peer is
    let peer = stitch4d::ros::context(&Default::default()).unwrap();
    let dp = peer.domain_participant();
    let qos = rustdds::QosPolicyBuilder::new()
        .reliability(rustdds::policy::Reliability::Reliable {
            max_blocking_time: rustdds::Duration::from_millis(100),
        })
        .history(rustdds::policy::History::KeepLast { depth: 16 })
        .build();
    let t = dp
        .create_topic(
            "rt/encapsulation_test".into(),
            "std_msgs::msg::dds_::Header_".into(),
            &qos,
            TopicKind::NoKey,
        )
        .unwrap();
    let publisher = dp.create_publisher(&qos).unwrap();
    let be = publisher
        .create_datawriter_no_key::<Vec<u8>, Under<0>>(&t, None)
        .unwrap();
    let le = publisher
        .create_datawriter_no_key::<Vec<u8>, Under<1>>(&t, None)
        .unwrap();
    let pl = publisher
        .create_datawriter_no_key::<Vec<u8>, Under<2>>(&t, None)
        .unwrap();
    let header = |sec: i32| Header {
        stamp: Time { sec, nanosec: 7 },
        frame_id: "world".into(),
    };
    // the little-endian body (without the 4-byte encapsulation header encode() adds)
    let body = |h: &Header| h.encode()[4..].to_vec();
    // matched before the first write (discovery on loopback takes a moment)
    std::thread::sleep(Duration::from_secs(2));
    be.write(body(&header(1)), None).unwrap();
    pl.write(body(&header(2)), None).unwrap();
    le.write(body(&header(3)), None).unwrap();
    let malformed = AtomicU64::new(0);
    let mut got = Vec::new();
    let t0 = Instant::now();
    while t0.elapsed() < Duration::from_secs(10)
        && (got.is_empty() || malformed.load(Ordering::Relaxed) < 2)
    {
        let (ok, _) = stitch4d::ros::take_with(
            &sub,
            topic,
            &malformed,
            None,
            stitch4d::ros::wire::decode_body::<Header>,
        );
        got.extend(ok.into_iter().map(|(h, _)| h));
        std::thread::sleep(Duration::from_millis(20));
    }
    assert_eq!(
        got,
        vec![header(3)],
        "only the CDR_LE sample is decoded ({} malformed)",
        malformed.load(Ordering::Relaxed)
    );
    assert_eq!(
        malformed.load(Ordering::Relaxed),
        2,
        "the CDR_BE and PL_CDR_LE samples are counted"
    );
}
