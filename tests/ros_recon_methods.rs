//! The reconstruction node with the other methods' engine layouts (`--method per-location`,
//! `no-inter`) and the shipped configs' profile (`--profile mini`; issue 33's settings
//! audit): each trains on the bundled bag and answers
//! render requests of every seen evaluation view, scored against the bag's ground truth
//! with a bound near what was measured. Runs inside a network namespace of its own with
//! only loopback (DESIGN.md's network rule; the test re-runs itself under `unshare -n`).
#![allow(clippy::unwrap_used)]

use std::process::{Child, Command};
use std::time::Duration;

use stitch4d::eval::live::LiveViews;
use stitch4d::eval::protocol::Condition;
use stitch4d::img::ImageF32;
use stitch4d::metrics::psnr;

mod ros_common;
use ros_common::{inside_netns, mean_black_psnr, repo, RenderClient};

struct Node(Child);

impl Drop for Node {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// Mean PSNR of a node training `method` on the bag over every seen evaluation view, once
/// all frames are in and 300 steps are done.
fn seen_psnr(method: &str, profile: &str, steps: u64) -> (f64, f64) {
    let bag = repo().join("bags/intersection_s1.mcap");
    let views = LiveViews::read(&bag).unwrap();
    let client = RenderClient::new();
    let dir = tempfile::tempdir().unwrap();
    let log = std::fs::File::create(dir.path().join("recon.log")).unwrap();
    let _node = Node(
        Command::new(env!("CARGO_BIN_EXE_stitch4d-recon"))
            .args([
                bag.to_str().unwrap(),
                "--profile",
                profile,
                "--method",
                method,
            ])
            .stdout(log.try_clone().unwrap())
            .stderr(log)
            .spawn()
            .unwrap(),
    );
    let frames = views.stamps_ns.len() as u64;
    client.wait_status(
        |s| s.frames_trained >= frames && s.step >= steps,
        Duration::from_secs(300),
    );
    let seen: Vec<usize> = (0..views.evals.len())
        .filter(|&i| views.evals[i].condition == Condition::Seen)
        .collect();
    let mut sum = 0.0;
    for (k, &i) in seen.iter().enumerate() {
        // the demo client's request of that view (`eval::live`)
        let r = client.render(views.request(i, k as u64));
        let e = &views.evals[i];
        let img = ImageF32::from_rgb8(
            r.image.width as usize,
            r.image.height as usize,
            &r.image.data,
        )
        .unwrap();
        sum += psnr(&img, &e.image).unwrap();
    }
    let black = mean_black_psnr(seen.iter().map(|&i| &views.evals[i].image));
    (sum / seen.len() as f64, black)
}

#[test]
fn a_node_trains_and_serves_the_other_methods() {
    if !inside_netns("a_node_trains_and_serves_the_other_methods") {
        return;
    }
    // measured (2 cores, session 24; training beside a mutation run): per-location
    // 17.25–17.80 dB (its sets rendered as one union, as the protocol defines the
    // baseline; the offline ci evaluation's 12 steps give 16.15), no-inter 22.89–23.17,
    // stitch4d with the shipped configs' profile `mini` (64-px views, 9 bridges per
    // segment) after 100 steps 24.62; each bound 2 dB below
    for (method, profile, steps, measured) in [
        ("per-location", "ci", 300, 17.25),
        ("no-inter", "ci", 300, 22.89),
        ("stitch4d", "mini", 100, 24.62),
    ] {
        let (p, black) = seen_psnr(method, profile, steps);
        println!("{method} --profile {profile}: seen views {p:.2} dB (black {black:.2} dB)");
        assert!(
            p >= measured - 2.0,
            "{method} --profile {profile}: {p:.2} dB, measured {measured} before (black {black:.2})"
        );
    }
}
