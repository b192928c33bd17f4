//! The reconstruction node's training priority (`recon.train_nice`, issue 33's settings
//! audit): by default its training threads run at nice 10 and its render threads at the
//! node's own priority, so that renders are not queued behind training; with
//! `--train-nice 0` every thread keeps the node's priority. Read from
//! `/proc/PID/task/*/stat` of a running node that trains on the bundled bag, in a network
//! namespace of its own with only loopback (DESIGN.md's network rule; needs root).
#![allow(clippy::unwrap_used)]

mod ros_common;
use ros_common::{netns_stdout, repo};

/// (thread name, nice) of every thread of a recon node once it trains, with `flags`.
fn thread_nices(flags: &str) -> Vec<(String, i64)> {
    let script = format!(
        "d=$(mktemp -d); '{recon}' '{bag}' --profile ci {flags} > \"$d/log\" 2>&1 & pid=$!; \
         for i in $(seq 600); do grep -q ' Gaussians, loss' \"$d/log\" && break; sleep 0.1; done; \
         for t in /proc/$pid/task/*; do echo \"T $(cat $t/stat)\"; done; \
         kill -INT $pid; wait $pid; echo \"rc=$?\"",
        recon = env!("CARGO_BIN_EXE_stitch4d-recon"),
        bag = repo().join("bags/intersection_s1.mcap").display(),
    );
    let out = netns_stdout(&script);
    assert!(out.contains("rc=0"), "{out}");
    let threads: Vec<(String, i64)> = out
        .lines()
        .filter_map(|l| l.strip_prefix("T "))
        .map(|stat| {
            // `pid (comm) state …`: the name may hold spaces; nice is field 19
            let (head, rest) = stat.rsplit_once(')').unwrap();
            let name = head.split_once('(').unwrap().1.to_string();
            let nice: i64 = rest.split_whitespace().nth(16).unwrap().parse().unwrap();
            (name, nice)
        })
        .collect();
    assert!(threads.len() > 2, "{out}");
    threads
}

#[test]
fn training_runs_at_its_nice_and_renders_at_the_node_s_priority() {
    let default = thread_nices("");
    let at = |n: i64| default.iter().filter(|(_, v)| *v == n).count();
    assert!(at(10) >= 1, "no thread at nice 10 by default: {default:?}");
    // the named training thread is lowered, the node's own thread is not
    assert!(
        default.iter().any(|(n, v)| n == "train" && *v == 10),
        "{default:?}"
    );
    assert!(
        default
            .iter()
            .any(|(n, v)| n.starts_with("stitch4d") && *v == 0),
        "{default:?}"
    );
    // the render lanes and their pools keep it
    let renders: Vec<_> = default
        .iter()
        .filter(|(n, _)| n.starts_with("render"))
        .collect();
    assert!(
        !renders.is_empty() && renders.iter().all(|(_, v)| *v == 0),
        "{default:?}"
    );
    eprintln!("default: {default:?}");
    let zero = thread_nices("--train-nice 0");
    eprintln!("train_nice 0: {zero:?}");
    assert!(
        zero.iter().all(|(_, v)| *v == 0),
        "with --train-nice 0 every thread keeps the node's priority: {zero:?}"
    );
}
