//! Shared parts of the DDS tests: the Python peer's interpreter, render requests in the
//! peer's JSON form, and the scoring of the renders it saved.
#![allow(dead_code, clippy::unwrap_used)]

use std::path::{Path, PathBuf};

use stitch4d::img::ImageF32;
use stitch4d::metrics::psnr;

pub fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

pub fn python() -> PathBuf {
    let p = std::env::var_os("STITCH4D_PYTHON")
        .map(PathBuf::from)
        .unwrap_or_else(|| repo().join(".venv/bin/python"));
    assert!(
        p.exists(),
        "no Python at {} (run `bash tests/setup_and_test.sh`, or create the venv with \
         tests/py/requirements-dds.txt and set STITCH4D_PYTHON); `cargo test -- --skip peer_` \
         opts out of every Python-peer test",
        p.display()
    );
    p
}

pub struct Req {
    pub id: u64,
    pub json: String,
    pub truth: Option<ImageF32>,
}

pub fn request_json(
    id: u64,
    stamp_ns: u64,
    cam: &stitch4d::geometry::PinholeCamera,
    position_x: f64,
) -> String {
    let q = cam.pose.rotation;
    let t = cam.pose.translation;
    let i = cam.intrinsics;
    let x = if position_x.is_nan() {
        "NaN".to_string()
    } else {
        format!("{}", t.x + position_x)
    };
    format!(
        "{{\"id\": {id}, \"sec\": {}, \"nanosec\": {}, \"position\": [{x}, {}, {}], \
         \"orientation\": [{}, {}, {}, {}], \"width\": {}, \"height\": {}, \"fx\": {}, \
         \"fy\": {}, \"cx\": {}, \"cy\": {}}}",
        stamp_ns / 1_000_000_000,
        stamp_ns % 1_000_000_000,
        t.y,
        t.z,
        q.x,
        q.y,
        q.z,
        q.w,
        i.width,
        i.height,
        i.fx,
        i.fy,
        // internal pixel centres at i + 0.5 → ROS/OpenCV at integers
        i.cx - 0.5,
        i.cy - 0.5
    )
}

/// Mean PSNR of the peer's renders of every request with a truth, and of a black image
/// (the floor a render must clear).
pub fn score_renders<'a>(
    reqs: &[Req],
    by_id: &dyn Fn(u64) -> &'a serde_json::Value,
    out: &Path,
) -> (f64, f64) {
    let mut psnrs = Vec::new();
    let mut black = Vec::new();
    for r in reqs.iter().filter(|r| r.truth.is_some()) {
        let res = by_id(r.id);
        assert_eq!(res["status"].as_u64(), Some(0), "{res}");
        let truth = r.truth.as_ref().unwrap();
        assert_eq!(res["width"].as_u64(), Some(truth.width as u64));
        assert_eq!(res["height"].as_u64(), Some(truth.height as u64));
        assert_eq!(res["encoding"].as_str(), Some("rgb8"));
        let bytes = std::fs::read(out.join(format!("{}.rgb", r.id))).unwrap();
        let img = ImageF32::from_rgb8(truth.width, truth.height, &bytes).unwrap();
        psnrs.push(psnr(&img, truth).unwrap());
        black.push(psnr(&ImageF32::new(truth.width, truth.height, 3), truth).unwrap());
    }
    assert!(!psnrs.is_empty());
    let n = psnrs.len() as f64;
    (psnrs.iter().sum::<f64>() / n, black.iter().sum::<f64>() / n)
}
