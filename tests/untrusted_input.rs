//! Untrusted input, by class (issue: no panic, no memory bomb, no silent loss): each test
//! crafts the input an attacker or a careless writer would and checks the named error,
//! the bounded memory, or the counted and reported loss.
#![allow(clippy::unwrap_used)]

mod bag_common;
mod eval_common;
use bag_common::*;
use std::io::Write;
use std::path::Path;
use stitch4d::bag::scene_bag::{image_topic, pose_topic, SCENE_INFO_TOPIC};
use stitch4d::bag::{BagReader, BagWriter, Qos, WriterOptions};
use stitch4d::msgs::geometry_msgs::PoseStamped;
use stitch4d::msgs::sensor_msgs::{CompressedImage, Image};
use stitch4d::msgs::std_msgs::Header;
use stitch4d::msgs::stitch4d::{EvalView, SceneInfo};
use stitch4d::msgs::RosMessage;
use stitch4d::training_reader::TrainingReader;

fn stitch4d(args: &[&str]) -> std::process::Output {
    std::process::Command::new(env!("CARGO_BIN_EXE_stitch4d"))
        .args(args)
        .env("STITCH4D_REPORT_PEAK_RSS", "1")
        .output()
        .unwrap()
}

/// Peak RSS in MiB the CLI logged (`STITCH4D_REPORT_PEAK_RSS`).
fn peak_mib(stderr: &str) -> f64 {
    let line = stderr
        .lines()
        .find(|l| l.starts_with("peak RSS "))
        .unwrap_or_else(|| panic!("no peak RSS line in {stderr}"));
    let kb: f64 = line
        .trim_start_matches("peak RSS ")
        .trim_end_matches(" kB")
        .trim()
        .parse()
        .unwrap();
    kb / 1024.0
}

fn image(t: u64, w: u32, h: u32) -> Image {
    Image {
        header: Header::new(t, "cam0"),
        height: h,
        width: w,
        encoding: "rgb8".into(),
        is_bigendian: 0,
        step: 3 * w,
        data: vec![90; (3 * w * h) as usize],
    }
}

fn pose_at(t: u64, cam: usize) -> PoseStamped {
    PoseStamped {
        header: Header::new(t, "world"),
        pose: (&pose(cam)).into(),
    }
}

/// A scene bag with `info` and the frames `frames` gives as (camera, stamp, image); each
/// image gets its camera's pose at its stamp.
fn scene_with(p: &Path, info: &SceneInfo, frames: &[(usize, u64, Image)]) {
    let mut w = BagWriter::create(p).unwrap();
    w.add_topic::<SceneInfo>(SCENE_INFO_TOPIC, &Qos::LATCHED)
        .unwrap();
    let cams = (info.num_cameras as usize).clamp(1, 4);
    for c in 0..cams {
        w.add_topic::<Image>(&image_topic(c), &Qos::DEFAULT)
            .unwrap();
        w.add_topic::<PoseStamped>(&pose_topic(c), &Qos::DEFAULT)
            .unwrap();
    }
    w.write(SCENE_INFO_TOPIC, T0, info).unwrap();
    for (c, t, img) in frames {
        w.write(&image_topic(*c), T0, img).unwrap();
        w.write(&pose_topic(*c), T0, &pose_at(*t, *c)).unwrap();
    }
    w.finish().unwrap();
}

fn ok_image(t: u64) -> Image {
    image(t, W as u32, H as u32)
}

/// Every set, or the first error as text.
fn read_sets(p: &Path) -> Result<(Vec<u64>, Vec<String>), String> {
    let mut r = TrainingReader::open(p).map_err(|e| e.to_string())?;
    let mut stamps = vec![];
    for s in r.by_ref() {
        stamps.push(s.map_err(|e| e.to_string())?.stamp_ns);
    }
    Ok((stamps, r.warnings()))
}

#[test]
fn scene_info_is_checked_before_anything_is_sized_by_it() {
    let dir = tempfile::tempdir().unwrap();
    let base = scene_info(2, 3);
    let cases: Vec<(&str, SceneInfo, &str)> = vec![
        (
            "cameras",
            SceneInfo {
                num_cameras: u32::MAX,
                ..base.clone()
            },
            "num_cameras is 4294967295; must be 1..=64",
        ),
        (
            "names",
            SceneInfo {
                num_cameras: 3,
                ..base.clone()
            },
            "num_cameras is 3 but there are 2 camera names",
        ),
        (
            "empty",
            SceneInfo {
                erp_width: 0,
                erp_height: 0,
                ..base.clone()
            },
            "image is 0x0",
        ),
        (
            "aspect",
            SceneInfo {
                erp_width: 16,
                erp_height: 12,
                ..base.clone()
            },
            "16x12 is not equirectangular",
        ),
        (
            "fps",
            SceneInfo {
                fps: f64::NAN,
                ..base.clone()
            },
            "fps is NaN",
        ),
        (
            "frames",
            SceneInfo {
                frames: 0,
                ..base.clone()
            },
            "frames is 0",
        ),
        (
            "huge",
            SceneInfo {
                erp_width: 65536,
                erp_height: 32768,
                ..base.clone()
            },
            "over the limit",
        ),
    ];
    for (name, info, want) in cases {
        let p = dir.path().join(format!("{name}.mcap"));
        scene_with(&p, &info, &[(0, T0, ok_image(T0))]);
        let e = read_sets(&p).unwrap_err();
        assert!(
            e.contains("/scene/info message 0") && e.contains(want),
            "{name}: {e}"
        );
    }
}

#[test]
fn images_are_checked_against_the_scene_and_the_limits() {
    let dir = tempfile::tempdir().unwrap();
    // a 0x0 image (used to panic in bilinear sampling during training)
    let p = dir.path().join("zero.mcap");
    scene_with(&p, &scene_info(1, 3), &[(0, T0, image(T0, 0, 0))]);
    let e = read_sets(&p).unwrap_err();
    assert!(
        e.contains("/cam0/image_raw message 0") && e.contains("image is 0x0"),
        "{e}"
    );
    // 4:3 images, and 2:1 images of another size than /scene/info's 16x8
    for (w, h, want) in [
        (16, 12, "panorama 16x12 is not equirectangular"),
        (32, 16, "panorama 32x16, /scene/info declares 16x8"),
    ] {
        let p = dir.path().join(format!("size{w}.mcap"));
        let frames: Vec<_> = (0..5)
            .map(|f| (0, T0 + f * DT, image(T0 + f * DT, w, h)))
            .collect();
        scene_with(&p, &scene_info(1, 5), &frames);
        let e = read_sets(&p).unwrap_err();
        assert!(
            e.contains("/cam0/image_raw message 0") && e.contains(want),
            "{e}"
        );
    }
    // raw image declaring more pixels than the limit (data length matches the header, so
    // only the limit refuses it; no pixel buffer is allocated)
    let e = stitch4d::msgs::convert::image_to_rgb(&Image {
        width: 16384,
        height: 8192,
        step: 3 * 16384,
        data: vec![],
        ..image(T0, 1, 1)
    })
    .unwrap_err()
    .to_string();
    assert!(
        e.contains("16384x8192 = 134217728 pixels, over the limit"),
        "{e}"
    );
}

/// A 1x1 PNG whose header (IHDR) claims `w` x `h` pixels, CRC fixed.
fn png_claiming(w: u32, h: u32) -> Vec<u8> {
    let mut png = Vec::new();
    image::RgbImage::from_pixel(1, 1, image::Rgb([1, 2, 3]))
        .write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png)
        .unwrap();
    // signature (8) | length (4) | "IHDR" (4) | width (4) | height (4) | ... | CRC
    assert_eq!(&png[12..16], b"IHDR");
    png[16..20].copy_from_slice(&w.to_be_bytes());
    png[20..24].copy_from_slice(&h.to_be_bytes());
    let crc = crc32fast::hash(&png[12..29]);
    png[29..33].copy_from_slice(&crc.to_be_bytes());
    png
}

#[test]
fn compressed_images_are_sized_from_their_header_before_decoding() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("png_bomb.mcap");
    let mut w = BagWriter::create(&p).unwrap();
    w.add_topic::<SceneInfo>(SCENE_INFO_TOPIC, &Qos::LATCHED)
        .unwrap();
    w.add_topic::<CompressedImage>("/cam0/image_raw/compressed", &Qos::DEFAULT)
        .unwrap();
    w.add_topic::<PoseStamped>(&pose_topic(0), &Qos::DEFAULT)
        .unwrap();
    w.write(SCENE_INFO_TOPIC, T0, &scene_info(1, 40)).unwrap();
    for f in 0..40u64 {
        let t = T0 + f * DT;
        let ci = CompressedImage {
            header: Header::new(t, "cam0"),
            format: "png".into(),
            data: png_claiming(16384, 8192),
        };
        w.write("/cam0/image_raw/compressed", t, &ci).unwrap();
        w.write(&pose_topic(0), t, &pose_at(t, 0)).unwrap();
    }
    w.finish().unwrap();
    assert!(std::fs::metadata(&p).unwrap().len() < 20_000);
    // the training path refuses the first frame, naming it
    let e = read_sets(&p).unwrap_err();
    assert!(
        e.contains("/cam0/image_raw/compressed message 0")
            && e.contains("16384x8192 = 134217728 pixels, over the limit"),
        "{e}"
    );
    // bag check decodes every message: all 40 refused, memory stays small
    let out = stitch4d(&["bag", "check", p.to_str().unwrap()]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{stdout}");
    assert!(stdout.contains("undecodable messages: 40"), "{stdout}");
    let mib = peak_mib(&stderr);
    eprintln!("bag check of 40 PNGs claiming 16384x8192: peak RSS {mib:.0} MiB");
    assert!(mib < 200.0, "peak RSS {mib:.0} MiB");
    // a limits file can raise the bound; the decoder's own allocation cap stays
    let lim = dir.path().join("limits.json");
    std::fs::write(&lim, r#"{"max_image_pixels": 200000000}"#).unwrap();
    let out = stitch4d(&[
        "--limits",
        lim.to_str().unwrap(),
        "bag",
        "check",
        p.to_str().unwrap(),
    ]);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(!stdout.contains("over the limit of 33554432"), "{stdout}");
    assert!(peak_mib(&String::from_utf8_lossy(&out.stderr)) < 200.0);
}

/// Replaces the first message-bearing chunk of `bag` by one whose records are
/// `records` (zstd-compressed) and whose header declares `declared` decompressed bytes.
fn with_chunk(bag: &[u8], records_zstd: &[u8], declared: u64) -> Vec<u8> {
    let chunk = records(bag)
        .into_iter()
        .find(|r| r.1 == 0x06)
        .map(|r| (r.0, r.2));
    let (at, len) = chunk.unwrap();
    let mut body = Vec::new();
    body.extend(0u64.to_le_bytes()); // message_start_time
    body.extend(0u64.to_le_bytes()); // message_end_time
    body.extend(declared.to_le_bytes()); // uncompressed_size
    body.extend(0u32.to_le_bytes()); // uncompressed_crc (0: not checked)
    body.extend(4u32.to_le_bytes());
    body.extend(b"zstd");
    body.extend((records_zstd.len() as u64).to_le_bytes());
    body.extend(records_zstd);
    let mut out = bag[..at].to_vec();
    out.push(0x06);
    out.extend((body.len() as u64).to_le_bytes());
    out.extend(&body);
    out.extend(&bag[at + 9 + len..]);
    out
}

/// `n` zero bytes, zstd-compressed, streamed (never n bytes in memory).
fn zstd_zeros(n: u64) -> Vec<u8> {
    let mut enc = zstd::stream::write::Encoder::new(Vec::new(), 1).unwrap();
    let block = vec![0u8; 1 << 20];
    let mut left = n;
    while left > 0 {
        let k = left.min(block.len() as u64) as usize;
        enc.write_all(&block[..k]).unwrap();
        left -= k as u64;
    }
    enc.finish().unwrap()
}

#[test]
fn decompression_bombs_are_refused_before_inflating() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("ok.mcap");
    write_scene(&p, 2, 3, &WriterOptions::default());
    let bag = std::fs::read(&p).unwrap();
    let zeros = zstd_zeros(3 << 30);
    assert!(zeros.len() < 200_000, "{} bytes", zeros.len());
    // honest header: 3 GiB declared
    let honest = dir.path().join("bomb_declared.mcap");
    std::fs::write(&honest, with_chunk(&bag, &zeros, 3 << 30)).unwrap();
    // lying header: 1 MiB declared, 3 GiB inside
    let lying = dir.path().join("bomb_lying.mcap");
    std::fs::write(&lying, with_chunk(&bag, &zeros, 1 << 20)).unwrap();
    for (p, want) in [
        (
            &honest,
            "chunk declares 3221225472 decompressed bytes, over the limit of 268435456",
        ),
        // inflated only up to the declared 1 MiB, whose zeros are no valid records
        (&lying, "inside chunk"),
    ] {
        let e = BagReader::open(p)
            .unwrap()
            .find_map(|m| m.err())
            .unwrap()
            .to_string();
        assert!(
            e.contains("corrupt record at byte offset") && e.contains(want),
            "{e}"
        );
        let out = stitch4d(&["bag", "check", p.to_str().unwrap()]);
        let stdout = String::from_utf8_lossy(&out.stdout);
        assert!(
            !out.status.success() && stdout.contains("DAMAGE"),
            "{stdout}"
        );
        let mib = peak_mib(&String::from_utf8_lossy(&out.stderr));
        eprintln!("bag check of {}: peak RSS {mib:.0} MiB", p.display());
        assert!(mib < 200.0, "{}: peak RSS {mib:.0} MiB", p.display());
    }
    // relative to the file: 200 MiB (under the absolute cap) from a file of ~100 KiB
    let rel = dir.path().join("bomb_relative.mcap");
    std::fs::write(&rel, with_chunk(&bag, &zstd_zeros(200 << 20), 200 << 20)).unwrap();
    let e = BagReader::open(&rel)
        .unwrap()
        .find_map(|m| m.err())
        .unwrap()
        .to_string();
    assert!(e.contains("1024x the file"), "{e}");
}

#[test]
fn stamps_out_of_order_duplicated_or_all_equal_are_handled_or_named() {
    let dir = tempfile::tempdir().unwrap();
    let info = scene_info(2, 8);
    let frame = |f: u64| -> Vec<(usize, u64, Image)> {
        let t = T0 + f * DT;
        (0..2).map(|c| (c, t, ok_image(t))).collect()
    };
    // reversed within the window (3 frames): reordered, every frame used
    let p = dir.path().join("rev3.mcap");
    let frames: Vec<_> = [2, 1, 0].iter().flat_map(|&f| frame(f)).collect();
    scene_with(
        &p,
        &SceneInfo {
            frames: 3,
            ..info.clone()
        },
        &frames,
    );
    let (stamps, w) = read_sets(&p).unwrap();
    assert_eq!(stamps, vec![T0, T0 + DT, T0 + 2 * DT], "{w:?}");
    assert!(w.is_empty(), "{w:?}");
    // reversed beyond the window: an error naming topic, index and stamp
    let p = dir.path().join("rev8.mcap");
    let frames: Vec<_> = (0..8).rev().flat_map(frame).collect();
    scene_with(&p, &info, &frames);
    let e = read_sets(&p).unwrap_err();
    assert!(
        e.contains("/cam0/image_raw message 4")
            && e.contains(&format!("stamp {} ns", T0 + 3 * DT))
            && e.contains("out of order"),
        "{e}"
    );
    // every stamp equal: one set, the rest counted as duplicates and the shortfall said
    let p = dir.path().join("same.mcap");
    let frames: Vec<_> = (0..4).flat_map(|_| frame(0)).collect();
    scene_with(
        &p,
        &SceneInfo {
            frames: 4,
            ..info.clone()
        },
        &frames,
    );
    let (stamps, w) = read_sets(&p).unwrap();
    assert_eq!(stamps, vec![T0]);
    let w = w.join("\n");
    assert!(w.contains("12 message(s) not used: duplicate stamp"), "{w}");
    assert!(
        w.contains("1 of the 4 frame sets /scene/info declares"),
        "{w}"
    );
    // one duplicate frame: the first is kept, the second counted
    let p = dir.path().join("dup.mcap");
    let mut frames: Vec<_> = (0..3).flat_map(frame).collect();
    let mut dup = ok_image(T0 + DT);
    dup.data = vec![7; dup.data.len()];
    frames.insert(4, (1, T0 + DT, dup));
    scene_with(
        &p,
        &SceneInfo {
            frames: 3,
            ..info.clone()
        },
        &frames,
    );
    let mut r = TrainingReader::open(&p).unwrap();
    let sets: Vec<_> = r.by_ref().map(|s| s.unwrap()).collect();
    assert_eq!(sets.len(), 3);
    assert!((sets[1].cameras[1].rgb.data[0] - 90.0 / 255.0).abs() < 1e-6);
    let w = r.warnings().join("\n");
    assert!(
        w.contains("duplicate stamp") && w.contains("/cam1/image_raw message 2"),
        "{w}"
    );
    // more sets than /scene/info declares
    let p = dir.path().join("more.mcap");
    let frames: Vec<_> = (0..5).flat_map(frame).collect();
    scene_with(
        &p,
        &SceneInfo {
            frames: 4,
            ..info.clone()
        },
        &frames,
    );
    let e = read_sets(&p).unwrap_err();
    assert!(
        e.contains("is frame 5, but /scene/info declares 4 frames"),
        "{e}"
    );
}

#[test]
fn cameras_stamped_apart_are_synchronised_by_approximate_time() {
    let dir = tempfile::tempdir().unwrap();
    // cam1 3.3 ms after cam0 (used to be "camera cam1 has no image")
    let p = dir.path().join("apart.mcap");
    let lag = 3_300_000;
    let frames: Vec<_> = (0..4u64)
        .flat_map(|f| {
            let t = T0 + f * DT;
            [(0, t, ok_image(t)), (1, t + lag, ok_image(t + lag))]
        })
        .collect();
    scene_with(&p, &scene_info(2, 4), &frames);
    let (stamps, w) = read_sets(&p).unwrap();
    let want: Vec<u64> = (0..4).map(|f| T0 + f * DT + lag / 2).collect();
    assert_eq!(stamps, want, "{w:?}");
    assert!(w.is_empty(), "{w:?}");
    // shuffled within the window: cameras and frames interleaved out of order
    let p = dir.path().join("shuffled.mcap");
    let order = [
        (1, 1),
        (0, 0),
        (0, 2),
        (1, 0),
        (0, 1),
        (1, 2),
        (0, 3),
        (1, 3),
    ];
    let frames: Vec<_> = order
        .iter()
        .map(|&(c, f)| {
            let t = T0 + f * DT;
            (c, t, ok_image(t))
        })
        .collect();
    scene_with(&p, &scene_info(2, 4), &frames);
    let (stamps, w) = read_sets(&p).unwrap();
    assert_eq!(
        stamps,
        (0..4).map(|f| T0 + f * DT).collect::<Vec<_>>(),
        "{w:?}"
    );
}

#[test]
fn bag_check_reads_every_chunk_where_bag_info_reads_the_summary() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("crc.mcap");
    write_scene(
        &p,
        2,
        6,
        &WriterOptions {
            chunk_size: 4096,
            ..Default::default()
        },
    );
    let ok = stitch4d(&["bag", "check", p.to_str().unwrap()]);
    let stdout = String::from_utf8_lossy(&ok.stdout);
    assert!(
        ok.status.success() && stdout.contains("verdict:   OK"),
        "{stdout}"
    );
    assert!(
        stdout.contains("/cam0/image_raw") && stdout.contains("decoded"),
        "{stdout}"
    );
    // flip a byte in the middle of the second chunk's body (its compressed records)
    let mut bytes = std::fs::read(&p).unwrap();
    let chunks: Vec<(usize, usize)> = records(&bytes)
        .into_iter()
        .filter(|r| r.1 == 0x06)
        .map(|r| (r.0, r.2))
        .collect();
    assert!(chunks.len() > 3, "{chunks:?}");
    let (at, len) = chunks[1];
    bytes[at + 9 + len * 3 / 4] ^= 0x5a;
    std::fs::write(&p, &bytes).unwrap();
    let info = stitch4d(&["bag", "info", p.to_str().unwrap()]);
    let info_out = String::from_utf8_lossy(&info.stdout);
    assert!(info.status.success(), "{info_out}");
    assert!(
        info_out.contains("`stitch4d bag check` verifies them"),
        "{info_out}"
    );
    let bad = stitch4d(&["bag", "check", "--json", p.to_str().unwrap()]);
    assert!(!bad.status.success());
    let rep: serde_json::Value = serde_json::from_slice(&bad.stdout).unwrap();
    let damage = rep["damage"].as_array().unwrap();
    assert!(!damage.is_empty(), "{rep}");
    assert!(
        damage[0]
            .as_str()
            .unwrap()
            .contains("corrupt record at byte offset"),
        "{rep}"
    );
    // every other chunk is still read
    assert!(rep["chunks"].as_u64().unwrap() > 2, "{rep}");
    assert!(rep["messages"].as_u64().unwrap() > 0, "{rep}");
}

#[test]
fn cli_errors_print_their_cause_once() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("zero.mcap");
    scene_with(&p, &scene_info(2, 3), &[(0, T0, image(T0, 0, 0))]);
    let out = dir.path().join("out");
    let o = stitch4d(&["train", p.to_str().unwrap(), "--out", out.to_str().unwrap()]);
    assert!(!o.status.success());
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert_eq!(stderr.matches("image is 0x0").count(), 1, "{stderr}");
}

#[test]
fn one_camera_scenes_name_the_camera_count() {
    use stitch4d::depth::SphericalSweepStereo;
    use stitch4d::method::dataset::{build_training_set, read_scene};
    use stitch4d::method::{MethodConfig, Profile};
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("one.mcap");
    write_scene(&p, 1, 4, &WriterOptions::default());
    let scene = read_scene(&p).unwrap();
    let mut cfg = MethodConfig::profile(Profile::Ci);
    cfg.view_size = 16;
    let e = build_training_set(
        &scene,
        &[0, 1, 2],
        &cfg,
        &SphericalSweepStereo::default(),
        true,
    )
    .err()
    .unwrap()
    .to_string();
    assert!(
        e.contains("the scene has 1 camera") && e.contains("need ≥ 2 cameras"),
        "{e}"
    );
}

#[test]
fn evaluation_views_of_frames_the_bag_lacks_are_refused_or_reported() {
    use stitch4d::eval::protocol::evaluate_scene;
    let dir = tempfile::tempdir().unwrap();
    let src = eval_common::tiny_bag(dir.path(), "tiny.mcap", true);
    // every view moved past the bag's 10 frames
    let moved = dir.path().join("moved.mcap");
    let mut w = BagWriter::create(&moved).unwrap();
    let mut added = std::collections::BTreeSet::new();
    for m in BagReader::open(&src).unwrap() {
        let m = m.unwrap();
        if added.insert(m.topic.to_string()) {
            w.add_topic_of(&m.topic, &m.type_name, &Qos::DEFAULT)
                .unwrap();
        }
        if &*m.topic == "/eval/views" {
            let mut v: EvalView = m.decode().unwrap();
            v.frame += 100;
            w.write_raw(&m.topic, m.log_time, &v.encode()).unwrap();
        } else {
            w.write_raw(&m.topic, m.log_time, &m.data).unwrap();
        }
    }
    w.finish().unwrap();
    let cfg = eval_common::ci_config();
    let e = evaluate_scene(&moved, &cfg, None, dir.path())
        .err()
        .unwrap()
        .to_string();
    assert!(
        e.contains("none of the")
            && e.contains("evaluation views names one of the bag's 10 frames"),
        "{e}"
    );
}

#[test]
fn a_truncated_bag_is_marked_in_report_md_and_report_json() {
    use stitch4d::eval::protocol::{SceneReport, SuiteReport};
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("full.mcap");
    write_scene(
        &p,
        2,
        6,
        &WriterOptions {
            chunk_size: 4096,
            ..Default::default()
        },
    );
    let bytes = std::fs::read(&p).unwrap();
    let cut = dir.path().join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() / 3]).unwrap();
    let scene = stitch4d::method::dataset::read_scene(&cut).unwrap();
    assert!(scene.frames.len() < 6);
    let w = scene.warnings.join("\n");
    assert!(w.contains("truncated"), "{w}");
    assert!(
        w.contains("of the 6 frame sets /scene/info declares were read"),
        "{w}"
    );
    // what the protocol copies into the scene's report
    let rep = SceneReport {
        name: "cut".into(),
        input_warnings: scene.warnings.clone(),
        ..SceneReport::default()
    };
    let json = serde_json::to_value(&rep).unwrap();
    assert_eq!(
        json["input_warnings"].as_array().unwrap().len(),
        scene.warnings.len()
    );
    let md = stitch4d::eval::report::markdown_report(&SuiteReport::new(vec![rep]), None);
    assert!(md.contains("**cut: damaged or incomplete input**"), "{md}");
    assert!(md.contains("- bag truncated at byte"), "{md}");
    // a clean scene has no such key (clean reports stay byte-identical)
    let clean = serde_json::to_value(SceneReport::default()).unwrap();
    assert!(clean.get("input_warnings").is_none());
}

/// Found by cargo-fuzz (`fuzz/` mcap target, first 10-minute run): an attachment record
/// inside a chunk whose body is shorter than its own header made `mcap::parse_record`
/// panic (a slice index out of range). Chunks hold only schemas, channels and messages,
/// so other records there are stepped over unparsed.
#[test]
fn fuzz_crash_attachment_inside_a_chunk_is_stepped_over() {
    let crash = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fuzz_regressions/mcap/attachment_inside_chunk_short_body");
    let dir = tempfile::tempdir().unwrap();
    stitch4d::fuzz::mcap(&std::fs::read(&crash).unwrap(), &dir.path().join("f.mcap"));
    // the same record built on purpose: a 10-byte "attachment" between two messages of a
    // chunk; both messages are read
    let p = dir.path().join("att.mcap");
    write_scene(
        &p,
        1,
        1,
        &WriterOptions {
            compress: false,
            ..Default::default()
        },
    );
    let bag = std::fs::read(&p).unwrap();
    let chunk = records(&bag)
        .into_iter()
        .rev()
        .find(|r| r.1 == 0x06)
        .map(|r| (r.0, r.2));
    let (at, len) = chunk.unwrap();
    let body = &bag[at + 9..at + 9 + len];
    // chunk header: start, end, size, crc, compression "" (u32 0), compressed size
    let records = &body[40..];
    let mut att = vec![0x09u8];
    att.extend(10u64.to_le_bytes());
    att.extend([0u8; 10]);
    let mut new_records = att.clone();
    new_records.extend(records);
    let mut nb = body[..16].to_vec();
    nb.extend((new_records.len() as u64).to_le_bytes());
    nb.extend(0u32.to_le_bytes()); // no CRC
    nb.extend(0u32.to_le_bytes()); // compression ""
    nb.extend((new_records.len() as u64).to_le_bytes());
    nb.extend(&new_records);
    let mut out = bag[..at].to_vec();
    out.push(0x06);
    out.extend((nb.len() as u64).to_le_bytes());
    out.extend(&nb);
    out.extend(&bag[at + 9 + len..]);
    let q = dir.path().join("att_in_chunk.mcap");
    std::fs::write(&q, &out).unwrap();
    let want = BagReader::open(&p)
        .unwrap()
        .map(|m| m.unwrap().topic.to_string())
        .collect::<Vec<_>>();
    let got = BagReader::open(&q)
        .unwrap()
        .map(|m| m.unwrap().topic.to_string())
        .collect::<Vec<_>>();
    assert_eq!(got, want);
}
