//! Shared fixtures for the bag integration tests: small deterministic scene bags.
#![allow(dead_code, clippy::unwrap_used)]

use glam::{DQuat, DVec3};
use serde_json::Value;
use std::io::Write;
use std::path::Path;
use std::path::PathBuf;
use std::process::{Command, Stdio};
use stitch4d::bag::scene_bag::SceneBagWriter;
use stitch4d::bag::WriterOptions;
use stitch4d::geometry::Pose;
use stitch4d::img::ImageF32;
use stitch4d::msgs::geometry_msgs;
use stitch4d::msgs::stitch4d::SceneInfo;

pub const W: usize = 16;
pub const H: usize = 8;
pub const T0: u64 = 1_700_000_000_000_000_000;
pub const DT: u64 = 100_000_000;

pub fn pose(cam: usize) -> Pose {
    Pose::new(
        DQuat::from_rotation_z(0.3 * cam as f64),
        DVec3::new(10.0 * cam as f64, 1.5, 2.0),
    )
}

pub fn scene_info(cams: usize, frames: usize) -> SceneInfo {
    SceneInfo {
        area: "intersection".into(),
        seed: 7,
        num_cameras: cams as u32,
        camera_names: (0..cams).map(|i| format!("cam{i}")).collect(),
        spacing_m: 10.0,
        camera_height_m: 2.0,
        fps: 10.0,
        frames: frames as u32,
        erp_width: W as u32,
        erp_height: H as u32,
        camera_poses: (0..cams)
            .map(|i| geometry_msgs::Pose::from(&pose(i)))
            .collect(),
    }
}

/// Pixel values that are exact in 8 bits: (x + 3y + 7cam + 11f) mod 256 / 255.
pub fn rgb(cam: usize, frame: usize) -> ImageF32 {
    let mut img = ImageF32::new(W, H, 3);
    for y in 0..H {
        for x in 0..W {
            for c in 0..3 {
                let v = (x + 3 * y + 7 * cam + 11 * frame + 50 * c) % 256;
                img.set(x, y, c, v as f32 / 255.0);
            }
        }
    }
    img
}

pub fn depth(cam: usize, frame: usize) -> ImageF32 {
    let mut img = ImageF32::new(W, H, 1);
    for (i, v) in img.data.iter_mut().enumerate() {
        *v = 1.0 + i as f32 * 0.25 + cam as f32 + frame as f32 * 0.5;
    }
    img
}

pub fn mask(frame: usize) -> ImageF32 {
    let mut img = ImageF32::new(W, H, 1);
    for (i, v) in img.data.iter_mut().enumerate() {
        *v = if (i + frame).is_multiple_of(3) {
            1.0
        } else {
            0.0
        };
    }
    img
}

/// Writes a scene bag with `cams` cameras and `frames` frames (+ ground truth).
pub fn write_scene(path: &Path, cams: usize, frames: usize, opts: &WriterOptions) {
    let mut w = SceneBagWriter::create_with(path, &scene_info(cams, frames), opts).unwrap();
    for f in 0..frames {
        let t = T0 + f as u64 * DT;
        for c in 0..cams {
            w.write_camera(c, t, &rgb(c, f), &pose(c)).unwrap();
            w.write_ground_truth(c, t, &depth(c, f), &mask(f)).unwrap();
        }
    }
    w.finish().unwrap();
}

/// The Python interpreter of the peers: `$STITCH4D_PYTHON`, default `<repo>/.venv/bin/python`.
/// Missing → the test fails with a hint (no silent skip).
pub fn python() -> PathBuf {
    let p = std::env::var_os("STITCH4D_PYTHON")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join(".venv/bin/python"));
    assert!(
        p.exists(),
        "Python interpreter {} not found: run `bash tests/py/setup_venv.sh` (or set \
         STITCH4D_PYTHON; `cargo test -- --skip peer_` opts out of every Python-peer test \
         visibly)",
        p.display()
    );
    p
}

pub fn run_py(py: &PathBuf, args: &[&str], stdin: Option<&str>) -> Value {
    let script = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/py/interop.py");
    let mut child = Command::new(py)
        .arg(script)
        .args(args)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    {
        let mut si = child.stdin.take().unwrap();
        if let Some(s) = stdin {
            si.write_all(s.as_bytes()).unwrap();
        }
    }
    let out = child.wait_with_output().unwrap();
    assert!(
        out.status.success(),
        "interop.py {args:?} failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).unwrap()
}

/// Top-level records as (offset, opcode, body length).
pub fn records(bytes: &[u8]) -> Vec<(usize, u8, usize)> {
    let mut pos = 8;
    let mut out = vec![];
    while pos + 9 <= bytes.len() {
        let op = bytes[pos];
        let len = u64::from_le_bytes(bytes[pos + 1..pos + 9].try_into().unwrap()) as usize;
        out.push((pos, op, len));
        if op == 0x02 {
            break;
        }
        pos += 9 + len;
    }
    out
}
