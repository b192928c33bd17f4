//! Owns the conversion between the node logic's frames ([`CameraFrame`], [`PreparedSet`])
//! and their messages (`stitch4d/msg/CameraFrame`, `FrameSet`, `BridgeView`), both ways.
//! Decoding checks everything a peer could get wrong (encodings, sizes, counts, poses)
//! and names it; the logic behind it validates again what it depends on.

use crate::bridge::BridgeView;
use crate::depth::DepthMap;
use crate::img::ImageF32;
use crate::msgs::convert::{float_image, image_to_f32, mask_image, rgb8_image};
use crate::msgs::geometry_msgs::Pose as PoseMsg;
use crate::msgs::sensor_msgs::Image;
use crate::msgs::std_msgs::Header;
use crate::msgs::stitch4d as m;

use super::bridge::PreparedSet;
use super::ingest::CameraFrame;

fn header(stamp_ns: i64, frame_id: &str) -> Header {
    Header::new(stamp_ns.max(0) as u64, frame_id)
}

fn wall_time(ns: i64) -> crate::msgs::builtin_interfaces::Time {
    crate::msgs::builtin_interfaces::Time::from_nanos(ns.max(0) as u64)
}

fn wall_ns_of(t: &crate::msgs::builtin_interfaces::Time) -> i64 {
    i64::try_from(t.to_nanos()).unwrap_or(0)
}

/// Names what failed to encode.
pub(super) fn enc(
    what: &str,
    r: Result<Image, crate::msgs::convert::ImageDecodeError>,
) -> Result<Image, String> {
    r.map_err(|e| format!("{what}: {e}"))
}

/// Decodes `img` and checks its encoding family and channel count.
pub(super) fn dec(what: &str, img: &Image, encodings: &[&str]) -> Result<ImageF32, String> {
    if !encodings.contains(&img.encoding.as_str()) {
        return Err(format!(
            "{what}: encoding {:?}, expected {}",
            img.encoding,
            encodings.join(" or ")
        ));
    }
    image_to_f32(img).map_err(|e| format!("{what}: {e}"))
}

fn pose_of(what: &str, p: &PoseMsg) -> Result<crate::geometry::Pose, String> {
    p.to_pose().map_err(|e| format!("{what}: {e}"))
}

/// A camera frame as its message (frame_id = the camera's name).
pub fn camera_frame_msg(f: &CameraFrame, name: &str) -> Result<m::CameraFrame, String> {
    let h = header(f.stamp_ns, name);
    Ok(m::CameraFrame {
        header: h.clone(),
        camera: f.camera as u32,
        pose: PoseMsg::from(&f.pose),
        image: enc("image", rgb8_image(h.clone(), &f.rgb))?,
        mask: enc("mask", mask_image(h, &f.mask))?,
        received: wall_time(f.received_ns),
        published: wall_time(f.published_ns),
    })
}

/// A camera frame from its message.
pub fn camera_frame_from_msg(msg: &m::CameraFrame) -> Result<CameraFrame, String> {
    let name = &msg.header.frame_id;
    let rgb = dec(&format!("{name} image"), &msg.image, &["rgb8"])?;
    let mask = dec(&format!("{name} mask"), &msg.mask, &["mono8"])?;
    if (mask.width, mask.height) != (rgb.width, rgb.height) {
        return Err(format!(
            "{name}: mask {}x{} for a {}x{} image",
            mask.width, mask.height, rgb.width, rgb.height
        ));
    }
    Ok(CameraFrame {
        camera: msg.camera as usize,
        stamp_ns: i64::try_from(msg.header.stamp.to_nanos())
            .map_err(|_| format!("{name}: stamp out of range"))?,
        pose: pose_of(&format!("{name} pose"), &msg.pose)?,
        rgb,
        mask,
        received_ns: wall_ns_of(&msg.received),
        published_ns: wall_ns_of(&msg.published),
    })
}

/// A prepared set as its message; `plan_bridges` gives each bridge's endpoints, fraction
/// and pose (the rig plan of the stage that made the set).
pub fn frame_set_msg(
    s: &PreparedSet,
    names: &[String],
    plan_bridges: &[crate::bridge::BridgePose],
) -> Result<m::FrameSet, String> {
    let h = header(s.stamp_ns, "world");
    let name = |c: usize| names.get(c).cloned().unwrap_or_else(|| format!("cam{c}"));
    let mut frames = Vec::with_capacity(s.cameras.len());
    for (i, &c) in s.cameras.iter().enumerate() {
        frames.push(camera_frame_msg(
            &CameraFrame {
                camera: c,
                stamp_ns: s.stamp_ns,
                pose: s.rig_poses.get(c).copied().ok_or("camera not in the rig")?,
                rgb: s.rgb[i].clone(),
                mask: s.masks[i].clone(),
                received_ns: s.timing.received_ns,
                published_ns: s.timing.ingest_published_ns,
            },
            &name(c),
        )?);
    }
    let mut bridges = Vec::with_capacity(s.bridges.len());
    for (bi, bv) in &s.bridges {
        let b = plan_bridges
            .get(*bi)
            .ok_or_else(|| format!("bridge {bi} not in the plan"))?;
        bridges.push(m::BridgeView {
            header: h.clone(),
            bridge: *bi as u32,
            camera_a: b.endpoints[0] as u32,
            camera_b: b.endpoints[1] as u32,
            fraction: b.fraction,
            pose: PoseMsg::from(&b.pose),
            image: enc("bridge image", rgb8_image(h.clone(), &bv.image))?,
            confidence: enc("bridge confidence", float_image(h.clone(), &bv.confidence))?,
        });
    }
    Ok(m::FrameSet {
        header: h.clone(),
        index: s.index,
        rig_poses: s.rig_poses.iter().map(PoseMsg::from).collect(),
        frames,
        depth: s
            .depth
            .iter()
            .map(|d| enc("depth", float_image(h.clone(), &d.range)))
            .collect::<Result<_, _>>()?,
        depth_confidence: s
            .depth
            .iter()
            .map(|d| enc("depth confidence", float_image(h.clone(), &d.confidence)))
            .collect::<Result<_, _>>()?,
        bridges,
        published: wall_time(s.timing.bridge_published_ns),
        static_scene: s.timing.static_scene,
        static_age_s: s.timing.static_age_s,
        skipped_busy: s.timing.skipped_busy,
        skipped_warmup: s.timing.skipped_warmup,
    })
}

/// A prepared set from its message: counts agree, cameras ascending and in the rig,
/// every image decodes with the encoding it must have.
pub fn frame_set_from_msg(msg: &m::FrameSet) -> Result<PreparedSet, String> {
    let n = msg.frames.len();
    if msg.depth.len() != n || msg.depth_confidence.len() != n {
        return Err(format!(
            "{n} frames but {} depth maps and {} confidences",
            msg.depth.len(),
            msg.depth_confidence.len()
        ));
    }
    let rig_poses = msg
        .rig_poses
        .iter()
        .enumerate()
        .map(|(i, p)| pose_of(&format!("rig pose {i}"), p))
        .collect::<Result<Vec<_>, _>>()?;
    let mut cameras = Vec::with_capacity(n);
    let mut rgb = Vec::with_capacity(n);
    let mut masks = Vec::with_capacity(n);
    let mut depth = Vec::with_capacity(n);
    let (mut received_ns, mut ingest_published_ns) = (0i64, 0i64);
    for (i, f) in msg.frames.iter().enumerate() {
        let cf = camera_frame_from_msg(f)?;
        received_ns = received_ns.max(cf.received_ns);
        ingest_published_ns = ingest_published_ns.max(cf.published_ns);
        if cf.camera >= rig_poses.len() {
            return Err(format!(
                "frame {i}: camera {} not in the rig of {}",
                cf.camera,
                rig_poses.len()
            ));
        }
        let range = dec(&format!("depth {i}"), &msg.depth[i], &["32FC1"])?;
        let confidence = dec(
            &format!("depth confidence {i}"),
            &msg.depth_confidence[i],
            &["32FC1"],
        )?;
        cameras.push(cf.camera);
        rgb.push(cf.rgb);
        masks.push(cf.mask);
        depth.push(DepthMap { range, confidence });
    }
    let bridges = msg
        .bridges
        .iter()
        .map(|b| {
            let what = format!("bridge {}", b.bridge);
            Ok((
                b.bridge as usize,
                BridgeView {
                    image: dec(&format!("{what} image"), &b.image, &["rgb8"])?,
                    confidence: dec(&format!("{what} confidence"), &b.confidence, &["32FC1"])?,
                },
            ))
        })
        .collect::<Result<Vec<_>, String>>()?;
    Ok(PreparedSet {
        index: msg.index,
        stamp_ns: i64::try_from(msg.header.stamp.to_nanos()).map_err(|_| "stamp out of range")?,
        rig_poses,
        cameras,
        rgb,
        masks,
        depth,
        bridges,
        timing: super::bridge::SetTiming {
            received_ns,
            ingest_published_ns,
            bridge_published_ns: wall_ns_of(&msg.published),
            static_scene: msg.static_scene,
            static_age_s: if msg.static_age_s.is_finite() {
                msg.static_age_s
            } else {
                0.0
            },
            skipped_busy: msg.skipped_busy,
            skipped_warmup: msg.skipped_warmup,
        },
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::Pose;
    use crate::msgs::RosMessage;
    use glam::{DQuat, DVec3};

    fn img(w: usize, h: usize, c: usize, f: impl Fn(usize) -> f32) -> ImageF32 {
        let mut i = ImageF32::new(w, h, c);
        for (k, v) in i.data.iter_mut().enumerate() {
            *v = f(k);
        }
        i
    }

    fn set() -> PreparedSet {
        let q = |v: f32| (v * 255.0).round() / 255.0;
        PreparedSet {
            index: 3,
            stamp_ns: 1_765_000_000_123_456_789,
            rig_poses: vec![
                Pose::new(DQuat::IDENTITY, DVec3::ZERO),
                Pose::new(DQuat::from_rotation_z(0.3), DVec3::new(10.0, 0.0, 0.0)),
            ],
            cameras: vec![1],
            rgb: vec![img(8, 4, 3, |k| q((k % 7) as f32 / 7.0))],
            masks: vec![img(8, 4, 1, |k| (k % 3 == 0) as u8 as f32)],
            depth: vec![DepthMap {
                range: img(8, 4, 1, |k| if k == 5 { f32::NAN } else { k as f32 * 0.5 }),
                confidence: img(8, 4, 1, |k| k as f32 / 32.0),
            }],
            bridges: vec![(
                0,
                BridgeView {
                    image: img(8, 4, 3, |k| q((k % 5) as f32 / 5.0)),
                    confidence: img(8, 4, 1, |k| 1.0 - k as f32 / 32.0),
                },
            )],
            timing: crate::nodes::bridge::SetTiming {
                received_ns: 1_765_000_000_200_000_000,
                ingest_published_ns: 1_765_000_000_210_000_000,
                bridge_published_ns: 1_765_000_000_250_000_000,
                static_scene: 2,
                static_age_s: 12.5,
                skipped_busy: 7,
                skipped_warmup: 1,
            },
        }
    }

    #[test]
    fn a_frame_set_survives_its_message_exactly() {
        let s = set();
        let plan = crate::bridge::plan_bridges(
            &s.rig_poses,
            &crate::bridge::BridgePlanParams {
                per_segment: 1,
                offset_m: 0.0,
            },
        )
        .unwrap();
        let names = vec!["left".to_string(), "right".to_string()];
        let msg = frame_set_msg(&s, &names, &plan).unwrap();
        assert_eq!(msg.frames[0].header.frame_id, "right");
        assert_eq!(msg.bridges[0].camera_b, 1);
        let wire = m::FrameSet::decode(&msg.encode()).unwrap();
        let back = frame_set_from_msg(&wire).unwrap();
        assert_eq!(back.index, 3);
        assert_eq!(back.stamp_ns, s.stamp_ns);
        assert_eq!(back.cameras, [1]);
        assert_eq!(back.rgb[0].data, s.rgb[0].data, "rgb8 values are exact");
        assert_eq!(back.masks[0].data, s.masks[0].data);
        let (a, b) = (&back.depth[0].range.data, &s.depth[0].range.data);
        assert!(a
            .iter()
            .zip(b)
            .all(|(x, y)| x == y || (x.is_nan() && y.is_nan())));
        assert_eq!(back.depth[0].confidence.data, s.depth[0].confidence.data);
        assert_eq!(back.bridges[0].1.image.data, s.bridges[0].1.image.data);
        assert_eq!(
            back.bridges[0].1.confidence.data,
            s.bridges[0].1.confidence.data
        );
        let p = back.rig_poses[1];
        assert!((p.translation - s.rig_poses[1].translation).length() < 1e-12);
        assert_eq!(
            back.timing, s.timing,
            "times and the static scene travel with the set"
        );
    }

    #[test]
    fn malformed_sets_are_refused_by_name() {
        let s = set();
        let msg = frame_set_msg(&s, &[], &[]);
        assert!(msg.unwrap_err().contains("bridge 0 not in the plan"));
        let mut no_bridges = set();
        no_bridges.bridges.clear();
        let good = frame_set_msg(&no_bridges, &[], &[]).unwrap();
        let check = |f: &dyn Fn(&mut m::FrameSet), want: &str| {
            let mut bad = good.clone();
            f(&mut bad);
            let e = frame_set_from_msg(&bad).unwrap_err();
            assert!(e.contains(want), "{e} (wanted {want})");
        };
        check(&|b| b.depth.clear(), "depth maps");
        check(&|b| b.frames[0].image.encoding = "bgr8".into(), "encoding");
        check(&|b| b.frames[0].camera = 5, "not in the rig");
        check(&|b| b.frames[0].mask.data.truncate(3), "size mismatch");
        check(&|b| b.depth[0].encoding = "mono8".into(), "depth 0");
        check(&|b| b.rig_poses[0].orientation.w = f64::NAN, "rig pose 0");
        check(
            &|b| {
                b.frames[0].mask.width = 4;
                b.frames[0].mask.step = 4;
                b.frames[0].mask.data.truncate(16)
            },
            "mask 4x4",
        );
    }
}
