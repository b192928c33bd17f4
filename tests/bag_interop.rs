//! Interop with independent rosbag2 MCAP implementations (Python `rosbags` 0.11 and
//! `mcap` + `mcap-ros2-support` 0.6, driven by `tests/py/interop.py`):
//! (a) our bags read by both with the same topics, types, counts, pixels and poses;
//! (b) a bag written by rosbags reads here with exact values;
//! (c) our CDR bytes and schema texts equal rosbags' for the same .msg text and values.
//!
//! The interpreter is `$STITCH4D_PYTHON`, default `<repo>/.venv/bin/python` (create it with
//! `bash tests/py/setup_venv.sh`). Missing → the tests fail with a hint; there is no silent
//! skip (`cargo test -- --skip peer_` filters every Python-peer test out, visibly).
#![allow(clippy::unwrap_used)]

mod bag_common;
use bag_common::*;
use serde_json::{json, Value};
use std::collections::HashMap;
use stitch4d::bag::scene_bag::SceneBagWriter;
use stitch4d::bag::{info, BagReader, Qos, WriterOptions};
use stitch4d::msgs::convert::{compressed_to_rgb, image_to_rgb};
use stitch4d::msgs::geometry_msgs::PoseStamped;
use stitch4d::msgs::sensor_msgs::{CameraInfo, CompressedImage, Image};
use stitch4d::msgs::std_msgs::Header;
use stitch4d::msgs::stitch4d::{EvalView, SceneInfo};
use stitch4d::msgs::{msgdef, RosMessage, KNOWN_TYPES};

fn pose_vec(p: &stitch4d::msgs::geometry_msgs::Pose) -> Value {
    let (a, q) = (&p.position, &p.orientation);
    bits(&[a.x, a.y, a.z, q.x, q.y, q.z, q.w])
}

/// f64 values as their IEEE bits (exact through JSON; interop.py does the same).
fn bits(v: &[f64]) -> Value {
    json!(v.iter().map(|x| x.to_bits()).collect::<Vec<_>>())
}

fn eval_view() -> EvalView {
    let pin = stitch4d::geometry::Pinhole::from_fov(6, 4, 70.0);
    EvalView {
        header: Header::new(T0 + 3 * DT, "world"),
        condition: "seen".into(),
        frame: 3,
        viewpoint: 1,
        segment: 0,
        offset_m: 2.75,
        heading: 11,
        camera_info: CameraInfo::from_pinhole(Header::new(T0 + 3 * DT, "view_optical"), &pin),
        pose: (&pose(1)).into(),
        image: Image {
            header: Header::new(T0 + 3 * DT, "view_optical"),
            height: 4,
            width: 6,
            encoding: "rgb8".into(),
            is_bigendian: 0,
            step: 18,
            data: (0..72).map(|i| (i * 5) as u8).collect(),
        },
    }
}

#[test]
fn peer_our_bag_reads_in_rosbags_and_mcap_ros2() {
    let py = python();
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("ours.mcap");
    {
        let opts = WriterOptions {
            chunk_size: 4096,
            ..Default::default()
        };
        let mut w = SceneBagWriter::create_with(&p, &scene_info(2, 3), &opts).unwrap();
        for f in 0..3 {
            let t = T0 + f as u64 * DT;
            for c in 0..2 {
                w.write_camera(c, t, &rgb(c, f), &pose(c)).unwrap();
                w.write_ground_truth(c, t, &depth(c, f), &mask(f)).unwrap();
            }
        }
        w.write_eval_view(&eval_view()).unwrap();
        w.finish().unwrap();
    }
    let got = run_py(&py, &["read", p.to_str().unwrap()], None);
    let ours = info(&p).unwrap();

    // What we wrote, summarised as interop.py does, keyed by (topic, index in topic).
    let mut want: HashMap<(String, usize), Value> = HashMap::new();
    let mut per_topic: HashMap<String, usize> = HashMap::new();
    for m in BagReader::open(&p).unwrap() {
        let m = m.unwrap();
        let i = per_topic.entry(m.topic.to_string()).or_default();
        let v = match &*m.type_name {
            "sensor_msgs/msg/Image" => {
                let im: Image = m.decode().unwrap();
                json!({"width": im.width, "height": im.height, "encoding": im.encoding,
                       "step": im.step, "crc32": crc32fast::hash(&im.data),
                       "len": im.data.len(), "frame_id": im.header.frame_id,
                       "stamp": [im.header.stamp.sec, im.header.stamp.nanosec]})
            }
            "geometry_msgs/msg/PoseStamped" => {
                let ps: PoseStamped = m.decode().unwrap();
                json!({"pose": pose_vec(&ps.pose), "frame_id": ps.header.frame_id})
            }
            "stitch4d/msg/SceneInfo" => {
                let s: SceneInfo = m.decode().unwrap();
                json!({"area": s.area, "seed": s.seed, "num_cameras": s.num_cameras,
                       "camera_names": s.camera_names, "spacing_m": s.spacing_m.to_bits(),
                       "camera_height_m": s.camera_height_m.to_bits(), "fps": s.fps.to_bits(), "frames": s.frames,
                       "erp_width": s.erp_width, "erp_height": s.erp_height,
                       "camera_poses": s.camera_poses.iter().map(pose_vec).collect::<Vec<_>>()})
            }
            "stitch4d/msg/EvalView" => {
                let e: EvalView = m.decode().unwrap();
                json!({"condition": e.condition, "frame": e.frame, "viewpoint": e.viewpoint,
                       "offset_m": e.offset_m.to_bits(), "k": bits(&e.camera_info.k),
                       "pose": pose_vec(&e.pose), "image_crc32": crc32fast::hash(&e.image.data)})
            }
            t => panic!("unexpected type {t}"),
        };
        want.insert(
            (m.topic.to_string(), *i),
            json!({"log_time": m.log_time, "v": v}),
        );
        *i += 1;
    }
    assert_eq!(want.len() as u64, ours.message_count);

    for reader in ["rosbags", "mcap_ros2"] {
        let r = &got[reader];
        // Topics, types, counts.
        for t in &ours.topics {
            // mcap_ros2 only meets topics through their messages.
            if t.count == 0 && reader == "mcap_ros2" {
                continue;
            }
            let pt = &r["topics"][&t.name];
            assert_eq!(pt["type"], t.type_name, "{reader} {}", t.name);
            assert_eq!(pt["count"], t.count, "{reader} {}", t.name);
        }
        let msgs = r["messages"].as_array().unwrap();
        assert_eq!(msgs.len() as u64, ours.message_count, "{reader}");
        let mut idx: HashMap<String, usize> = HashMap::new();
        for m in msgs {
            let topic = m["topic"].as_str().unwrap().to_string();
            let i = idx.entry(topic.clone()).or_default();
            let w = &want[&(topic.clone(), *i)];
            *i += 1;
            assert_eq!(m["log_time"], w["log_time"], "{reader} {topic}");
            for (k, v) in w["v"].as_object().unwrap() {
                assert_eq!(&m[k], v, "{reader} {topic} field {k}");
            }
        }
    }
    // rosbags parses the QoS YAML: [history, depth, reliability, durability] rmw enums.
    let rq = &got["rosbags"]["topics"];
    assert_eq!(rq["/scene/info"]["qos"], json!([1, 1, 1, 1]));
    assert_eq!(rq["/cam0/image_raw"]["qos"], json!([1, 10, 1, 2]));
    let m = &got["mcap_ros2"];
    assert_eq!(m["profile"], "ros2");
    let img = &m["topics"]["/cam0/image_raw"];
    assert_eq!(
        (img["encoding"].as_str(), img["schema_encoding"].as_str()),
        (Some("cdr"), Some("ros2msg"))
    );
    assert_eq!(img["qos"], Qos::DEFAULT.to_yaml());
    assert_eq!(m["topics"]["/scene/info"]["qos"], Qos::LATCHED.to_yaml());
}

#[test]
fn peer_rosbags_bag_reads_here_with_exact_values() {
    let py = python();
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("rb");
    let got = run_py(&py, &["write", out.to_str().unwrap()], None);
    let file = got["files"][0].as_str().unwrap();
    let frames = got["frames"].as_array().unwrap();
    let (mut imgs, mut poses, mut pngs) = (0, 0, 0);
    for m in BagReader::open(file).unwrap() {
        let m = m.unwrap();
        let f = &frames[m.index as usize];
        assert_eq!(m.log_time, f["t"].as_u64().unwrap());
        let bytes = |k: &str| -> Vec<u8> {
            f[k].as_array()
                .unwrap()
                .iter()
                .map(|v| v.as_u64().unwrap() as u8)
                .collect()
        };
        match &*m.topic {
            "/cam0/image_raw" => {
                let im: Image = m.decode().unwrap();
                assert_eq!((im.width, im.height, im.encoding.as_str()), (5, 3, "rgb8"));
                assert_eq!(im.header.stamp.to_nanos(), m.log_time);
                assert_eq!(im.data, bytes("rgb"));
                let rgb = image_to_rgb(&im).unwrap();
                assert_eq!(
                    rgb.get(4, 2, 1),
                    bytes("rgb")[(2 * 5 + 4) * 3 + 1] as f32 / 255.0
                );
                imgs += 1;
            }
            "/cam0/pose" => {
                let ps: PoseStamped = m.decode().unwrap();
                assert_eq!(pose_vec(&ps.pose), f["pose"]);
                assert!(ps.pose.to_pose().is_ok());
                poses += 1;
            }
            "/cam1/image_raw/compressed" => {
                let c: CompressedImage = m.decode().unwrap();
                assert_eq!(c.format, "png");
                let rgb = compressed_to_rgb(&c).unwrap();
                assert_eq!((rgb.width, rgb.height), (5, 3));
                assert_eq!(rgb.to_u8(), bytes("png_rgb"));
                pngs += 1;
            }
            t => panic!("unexpected topic {t}"),
        }
    }
    assert_eq!((imgs, poses, pngs), (3, 3, 3));
    let i = info(file).unwrap();
    assert_eq!(i.message_count, 9);
    assert!(
        i.topics.iter().all(|t| t.count == 3 && t.encoding == "cdr"),
        "{:?}",
        i.topics
    );
}

#[test]
fn peer_cdr_bytes_and_definitions_match_rosbags() {
    let py = python();
    let s = scene_info(3, 10);
    let e = eval_view();
    let hdr = |h: &Header| json!({"sec": h.stamp.sec, "nanosec": h.stamp.nanosec, "frame_id": h.frame_id});
    let ci = &e.camera_info;
    let spec = json!({
        "scene_info": {"area": s.area, "seed": s.seed, "num_cameras": s.num_cameras,
            "camera_names": s.camera_names, "spacing_m": s.spacing_m.to_bits(),
            "camera_height_m": s.camera_height_m.to_bits(), "fps": s.fps.to_bits(), "frames": s.frames,
            "erp_width": s.erp_width, "erp_height": s.erp_height,
            "camera_poses": s.camera_poses.iter().map(pose_vec).collect::<Vec<_>>()},
        "eval_view": {"header": hdr(&e.header), "condition": e.condition, "frame": e.frame,
            "viewpoint": e.viewpoint, "segment": e.segment, "offset_m": e.offset_m.to_bits(),
            "heading": e.heading,
            "camera_info": {"header": hdr(&ci.header), "height": ci.height, "width": ci.width,
                "distortion_model": ci.distortion_model, "d": bits(&ci.d), "k": bits(&ci.k),
                "r": bits(&ci.r), "p": bits(&ci.p), "binning_x": ci.binning_x,
                "binning_y": ci.binning_y},
            "pose": pose_vec(&e.pose),
            "image": {"header": hdr(&e.image.header), "height": e.image.height,
                "width": e.image.width, "encoding": e.image.encoding, "step": e.image.step,
                "data": e.image.data}},
    });
    let got = run_py(&py, &["serialize"], Some(&spec.to_string()));
    let hex = |b: &[u8]| b.iter().map(|x| format!("{x:02x}")).collect::<String>();
    assert_eq!(got["scene_info"].as_str().unwrap(), hex(&s.encode()));
    assert_eq!(got["eval_view"].as_str().unwrap(), hex(&e.encode()));
    // Decoding rosbags' bytes gives the values back.
    assert_eq!(EvalView::decode(&e.encode()).unwrap(), e);

    let defs = run_py(&py, &["msgdefs"], None);
    for ty in KNOWN_TYPES {
        assert_eq!(
            defs[ty].as_str().unwrap(),
            msgdef::generate(ty).unwrap(),
            "definition of {ty}"
        );
    }
    assert_eq!(
        SceneInfo::definition(),
        defs["stitch4d/msg/SceneInfo"].as_str().unwrap()
    );
}
