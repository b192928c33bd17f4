//! The reconstruction node survives SIGKILL: started with `--checkpoint`, killed with
//! SIGKILL after it has written a checkpoint, restarted with the same file, it resumes at
//! the saved step and goes on training; a checkpoint that does not load stops the node with
//! its path named and is left as it was.
//!
//! A SIGINT that lands while a checkpoint is being written (held open at a failpoint,
//! `STITCH4D_FAILPOINT=checkpoint.before_rename:2:sleep=…`) lets the save finish: the node
//! stops cleanly with exit 0 and leaves a whole checkpoint and no temporary file.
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

/// A tiny scene bag in `dir`: 3 frames, 64×32 panoramas (preparation takes seconds).
fn tiny_bag(dir: &std::path::Path) -> std::path::PathBuf {
    let bag = dir.join("tiny.mcap");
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
    bag
}

/// Runs the node on `bag` with `--checkpoint` (every second) in its own netns, holding it
/// at `point`'s `hit`-th hit for `sleep_ms` (a failpoint), sends SIGINT once it is held,
/// and returns the checkpoint's path and the node's log with its exit status last
/// (`rc=N`).
fn sigint_while_held(
    dir: &std::path::Path,
    bag: &std::path::Path,
    point: &str,
    hit: u32,
    sleep_ms: u32,
) -> (std::path::PathBuf, String) {
    let ck = dir.join("recon.ckpt");
    let log = dir.join("run.log");
    let script = format!(
        "STITCH4D_FAILPOINT={point}:{hit}:sleep={sleep_ms} \
         '{r}' '{b}' --profile ci --checkpoint '{c}' --checkpoint-every 1 > '{l}' 2>&1 & pid=$!; \
         for i in $(seq 1500); do grep -q 'failpoint {point} (hit {hit})' '{l}' && break; sleep 0.1; done; \
         kill -INT $pid; wait $pid; echo \"rc=$?\" >> '{l}'",
        r = recon(),
        b = bag.display(),
        c = ck.display(),
        l = log.display()
    );
    assert!(in_netns(&script).success());
    (ck, std::fs::read_to_string(&log).unwrap())
}

#[test]
fn sigint_while_a_checkpoint_is_written_lets_it_finish_and_stops_cleanly() {
    let dir = tempfile::tempdir().unwrap();
    let bag = tiny_bag(dir.path());
    let (ck, l) = sigint_while_held(dir.path(), &bag, "checkpoint.before_rename", 2, 3000);
    assert!(
        l.contains("(hit 2): sleeping 3000 ms"),
        "the save was never held:\n{l}"
    );
    assert!(l.contains("rc=0"), "the node must stop cleanly:\n{l}");
    assert!(l.contains("stopped after"), "{l}");
    // the held save finished after the signal (a second "checkpoint saved" line)
    assert!(
        l.matches("checkpoint saved: step ").count() >= 2,
        "the save in progress was not finished:\n{l}"
    );
    let last = step_after(&l, "checkpoint saved: step ").expect(&l);
    let loaded = stitch4d::train::checkpoint::load(&ck).unwrap_or_else(|e| panic!("{e}\n{l}"));
    assert_eq!(loaded.iteration, last, "the file is the last save logged");
    let mut tmp = ck.as_os_str().to_owned();
    tmp.push(".tmp");
    assert!(
        !std::path::Path::new(&tmp).exists(),
        "a temporary file was left"
    );
}

/// A SIGINT before the node has any input (held at the `recon.before_input` failpoint,
/// after its signal handlers are in and its DDS participant is up): it prepares nothing
/// more than it must, takes no step, writes no checkpoint, and stops cleanly with exit 0.
#[test]
fn sigint_before_any_input_stops_cleanly_without_a_checkpoint() {
    let dir = tempfile::tempdir().unwrap();
    let bag = tiny_bag(dir.path());
    let (ck, l) = sigint_while_held(dir.path(), &bag, "recon.before_input", 1, 1500);
    assert!(l.contains("(hit 1): sleeping 1500 ms"), "never held:\n{l}");
    assert!(l.contains("rc=0"), "the node must stop cleanly:\n{l}");
    assert_eq!(
        step_after(&l, "stopped after "),
        Some(0),
        "no step after the signal:\n{l}"
    );
    assert!(
        !ck.exists(),
        "a checkpoint was written for a run that never trained:\n{l}"
    );
}

#[test]
fn sigkill_then_restart_resumes_from_the_checkpoint() {
    let dir = tempfile::tempdir().unwrap();
    let bag = tiny_bag(dir.path());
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

/// A SIGINT while a frame set is entering the model (held at the `recon.mid_set` failpoint
/// of the second set, after its views and points are made and before the engine takes
/// them): the set finishes entering, is in the model the node stops with, and the node
/// saves a whole checkpoint and exits 0.
#[test]
fn sigint_while_a_set_enters_the_model_keeps_it_and_stops_cleanly() {
    let dir = tempfile::tempdir().unwrap();
    let bag = tiny_bag(dir.path());
    let (ck, l) = sigint_while_held(dir.path(), &bag, "recon.mid_set", 2, 2000);
    assert!(l.contains("(hit 2): sleeping 2000 ms"), "never held:\n{l}");
    assert!(l.contains("rc=0"), "the node must stop cleanly:\n{l}");
    let stopped = step_after(&l, "stopped after ").expect(&l);
    let frames = step_after(&l, " steps with ").expect(&l);
    assert!(
        frames >= 2,
        "the set held at the signal was lost ({frames} frames in the model):\n{l}"
    );
    assert!(stopped > 0, "{l}");
    let loaded = stitch4d::train::checkpoint::load(&ck).unwrap_or_else(|e| panic!("{e}\n{l}"));
    assert_eq!(
        loaded.iteration, stopped,
        "the checkpoint is the stop's:\n{l}"
    );
}
