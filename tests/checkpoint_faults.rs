//! Checkpoint durability at deterministic fault points (issue 33, item 2), through the
//! real command (`stitch4d train`), not a random SIGKILL:
//! - the process aborts half way through writing a checkpoint, and after writing and
//!   fsyncing it but before the rename (`util::failpoint`, `STITCH4D_FAILPOINT`): the
//!   previous checkpoint is what is on disk, whole, and `--resume` continues from it to
//!   the end, leaving no temporary file;
//! - the disk is full (a small tmpfs in a mount namespace of the test's own): the save
//!   fails naming the file and the cause, the previous checkpoint stays byte for byte,
//!   the half-written temporary file is removed.
//!
//! Damaged files (truncated, bit-flipped, NaN or Inf inside valid tensors) are refused by
//! `train::checkpoint`'s unit tests.
#![allow(clippy::unwrap_used)]

use std::os::unix::process::ExitStatusExt;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use stitch4d::train::checkpoint;

fn bag() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("bags/intersection_s1.mcap")
}

/// `stitch4d train` at a tiny size into `out` (ground-sphere depth: no stereo to wait for).
fn train(out: &Path, extra: &[&str], failpoint: Option<&str>) -> Output {
    let mut c = Command::new(env!("CARGO_BIN_EXE_stitch4d"));
    c.arg("train")
        .arg(bag())
        .arg("--out")
        .arg(out)
        .args(["--size", "16", "--views", "6", "--depth", "ground-sphere"])
        .args(extra)
        .env_remove(stitch4d::util::FAILPOINT_ENV);
    if let Some(f) = failpoint {
        c.env(stitch4d::util::FAILPOINT_ENV, f);
    }
    c.output().expect("run stitch4d train")
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn tmp_of(ck: &Path) -> PathBuf {
    let mut s = ck.as_os_str().to_owned();
    s.push(".tmp");
    PathBuf::from(s)
}

/// With 20 steps a checkpoint is saved every 2 (`scale_schedule`): the crash at the
/// second save leaves the first, at step 2.
#[test]
fn a_crash_while_saving_leaves_the_previous_checkpoint_and_resume_finishes() {
    for point in ["checkpoint.mid_write", "checkpoint.before_rename"] {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("run");
        let ck = out.join("checkpoint.safetensors");
        let o = train(&out, &["--iterations", "20"], Some(&format!("{point}:2")));
        assert_eq!(
            o.status.signal(),
            Some(6),
            "{point}: the process must abort at the failpoint, got {:?}\n{}",
            o.status,
            stderr(&o)
        );
        assert!(
            stderr(&o).contains(&format!("failpoint {point} (hit 2)")),
            "{}",
            stderr(&o)
        );
        let kept = checkpoint::load(&ck).unwrap_or_else(|e| panic!("{point}: {e}"));
        assert_eq!(
            kept.iteration, 2,
            "{point}: the first checkpoint is the one kept"
        );
        // what the crash left: the second save's temporary file, half or whole
        let tmp = tmp_of(&ck);
        let left = std::fs::metadata(&tmp).map(|m| m.len()).unwrap_or(0);
        let full = std::fs::metadata(&ck).unwrap().len();
        assert!(
            left > 0,
            "{point}: the crash should leave its temporary file"
        );
        if point == "checkpoint.mid_write" {
            // half the second checkpoint: more than a quarter of the first, less than all
            assert!(
                left > full / 4 && left < full,
                "{point}: {left} of ~{full} bytes"
            );
            assert!(checkpoint::load(&tmp).is_err());
        }
        let o = train(&out, &["--iterations", "20", "--resume"], None);
        assert!(o.status.success(), "{point}: resume failed\n{}", stderr(&o));
        assert!(
            stderr(&o).contains("resumed at step 2 of 20"),
            "{point}: {}",
            stderr(&o)
        );
        assert_eq!(checkpoint::load(&ck).unwrap().iteration, 20);
        assert!(
            !tmp.exists(),
            "{point}: the temporary file is left after the resume"
        );
        let report: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(out.join("report.json")).unwrap())
                .unwrap();
        assert_eq!(report["iterations"], 20);
    }
}

/// A resumed run on a disk with no room for the next checkpoint: exit 1 with the file and
/// "No space left on device" named, the checkpoint it resumed from unchanged, no
/// temporary file. Needs root (a mount namespace and a tmpfs), as the DDS tests do.
#[test]
fn a_full_disk_fails_the_save_by_name_and_keeps_the_previous_checkpoint() {
    let dir = tempfile::tempdir().unwrap();
    let first = dir.path().join("first");
    let o = train(&first, &["--iterations", "4"], None);
    assert!(o.status.success(), "{}", stderr(&o));
    let ck = first.join("checkpoint.safetensors");
    let size = std::fs::metadata(&ck).unwrap().len();
    let small = dir.path().join("small");
    std::fs::create_dir(&small).unwrap();
    // room for the copied checkpoint and a little, not for a second one beside it
    let kib = size / 1024 + 64;
    let script = format!(
        "set -e; mount -t tmpfs -o size={kib}k tmpfs '{s}'; mkdir '{s}/run'; \
         cp '{ck}' '{s}/run/checkpoint.safetensors'; \
         set +e; '{exe}' train '{bag}' --out '{s}/run' --size 16 --views 6 \
           --depth ground-sphere --iterations 8 --resume > '{s}/../train.log' 2>&1; \
         echo $? > '{s}/../rc'; \
         cmp '{ck}' '{s}/run/checkpoint.safetensors' && echo same > '{s}/../cmp'; \
         ls -a '{s}/run' > '{s}/../ls'",
        s = small.display(),
        ck = ck.display(),
        exe = env!("CARGO_BIN_EXE_stitch4d"),
        bag = bag().display(),
    );
    let st = Command::new("unshare")
        .args(["-m", "sh", "-c", &script])
        .env_remove(stitch4d::util::FAILPOINT_ENV)
        .status()
        .expect("unshare (util-linux) must exist: run tests/setup_and_test.sh");
    assert!(
        st.success(),
        "mounting a tmpfs in a mount namespace failed ({st:?}): the test needs root"
    );
    let read = |f: &str| std::fs::read_to_string(dir.path().join(f)).unwrap_or_default();
    let log = read("train.log");
    assert_eq!(
        read("rc").trim(),
        "1",
        "train should fail with exit 1:\n{log}"
    );
    assert!(
        log.contains("checkpoint.safetensors.tmp") && log.contains("No space left on device"),
        "the error must name the file and the cause:\n{log}"
    );
    assert_eq!(
        read("cmp").trim(),
        "same",
        "the checkpoint resumed from was changed:\n{log}"
    );
    let listing = read("ls");
    assert!(
        !listing.contains("checkpoint.safetensors.tmp"),
        "the half-written temporary file was left: {listing}"
    );
}
