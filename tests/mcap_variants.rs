//! Valid input stays valid: the MCAP variants other writers produce (the layouts the MCAP
//! specification's conformance cases describe: chunked zstd / lz4 / uncompressed,
//! unchunked, no summary, statistics or indexes, no CRCs, attachments, metadata and
//! private records between messages, a schemaless channel) are written with the `mcap`
//! crate's own writer and must give the training reader exactly the frames of our own
//! writer's bag, and `bag check` must call them OK.
#![allow(clippy::unwrap_used)]

mod bag_common;
use bag_common::*;
use std::collections::BTreeMap;
use std::path::Path;
use stitch4d::bag::scene_bag::{image_topic, pose_topic, SCENE_INFO_TOPIC};
use stitch4d::bag::{BagReader, WriterOptions};
use stitch4d::msgs::convert::rgb8_image;
use stitch4d::msgs::geometry_msgs::PoseStamped;
use stitch4d::msgs::sensor_msgs::Image;
use stitch4d::msgs::std_msgs::Header;
use stitch4d::msgs::stitch4d::SceneInfo;
use stitch4d::msgs::RosMessage;
use stitch4d::training_reader::TrainingReader;

const CAMS: usize = 2;
const FRAMES: usize = 3;

/// The scene of `write_scene(CAMS, FRAMES)` (camera topics only) written by `mcap::Writer`.
fn write_variant(p: &Path, opts: mcap::WriteOptions, extras: bool) {
    let f = std::io::BufWriter::new(std::fs::File::create(p).unwrap());
    let mut w = mcap::Writer::with_options(f, opts.profile("ros2")).unwrap();
    let schema = |w: &mut mcap::Writer<_>, name: &str, def: String| {
        w.add_schema(name, "ros2msg", def.as_bytes()).unwrap()
    };
    let s_info = schema(&mut w, SceneInfo::TYPE, SceneInfo::definition());
    let s_img = schema(&mut w, Image::TYPE, Image::definition());
    let s_pose = schema(&mut w, PoseStamped::TYPE, PoseStamped::definition());
    let none = BTreeMap::new();
    let c_info = w
        .add_channel(s_info, SCENE_INFO_TOPIC, "cdr", &none)
        .unwrap();
    let mut c_img = vec![];
    let mut c_pose = vec![];
    for c in 0..CAMS {
        c_img.push(w.add_channel(s_img, &image_topic(c), "cdr", &none).unwrap());
        c_pose.push(w.add_channel(s_pose, &pose_topic(c), "cdr", &none).unwrap());
    }
    let c_json = extras.then(|| w.add_channel(0, "/notes", "json", &none).unwrap());
    let mut seq = 0;
    let mut put = |w: &mut mcap::Writer<_>, ch: u16, t: u64, data: &[u8]| {
        seq += 1;
        let h = mcap::records::MessageHeader {
            channel_id: ch,
            sequence: seq,
            log_time: t,
            publish_time: t,
        };
        w.write_to_known_channel(&h, data).unwrap();
    };
    put(&mut w, c_info, T0, &scene_info(CAMS, FRAMES).encode());
    for f in 0..FRAMES {
        let t = T0 + f as u64 * DT;
        for c in 0..CAMS {
            let img = rgb8_image(Header::new(t, format!("cam{c}")), &rgb(c, f)).unwrap();
            put(&mut w, c_img[c], t, &img.encode());
            let ps = PoseStamped {
                header: Header::new(t, "world"),
                pose: (&pose(c)).into(),
            };
            put(&mut w, c_pose[c], t, &ps.encode());
        }
        if let Some(ch) = c_json {
            put(&mut w, ch, t, br#"{"note": "schemaless"}"#);
            w.attach(&mcap::Attachment {
                log_time: t,
                create_time: t,
                name: format!("calibration{f}.bin"),
                media_type: "application/octet-stream".into(),
                data: vec![0xab; 300_000].into(),
            })
            .unwrap();
            let mut m = BTreeMap::new();
            m.insert("frame".to_string(), f.to_string());
            w.write_metadata(&mcap::records::Metadata {
                name: "site".into(),
                metadata: m,
            })
            .unwrap();
            w.write_private_record(0x90, b"vendor data", Default::default())
                .unwrap();
        }
    }
    w.finish().unwrap();
}

/// (stamp, camera, pixels, pose) of every frame the training reader yields.
fn frames(p: &Path) -> Vec<(u64, usize, Vec<f32>, [f64; 7])> {
    let mut r = TrainingReader::open(p).unwrap();
    let mut out = vec![];
    for s in r.by_ref() {
        let s = s.unwrap();
        for c in s.cameras {
            let q = c.pose.rotation;
            let t = c.pose.translation;
            out.push((
                s.stamp_ns,
                c.camera,
                c.rgb.data,
                [q.x, q.y, q.z, q.w, t.x, t.y, t.z],
            ));
        }
    }
    assert!(
        r.warnings().is_empty(),
        "{}: {:?}",
        p.display(),
        r.warnings()
    );
    out
}

#[test]
fn mcap_variants_of_other_writers_read_like_ours() {
    let dir = tempfile::tempdir().unwrap();
    let ours = dir.path().join("ours.mcap");
    write_scene(&ours, CAMS, FRAMES, &WriterOptions::default());
    let want = frames(&ours);
    assert_eq!(want.len(), CAMS * FRAMES);
    let base = || mcap::WriteOptions::new().chunk_size(Some(4096));
    let variants: Vec<(&str, mcap::WriteOptions, bool)> = vec![
        ("chunked_zstd", base(), false),
        (
            "chunked_lz4",
            base().compression(Some(mcap::Compression::Lz4)),
            false,
        ),
        ("chunked_uncompressed", base().compression(None), false),
        ("unchunked", base().use_chunks(false), false),
        (
            "no_summary",
            base()
                .emit_summary_records(false)
                .emit_summary_offsets(false)
                .emit_statistics(false)
                .emit_message_indexes(false)
                .emit_chunk_indexes(false),
            false,
        ),
        (
            "no_crcs",
            base()
                .calculate_chunk_crcs(false)
                .calculate_data_section_crc(false)
                .calculate_summary_section_crc(false),
            false,
        ),
        ("extras_chunked", base(), true),
        ("extras_unchunked", base().use_chunks(false), true),
    ];
    for (name, opts, extras) in variants {
        let p = dir.path().join(format!("{name}.mcap"));
        write_variant(&p, opts, extras);
        assert_eq!(frames(&p), want, "{name}: frames differ from our writer's");
        // raw reading sees every message, the schemaless one with an empty type
        let msgs: Vec<_> = BagReader::open(&p).unwrap().map(|m| m.unwrap()).collect();
        let n = 1 + 2 * CAMS * FRAMES + if extras { FRAMES } else { 0 };
        assert_eq!(msgs.len(), n, "{name}");
        if extras {
            let note = msgs.iter().find(|m| &*m.topic == "/notes").unwrap();
            assert_eq!(&*note.type_name, "", "{name}");
        }
        let info = stitch4d::bag::info(&p).unwrap();
        assert_eq!(info.message_count as usize, n, "{name}");
        let check = stitch4d::bag::check(&p).unwrap();
        assert!(check.ok(), "{name}: {}", check.to_table());
        assert_eq!(check.messages as usize, n, "{name}");
        if extras {
            assert!(check.unchecked_topics.contains_key("/notes"), "{name}");
        }
    }
}
