//! The remote view synthesizer without a server: in a network namespace of its own with
//! only loopback (DESIGN.md's network rule; the test re-runs itself under `unshare -n`,
//! so it needs root), a `RemoteSynthesizer` whose service nobody serves gives the depth
//! warp's bridge, bit for bit, after its timeout; the next bridge, inside the retry pause,
//! is not asked for at all. (The served path, with a Cyclone DDS peer, is
//! `tests/ros_suite.rs`, `peer_bridges_come_from_a_remote_synthesis_service`.)
#![allow(clippy::unwrap_used)]

use std::sync::atomic::Ordering;
use std::time::Duration;

use glam::{DQuat, DVec3};
use stitch4d::bridge::{BridgeRequest, BridgeSource, DepthWarpSynthesizer, ViewSynthesizer};
use stitch4d::geometry::{Erp, Pose};
use stitch4d::img::ImageF32;
use stitch4d::ros::synth_client::{RemoteSettings, RemoteSynthesizer};

mod ros_common;
use ros_common::inside_netns;

fn request() -> BridgeRequest {
    let src = |x: f64, shade: f32| {
        let mut image = ImageF32::new(16, 8, 3);
        for (k, v) in image.data.iter_mut().enumerate() {
            *v = ((k % 11) as f32 / 11.0 * shade * 255.0).round() / 255.0;
        }
        let mut range = ImageF32::new(16, 8, 1);
        range.data.fill(6.0);
        BridgeSource {
            pose: Pose::new(DQuat::IDENTITY, DVec3::new(x, 0.0, 2.5)),
            image,
            range,
            dynamic_mask: None,
            depth_confidence: None,
        }
    };
    BridgeRequest {
        target: Pose::new(DQuat::IDENTITY, DVec3::new(3.0, 0.0, 2.5)),
        time: 0.0,
        erp: Erp::new(16, 8),
        sources: vec![src(0.0, 1.0), src(10.0, 0.5)],
    }
}

#[test]
fn without_a_server_bridges_come_from_the_depth_warp_and_the_service_is_paused() {
    if !inside_netns("without_a_server_bridges_come_from_the_depth_warp_and_the_service_is_paused")
    {
        return;
    }
    let ctx = stitch4d::ros::context(&Default::default()).unwrap();
    let mut node = stitch4d::ros::node(&ctx, "synth_test").unwrap();
    let remote = RemoteSynthesizer::new(
        &ctx,
        &mut node,
        RemoteSettings {
            timeout: Duration::from_millis(500),
            retry_after: Duration::from_secs(600),
            ..Default::default()
        },
    )
    .unwrap();
    assert!(!remote.server_matched(&node), "nobody serves it");
    let req = request();
    let want = DepthWarpSynthesizer::default().synthesize(&req).unwrap();
    let counts = remote.counts();
    for round in 0..2 {
        let got = remote.synthesize(&req).unwrap();
        assert_eq!(got.image.data, want.image.data, "round {round}");
        assert_eq!(got.confidence.data, want.confidence.data, "round {round}");
    }
    assert_eq!(
        counts.asked.load(Ordering::Relaxed),
        1,
        "paused after the timeout"
    );
    assert_eq!(counts.fallback.load(Ordering::Relaxed), 2);
    assert_eq!(counts.remote.load(Ordering::Relaxed), 0);
    assert_eq!(remote.name(), "remote /stitch4d/synthesize_view");
}
