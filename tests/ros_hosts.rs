//! The deployment of issue 12 simulated on one machine: the cameras' host (replay of the
//! bundled bag's camera topics, two `stitch4d ingest`, `stitch4d bridge`, the render
//! client `stitch4d live-eval`) and the reconstruction host (`stitch4d recon`) are two
//! network namespaces joined by a veth pair (1500-byte MTU, no other route), the link
//! capped at 40 Mbit/s by `tc … tbf`, and 20 % of the UDP datagrams arriving at the
//! reconstruction host dropped by iptables' statistic match for its first 45 s. The suite
//! must degrade gracefully (every node stays up, the client's checkpoint during the loss
//! gets its answers or counts them lost) and recover: once the loss stops, every frame set
//! reaches the model (reliable QoS repairs what was dropped) and a checkpoint gets every
//! evaluation view of all 10 frames answered, with the scene's quality. Last, a Cyclone
//! DDS Python peer on the cameras' host asks the reconstruction node across the link for
//! a full-size 1024×512 panorama through the service `/stitch4d/render` (a 1.5 MB reply
//! over the 1500-byte-MTU link). Needs root (`unshare -n`), `ip`, `tc` and `iptables`
//! (the test script installs them) and the venv with `cyclonedds`.
#![allow(clippy::unwrap_used)]

use std::path::Path;
use std::process::Command;

use stitch4d::eval::protocol::{read_eval_views, Condition};

mod ros_common;
use ros_common::{
    assert_service_image, mean_black_psnr, our_log_lines, python, repo, request_json,
    write_requests, Req, LIVE_SEEN_PSNR_MIN_DB,
};

/// The last 25 of a log's own lines.
fn log_tail(path: &Path) -> String {
    let lines = our_log_lines(path);
    lines[lines.len().saturating_sub(25)..].join("\n")
}

#[test]
fn peer_the_suite_across_a_lossy_capped_link_degrades_and_recovers() {
    if Command::new("iptables").arg("--version").output().is_err() {
        panic!("iptables is missing: run tests/setup_and_test.sh, which installs it");
    }
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let bag = repo().join("bags/intersection_s1.mcap");
    let exe = env!("CARGO_BIN_EXE_stitch4d");
    let rule = "INPUT -i vB -p udp -m statistic --mode random --probability 0.2 -j DROP";
    // the reconstruction host: waits for its end of the link, drops 20 % of the UDP
    // datagrams for 45 s (then prints what it dropped), runs the node
    let host_b = format!(
        "while [ ! -e {d}/go ]; do sleep 0.05; done; \
         ip link set lo up; ip addr add 10.77.0.2/24 dev vB; ip link set vB up; \
         ip route add 224.0.0.0/4 dev vB; \
         iptables -A {rule}; \
         (sleep 45; iptables -L INPUT -v -n -x | grep DROP | sed 's/^/dropped: /'; iptables -D {rule}; echo 'loss stopped') & \
         exec '{exe}' recon --cameras 2 --profile ci --interface 10.77.0.2",
        d = d.display()
    );
    std::fs::write(d.join("host_b.sh"), &host_b).unwrap();
    let topics = "/cam0/image_raw,/cam0/pose,/cam1/image_raw,/cam1/pose";
    // the peer's requests: one seen view by topic, a full-size panorama by the service
    let py = python();
    let scene = stitch4d::method::read_scene(&bag).unwrap();
    let evals = read_eval_views(&bag).unwrap();
    let e0 = evals
        .iter()
        .find(|e| e.condition == Condition::Seen)
        .unwrap();
    let stamp = scene.frames[e0.frame].stamp_ns;
    let req = Req {
        id: 1,
        json: request_json(1, stamp, &e0.camera, 0.0),
        truth: None,
    };
    let req_file = write_requests(d, &[req]);
    let (q, t) = (e0.camera.pose.rotation, e0.camera.pose.translation);
    let erp = format!(
        "[{{\"id\": 2000, \"sec\": {}, \"nanosec\": {}, \"position\": [{}, {}, {}], \
         \"orientation\": [{}, {}, {}, {}], \"projection\": 1, \"width\": 1024, \"height\": 512, \
         \"fx\": 0, \"fy\": 0, \"cx\": 0, \"cy\": 0}}]",
        stamp / 1_000_000_000,
        stamp % 1_000_000_000,
        t.x,
        t.y,
        t.z,
        q.x,
        q.y,
        q.z,
        q.w
    );
    std::fs::write(d.join("service.json"), erp).unwrap();
    // Cyclone DDS on the cameras' end of the link, the node's address as its peer
    std::fs::write(
        d.join("cyclonedds.xml"),
        "<CycloneDDS><Domain id=\"any\"><General><Interfaces>\
         <NetworkInterface address=\"10.77.0.1\" multicast=\"false\"/></Interfaces></General>\
         <Discovery><ParticipantIndex>auto</ParticipantIndex><Peers><Peer Address=\"10.77.0.2\"/>\
         <Peer Address=\"10.77.0.1\"/></Peers></Discovery></Domain></CycloneDDS>",
    )
    .unwrap();
    // the cameras' host: this script's namespace
    let script = format!(
        r#"set -u
D={d}; S='{exe}'; BAG='{bag}'; I="--interface 10.77.0.1"
ip link set lo up
ip link add vA type veth peer name vB
ip addr add 10.77.0.1/24 dev vA; ip link set vA up; ip route add 224.0.0.0/4 dev vA
tc qdisc add dev vA root tbf rate 40mbit burst 64kb latency 400ms
unshare -n sh $D/host_b.sh > $D/recon.log 2>&1 & pb=$!
me=$(readlink /proc/self/ns/net)
n=0; while [ "$(readlink /proc/$pb/ns/net)" = "$me" ] && [ $n -lt 100 ]; do sleep 0.05; n=$((n+1)); done
ip link set vB netns $pb && touch $D/go
$S ingest --name cam0 --index 0 --image-topic /cam0/image_raw --pose-topic /cam0/pose $I > $D/ingest0.log 2>&1 & p0=$!
$S ingest --name cam1 --index 1 --image-topic /cam1/image_raw --pose-topic /cam1/pose $I > $D/ingest1.log 2>&1 & p1=$!
$S bridge --cameras cam0,cam1 --profile ci --camera-height 2.5 --lower-bound-ms 90 $I > $D/bridge.log 2>&1 & p2=$!
$S live-eval "$BAG" --checkpoints 40 --out $D/lossy $I > $D/live_lossy.log 2>&1 & pl=$!
$S replay "$BAG" --delay 3 --topics {topics} $I > $D/replay.log 2>&1
wait $pl; rc1=$?
t=0; until grep -q ' of 10 received' $D/recon.log || [ $t -ge 300 ]; do sleep 1; t=$((t+1)); done
echo "all sets after $t s more" > $D/wait.txt
$S live-eval "$BAG" --checkpoints 0 --out $D/after $I > $D/live_after.log 2>&1; rc2=$?
CYCLONEDDS_URI="file://$D/cyclonedds.xml" '{py}' '{client}' --requests {req} --out $D/peer \
  --min-frames 10 --timeout 120 --service-requests $D/service.json > $D/peer.log 2>&1; rc3=$?
alive=""; for p in $pb $p0 $p1 $p2; do kill -0 $p 2>/dev/null && alive="$alive $p"; done
echo "$alive" > $D/alive.txt
kill -INT $pb $p0 $p1 $p2 2>/dev/null
wait $pb $p0 $p1 $p2
echo "$rc1 $rc2 $rc3" > $D/rc.txt
"#,
        d = d.display(),
        bag = bag.display(),
        py = py.display(),
        client = repo().join("tests/py/dds_render_client.py").display(),
        req = req_file.display(),
    );
    let st = Command::new("timeout")
        .args(["-s", "KILL", "600", "unshare", "-n", "sh", "-c", &script])
        .status()
        .expect("unshare (util-linux) must exist");
    let logs = || {
        [
            "recon",
            "bridge",
            "ingest0",
            "live_lossy",
            "live_after",
            "peer",
            "replay",
        ]
        .iter()
        .map(|n| format!("--- {n} ---\n{}", log_tail(&d.join(format!("{n}.log")))))
        .collect::<Vec<_>>()
        .join("\n")
    };
    assert!(
        st.success(),
        "the two-host script failed ({st}):\n{}",
        logs()
    );
    let rc = std::fs::read_to_string(d.join("rc.txt")).unwrap_or_default();
    let alive = std::fs::read_to_string(d.join("alive.txt")).unwrap_or_default();
    let recon = std::fs::read_to_string(d.join("recon.log")).unwrap();
    eprintln!(
        "{}; {}",
        std::fs::read_to_string(d.join("wait.txt"))
            .unwrap_or_default()
            .trim(),
        recon
            .lines()
            .find(|l| l.starts_with("dropped:"))
            .unwrap_or("no drop count")
    );
    // every node was still running when the test stopped it
    assert_eq!(
        alive.split_whitespace().count(),
        4,
        "nodes alive: {alive:?}\n{}",
        logs()
    );
    assert_eq!(
        rc.trim(),
        "0 0 0",
        "all three clients finished:\n{}",
        logs()
    );
    // the loss was real: iptables dropped datagrams before it was removed
    let dropped: u64 = recon
        .lines()
        .find_map(|l| l.strip_prefix("dropped:"))
        .and_then(|l| l.split_whitespace().next())
        .and_then(|n| n.parse().ok())
        .unwrap_or(0);
    assert!(dropped > 100, "datagrams dropped: {dropped}\n{}", logs());
    assert!(recon.contains("loss stopped"));
    assert!(
        recon.contains(" of 10 received"),
        "all sets reached the model:\n{}",
        logs()
    );

    // during the loss: a report, every request answered or counted lost, none refused
    let j = |p: &str| -> serde_json::Value {
        serde_json::from_slice(&std::fs::read(d.join(p)).unwrap()).unwrap()
    };
    let lossy = j("lossy/live.json");
    let r = &lossy["requests"][0];
    let (asked, ok, lost) = (
        r["asked"].as_u64().unwrap(),
        r["answered_ok"].as_u64().unwrap(),
        r["lost"].as_u64().unwrap(),
    );
    // (`asked = ok + lost + refused` holds by the client's construction; what the loss
    // may not do is stop the answers or turn them into refusals)
    assert!(
        asked > 0 && ok > 0,
        "no request answered during the loss: {r:#}"
    );
    assert_eq!(r["refused_count"].as_u64(), Some(0), "{r:#}");
    eprintln!(
        "during the loss (40 s): {} frames in the model, {ok}/{asked} answered, {lost} lost",
        r["frames"].as_array().unwrap().len()
    );

    // after it: every view of all 10 frames answered, nothing dropped on the way
    let after = j("after/live.json");
    let r = &after["requests"][0];
    let evals = read_eval_views(&bag).unwrap();
    assert_eq!(r["frames"].as_array().unwrap().len(), 10, "{r:#}");
    assert_eq!(r["asked"].as_u64().unwrap() as usize, evals.len());
    assert_eq!(r["answered_ok"], r["asked"], "{r:#}");
    assert_eq!(r["node"]["frames_received"], 10);
    assert_eq!(r["node"]["frames_dropped"], 0, "{r:#}");
    let seen = &after["anytime"][0]["seen"];
    let psnr = seen["psnr"].as_f64().unwrap();
    let black = mean_black_psnr(
        evals
            .iter()
            .filter(|e| e.condition == Condition::Seen)
            .map(|e| &e.image),
    );
    eprintln!("after the loss: seen PSNR {psnr:.2} dB over all 10 frames (black {black:.2} dB)");
    assert!(
        psnr > LIVE_SEEN_PSNR_MIN_DB,
        "{psnr:.2} dB (black {black:.2})"
    );
    // the service reply of a full-size panorama crossed the 1500-byte-MTU link whole
    let rtt = assert_service_image(&d.join("peer"), 1024, 512);
    eprintln!("service reply of 1.5 MB over the link: round trip {rtt:.1} ms");
}
