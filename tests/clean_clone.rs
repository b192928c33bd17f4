//! Nothing a user runs reads beside the checkout. CI has `../shared` next to its clone, a
//! user does not, so a path into it works in CI and fails for everyone else (the LPIPS
//! weights once did: `launch_configs/demo.yaml` read `../shared/weights/`, and the test
//! script fell back to a converter that had never run). This guard reads every text file
//! of the repository — sources and their comments, launch configs, scripts, docs, results
//! — and refuses a path that leaves the repository for `shared/`. It also checks that
//! every file the shipped launch configs name is in the repository.
#![allow(clippy::unwrap_used)]

use std::path::{Path, PathBuf};

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

fn walk(dir: &Path, out: &mut Vec<PathBuf>) {
    let Ok(rd) = std::fs::read_dir(dir) else {
        return;
    };
    for e in rd.flatten() {
        let p = e.path();
        let name = e.file_name().to_string_lossy().to_string();
        // build output, the test venv, git's own files, a user's demo output
        if matches!(name.as_str(), "target" | ".venv" | ".git" | "out") {
            continue;
        }
        if p.is_dir() {
            walk(&p, out);
        } else {
            out.push(p);
        }
    }
}

/// A path out of the repository into CI's `shared/` folder.
fn reads_shared(line: &str) -> bool {
    line.contains("../shared") || line.contains("/work/shared")
}

#[test]
fn no_file_of_the_repository_points_beside_the_checkout() {
    let root = repo();
    let mut files = Vec::new();
    walk(&root, &mut files);
    let this = root.join("tests/clean_clone.rs");
    let mut bad = Vec::new();
    let mut checked = 0;
    for f in files.iter().filter(|f| **f != this) {
        // binary files (bags, weights, PNGs) are not text and are skipped here
        let Ok(text) = std::fs::read_to_string(f) else {
            continue;
        };
        checked += 1;
        for (i, line) in text.lines().enumerate() {
            if reads_shared(line) {
                bad.push(format!("{}:{}: {}", f.display(), i + 1, line.trim()));
            }
        }
    }
    assert!(
        checked > 100,
        "only {checked} files read: the walk is broken"
    );
    assert!(
        bad.is_empty(),
        "paths beside the checkout:\n{}",
        bad.join("\n")
    );
}

#[test]
fn files_the_launch_configs_name_are_in_the_repository() {
    let root = repo();
    let mut named = 0;
    for e in std::fs::read_dir(root.join("launch_configs")).unwrap() {
        let p = e.unwrap().path();
        if p.extension().and_then(|e| e.to_str()) != Some("yaml") {
            continue;
        }
        let text = std::fs::read_to_string(&p).unwrap();
        for line in text.lines() {
            let value = line.split('#').next().unwrap_or("");
            let Some((_, v)) = value.split_once(':') else {
                continue;
            };
            let v = v.trim().trim_matches('"').trim_matches('\'');
            if [".mcap", ".safetensors", ".onnx", ".params.yaml"]
                .iter()
                .any(|ext| v.ends_with(ext))
            {
                named += 1;
                assert!(
                    root.join(v).is_file(),
                    "{} names {v}, which is not in the repository",
                    p.display()
                );
            }
        }
    }
    // demo.yaml alone names the bag and the weights
    assert!(named >= 2, "only {named} files named");
}
