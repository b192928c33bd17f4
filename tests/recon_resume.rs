//! A training process killed with SIGKILL mid-run leaves a checkpoint that loads, and
//! `stitch4d train --resume` continues from it to the end (checkpoints are written to a
//! temporary file, fsynced and renamed over the old one, so a kill at any moment leaves
//! the old or the new checkpoint, never a torn one). The kill lands at a random moment,
//! so this test guards resuming, not atomicity: the deterministic crash points of a save
//! are `tests/checkpoint_faults.rs`.
#![allow(clippy::unwrap_used)]

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};
use stitch4d::recon::Engine;
use stitch4d::splat::CpuBackend;

fn steps_in(ck: &Path) -> Option<u64> {
    Engine::<CpuBackend<f32>>::resume(ck, CpuBackend::new())
        .ok()
        .map(|e| e.steps())
}

#[test]
fn sigkill_mid_run_then_resume_completes() {
    let bag = Path::new(env!("CARGO_MANIFEST_DIR")).join("bags/intersection_s1.mcap");
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("run");
    let cfg = dir.path().join("long.json");
    // far more steps than the test waits for, a checkpoint every 5 steps
    std::fs::write(&cfg, r#"{"iterations": 1000000, "checkpoint_every": 5}"#).unwrap();
    let log = dir.path().join("train.log");
    let train = |config: &Path| {
        let mut c = Command::new(env!("CARGO_BIN_EXE_stitch4d"));
        c.arg("train")
            .arg(&bag)
            .arg("--out")
            .arg(&out)
            .args(["--size", "16", "--views", "6", "--config"])
            .arg(config)
            .stdout(Stdio::null());
        c
    };
    // stderr to a file: an unread pipe could fill and stall the child
    let err_file = std::fs::File::create(&log).unwrap();
    let mut child = train(&cfg)
        .stderr(Stdio::from(err_file))
        .spawn()
        .expect("spawn stitch4d train");
    let ck = out.join("checkpoint.safetensors");
    let t0 = Instant::now();
    // wait for at least the third checkpoint, so the kill lands between later ones
    loop {
        if let Some(status) = child.try_wait().expect("try_wait") {
            let err = std::fs::read_to_string(&log).unwrap_or_default();
            panic!("train exited by itself ({status}) before the kill: {err}");
        }
        if ck.exists() && steps_in(&ck).is_some_and(|s| s >= 15) {
            break;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(240),
            "no checkpoint in 240 s"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    child.kill().expect("SIGKILL"); // std's Child::kill is SIGKILL on Unix
    let status = child.wait().expect("wait");
    assert!(
        !status.success(),
        "the process was killed, not finished: {status}"
    );

    let at_kill = steps_in(&ck).expect("the checkpoint left by the killed process loads");
    assert!(
        at_kill >= 15 && at_kill.is_multiple_of(5),
        "steps {at_kill}"
    );
    let target = at_kill + 7;
    let short = dir.path().join("short.json");
    std::fs::write(
        &short,
        format!(r#"{{"iterations": {target}, "checkpoint_every": 5}}"#),
    )
    .unwrap();
    let res = train(&short).arg("--resume").output().expect("resume");
    assert!(
        res.status.success(),
        "resume failed: {}",
        String::from_utf8_lossy(&res.stderr)
    );
    assert_eq!(
        steps_in(&ck),
        Some(target),
        "final checkpoint at the last step"
    );
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("report.json")).unwrap()).unwrap();
    assert_eq!(report["iterations"], target);
    assert!(report["seen"]["psnr"]
        .as_f64()
        .is_some_and(|p| p.is_finite() && p > 5.0));
}
