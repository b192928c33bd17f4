//! Scene-bag round trips: writer → TrainingReader / GroundTruthReader / EvalViewReader,
//! `bag info` with and without a summary, and the streaming memory bound.
#![allow(clippy::unwrap_used)]

mod bag_common;
use bag_common::*;
use stitch4d::bag::scene_bag::{EvalViewReader, GroundTruthReader, SceneBagWriter};
use stitch4d::bag::{info, BagReader, WriterOptions};
use stitch4d::msgs::sensor_msgs::{CameraInfo, Image};
use stitch4d::msgs::std_msgs::Header;
use stitch4d::msgs::stitch4d::EvalView;
use stitch4d::training_reader::TrainingReader;

#[test]
fn training_reader_round_trip() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("s.mcap");
    write_scene(&p, 2, 4, &WriterOptions::default());
    assert!(!dir.path().join("s.mcap.tmp").exists());
    let mut r = TrainingReader::open(&p).unwrap();
    assert_eq!(r.info(), &scene_info(2, 4));
    let sets: Vec<_> = r.by_ref().map(|s| s.unwrap()).collect();
    assert_eq!(sets.len(), 4);
    for (f, s) in sets.iter().enumerate() {
        assert_eq!(s.frame_index, f);
        assert_eq!(s.stamp_ns, T0 + f as u64 * DT);
        assert_eq!(s.cameras.len(), 2);
        for c in &s.cameras {
            assert_eq!(c.rgb, rgb(c.camera, f), "cam {} frame {f}", c.camera);
            let want = pose(c.camera);
            assert!((c.pose.translation - want.translation).length() < 1e-12);
            assert!(c.pose.rotation.angle_between(want.rotation) < 1e-9);
        }
    }
    assert!(r.warnings().is_empty());
}

#[test]
fn ground_truth_and_eval_views_are_separate_readers() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("s.mcap");
    let mut w = SceneBagWriter::create(&p, &scene_info(1, 2)).unwrap();
    for f in 0..2 {
        let t = T0 + f as u64 * DT;
        w.write_camera(0, t, &rgb(0, f), &pose(0)).unwrap();
        w.write_ground_truth(0, t, &depth(0, f), &mask(f)).unwrap();
    }
    let pin = stitch4d::geometry::Pinhole::from_fov(8, 6, 60.0);
    let view = EvalView {
        header: Header::new(T0, "world"),
        condition: "trajectory".into(),
        frame: 0,
        viewpoint: 3,
        segment: 0,
        offset_m: 3.0,
        heading: 5,
        camera_info: CameraInfo::from_pinhole(Header::new(T0, "view"), &pin),
        pose: (&pose(0)).into(),
        image: Image {
            header: Header::new(T0, "view"),
            height: 6,
            width: 8,
            encoding: "rgb8".into(),
            is_bigendian: 0,
            step: 24,
            data: (0..144).collect(),
        },
    };
    w.write_eval_view(&view).unwrap();
    w.finish().unwrap();

    let gt: Vec<_> = GroundTruthReader::open(&p)
        .unwrap()
        .map(|g| g.unwrap())
        .collect();
    assert_eq!(gt.len(), 2);
    for (f, g) in gt.iter().enumerate() {
        assert_eq!(
            (g.camera, g.frame_index, g.stamp_ns),
            (0, f, T0 + f as u64 * DT)
        );
        assert_eq!(g.depth.as_ref().unwrap(), &depth(0, f));
        assert_eq!(g.dynamic_mask.as_ref().unwrap(), &mask(f));
    }
    let views: Vec<_> = EvalViewReader::open(&p)
        .unwrap()
        .map(|v| v.unwrap())
        .collect();
    assert_eq!(views, vec![view]);
    // The training reader still sees exactly the 2 frame sets, nothing of /gt or /eval.
    assert_eq!(TrainingReader::open(&p).unwrap().count(), 2);
}

#[test]
fn info_from_summary_and_from_scan_agree() {
    let dir = tempfile::tempdir().unwrap();
    let a = dir.path().join("a.mcap");
    let b = dir.path().join("b.mcap");
    write_scene(&a, 2, 3, &WriterOptions::default());
    let no_summary = WriterOptions {
        summary: false,
        ..Default::default()
    };
    write_scene(&b, 2, 3, &no_summary);
    let ia = info(&a).unwrap();
    let ib = info(&b).unwrap();
    assert!(ia.from_summary);
    assert!(!ib.from_summary);
    assert_eq!(ia.message_count, 1 + 3 * 2 * 4);
    assert_eq!(ia.message_count, ib.message_count);
    assert_eq!((ia.start_ns, ia.end_ns), (T0, T0 + 2 * DT));
    assert_eq!(ia.duration_ns, 2 * DT);
    assert!((ia.duration - 0.2).abs() < 1e-12);
    assert_eq!((ib.start_ns, ib.end_ns), (T0, T0 + 2 * DT));
    let counts = |i: &stitch4d::bag::BagInfo| {
        i.topics
            .iter()
            .filter(|t| t.count > 0)
            .map(|t| {
                (
                    t.name.clone(),
                    t.type_name.clone(),
                    t.count,
                    t.encoding.clone(),
                )
            })
            .collect::<Vec<_>>()
    };
    assert_eq!(counts(&ia), counts(&ib));
    let img = ia
        .topics
        .iter()
        .find(|t| t.name == "/cam1/image_raw")
        .unwrap();
    assert_eq!(
        (img.type_name.as_str(), img.count),
        ("sensor_msgs/msg/Image", 3)
    );
    assert!(ia.to_table().contains("/gt/cam0/depth"));
    // The summary-less bag still trains.
    assert_eq!(TrainingReader::open(&b).unwrap().count(), 3);
}

#[test]
fn cli_bag_info_json_and_table() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("a.mcap");
    write_scene(&p, 1, 2, &WriterOptions::default());
    let exe = env!("CARGO_BIN_EXE_stitch4d");
    let out = std::process::Command::new(exe)
        .args(["bag", "info", p.to_str().unwrap(), "--json"])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["message_count"], 1 + 2 * 4);
    let t = v["topics"].as_array().unwrap();
    assert!(t.iter().any(|t| t["name"] == "/scene/info"
        && t["type"] == "stitch4d/msg/SceneInfo"
        && t["count"] == 1));
    let out = std::process::Command::new(exe)
        .args(["bag", "info", p.to_str().unwrap()])
        .output()
        .unwrap();
    let s = String::from_utf8(out.stdout).unwrap();
    assert!(
        s.contains("/cam0/pose") && s.contains("geometry_msgs/msg/PoseStamped"),
        "{s}"
    );
    // Garbage input fails with a message, not a panic.
    let g = dir.path().join("g.mcap");
    std::fs::write(&g, b"definitely not a bag").unwrap();
    let out = std::process::Command::new(exe)
        .args(["bag", "info", g.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("not an MCAP file"));
}

/// The reader's peak buffer must not grow with the bag: compare 10 and 80 frames at a
/// 16 KiB chunk size.
#[test]
fn reader_memory_is_bounded_by_one_chunk() {
    let dir = tempfile::tempdir().unwrap();
    let chunk = 16 * 1024u64;
    let opts = WriterOptions {
        chunk_size: chunk,
        ..Default::default()
    };
    let mut peaks = Vec::new();
    for frames in [10, 80] {
        let p = dir.path().join(format!("m{frames}.mcap"));
        write_scene(&p, 2, frames, &opts);
        let mut r = BagReader::open(&p).unwrap();
        let (mut n, mut payload) = (0, 0u64);
        for m in r.by_ref() {
            n += 1;
            payload += m.unwrap().data.len() as u64;
        }
        assert_eq!(n, 1 + frames * 2 * 4);
        let peak = r.buffered_high_water();
        // One message here is at most W*H*4 + header bytes; a chunk holds ≤ chunk + 1 msg,
        // buffered once compressed and once decompressed (messages are views into it).
        let one_msg = (W * H * 4 + 64) as u64;
        let bound = 2 * (chunk + one_msg);
        assert!(
            peak as u64 <= bound,
            "{frames} frames: peak {peak} > {bound}"
        );
        assert!(peak as u64 >= chunk / 2, "peak {peak} implausibly small");
        peaks.push((frames, peak, payload));
        // The training reader holds the same.
        let mut tr = TrainingReader::open(&p).unwrap();
        assert_eq!(tr.by_ref().count(), frames);
        assert!(tr.buffered_high_water() as u64 <= bound);
    }
    let (small, large) = (peaks[0].1 as f64, peaks[1].1 as f64);
    assert!(peaks[1].2 > 4 * peaks[0].2, "payloads differ: {peaks:?}");
    assert!(large <= small * 1.5, "peak grew with bag length: {peaks:?}");
    eprintln!("reader peak buffered bytes (frames, peak, payload bytes): {peaks:?}");
}

/// The training reader's alternatives: png CompressedImage, bgr8 and mono8 images, poses
/// from `/tf_static` instead of `/cam{i}/pose`.
#[test]
fn training_reader_accepts_compressed_bgr_mono_and_tf_static() {
    use stitch4d::bag::scene_bag::{
        compressed_topic, image_topic, SCENE_INFO_TOPIC, TF_STATIC_TOPIC,
    };
    use stitch4d::bag::{BagWriter, Qos};
    use stitch4d::msgs::convert::png_compressed;
    use stitch4d::msgs::geometry_msgs::{Transform, TransformStamped};
    use stitch4d::msgs::sensor_msgs::CompressedImage;
    use stitch4d::msgs::stitch4d::SceneInfo;
    use stitch4d::msgs::tf2_msgs::TFMessage;

    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("alt.mcap");
    let mut w = BagWriter::create(&p).unwrap();
    w.add_topic::<SceneInfo>(SCENE_INFO_TOPIC, &Qos::LATCHED)
        .unwrap();
    w.add_topic::<TFMessage>(TF_STATIC_TOPIC, &Qos::LATCHED)
        .unwrap();
    w.add_topic::<CompressedImage>(&compressed_topic(0), &Qos::DEFAULT)
        .unwrap();
    w.add_topic::<Image>(&image_topic(1), &Qos::DEFAULT)
        .unwrap();
    w.add_topic::<Image>(&image_topic(2), &Qos::DEFAULT)
        .unwrap();
    w.write(SCENE_INFO_TOPIC, T0, &scene_info(3, 2)).unwrap();
    let tf = TFMessage {
        transforms: (0..3)
            .map(|c| TransformStamped {
                header: Header::new(T0, "world"),
                child_frame_id: format!("cam{c}"),
                transform: Transform::from(&pose(c)),
            })
            .collect(),
    };
    w.write(TF_STATIC_TOPIC, T0, &tf).unwrap();
    for f in 0..2 {
        let t = T0 + f as u64 * DT;
        let png = png_compressed(Header::new(t, "cam0"), &rgb(0, f)).unwrap();
        w.write(&compressed_topic(0), t, &png).unwrap();
        // bgr8: swap channels of the reference image.
        let src = rgb(1, f).to_u8();
        let bgr: Vec<u8> = src.chunks(3).flat_map(|p| [p[2], p[1], p[0]]).collect();
        let im = Image {
            header: Header::new(t, "cam1"),
            height: H as u32,
            width: W as u32,
            encoding: "bgr8".into(),
            is_bigendian: 0,
            step: (W * 3) as u32,
            data: bgr,
        };
        w.write(&image_topic(1), t, &im).unwrap();
        let mono = Image {
            header: Header::new(t, "cam2"),
            height: H as u32,
            width: W as u32,
            encoding: "mono8".into(),
            is_bigendian: 0,
            step: W as u32,
            data: (0..W * H).map(|i| (i * 3 + f) as u8).collect(),
        };
        w.write(&image_topic(2), t, &mono).unwrap();
    }
    w.finish().unwrap();
    let sets: Vec<_> = TrainingReader::open(&p)
        .unwrap()
        .map(|s| s.unwrap())
        .collect();
    assert_eq!(sets.len(), 2);
    for (f, s) in sets.iter().enumerate() {
        assert_eq!(s.cameras[0].rgb, rgb(0, f));
        assert_eq!(s.cameras[1].rgb, rgb(1, f));
        let g = &s.cameras[2].rgb;
        assert_eq!(g.channels, 3);
        assert_eq!(g.pixel(5, 1), [((W + 5) * 3 + f) as f32 / 255.0; 3]);
        for c in &s.cameras {
            assert!((c.pose.translation - pose(c.camera).translation).length() < 1e-12);
        }
    }
}

#[test]
fn dropped_writer_leaves_no_file() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("never.mcap");
    {
        let mut w = stitch4d::bag::BagWriter::create(&p).unwrap();
        w.add_topic::<Image>("/x", &stitch4d::bag::Qos::DEFAULT)
            .unwrap();
        w.write("/x", 5, &Image::default()).unwrap();
        assert!(dir.path().join("never.mcap.tmp").exists());
        assert!(!p.exists(), "the bag appears only on finish()");
    }
    assert!(!p.exists());
    assert!(!dir.path().join("never.mcap.tmp").exists());
}

/// Chunks compressed with lz4 or not compressed at all (other writers' choices) read the
/// same; `read_topic` decodes one topic.
#[test]
fn lz4_and_uncompressed_chunks_read() {
    use stitch4d::msgs::RosMessage;
    let dir = tempfile::tempdir().unwrap();
    for (name, comp) in [("lz4", Some(mcap::Compression::Lz4)), ("none", None)] {
        let p = dir.path().join(format!("{name}.mcap"));
        let f = std::io::BufWriter::new(std::fs::File::create(&p).unwrap());
        let mut w = mcap::WriteOptions::new()
            .profile("ros2")
            .compression(comp)
            .chunk_size(Some(300))
            .create(f)
            .unwrap();
        let s = w
            .add_schema(Image::TYPE, "ros2msg", Image::definition().as_bytes())
            .unwrap();
        let c = w
            .add_channel(s, "/img", "cdr", &Default::default())
            .unwrap();
        for i in 0..5u32 {
            let im = Image {
                header: Header::new(u64::from(i), "c"),
                height: 1,
                width: 4,
                encoding: "mono8".into(),
                is_bigendian: 0,
                step: 4,
                data: vec![i as u8; 4],
            };
            let h = mcap::records::MessageHeader {
                channel_id: c,
                sequence: i,
                log_time: u64::from(i) * 10,
                publish_time: 0,
            };
            w.write_to_known_channel(&h, &im.encode()).unwrap();
        }
        w.finish().unwrap();
        drop(w);
        let got: Vec<(u64, Image)> = BagReader::read_topic::<Image>(&p, "/img")
            .unwrap()
            .map(|m| m.unwrap())
            .collect();
        assert_eq!(got.len(), 5, "{name}");
        for (i, (t, im)) in got.iter().enumerate() {
            assert_eq!(*t, i as u64 * 10);
            assert_eq!(im.data, vec![i as u8; 4]);
        }
    }
}

/// Throughput and memory on full-size ERP frames (512×1024 rgb8, 2 cameras, 10 frames).
/// Slow-ish: run with `cargo test --test bag_scene -- --ignored --nocapture`.
#[test]
#[ignore]
fn full_size_frames_throughput() {
    use stitch4d::bag::scene_bag::SceneBagWriter;
    use stitch4d::img::ImageF32;
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("big.mcap");
    let (w, h) = (1024, 512);
    let mut info = scene_info(2, 10);
    info.erp_width = w as u32;
    info.erp_height = h as u32;
    let mut img = ImageF32::new(w, h, 3);
    // A gradient plus noise: compresses about like camera footage would (not to nothing).
    let mut rng = stitch4d::util::Rng::new(3);
    for (i, v) in img.data.iter_mut().enumerate() {
        let x = (i / 3) % w;
        *v = (x as f64 / w as f64 * 0.7 + rng.f64() * 0.3) as f32;
    }
    let t = std::time::Instant::now();
    let mut bw = SceneBagWriter::create(&p, &info).unwrap();
    for f in 0..10 {
        for c in 0..2 {
            bw.write_camera(c, T0 + f * DT, &img, &pose(c)).unwrap();
        }
    }
    bw.finish().unwrap();
    let tw = t.elapsed().as_secs_f64();
    let size = std::fs::metadata(&p).unwrap().len();
    let t = std::time::Instant::now();
    let mut tr = TrainingReader::open(&p).unwrap();
    let mut n = 0;
    for s in tr.by_ref() {
        assert_eq!(s.unwrap().cameras.len(), 2);
        n += 1;
    }
    let trd = t.elapsed().as_secs_f64();
    assert_eq!(n, 10);
    let raw = 20.0 * (w * h * 3) as f64 / 1e6;
    eprintln!(
        "20 frames of {w}x{h} rgb8 ({raw:.1} MB raw): write {tw:.2} s ({:.0} MB/s), file {:.1} MB, \
         TrainingReader {trd:.2} s ({:.0} MB/s), reader peak {:.1} MB",
        raw / tw,
        size as f64 / 1e6,
        raw / trd,
        tr.buffered_high_water() as f64 / 1e6
    );
}

/// rosbag2 logs in receive order: cameras of neighbouring stamps may interleave. Sets are
/// still assembled by stamp (within a reorder window of 3 stamps).
#[test]
fn training_reader_reassembles_interleaved_stamps() {
    use stitch4d::bag::scene_bag::{image_topic, pose_topic, SCENE_INFO_TOPIC};
    use stitch4d::bag::{BagWriter, Qos};
    use stitch4d::msgs::convert::rgb8_image;
    use stitch4d::msgs::geometry_msgs::PoseStamped;
    use stitch4d::msgs::stitch4d::SceneInfo;
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("il.mcap");
    let mut w = BagWriter::create(&p).unwrap();
    w.add_topic::<SceneInfo>(SCENE_INFO_TOPIC, &Qos::LATCHED)
        .unwrap();
    for c in 0..2 {
        w.add_topic::<Image>(&image_topic(c), &Qos::DEFAULT)
            .unwrap();
        w.add_topic::<PoseStamped>(&pose_topic(c), &Qos::DEFAULT)
            .unwrap();
    }
    w.write(SCENE_INFO_TOPIC, T0, &scene_info(2, 3)).unwrap();
    let put = |w: &mut BagWriter, c: usize, f: usize, log: u64| {
        let t = T0 + f as u64 * DT;
        let im = rgb8_image(Header::new(t, format!("cam{c}")), &rgb(c, f)).unwrap();
        w.write(&image_topic(c), log, &im).unwrap();
        let ps = PoseStamped {
            header: Header::new(t, "world"),
            pose: (&pose(c)).into(),
        };
        w.write(&pose_topic(c), log, &ps).unwrap();
    };
    // cam1 lags cam0 by two frames.
    let order = [(0, 0), (0, 1), (0, 2), (1, 0), (1, 1), (1, 2)];
    for (k, &(c, f)) in order.iter().enumerate() {
        put(&mut w, c, f, T0 + k as u64);
    }
    w.finish().unwrap();
    let sets: Vec<_> = TrainingReader::open(&p)
        .unwrap()
        .map(|s| s.unwrap())
        .collect();
    assert_eq!(sets.len(), 3);
    for (f, s) in sets.iter().enumerate() {
        assert_eq!(s.stamp_ns, T0 + f as u64 * DT);
        assert_eq!(s.cameras[1].rgb, rgb(1, f));
    }
}
