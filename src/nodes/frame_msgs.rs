//! Owns the conversion between the node logic's frames ([`IngestedFrame`], [`PreparedSet`],
//! [`RigGeometry`]) and their messages (`stitch4d/msg/CameraFrame`, `FrameSet`,
//! `BridgeView`, `RigPlan`), both ways.
//! Decoding checks everything a peer could get wrong (encodings, sizes, counts, poses)
//! and names it; the logic behind it validates again what it depends on.

use crate::bridge::BridgePose;
use crate::bridge::BridgeView;
use crate::depth::DepthMap;
use crate::geometry::Erp;
use crate::img::ImageF32;
use crate::limits::InputLimits;
use crate::method::RigGeometry;
use crate::msgs::convert::{float_image, image_to_f32, mask_image, rgb8_image};
use crate::msgs::geometry_msgs::Pose as PoseMsg;
use crate::msgs::sensor_msgs::Image;
use crate::msgs::std_msgs::Header;
use crate::msgs::stitch4d as m;

use super::bridge::PreparedSet;
use super::ingest::IngestedFrame;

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
pub fn camera_frame_msg(f: &IngestedFrame, name: &str) -> Result<m::CameraFrame, String> {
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
pub fn camera_frame_from_msg(msg: &m::CameraFrame) -> Result<IngestedFrame, String> {
    let name = &msg.header.frame_id;
    let rgb = dec(&format!("{name} image"), &msg.image, &["rgb8"])?;
    let mask = dec(&format!("{name} mask"), &msg.mask, &["mono8"])?;
    if (mask.width, mask.height) != (rgb.width, rgb.height) {
        return Err(format!(
            "{name}: mask {}x{} for a {}x{} image",
            mask.width, mask.height, rgb.width, rgb.height
        ));
    }
    Ok(IngestedFrame {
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

/// The rig plan's geometry as its message (`stitch4d/msg/RigPlan`, stamped `stamp_ns`).
pub fn rig_plan_msg(g: &RigGeometry, stamp_ns: i64) -> m::RigPlan {
    let b = &g.bridges;
    m::RigPlan {
        header: header(stamp_ns, "world"),
        poses: g.poses.iter().map(PoseMsg::from).collect(),
        erp_width: g.erp.width as u32,
        erp_height: g.erp.height as u32,
        camera_height_m: g.camera_height_m.unwrap_or(0.0),
        bridge_segment: b.iter().map(|b| b.segment as u32).collect(),
        bridge_index: b.iter().map(|b| b.index as u32).collect(),
        bridge_camera_a: b.iter().map(|b| b.endpoints[0] as u32).collect(),
        bridge_camera_b: b.iter().map(|b| b.endpoints[1] as u32).collect(),
        bridge_fraction: b.iter().map(|b| b.fraction).collect(),
        bridge_poses: b.iter().map(|b| PoseMsg::from(&b.pose)).collect(),
    }
}

/// A rig plan from its message: the bridge arrays agree in length, the panorama size and
/// the camera count are within the input limits, every pose is finite and within the
/// scene radius, every bridge joins two cameras of the rig ([`RigGeometry::validate`]).
pub fn rig_plan_from_msg(msg: &m::RigPlan) -> Result<RigGeometry, String> {
    let limits = InputLimits::default();
    let n = msg.bridge_poses.len();
    let lens = [
        msg.bridge_segment.len(),
        msg.bridge_index.len(),
        msg.bridge_camera_a.len(),
        msg.bridge_camera_b.len(),
        msg.bridge_fraction.len(),
    ];
    if lens.iter().any(|&l| l != n) {
        return Err(format!(
            "bridge arrays of different lengths (segment, index, camera_a, camera_b, fraction, poses: {lens:?}, {n})"
        ));
    }
    if msg.poses.len() > limits.max_cameras as usize {
        return Err(format!(
            "{} cameras, more than the limit of {}",
            msg.poses.len(),
            limits.max_cameras
        ));
    }
    limits
        .check_image(msg.erp_width.into(), msg.erp_height.into())
        .map_err(|e| format!("panorama size: {e}"))?;
    let located = |what: String, p: &PoseMsg| {
        let pose = pose_of(&what, p)?;
        limits
            .check_position(pose.translation.to_array())
            .map_err(|e| format!("{what}: {e}"))?;
        Ok::<_, String>(pose)
    };
    let poses = msg
        .poses
        .iter()
        .enumerate()
        .map(|(i, p)| located(format!("camera {i}"), p))
        .collect::<Result<Vec<_>, _>>()?;
    let bridges = (0..n)
        .map(|i| {
            Ok(BridgePose {
                segment: msg.bridge_segment[i] as usize,
                index: msg.bridge_index[i] as usize,
                fraction: msg.bridge_fraction[i],
                pose: located(format!("bridge {i}"), &msg.bridge_poses[i])?,
                endpoints: [
                    msg.bridge_camera_a[i] as usize,
                    msg.bridge_camera_b[i] as usize,
                ],
            })
        })
        .collect::<Result<Vec<_>, String>>()?;
    let h = msg.camera_height_m;
    let g = RigGeometry {
        poses,
        erp: Erp::new(msg.erp_width as usize, msg.erp_height as usize),
        camera_height_m: (h != 0.0).then_some(h),
        bridges,
    };
    g.validate().map_err(|e| e.to_string())?;
    Ok(g)
}

/// Checks that a frame set was made in `plan`'s rig: as many rig poses, and every bridge
/// one of the plan's (same endpoints and fraction). A bridge node that planned another
/// rig (restarted with other cameras or settings) is refused by name, not trained on.
pub fn check_set_in_plan(msg: &m::FrameSet, plan: &RigGeometry) -> Result<(), String> {
    if msg.rig_poses.len() != plan.poses.len() {
        return Err(format!(
            "a rig of {} cameras, the rig plan has {}",
            msg.rig_poses.len(),
            plan.poses.len()
        ));
    }
    for (i, (p, planned)) in msg.rig_poses.iter().zip(&plan.poses).enumerate() {
        let p = pose_of(&format!("rig pose {i}"), p)?;
        if p.translation.distance(planned.translation) > 1e-6 {
            return Err(format!(
                "rig pose {i} is {:.3} m from the rig plan's camera {i}",
                p.translation.distance(planned.translation)
            ));
        }
    }
    for b in &msg.bridges {
        let Some(p) = plan.bridges.get(b.bridge as usize) else {
            return Err(format!(
                "bridge {}, the rig plan has {}",
                b.bridge,
                plan.bridges.len()
            ));
        };
        let same = p.endpoints == [b.camera_a as usize, b.camera_b as usize]
            && (p.fraction - b.fraction).abs() < 1e-9;
        if !same {
            return Err(format!(
                "bridge {} joins cameras {}–{} at {:.3}, the rig plan's joins {}–{} at {:.3}",
                b.bridge,
                b.camera_a,
                b.camera_b,
                b.fraction,
                p.endpoints[0],
                p.endpoints[1],
                p.fraction
            ));
        }
    }
    Ok(())
}

/// A prepared set as its message; its rig gives each bridge's endpoints, fraction and pose.
pub fn frame_set_msg(s: &PreparedSet, names: &[String]) -> Result<m::FrameSet, String> {
    let plan_bridges = &s.rig.bridges;
    let h = header(s.stamp_ns, "world");
    let name = |c: usize| names.get(c).cloned().unwrap_or_else(|| format!("cam{c}"));
    let mut frames = Vec::with_capacity(s.cameras.len());
    for (i, &c) in s.cameras.iter().enumerate() {
        frames.push(camera_frame_msg(
            &IngestedFrame {
                camera: c,
                stamp_ns: s.stamp_ns,
                pose: s.rig.poses.get(c).copied().ok_or("camera not in the rig")?,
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
        rig_poses: s.rig.poses.iter().map(PoseMsg::from).collect(),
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

/// A prepared set from its message, made in the rig `plan` (the latched rig plan): counts
/// agree, the set's rig and bridges are the plan's ([`check_set_in_plan`]), cameras
/// ascending and in the rig, every image decodes with the encoding it must have.
pub fn frame_set_from_msg(
    msg: &m::FrameSet,
    plan: &std::sync::Arc<RigGeometry>,
) -> Result<PreparedSet, String> {
    check_set_in_plan(msg, plan)?;
    let n = msg.frames.len();
    if msg.depth.len() != n || msg.depth_confidence.len() != n {
        return Err(format!(
            "{n} frames but {} depth maps and {} confidences",
            msg.depth.len(),
            msg.depth_confidence.len()
        ));
    }
    let mut cameras = Vec::with_capacity(n);
    let mut rgb = Vec::with_capacity(n);
    let mut masks = Vec::with_capacity(n);
    let mut depth = Vec::with_capacity(n);
    let (mut received_ns, mut ingest_published_ns) = (0i64, 0i64);
    for (i, f) in msg.frames.iter().enumerate() {
        let cf = camera_frame_from_msg(f)?;
        received_ns = received_ns.max(cf.received_ns);
        ingest_published_ns = ingest_published_ns.max(cf.published_ns);
        if cf.camera >= plan.poses.len() {
            return Err(format!(
                "frame {i}: camera {} not in the rig of {}",
                cf.camera,
                plan.poses.len()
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
        rig: plan.clone(),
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
    use std::sync::Arc;

    fn img(w: usize, h: usize, c: usize, f: impl Fn(usize) -> f32) -> ImageF32 {
        let mut i = ImageF32::new(w, h, c);
        for (k, v) in i.data.iter_mut().enumerate() {
            *v = f(k);
        }
        i
    }

    fn rig() -> RigGeometry {
        let poses = vec![
            Pose::new(DQuat::IDENTITY, DVec3::ZERO),
            Pose::new(DQuat::from_rotation_z(0.3), DVec3::new(10.0, 0.0, 0.0)),
        ];
        let bridges = crate::bridge::plan_bridges(
            &poses,
            &crate::bridge::BridgePlanParams {
                per_segment: 1,
                offset_m: 0.0,
            },
        )
        .unwrap();
        RigGeometry {
            poses,
            erp: Erp::new(8, 4),
            camera_height_m: Some(2.5),
            bridges,
        }
    }

    fn set() -> PreparedSet {
        let q = |v: f32| (v * 255.0).round() / 255.0;
        PreparedSet {
            index: 3,
            stamp_ns: 1_765_000_000_123_456_789,
            rig: Arc::new(rig()),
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
        let names = vec!["left".to_string(), "right".to_string()];
        let msg = frame_set_msg(&s, &names).unwrap();
        assert_eq!(msg.frames[0].header.frame_id, "right");
        assert_eq!(msg.bridges[0].camera_b, 1);
        let wire = m::FrameSet::decode(&msg.encode()).unwrap();
        // the plan as the receiving node has it: from its own message
        let plan = m::RigPlan::decode(&rig_plan_msg(&s.rig, s.stamp_ns).encode()).unwrap();
        let plan = Arc::new(rig_plan_from_msg(&plan).unwrap());
        let back = frame_set_from_msg(&wire, &plan).unwrap();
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
        assert!(
            Arc::ptr_eq(&back.rig, &plan),
            "the set carries the plan it was made in"
        );
        assert_eq!(
            back.timing, s.timing,
            "times and the static scene travel with the set"
        );
    }

    #[test]
    fn malformed_sets_are_refused_by_name() {
        let mut s = set();
        s.rig = Arc::new(RigGeometry {
            bridges: Vec::new(),
            ..rig()
        });
        let msg = frame_set_msg(&s, &[]);
        assert!(msg.unwrap_err().contains("bridge 0 not in the plan"));
        let with_bridge = frame_set_msg(&set(), &[]).unwrap();
        let mut no_bridges = set();
        no_bridges.bridges.clear();
        let good = frame_set_msg(&no_bridges, &[]).unwrap();
        let plan = Arc::new(rig());
        let check_with = |good: &m::FrameSet, f: &dyn Fn(&mut m::FrameSet), want: &str| {
            let mut bad = good.clone();
            f(&mut bad);
            let e = frame_set_from_msg(&bad, &plan).unwrap_err();
            assert!(e.contains(want), "{e} (wanted {want})");
        };
        let check = |f: &dyn Fn(&mut m::FrameSet), want: &str| check_with(&good, f, want);
        // made in another rig than the plan's: by name, not trained on
        check(
            &|b| b.rig_poses.truncate(1),
            "rig of 1 cameras, the rig plan has 2",
        );
        check(
            &|b| b.rig_poses[1].position.x = 12.0,
            "rig pose 1 is 2.000 m",
        );
        check_with(
            &with_bridge,
            &|b| b.bridges[0].bridge = 4,
            "bridge 4, the rig plan has 1",
        );
        check_with(
            &with_bridge,
            &|b| b.bridges[0].fraction = 0.25,
            "bridge 0 joins cameras 0–1 at 0.250, the rig plan's joins 0–1 at 0.500",
        );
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

    /// The limits' edges: a plan of exactly `max_cameras` cameras passes that check, one
    /// more is refused; a set's rig pose exactly 1e-6 m from the plan's is the plan's,
    /// more is refused.
    #[test]
    fn a_plan_at_the_camera_limit_and_a_rig_pose_at_the_tolerance_pass() {
        let g = rig();
        let max = InputLimits::default().max_cameras as usize;
        let mut at = rig_plan_msg(&g, 5);
        while at.poses.len() < max {
            let p = at.poses[1].clone();
            at.poses.push(p);
        }
        if let Err(e) = rig_plan_from_msg(&at) {
            assert!(!e.contains("more than the limit"), "{max} cameras: {e}");
        }
        let mut over = at.clone();
        over.poses.push(at.poses[1].clone());
        let e = rig_plan_from_msg(&over).unwrap_err();
        assert!(e.contains("more than the limit of 64"), "{e}");
        // the rig pose tolerance, 1e-6 m, inclusive
        let plan = rig();
        let set_msg = frame_set_msg(&set(), &[]).unwrap();
        let mut edge = set_msg.clone();
        edge.rig_poses[0].position.x += 1e-6;
        let moved = pose_of("p", &edge.rig_poses[0]).unwrap();
        assert_eq!(moved.translation.distance(plan.poses[0].translation), 1e-6);
        assert_eq!(check_set_in_plan(&edge, &plan), Ok(()));
        let mut past = set_msg;
        past.rig_poses[0].position.x += 2e-6;
        let e = check_set_in_plan(&past, &plan).unwrap_err();
        assert!(e.contains("rig pose 0"), "{e}");
    }

    #[test]
    fn a_rig_plan_survives_its_message_and_bad_ones_are_refused_by_name() {
        let g = rig();
        let msg = rig_plan_msg(&g, 5);
        let back = rig_plan_from_msg(&m::RigPlan::decode(&msg.encode()).unwrap()).unwrap();
        assert_eq!(back.erp, g.erp);
        assert_eq!(back.camera_height_m, Some(2.5));
        assert_eq!(back.bridges.len(), 1);
        assert_eq!(back.bridges[0].endpoints, [0, 1]);
        assert_eq!(back.bridges[0].fraction, g.bridges[0].fraction);
        for (a, b) in back.poses.iter().zip(&g.poses) {
            assert!(a.translation.distance(b.translation) < 1e-12);
        }
        let unknown = RigGeometry {
            camera_height_m: None,
            ..rig()
        };
        let m0 = rig_plan_msg(&unknown, 5);
        assert_eq!(rig_plan_from_msg(&m0).unwrap().camera_height_m, None);
        let check = |f: &dyn Fn(&mut m::RigPlan), want: &str| {
            let mut bad = msg.clone();
            f(&mut bad);
            let e = rig_plan_from_msg(&bad).unwrap_err();
            assert!(e.contains(want), "{e} (wanted {want})");
        };
        check(
            &|b| b.bridge_fraction.clear(),
            "bridge arrays of different lengths",
        );
        check(&|b| b.poses.clear(), "rig has no cameras");
        check(&|b| b.poses[1].orientation.w = f64::NAN, "camera 1");
        check(&|b| b.poses[0].position.x = 1e12, "camera 0");
        check(
            &|b| b.bridge_poses[0].position.y = f64::INFINITY,
            "bridge 0",
        );
        check(&|b| b.erp_width = 0, "panorama size");
        check(&|b| b.erp_width = 1 << 20, "panorama size");
        check(
            &|b| b.bridge_camera_b[0] = 9,
            "not two cameras of the rig of 2",
        );
        check(
            &|b| b.bridge_camera_b[0] = 0,
            "not two cameras of the rig of 2",
        );
        check(&|b| b.bridge_fraction[0] = 1.5, "fraction 1.5");
        check(&|b| b.camera_height_m = -2.0, "camera height -2");
        check(&|b| b.camera_height_m = f64::NAN, "camera height NaN");
    }
}
