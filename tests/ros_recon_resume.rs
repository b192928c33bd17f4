//! The reconstruction node survives SIGKILL: started with `--checkpoint`, killed with
//! SIGKILL after it has written a checkpoint, restarted with the same file, it resumes at
//! the saved step and goes on training; a checkpoint that does not load stops the node with
//! its path named and is left as it was.
//!
//! The node opens DDS sockets, so every run is inside a network namespace of its own with
//! only loopback (DESIGN.md's network rule); needs root for `unshare -n`.
#![allow(clippy::unwrap_used)]

use std::process::Command;

fn stitch4d() -> &'static str {
    env!("CARGO_BIN_EXE_stitch4d")
}

fn recon() -> &'static str {
    env!("CARGO_BIN_EXE_stitch4d-recon")
}

/// Runs `script` with `sh` in a fresh loopback-only network namespace.
fn in_netns(script: &str) -> std::process::ExitStatus {
    Command::new("unshare")
        .args(["-n", "sh", "-c", &format!("ip link set lo up; {script}")])
        .status()
        .expect("unshare (util-linux) must exist")
}

/// The step in the last line of `log` containing `marker` followed by "step N".
fn step_after(log: &str, marker: &str) -> Option<u64> {
    let line = log.lines().rev().find(|l| l.contains(marker))?;
    let rest = &line[line.find(marker)? + marker.len()..];
    rest.split(|c: char| !c.is_ascii_digit())
        .find(|s| !s.is_empty())?
        .parse()
        .ok()
}

#[test]
fn sigkill_then_restart_resumes_from_the_checkpoint() {
    let dir = tempfile::tempdir().unwrap();
    let bag = dir.path().join("tiny.mcap");
    // 3 frames, 64×32 panoramas: preparation takes seconds.
    let st = Command::new(stitch4d())
        .args(["synth", "--out"])
        .arg(&bag)
        .args([
            "--frames",
            "3",
            "--erp-width",
            "64",
            "--supersample",
            "1",
            "--eval-size",
            "32",
            "--headings",
            "1",
        ])
        .status()
        .unwrap();
    assert!(st.success());
    let ck = dir.path().join("recon.ckpt");
    let (log1, log2) = (dir.path().join("run1.log"), dir.path().join("run2.log"));
    let run1 = format!(
        "'{r}' '{b}' --profile ci --checkpoint '{c}' --checkpoint-every 1 > '{l}' 2>&1 & pid=$!; \
         for i in $(seq 1500); do grep -q 'checkpoint saved' '{l}' && break; sleep 0.2; done; \
         sleep 1.5; kill -KILL $pid; wait $pid; true",
        r = recon(),
        b = bag.display(),
        c = ck.display(),
        l = log1.display()
    );
    assert!(in_netns(&run1).success());
    let l1 = std::fs::read_to_string(&log1).unwrap();
    let saved = step_after(&l1, "checkpoint saved: step ").expect(&l1);
    assert!(saved > 0, "{l1}");
    assert!(
        !l1.contains("stopped after"),
        "SIGKILL leaves no clean stop:\n{l1}"
    );
    assert!(ck.exists());

    let run2 = format!(
        "'{r}' '{b}' --profile ci --checkpoint '{c}' --duration 3 > '{l}' 2>&1",
        r = recon(),
        b = bag.display(),
        c = ck.display(),
        l = log2.display()
    );
    assert!(
        in_netns(&run2).success(),
        "{}",
        std::fs::read_to_string(&log2).unwrap()
    );
    let l2 = std::fs::read_to_string(&log2).unwrap();
    let resumed = step_after(&l2, "at step ").expect(&l2);
    assert!(l2.contains("resumed from"), "{l2}");
    // The last checkpoint before the kill is at or after the last one logged.
    assert!(
        resumed >= saved,
        "resumed at {resumed}, last logged save {saved}:\n{l2}"
    );
    let stopped = step_after(&l2, "stopped after ").expect(&l2);
    assert!(
        stopped > resumed,
        "it must go on training: {stopped} ≤ {resumed}"
    );

    // A damaged checkpoint: the node refuses to start, names the file, keeps it.
    std::fs::write(&ck, b"not a checkpoint").unwrap();
    let run3 = format!(
        "'{r}' '{b}' --profile ci --checkpoint '{c}' --duration 2 > '{l}' 2>&1",
        r = recon(),
        b = bag.display(),
        c = ck.display(),
        l = log2.display()
    );
    assert!(!in_netns(&run3).success());
    let l3 = std::fs::read_to_string(&log2).unwrap();
    assert!(
        l3.contains("cannot resume from") && l3.contains("recon.ckpt"),
        "{l3}"
    );
    assert_eq!(std::fs::read(&ck).unwrap(), b"not a checkpoint");
}
