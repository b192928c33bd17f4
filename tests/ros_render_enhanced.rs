//! The render service in the Enhanced request mapping (`recon.render_service_mapping:
//! enhanced`, the mapping of `rmw_fastrtps_cpp`, ROS 2's default RMW): a client of another
//! implementation — ros2-client's own `Client` in `ServiceMapping::Enhanced`, which puts
//! no id in the payload and matches replies by their related sample identity — gets its
//! renders from a launched recon node. The 256×128 panorama reply (98 KB) is many
//! datagrams with inline QoS: the case stock RustDDS 0.15.1 could not send.
//!
//! Fast DDS itself is not installable here; this is the same mapping from an independent
//! implementation. In a network namespace of its own with only loopback (DESIGN.md's
//! network rule; the test re-runs itself under `unshare -n`, so it needs root).
#![allow(clippy::unwrap_used)]

use std::time::{Duration, Instant};

use ros2_client::service::ServiceMapping;
use ros2_client::{Name, ServiceTypeName};
use serde::{Deserialize, Serialize};

mod ros_common;
use ros_common::{first_seen_view, inside_netns};

/// `stitch4d/msg/RenderRequest` as serde structs, field for field (msgs/msg/RenderRequest.msg):
/// what a client generated from the .msg files sends.
#[derive(Serialize, Deserialize, Clone, Debug, Default)]
struct Time {
    sec: i32,
    nanosec: u32,
}

#[derive(Serialize, Deserialize, Clone, Debug, Default)]
struct Pose {
    position: [f64; 3],
    orientation: [f64; 4],
}

#[derive(Serialize, Deserialize, Clone, Debug, Default)]
struct RenderRequest {
    id: u64,
    scene_time: Time,
    pose: Pose,
    projection: u8,
    width: u32,
    height: u32,
    fx: f64,
    fy: f64,
    cx: f64,
    cy: f64,
    want_depth: bool,
    deadline_ms: u32,
    image_format: String,
    jpeg_quality: u8,
}

#[derive(Serialize, Deserialize, Clone, Debug, Default)]
struct Header {
    stamp: Time,
    frame_id: String,
}

#[derive(Serialize, Deserialize, Clone, Debug, Default)]
struct Image {
    header: Header,
    height: u32,
    width: u32,
    encoding: String,
    is_bigendian: u8,
    step: u32,
    data: Vec<u8>,
}

/// The leading fields of `stitch4d/msg/RenderResult` (the rest is not read).
#[derive(Serialize, Deserialize, Clone, Debug, Default)]
struct RenderResult {
    id: u64,
    status: u8,
    message: String,
    header: Header,
    model_step: u64,
    latency_ms: f64,
    image: Image,
}

impl ros2_client::Message for RenderRequest {}
impl ros2_client::Message for RenderResult {}

#[test]
fn an_enhanced_mapping_client_gets_its_render_from_the_recon_node() {
    if !inside_netns("an_enhanced_mapping_client_gets_its_render_from_the_recon_node") {
        return;
    }
    // a camera's own pose and time: the model has seen it from there
    let (bag, t, camera) = first_seen_view();
    let dir = tempfile::tempdir().unwrap();
    let log = dir.path().join("recon.log");
    let log_file = std::fs::File::create(&log).unwrap();
    let mut node = std::process::Command::new(env!("CARGO_BIN_EXE_stitch4d"))
        .args(["recon", bag.to_str().unwrap(), "--profile", "ci"])
        .args(["--render-service-mapping", "enhanced", "--duration", "150"])
        .stdout(log_file.try_clone().unwrap())
        .stderr(log_file)
        .spawn()
        .unwrap();

    let ctx = stitch4d::ros::context(&Default::default()).unwrap();
    let mut client_node = stitch4d::ros::node(&ctx, "enhanced_render_client").unwrap();
    let qos = stitch4d::ros::reliable_qos(16);
    let client = client_node
        .create_client::<RenderRequest, RenderResult>(
            ServiceMapping::Enhanced,
            &Name::new("/stitch4d", "render").unwrap(),
            &ServiceTypeName::new("stitch4d", "Render"),
            qos.clone(),
            qos,
        )
        .unwrap();
    let (p, q) = (camera.pose.translation, camera.pose.rotation);
    let request = |id: u64| RenderRequest {
        id,
        scene_time: Time {
            sec: (t / 1_000_000_000) as i32,
            nanosec: (t % 1_000_000_000) as u32,
        },
        pose: Pose {
            position: [p.x, p.y, p.z],
            orientation: [q.x, q.y, q.z, q.w],
        },
        projection: 1,
        width: 256,
        height: 128,
        ..Default::default()
    };
    // Ask every 2 s (replies NO_MODEL until the first frame set is in) until a render
    // comes back; every reply must answer the request it names.
    let t0 = Instant::now();
    let mut sent = std::collections::BTreeMap::new();
    let mut next_send = t0;
    let mut replies = 0;
    let mut ok = None;
    while ok.is_none() && t0.elapsed() < Duration::from_secs(120) {
        if Instant::now() >= next_send {
            let id = sent.len() as u64 + 1;
            sent.insert(client.send_request(request(id)).unwrap(), id);
            next_send = Instant::now() + Duration::from_secs(2);
        }
        while let Some((rid, r)) = client.receive_response().unwrap() {
            replies += 1;
            let asked = sent
                .get(&rid)
                .unwrap_or_else(|| panic!("a reply ({r:?}) names no request of ours ({rid:?})"));
            assert_eq!(r.id, *asked, "the reply names the request it answers");
            if r.status == 0 {
                ok = Some(r);
                break;
            }
            assert_eq!(r.status, 2, "before a model exists: NO_MODEL, got {r:?}");
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    let _ = std::process::Command::new("kill")
        .args(["-INT", &node.id().to_string()])
        .status();
    let st = node.wait().unwrap();
    let log_text = std::fs::read_to_string(&log).unwrap_or_default();
    let r = ok.unwrap_or_else(|| {
        panic!(
            "no render in 120 s ({replies} replies to {} requests); node log:\n{log_text}",
            sent.len()
        )
    });
    assert!(
        st.success(),
        "the node did not stop cleanly ({st}):\n{log_text}"
    );
    assert!(
        log_text.contains("in the enhanced request mapping"),
        "the node names its mapping:\n{log_text}"
    );
    let img = &r.image;
    assert_eq!(
        (img.width, img.height, img.encoding.as_str()),
        (256, 128, "rgb8")
    );
    assert_eq!(img.data.len(), 256 * 128 * 3, "the whole image arrived");
    // the scene, not a blank: its pixels vary as a street panorama's do
    let mean = img.data.iter().map(|&v| v as f64).sum::<f64>() / img.data.len() as f64;
    let var = img
        .data
        .iter()
        .map(|&v| (v as f64 - mean).powi(2))
        .sum::<f64>()
        / img.data.len() as f64;
    assert!(
        var.sqrt() > 10.0,
        "a flat image (mean {mean:.1}, sd {:.1})",
        var.sqrt()
    );
    eprintln!(
        "render {} after {:.1} s, {} requests, {replies} replies, model step {}",
        r.id,
        t0.elapsed().as_secs_f64(),
        sent.len(),
        r.model_step
    );
}
