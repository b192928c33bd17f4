//! Bad input never panics and errors name what was wrong: truncated and corrupted MCAP,
//! unknown schemas, bad images and poses, missing cameras, garbage files, random flips.
#![allow(clippy::unwrap_used)]

mod bag_common;
use bag_common::*;
use std::collections::BTreeMap;
use std::path::Path;
use stitch4d::bag::scene_bag::{image_topic, pose_topic, SCENE_INFO_TOPIC};
use stitch4d::bag::{info, BagError, BagReader, BagWriter, Qos, WriterOptions};
use stitch4d::msgs::geometry_msgs::{self, PoseStamped};
use stitch4d::msgs::sensor_msgs::Image;
use stitch4d::msgs::std_msgs::Header;
use stitch4d::msgs::stitch4d::SceneInfo;
use stitch4d::training_reader::TrainingReader;
use stitch4d::util::Rng;

fn small_chunks() -> WriterOptions {
    WriterOptions {
        chunk_size: 2048,
        ..Default::default()
    }
}

/// (topic, index, data) of one message.
type Msg = (String, u64, Vec<u8>);

/// Every message up to the end or the first error, the warnings, and that error.
fn read_all(p: &Path) -> (Vec<Msg>, Vec<String>, Option<BagError>) {
    let mut r = match BagReader::open(p) {
        Ok(r) => r,
        Err(e) => return (vec![], vec![], Some(e)),
    };
    let mut out = vec![];
    let mut err = None;
    for m in r.by_ref() {
        match m {
            Ok(m) => out.push((m.topic.to_string(), m.index, m.data.to_vec())),
            Err(e) => {
                err = Some(e);
                break;
            }
        }
    }
    (out, r.warnings().to_vec(), err)
}

#[test]
fn truncated_bag_yields_the_prefix_and_a_warning() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("full.mcap");
    write_scene(&p, 2, 12, &small_chunks());
    let bytes = std::fs::read(&p).unwrap();
    let (full, w, e) = read_all(&p);
    assert!(e.is_none() && w.is_empty(), "{w:?} {e:?}");
    let data_end = records(&bytes).iter().find(|r| r.1 == 0x0f).unwrap().0;
    let mut last_n = 0;
    let cuts: Vec<usize> = (1..20)
        .map(|i| data_end * i / 20)
        .chain([data_end, bytes.len() - 1])
        .collect();
    for cut in cuts {
        let t = dir.path().join(format!("cut{cut}.mcap"));
        std::fs::write(&t, &bytes[..cut]).unwrap();
        let (got, warnings, err) = read_all(&t);
        assert!(err.is_none(), "cut {cut}: {err:?}");
        assert!(!warnings.is_empty(), "cut {cut}: no warning");
        assert!(
            warnings[0].contains("truncated") || warnings[0].contains("without footer"),
            "{warnings:?}"
        );
        assert_eq!(&full[..got.len()], &got[..], "cut {cut}: not a prefix");
        assert!(
            got.len() >= last_n,
            "cut {cut}: fewer messages than an earlier cut"
        );
        last_n = got.len();
        // The training path: complete frame sets only, never an error or panic.
        if let Ok(mut tr) = TrainingReader::open(&t) {
            for s in tr.by_ref() {
                let s = s.unwrap();
                assert_eq!(s.cameras.len(), 2);
            }
            assert!(!tr.warnings().is_empty());
        }
        let _ = info(&t).unwrap();
    }
    // A cut in the summary section loses no message.
    assert_eq!(last_n, full.len());
    // Mid-chunk cuts recover the complete messages of the cut chunk (uncompressed chunks;
    // a zstd block only decodes whole, and these chunks are single blocks).
    write_scene(
        &p,
        2,
        12,
        &WriterOptions {
            compress: false,
            ..small_chunks()
        },
    );
    let bytes = std::fs::read(&p).unwrap();
    let mid = dir.path().join("mid.mcap");
    let chunks: Vec<_> = records(&bytes)
        .into_iter()
        .filter(|r| r.1 == 0x06)
        .collect();
    // chunks[0] holds schemas and channels only; cut chunks[1], the first with messages.
    let c = chunks[1];
    std::fs::write(&mid, &bytes[..c.0 + 9 + c.2 * 3 / 4]).unwrap();
    let (got, warnings, err) = read_all(&mid);
    assert!(err.is_none() && !got.is_empty(), "{warnings:?} {err:?}");
    assert!(warnings[0].contains("recovered"), "{warnings:?}");
}

#[test]
fn corrupt_chunk_is_an_error_naming_the_offset() {
    let dir = tempfile::tempdir().unwrap();
    for compress in [true, false] {
        let p = dir.path().join("c.mcap");
        let opts = WriterOptions {
            compress,
            ..small_chunks()
        };
        write_scene(&p, 1, 6, &opts);
        let mut bytes = std::fs::read(&p).unwrap();
        let chunks: Vec<_> = records(&bytes)
            .into_iter()
            .filter(|r| r.1 == 0x06)
            .collect();
        assert!(chunks.len() >= 4);
        // chunks[0] holds only schemas and channels; corrupt the third.
        let (off, _, len) = chunks[2];
        bytes[off + 9 + len - 20] ^= 0x5a;
        std::fs::write(&p, &bytes).unwrap();
        let (got, _, err) = read_all(&p);
        let err = err.expect("corruption must be an error");
        let msg = err.to_string();
        assert!(matches!(err, BagError::Corrupt { .. }), "{msg}");
        assert!(msg.contains(&format!("byte offset {off}")), "{msg}");
        if !compress {
            assert!(msg.contains("CRC"), "{msg}");
        }
        assert!(
            !got.is_empty(),
            "messages of the first chunk come before the error"
        );
    }
}

#[test]
fn unknown_schema_errors_name_topic_and_index() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("u.mcap");
    {
        let f = std::io::BufWriter::new(std::fs::File::create(&p).unwrap());
        let mut w = mcap::WriteOptions::new().profile("ros2").create(f).unwrap();
        let s = w
            .add_schema("foo_msgs/msg/Bar", "ros2msg", b"int32 x\n")
            .unwrap();
        let c = w.add_channel(s, "/foo", "cdr", &BTreeMap::new()).unwrap();
        for i in 0..3u32 {
            let h = mcap::records::MessageHeader {
                channel_id: c,
                sequence: i,
                log_time: u64::from(i),
                publish_time: u64::from(i),
            };
            w.write_to_known_channel(&h, &[0, 1, 0, 0, 7, 0, 0, 0])
                .unwrap();
        }
        w.finish().unwrap();
    }
    let msgs: Vec<_> = BagReader::open(&p).unwrap().map(|m| m.unwrap()).collect();
    assert_eq!(msgs.len(), 3);
    assert_eq!(&*msgs[2].type_name, "foo_msgs/msg/Bar");
    let e = msgs[2].decode::<Image>().unwrap_err().to_string();
    assert!(
        e.contains("/foo") && e.contains("message 2") && e.contains("foo_msgs/msg/Bar"),
        "{e}"
    );
    // A known type on the wrong topic is a type mismatch naming both.
    let bag = dir.path().join("k.mcap");
    let mut w = BagWriter::create(&bag).unwrap();
    w.add_topic::<PoseStamped>("/p", &Qos::DEFAULT).unwrap();
    w.write("/p", 1, &PoseStamped::default()).unwrap();
    assert!(matches!(
        w.write("/p", 1, &Image::default()),
        Err(BagError::TypeMismatch { .. })
    ));
    assert!(matches!(
        w.write("/nope", 1, &Image::default()),
        Err(BagError::UnknownTopic(_))
    ));
    w.finish().unwrap();
    let m = BagReader::open(&bag).unwrap().next().unwrap().unwrap();
    let e = m.decode::<Image>().unwrap_err().to_string();
    assert!(
        e.contains("/p message 0") && e.contains("geometry_msgs/msg/PoseStamped"),
        "{e}"
    );
}

/// A one-camera scene bag whose messages the caller writes.
fn custom_scene(p: &Path, cams: usize, f: impl FnOnce(&mut BagWriter)) {
    let mut w = BagWriter::create(p).unwrap();
    w.add_topic::<SceneInfo>(SCENE_INFO_TOPIC, &Qos::LATCHED)
        .unwrap();
    for c in 0..cams {
        w.add_topic::<Image>(&image_topic(c), &Qos::DEFAULT)
            .unwrap();
        w.add_topic::<PoseStamped>(&pose_topic(c), &Qos::DEFAULT)
            .unwrap();
    }
    w.write(SCENE_INFO_TOPIC, T0, &scene_info(cams, 2)).unwrap();
    f(&mut w);
    w.finish().unwrap();
}

fn image(t: u64, enc: &str, w: u32, h: u32, step: u32, len: usize) -> Image {
    Image {
        header: Header::new(t, "cam0"),
        height: h,
        width: w,
        encoding: enc.into(),
        is_bigendian: 0,
        step,
        data: vec![100; len],
    }
}

/// An rgb8 image of the size `scene_info` declares.
fn full_image(t: u64) -> Image {
    image(t, "rgb8", W as u32, H as u32, 3 * W as u32, 3 * W * H)
}

fn pose_msg(t: u64, q: [f64; 4], p: [f64; 3]) -> PoseStamped {
    PoseStamped {
        header: Header::new(t, "world"),
        pose: geometry_msgs::Pose {
            position: geometry_msgs::Point {
                x: p[0],
                y: p[1],
                z: p[2],
            },
            orientation: geometry_msgs::Quaternion {
                x: q[0],
                y: q[1],
                z: q[2],
                w: q[3],
            },
        },
    }
}

fn training_error(p: &Path) -> String {
    let r = TrainingReader::open(p).unwrap();
    for s in r {
        if let Err(e) = s {
            return e.to_string();
        }
    }
    panic!("no error");
}

#[test]
fn bad_images_and_poses_name_topic_and_index() {
    let dir = tempfile::tempdir().unwrap();
    let ok_pose = |t| pose_msg(t, [0.0, 0.0, 0.0, 1.0], [1.0, 2.0, 3.0]);
    type Case<'a> = (
        &'static str,
        Box<dyn Fn(&mut BagWriter) + 'a>,
        Vec<&'static str>,
    );
    let cases: Vec<Case> = vec![
        (
            "yuv422",
            Box::new(|w| {
                w.write("/cam0/image_raw", T0, &image(T0, "rgb8", 4, 2, 12, 24))
                    .unwrap();
                w.write("/cam0/pose", T0, &ok_pose(T0)).unwrap();
                w.write(
                    "/cam0/image_raw",
                    T0 + DT,
                    &image(T0 + DT, "yuv422", 4, 2, 8, 16),
                )
                .unwrap();
            }),
            vec!["/cam0/image_raw message 1", "yuv422"],
        ),
        (
            "step",
            Box::new(|w| {
                w.write("/cam0/image_raw", T0, &image(T0, "rgb8", 4, 2, 10, 20))
                    .unwrap();
            }),
            vec!["/cam0/image_raw message 0", "step 10 < width 4"],
        ),
        (
            "size",
            Box::new(|w| {
                w.write("/cam0/image_raw", T0, &image(T0, "rgb8", 4, 2, 12, 23))
                    .unwrap();
            }),
            vec!["/cam0/image_raw message 0", "data has 23 bytes"],
        ),
        (
            "nan",
            Box::new(|w| {
                w.write("/cam0/image_raw", T0, &image(T0, "rgb8", 4, 2, 12, 24))
                    .unwrap();
                w.write(
                    "/cam0/pose",
                    T0,
                    &pose_msg(T0, [0.0, 0.0, 0.0, 1.0], [f64::NAN, 0.0, 0.0]),
                )
                .unwrap();
            }),
            vec!["/cam0/pose message 0", "non-finite"],
        ),
        (
            "quat",
            Box::new(|w| {
                w.write("/cam0/image_raw", T0, &image(T0, "rgb8", 4, 2, 12, 24))
                    .unwrap();
                w.write(
                    "/cam0/pose",
                    T0,
                    &pose_msg(T0, [0.0, 0.0, 0.0, 0.7], [0.0; 3]),
                )
                .unwrap();
            }),
            vec!["/cam0/pose message 0", "not unit length"],
        ),
        (
            "truncated cdr",
            Box::new(|w| {
                w.write_raw("/cam0/image_raw", T0, &[0, 1, 0, 0, 1, 0])
                    .unwrap();
            }),
            vec!["/cam0/image_raw message 0", "truncated", "Time.sec"],
        ),
    ];
    for (name, f, wants) in cases {
        let p = dir.path().join(format!("{name}.mcap"));
        custom_scene(&p, 1, f);
        let e = training_error(&p);
        for want in wants {
            assert!(e.contains(want), "{name}: {e:?} lacks {want:?}");
        }
    }
}

#[test]
fn missing_frames_are_counted_and_named_not_silent() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("m.mcap");
    let ok = |t| pose_msg(t, [0.0, 0.0, 0.0, 1.0], [0.0; 3]);
    custom_scene(&p, 2, |w| {
        for c in 0..2 {
            w.write(&image_topic(c), T0, &full_image(T0)).unwrap();
            w.write(&pose_topic(c), T0, &ok(T0)).unwrap();
        }
        // frame 1: cam1 has a pose but no image
        let t = T0 + DT;
        w.write(&image_topic(0), t, &full_image(t)).unwrap();
        w.write(&pose_topic(0), t, &ok(t)).unwrap();
        w.write(&pose_topic(1), t, &ok(t)).unwrap();
        // frame 2: cam0's image without its pose
        let t = T0 + 2 * DT;
        w.write(&image_topic(0), t, &full_image(t)).unwrap();
    });
    let mut r = TrainingReader::open(&p).unwrap();
    let sets: Vec<_> = r.by_ref().map(|s| s.unwrap()).collect();
    assert_eq!(sets.len(), 1);
    assert_eq!(sets[0].stamp_ns, T0);
    let w = r.warnings().join("\n");
    for want in [
        // cam1's lone pose, named with its stamp
        format!(
            "1 message(s) not used: pose without image (first: cam1 pose at stamp {} ns",
            T0 + DT
        ),
        // cam0's frame 1 had no partner in cam1
        format!(
            "not synchronised (first: cam0 frame at stamp {} ns",
            T0 + DT
        ),
        // cam0's frame 2 had no pose
        format!(
            "image without pose (first: topic /cam0/image_raw message 2 (stamp {} ns)",
            T0 + 2 * DT
        ),
        "1 of the 2 frame sets /scene/info declares were read".to_string(),
    ] {
        assert!(w.contains(&want), "{w}\nlacks {want}");
    }
}

#[test]
fn garbage_and_non_scene_files() {
    let dir = tempfile::tempdir().unwrap();
    for (name, bytes) in [
        ("empty", vec![]),
        ("text", b"hello, this is not a bag at all".to_vec()),
        ("png", vec![0x89, b'P', b'N', b'G', 13, 10, 26, 10, 0, 0]),
    ] {
        let p = dir.path().join(name);
        std::fs::write(&p, &bytes).unwrap();
        let e = BagReader::open(&p).err().unwrap();
        assert!(e.to_string().contains("is not an MCAP file"), "{name}: {e}");
        assert!(info(&p).is_err());
        assert!(TrainingReader::open(&p).is_err());
    }
    // MCAP magic followed by junk: no panic, an error or a warning.
    let p = dir.path().join("junk.mcap");
    let mut b = mcap::MAGIC.to_vec();
    b.extend((0..500u32).map(|i| (i * 37 % 251) as u8));
    std::fs::write(&p, &b).unwrap();
    let (_, w, e) = read_all(&p);
    assert!(e.is_some() || !w.is_empty());
    // A valid bag that is not a scene bag.
    let p = dir.path().join("plain.mcap");
    let mut w = BagWriter::create(&p).unwrap();
    w.add_topic::<Image>("/x", &Qos::DEFAULT).unwrap();
    w.finish().unwrap();
    let e = TrainingReader::open(&p).err().unwrap().to_string();
    assert!(e.contains("/scene/info"), "{e}");
    // A missing file names the path.
    let e = BagReader::open(dir.path().join("nope.mcap"))
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("nope.mcap"), "{e}");
}

#[test]
fn random_byte_flips_never_panic() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("f.mcap");
    write_scene(
        &p,
        2,
        3,
        &WriterOptions {
            chunk_size: 1024,
            ..Default::default()
        },
    );
    let clean = std::fs::read(&p).unwrap();
    let mut rng = Rng::new(0x5eed);
    let t = dir.path().join("flip.mcap");
    let (mut errors, mut oks) = (0, 0);
    // STITCH4D_FUZZ_ITERS raises the count for a longer local run.
    let iters = std::env::var("STITCH4D_FUZZ_ITERS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(150);
    for _ in 0..iters {
        let mut b = clean.clone();
        for _ in 0..1 + rng.below(4) {
            let i = rng.below(b.len());
            b[i] ^= 1 << rng.below(8);
        }
        std::fs::write(&t, &b).unwrap();
        let (_, _, e) = read_all(&t);
        if e.is_some() {
            errors += 1;
        } else {
            oks += 1;
        }
        let _ = info(&t);
        if let Ok(tr) = TrainingReader::open(&t) {
            for s in tr {
                if s.is_err() {
                    break;
                }
            }
        }
    }
    assert!(errors > 0, "flips were never detected ({oks} clean reads)");
}

/// CDR decoding of flipped and cut payloads returns errors, never panics, and never
/// allocates for absurd counts (checked against the bytes left before allocating).
#[test]
fn cdr_decode_of_damaged_payloads_never_panics() {
    use stitch4d::msgs::stitch4d::EvalView;
    use stitch4d::msgs::tf2_msgs::TFMessage;
    use stitch4d::msgs::RosMessage;
    fn churn<T: RosMessage>(valid: Vec<u8>, rng: &mut Rng) -> usize {
        let mut errors = 0;
        for i in 0..400 {
            let mut b = valid.clone();
            if i % 2 == 0 {
                b.truncate(rng.below(b.len() + 1));
            }
            for _ in 0..1 + rng.below(3) {
                if !b.is_empty() {
                    let j = rng.below(b.len());
                    b[j] = (rng.next_u64() & 0xff) as u8;
                }
            }
            errors += usize::from(T::decode(&b).is_err());
        }
        errors
    }
    let mut rng = Rng::new(11);
    let info = scene_info(3, 4);
    assert!(churn::<SceneInfo>(info.encode(), &mut rng) > 100);
    assert!(churn::<Image>(image(T0, "rgb8", 4, 2, 12, 24).encode(), &mut rng) > 100);
    let tf = TFMessage {
        transforms: vec![Default::default(); 3],
    };
    assert!(churn::<TFMessage>(tf.encode(), &mut rng) > 100);
    assert!(churn::<EvalView>(EvalView::default().encode(), &mut rng) > 100);
}
