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

/// Reads `sub` through the nodes' read path (`ros::take_with`) until `done(got, malformed)`
/// or 10 s.
fn take_headers(
    sub: &ros2_client::Subscription<stitch4d::ros::wire::RawBody>,
    topic: &str,
    malformed: &AtomicU64,
    done: impl Fn(&[Header], u64) -> bool,
) -> Vec<Header> {
    let mut got = Vec::new();
    let t0 = Instant::now();
    while t0.elapsed() < Duration::from_secs(10) && !done(&got, malformed.load(Ordering::Relaxed)) {
        let (ok, _) = stitch4d::ros::take_with(
            sub,
            topic,
            malformed,
            None,
            stitch4d::ros::wire::decode_body::<Header>,
        );
        got.extend(ok.into_iter().map(|(h, _)| h));
        std::thread::sleep(Duration::from_millis(20));
    }
    got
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
    let got = take_headers(&sub, topic, &malformed, |got, bad| {
        !got.is_empty() && bad >= 2
    });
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

/// A DATA submessage that claims data but carries an empty payload (not even the 4-byte
/// encapsulation header) is dropped with a warning naming the writer, the sample and the
/// topic (vendored RustDDS, patch 6; it was a debug line only, issue 32 item 9), and the
/// stream goes on: the writer's real sample of that sequence number and the next arrive.
/// The empty DATA is written by hand, as a hostile peer would, under the GUID of a
/// matched writer, to the reader participant's user-traffic port.
#[test]
fn a_data_sample_with_an_empty_payload_is_named_and_the_stream_goes_on() {
    if let Some(out) =
        rerun_in_netns("a_data_sample_with_an_empty_payload_is_named_and_the_stream_goes_on")
    {
        let text = String::from_utf8_lossy(&out.stdout).to_string()
            + &String::from_utf8_lossy(&out.stderr);
        assert!(
            out.status.success(),
            "the test inside the namespace failed:\n{text}"
        );
        assert!(
            text.contains(
                "dropped: its payload of 0 bytes is shorter than the 4-byte encapsulation header"
            ) && text.contains("sequence number 2")
                && text.contains("rt/empty_payload_test"),
            "the drop is logged naming the sample and the topic:\n{text}"
        );
        return;
    }
    let _ = tracing_subscriber::fmt()
        .with_writer(std::io::stderr)
        .with_max_level(tracing::Level::WARN)
        .try_init();
    // the reader's participant first: participant id 0 on domain 0
    let ctx = stitch4d::ros::context(&Default::default()).unwrap();
    let mut node = stitch4d::ros::node(&ctx, "empty_payload_reader").unwrap();
    let topic = "/empty_payload_test";
    let qos = stitch4d::ros::reliable_qos(16);
    let sub = stitch4d::ros::subscription::<Header>(&mut node, topic, &qos).unwrap();
    let peer = stitch4d::ros::context(&Default::default()).unwrap();
    let mut peer_node = stitch4d::ros::node(&peer, "empty_payload_writer").unwrap();
    let publisher = stitch4d::ros::publisher::<Header>(&mut peer_node, topic, &qos).unwrap();
    let header = |sec: i32| Header {
        stamp: Time { sec, nanosec: 7 },
        frame_id: "world".into(),
    };
    std::thread::sleep(Duration::from_secs(2));
    publisher
        .publish(stitch4d::ros::wire::Wire(header(1)))
        .unwrap_or_else(|_| panic!("publish"));
    // RTPS message: header (protocol 2.4, vendor 01.12 RustDDS, the writer's GUID
    // prefix), then one DATA submessage (id 0x15, flags E|D: little endian, data
    // present) with readerId unknown, the writer's entity id, sequence number 2, and no
    // serialized payload at all.
    let guid = publisher.guid().to_bytes();
    let mut msg = b"RTPS".to_vec();
    msg.extend_from_slice(&[2, 4, 0x01, 0x12]);
    msg.extend_from_slice(&guid[..12]);
    msg.extend_from_slice(&[0x15, 0x05]);
    msg.extend_from_slice(&20u16.to_le_bytes()); // octetsToNextHeader
    msg.extend_from_slice(&0u16.to_le_bytes()); // extraFlags
    msg.extend_from_slice(&16u16.to_le_bytes()); // octetsToInlineQos
    msg.extend_from_slice(&[0, 0, 0, 0]); // readerId: ENTITYID_UNKNOWN
    msg.extend_from_slice(&guid[12..]); // writerId
    msg.extend_from_slice(&0i32.to_le_bytes()); // writerSN high
    msg.extend_from_slice(&2u32.to_le_bytes()); // writerSN low
                                                // the user-traffic unicast port of participant 0 on domain 0 (RTPS 2.x default port
                                                // mapping: 7400 + 250·domain + 10 + 2·participant + 1)
    let sock = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    sock.send_to(&msg, "127.0.0.1:7411").unwrap();
    std::thread::sleep(Duration::from_millis(300));
    for sec in [2, 3] {
        publisher
            .publish(stitch4d::ros::wire::Wire(header(sec)))
            .unwrap_or_else(|_| panic!("publish"));
    }
    let malformed = AtomicU64::new(0);
    let got = take_headers(&sub, topic, &malformed, |got, _| got.len() >= 3);
    assert_eq!(
        got,
        vec![header(1), header(2), header(3)],
        "every real sample arrives, the one after the empty DATA included"
    );
}
