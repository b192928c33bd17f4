//! A service reply larger than one datagram reaches a client in the Enhanced service
//! mapping (the request id in inline QoS, as the default ROS 2 RMW peers send it): the
//! vendored RustDDS writes a fragmented sample with inline QoS well-formed (patch 1 of
//! vendor/rustdds/STITCH4D_PATCHES.md; stock 0.15.1 wrote a malformed DATA_FRAG and such a
//! reply never arrived, notes/ros2.md). ros2-client's own `Server` and `Client`, two
//! participants, a 1.5 MB reply.
//!
//! In a network namespace of its own with only loopback (DESIGN.md's network rule; the
//! test re-runs itself under `unshare -n`, so it needs root).
#![allow(clippy::unwrap_used)]

use std::time::{Duration, Instant};

use ros2_client::service::ServiceMapping;
use ros2_client::{Name, ServiceTypeName};

mod ros_common;
use ros_common::inside_netns;

#[test]
fn an_enhanced_mapping_reply_of_many_datagrams_arrives_whole() {
    if !inside_netns("an_enhanced_mapping_reply_of_many_datagrams_arrives_whole") {
        return;
    }
    let name = Name::new("/", "big_reply_test").unwrap();
    let ty = ServiceTypeName::new("stitch4d_test", "BigReply");
    let qos = stitch4d::ros::reliable_qos(4);
    let server_ctx = stitch4d::ros::context(&Default::default()).unwrap();
    let mut server_node = stitch4d::ros::node(&server_ctx, "big_reply_server").unwrap();
    let server = server_node
        .create_server::<u32, Vec<u8>>(
            ServiceMapping::Enhanced,
            &name,
            &ty,
            qos.clone(),
            qos.clone(),
        )
        .unwrap();
    let client_ctx = stitch4d::ros::context(&Default::default()).unwrap();
    let mut client_node = stitch4d::ros::node(&client_ctx, "big_reply_client").unwrap();
    let client = client_node
        .create_client::<u32, Vec<u8>>(ServiceMapping::Enhanced, &name, &ty, qos.clone(), qos)
        .unwrap();
    // both endpoints matched, and a little more (notes/ros2.md)
    std::thread::sleep(Duration::from_secs(2));
    let size: u32 = 1_500_000;
    let sent = client.send_request(size).unwrap();
    let body = |n: u32| (0..n).map(|i| (i % 251) as u8).collect::<Vec<u8>>();
    let t0 = Instant::now();
    let mut reply = None;
    while reply.is_none() && t0.elapsed() < Duration::from_secs(20) {
        if let Some((id, n)) = server.receive_request().unwrap() {
            server.send_response(id, body(n)).unwrap();
        }
        if let Some((id, r)) = client.receive_response().unwrap() {
            assert_eq!(id, sent, "the reply to our request");
            reply = Some(r);
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    let reply = reply.unwrap_or_else(|| {
        panic!(
            "no reply within 20 s (a malformed DATA_FRAG, {:.0} s)",
            t0.elapsed().as_secs_f64()
        )
    });
    eprintln!(
        "{} B reply in {:.0} ms",
        reply.len(),
        t0.elapsed().as_secs_f64() * 1e3
    );
    assert_eq!(reply.len(), size as usize);
    assert!(reply == body(size), "the reply arrived altered");
}
