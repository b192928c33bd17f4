use super::*;
use crate::msgs::sensor_msgs::{CompressedImage, PointCloud2, PointField};

fn window() -> ModelWindow {
    ModelWindow {
        start_ns: 10_000_000_000,
        end_ns: 14_000_000_000,
        step: 5,
    }
}

fn view_json(extra: &str) -> String {
    let base = serde_json::json!({
        "type": "view", "position": [1.0, 2.0, 3.0], "yaw": 0.5, "pitch": 0.1,
        "fov_deg": 90.0, "projection": "pinhole", "time_s": null, "moving": false
    });
    let mut v = base.as_object().unwrap().clone();
    if !extra.is_empty() {
        let e: serde_json::Value = serde_json::from_str(extra).unwrap();
        for (k, x) in e.as_object().unwrap() {
            v.insert(k.clone(), x.clone());
        }
    }
    serde_json::Value::Object(v).to_string()
}

fn checked(extra: &str) -> Result<Checked, String> {
    check_message(&view_json(extra), &ViewerLimits::default(), Some(window()))
}

/// Yaw turns the body's forward axis (x) about world z from +x, pitch tilts it up; the
/// page's angles come back from a pose unchanged.
#[test]
fn yaw_and_pitch_point_the_body_s_forward_axis() {
    let f = |yaw: f64, pitch: f64| look_rotation(yaw, pitch) * DVec3::X;
    assert!(f(0.0, 0.0).distance(DVec3::X) < 1e-12);
    assert!(f(std::f64::consts::FRAC_PI_2, 0.0).distance(DVec3::Y) < 1e-12);
    let up = f(0.0, 0.3);
    assert!((up.z - 0.3f64.sin()).abs() < 1e-12 && up.x > 0.0);
    // no roll: body y stays horizontal
    assert!((look_rotation(1.1, -0.4) * DVec3::Y).z.abs() < 1e-12);
    for (y, p) in [(0.5, 0.1), (-2.9, -1.2), (3.0, 1.5)] {
        let (y2, p2) = yaw_pitch(look_rotation(y, p));
        assert!((y2 - y).abs() < 1e-9 && (p2 - p).abs() < 1e-9, "{y} {p}");
    }
}

#[test]
fn a_well_formed_view_is_taken_and_live_has_no_time() {
    let Checked::View(v) = checked("").unwrap() else {
        panic!()
    };
    assert_eq!(v.pose.translation, DVec3::new(1.0, 2.0, 3.0));
    assert_eq!((v.time_ns, v.moving, v.fov_deg), (None, false, 90.0));
    let Checked::View(v) = checked(r#"{"time_s": 12.5}"#).unwrap() else {
        panic!()
    };
    assert_eq!(v.time_ns, Some(12_500_000_000));
    assert_eq!(
        check_message(
            r#"{"type":"snapshot"}"#,
            &ViewerLimits::default(),
            Some(window())
        ),
        Ok(Checked::Snapshot)
    );
}

/// Each way a message can be wrong is named.
#[test]
fn malformed_and_impossible_views_are_refused_by_name() {
    let cases = [
        (r#"{"position": [1e5, 0, 0]}"#, "from the origin"),
        (r#"{"pitch": 1.6}"#, "pitch"),
        (r#"{"fov_deg": 9.9}"#, "field of view"),
        (r#"{"fov_deg": 150.1}"#, "field of view"),
        (r#"{"time_s": 8.9}"#, "outside the model's window"),
        (r#"{"time_s": 15.1}"#, "outside the model's window"),
        (r#"{"time_s": -1}"#, "not a time"),
        (r#"{"zoom": 2}"#, "unknown field"),
        (r#"{"position": [1, 2]}"#, "not a message"),
        (r#"{"projection": "fisheye"}"#, "unknown variant"),
    ];
    for (extra, why) in cases {
        let e = checked(extra).unwrap_err();
        assert!(e.contains(why), "{extra}: {e}");
    }
    // within the slack of the window (1 s), its ends included: clamped to its edge
    for (t, at) in [(14.9, 14), (15.0, 14), (9.0, 10), (9.5, 10), (10.5, 10)] {
        let Checked::View(v) = checked(&format!(r#"{{"time_s": {t}}}"#)).unwrap() else {
            panic!()
        };
        let want = if t == 10.5 {
            10_500_000_000
        } else {
            at * 1_000_000_000
        };
        assert_eq!(v.time_ns, Some(want), "{t}");
    }
    let l = ViewerLimits::default();
    for (text, why) in [
        ("{", "not a message"),
        (r#"{"type":"teleport"}"#, "unknown variant"),
        ("[]", "not a message"),
    ] {
        let e = check_message(text, &l, Some(window())).unwrap_err();
        assert!(e.contains(why), "{text}: {e}");
    }
    // no JSON number is infinite or NaN: the parser refuses them before any check
    let inf = view_json("").replace("\"yaw\":0.5", "\"yaw\":-1e999");
    assert!(inf.contains("1e999"));
    let e = check_message(&inf, &l, Some(window())).unwrap_err();
    assert!(
        e.contains("not a message") && e.contains("out of range"),
        "{e}"
    );
    for nan in ["NaN", "Infinity"] {
        let t = view_json("").replace("\"yaw\":0.5", &format!("\"yaw\":{nan}"));
        assert!(check_message(&t, &l, Some(window())).is_err(), "{t}");
    }
    let long = " ".repeat(l.max_message_bytes + 1);
    assert!(check_message(&long, &l, None)
        .unwrap_err()
        .contains("bytes"));
    // exactly at the bound the message is read (and refused for what it is)
    let at = " ".repeat(l.max_message_bytes);
    assert!(check_message(&at, &l, None)
        .unwrap_err()
        .contains("not a message"));
    // a time before the node has said its window
    let e = check_message(&view_json(r#"{"time_s": 12}"#), &l, None).unwrap_err();
    assert!(e.contains("no model yet"), "{e}");
}

/// The field of view's bounds themselves are allowed.
#[test]
fn the_field_of_view_s_bounds_are_inside() {
    for fov in [FOV_RANGE.0, FOV_RANGE.1] {
        assert!(
            checked(&format!(r#"{{"fov_deg": {fov}}}"#)).is_ok(),
            "{fov}"
        );
    }
    assert!(checked(r#"{"pitch": 1.5707963267948966}"#).is_ok());
    // exactly at the distance bound
    assert!(checked(r#"{"position": [10000, 0, 0]}"#).is_ok());
    // time 0 is a time on the cameras' clock (this window starts later)
    let e = checked(r#"{"time_s": 0}"#).unwrap_err();
    assert!(e.contains("outside the model's window"), "{e}");
}

fn view(moving: bool) -> View {
    View {
        pose: Pose::IDENTITY,
        fov_deg: 90.0,
        projection: Projection::Pinhole,
        time_ns: None,
        moving,
    }
}

/// A moving view gets drafts, one at a time; once it rests, one full render; while the
/// model trains, the resting view again after the refresh period, not before.
#[test]
fn a_session_drafts_while_moving_and_renders_full_once_at_rest() {
    let l = ViewerLimits::default();
    let t0 = Instant::now();
    let mut s = ViewSession::new(t0, &l);
    assert_eq!(s.next(t0, 1, &l), None, "no view yet");
    s.apply(Checked::View(view(true)));
    let (q, _) = s.next(t0, 1, &l).unwrap();
    assert_eq!(q, Quality::Draft);
    s.sent(1, q, t0);
    s.apply(Checked::View(view(true)));
    assert_eq!(s.next(t0, 1, &l), None, "one render in flight");
    assert!(!s.answered(99, 1, true, t0), "another id");
    assert!(s.answered(1, 1, true, t0));
    // the newer view, still moving
    let (q, _) = s.next(t0, 1, &l).unwrap();
    assert_eq!(q, Quality::Draft);
    s.sent(2, q, t0);
    assert!(s.answered(2, 1, true, t0));
    assert_eq!(s.next(t0, 1, &l), None, "shown what it asked for");
    s.apply(Checked::View(view(false)));
    let (q, _) = s.next(t0, 1, &l).unwrap();
    assert_eq!(q, Quality::Full);
    s.sent(3, q, t0);
    assert!(s.answered(3, 1, true, t0));
    assert_eq!(s.next(t0, 1, &l), None, "at rest and shown");
    let just_before = t0 + l.refresh - Duration::from_millis(1);
    assert_eq!(s.next(just_before, 2, &l), None, "not before the refresh");
    assert_eq!(
        s.next(t0 + l.refresh, 1, &l),
        None,
        "the model has not moved on"
    );
    assert_eq!(
        s.next(t0 + l.refresh, 2, &l).map(|(q, _)| q),
        Some(Quality::Full)
    );
}

/// A resting page's first image is a draft, and the full size of the same view follows
/// without another message; then nothing until something changes.
#[test]
fn a_resting_page_gets_a_draft_then_the_full_size() {
    let l = ViewerLimits::default();
    let t0 = Instant::now();
    let mut s = ViewSession::new(t0, &l);
    s.apply(Checked::View(view(false)));
    let (q, _) = s.next(t0, 1, &l).unwrap();
    assert_eq!(q, Quality::Draft);
    s.sent(1, q, t0);
    assert!(s.answered(1, 1, true, t0));
    let (q, _) = s.next(t0, 1, &l).unwrap();
    assert_eq!(q, Quality::Full, "the full size of the same view");
    s.sent(2, q, t0);
    assert!(s.answered(2, 1, true, t0));
    assert_eq!(s.next(t0, 1, &l), None);
}

/// A reply that never comes holds the page up for the reply timeout only; a late reply is
/// not shown.
#[test]
fn a_lost_reply_is_given_up_after_the_timeout() {
    let l = ViewerLimits::default();
    let t0 = Instant::now();
    let mut s = ViewSession::new(t0, &l);
    s.apply(Checked::View(view(false)));
    s.sent(1, Quality::Full, t0);
    let almost = t0 + l.reply_timeout - Duration::from_millis(1);
    assert_eq!(s.next(almost, 1, &l), None);
    assert_eq!(s.timed_out, 0);
    let (q, _) = s.next(t0 + l.reply_timeout, 1, &l).unwrap();
    assert_eq!(
        (q, s.timed_out),
        (Quality::Draft, 1),
        "nothing shown yet: a draft"
    );
    s.sent(2, q, t0 + l.reply_timeout);
    assert!(
        !s.answered(1, 1, true, t0 + l.reply_timeout),
        "the late reply"
    );
    assert!(s.answered(2, 1, true, t0 + l.reply_timeout));
}

/// A snapshot is rendered before anything else, once, and does not count as shown.
#[test]
fn a_snapshot_comes_first_and_once() {
    let l = ViewerLimits::default();
    let t0 = Instant::now();
    let mut s = ViewSession::new(t0, &l);
    s.apply(Checked::View(view(true)));
    s.apply(Checked::Snapshot);
    let (q, _) = s.next(t0, 1, &l).unwrap();
    assert_eq!(q, Quality::Snapshot);
    s.sent(1, q, t0);
    assert!(s.answered(1, 1, true, t0));
    assert_eq!(s.next(t0, 1, &l).map(|(q, _)| q), Some(Quality::Draft));
}

/// A page may send `burst` messages at once and `messages_per_s` after that.
#[test]
fn a_page_s_messages_are_held_to_its_rate() {
    let l = ViewerLimits {
        messages_per_s: 10.0,
        burst: 3.0,
        ..Default::default()
    };
    let t0 = Instant::now();
    let mut s = ViewSession::new(t0, &l);
    let admitted = (0..5).filter(|_| s.admit(t0, &l)).count();
    assert_eq!(admitted, 3);
    assert!(!s.admit(t0 + Duration::from_millis(99), &l));
    assert!(s.admit(t0 + Duration::from_millis(201), &l));
    // a long pause refills only up to the burst
    let later = t0 + Duration::from_secs(60);
    assert_eq!((0..5).filter(|_| s.admit(later, &l)).count(), 3);
}

/// Intrinsics follow the field of view (a centred principal point in the ROS
/// convention); a panorama is 2:1 with no intrinsics; the newest frame's time for a
/// live view, the view's own otherwise.
#[test]
fn render_requests_say_the_view_s_projection_size_and_time() {
    let l = ViewerLimits::default();
    let w = window();
    let mut moved = view(true);
    moved.pose = Pose {
        rotation: look_rotation(0.7, -0.2),
        translation: DVec3::new(3.0, -4.0, 1.5),
    };
    let r = render_request(7, &moved, Quality::Draft, w, &l);
    assert_eq!((r.id, r.width, r.height), (7, 512, 256));
    let back = r.pose.to_pose().unwrap();
    assert!(back.translation.distance(moved.pose.translation) < 1e-12);
    assert!(back.rotation.dot(moved.pose.rotation).abs() > 1.0 - 1e-12);
    assert_eq!((r.image_format.as_str(), r.jpeg_quality), ("jpeg", 70));
    assert_eq!(
        r.deadline_ms, 500,
        "a draft gives up early: the view moves on"
    );
    assert!((r.fx - 256.0).abs() < 1e-9 && (r.fy - 256.0).abs() < 1e-9);
    assert_eq!((r.cx, r.cy), (255.5, 127.5));
    assert_eq!(r.scene_time.to_nanos(), w.end_ns);
    let mut v = view(false);
    v.fov_deg = 60.0;
    v.time_ns = Some(11_000_000_000);
    let r = render_request(8, &v, Quality::Full, w, &l);
    assert_eq!((r.width, r.height, r.jpeg_quality), (1024, 512, 90));
    assert_eq!(r.deadline_ms, 3000);
    assert!((r.fx - 512.0 / 30f64.to_radians().tan()).abs() < 1e-9);
    assert_eq!(r.scene_time.to_nanos(), 11_000_000_000);
    v.projection = Projection::Equirectangular;
    let r = render_request(9, &v, Quality::Snapshot, w, &l);
    assert_eq!(r.projection, RenderRequest::PROJECTION_EQUIRECTANGULAR);
    assert_eq!(
        (r.width, r.height, r.image_format.as_str()),
        (1024, 512, "png")
    );
    assert_eq!(r.fx, 0.0);
}

fn reply(id: u64, status: u8) -> RenderResult {
    RenderResult {
        id,
        status,
        model_step: 5,
        message: if status == 0 {
            String::new()
        } else {
            "busy".into()
        },
        compressed_image: CompressedImage {
            format: "jpeg".into(),
            data: vec![0xff, 0xd8, id as u8],
            ..Default::default()
        },
        ..Default::default()
    }
}

fn view_text(moving: bool) -> String {
    view_json(&format!(r#"{{"moving": {moving}}}"#))
}

/// Replies reach the page whose render they are; other clients' replies on the shared
/// topic and replies after a page left are ignored; refusals become error messages.
#[test]
fn the_hub_routes_replies_to_their_pages() {
    let t0 = Instant::now();
    let mut hub = ViewerHub::new(ViewerLimits::default(), 1 << 40);
    let (a, b) = (hub.join(t0).unwrap(), hub.join(t0).unwrap());
    hub.message(a, &view_text(false), t0);
    hub.message(b, &view_text(true), t0);
    assert!(hub.due(t0).is_empty(), "no model yet");
    // a window before the first step: still nothing to render
    let mut early = window();
    early.step = 0;
    hub.set_status(Some(early), r#"{"type":"status"}"#.into());
    assert!(hub.due(t0).is_empty(), "no step yet");
    hub.set_status(Some(window()), r#"{"type":"status"}"#.into());
    let reqs = hub.due(t0);
    assert_eq!(reqs.len(), 2);
    assert!(reqs.iter().all(|r| r.id >= 1 << 40));
    assert!(hub.due(t0).is_empty(), "one in flight per page");
    let (ra, rb) = (&reqs[0], &reqs[1]);
    // a page's first image is a draft, resting or not
    assert_eq!((ra.width, rb.width), (512, 512));
    hub.result(&reply(3, 0), t0); // another client's
    hub.result(&reply(ra.id, 0), t0);
    hub.result(&reply(rb.id, RenderResult::STATUS_BUSY), t0);
    let out_a = hub.take_outgoing(a).unwrap();
    let out_b = hub.take_outgoing(b).unwrap();
    // the two status texts, then the render
    assert_eq!(out_a.len(), 3, "{out_a:?}");
    let Outgoing::Binary(m) = &out_a[2] else {
        panic!("{out_a:?}")
    };
    assert_eq!(m[0], FRAME_KIND_RENDER);
    let hl = u32::from_le_bytes([m[1], m[2], m[3], m[4]]) as usize;
    let h: serde_json::Value = serde_json::from_slice(&m[5..5 + hl]).unwrap();
    assert_eq!(
        (h["id"].as_u64(), h["quality"].as_str()),
        (Some(ra.id), Some("draft"))
    );
    assert_eq!(&m[5 + hl..], &[0xff, 0xd8, ra.id as u8]);
    assert!(matches!(&out_b[2], Outgoing::Text(t) if t.contains("render refused: busy")));
    // the refused page asks again after a pause, not at once
    hub.message(a, &view_text(true), t0);
    let r = hub.due(t0);
    assert_eq!(r.len(), 1);
    let later = t0 + RETRY_AFTER;
    let again = hub.due(later);
    assert_eq!((again.len(), again[0].width), (1, 512));
    // a page that left: its reply goes nowhere, and it gets no requests
    hub.leave(a);
    hub.result(&reply(r[0].id, 0), t0);
    assert_eq!(hub.take_outgoing(a), None);
    assert_eq!(hub.clients(), 1);
}

/// A render given up after the reply timeout is forgotten when the next one goes out: its
/// late reply reaches no page, and nothing of it is kept.
#[test]
fn a_given_up_render_is_forgotten() {
    let t0 = Instant::now();
    let l = ViewerLimits::default();
    let timeout = l.reply_timeout;
    let mut hub = ViewerHub::new(l, 0);
    hub.set_status(Some(window()), "s".into());
    let a = hub.join(t0).unwrap();
    hub.message(a, &view_text(false), t0);
    let first = hub.due(t0)[0].id;
    let later = t0 + timeout;
    let second = hub.due(later)[0].id;
    assert_ne!(first, second);
    assert_eq!(hub.clients[&a].pending.len(), 1);
    assert_eq!(hub.owner.len(), 1);
    hub.take_outgoing(a);
    hub.result(&reply(first, 0), later);
    assert_eq!(
        hub.take_outgoing(a).unwrap(),
        [],
        "the late reply is not shown"
    );
    hub.result(&reply(second, 0), later);
    assert_eq!(hub.take_outgoing(a).unwrap().len(), 1);
    assert!(hub.owner.is_empty() && hub.clients[&a].pending.is_empty());
}

/// At most `max_clients` pages; a new page is sent the rig, the status and the cloud.
#[test]
fn pages_are_bounded_and_start_with_the_latest_state() {
    let t0 = Instant::now();
    let l = ViewerLimits {
        max_clients: 2,
        ..Default::default()
    };
    let mut hub = ViewerHub::new(l, 0);
    hub.set_rig("rig".into());
    hub.set_status(None, "status".into());
    hub.set_cloud(vec![FRAME_KIND_CLOUD]);
    let a = hub.join(t0).unwrap();
    let _b = hub.join(t0).unwrap();
    assert_eq!(hub.join(t0), Err(Full(2)));
    let out = hub.take_outgoing(a).unwrap();
    assert_eq!(
        out,
        [
            Outgoing::Text("rig".into()),
            Outgoing::Text("status".into()),
            Outgoing::Binary(vec![FRAME_KIND_CLOUD])
        ]
    );
    hub.leave(a);
    assert!(hub.join(t0).is_ok(), "a place freed");
}

/// A malformed message and one over the rate are answered with an error; the page's next
/// good message is taken.
#[test]
fn refused_messages_are_answered_and_the_page_goes_on() {
    let t0 = Instant::now();
    let l = ViewerLimits {
        burst: 2.0,
        messages_per_s: 1.0,
        ..Default::default()
    };
    let mut hub = ViewerHub::new(l, 0);
    hub.set_status(Some(window()), "s".into());
    let a = hub.join(t0).unwrap();
    hub.take_outgoing(a);
    hub.message(a, "{\"type\": 3}", t0);
    hub.message(a, &view_text(false), t0);
    hub.message(a, &view_text(false), t0);
    hub.message(a, &view_text(false), t0);
    let out = hub.take_outgoing(a).unwrap();
    assert_eq!(out.len(), 2, "{out:?}");
    assert!(
        matches!(&out[0], Outgoing::Text(t) if t.contains("\"error\"") && t.contains("not a message"))
    );
    assert!(matches!(&out[1], Outgoing::Text(t) if t.contains("messages per second")));
    assert_eq!(hub.refused(a), 3);
    assert_eq!(hub.due(t0).len(), 1, "the good view was taken");
}

/// A page that does not read keeps only the newest render and a bounded queue.
#[test]
fn a_page_that_does_not_read_holds_a_bounded_queue() {
    let t0 = Instant::now();
    let l = ViewerLimits {
        max_queued: 5,
        ..Default::default()
    };
    let mut hub = ViewerHub::new(l, 0);
    let a = hub.join(t0).unwrap();
    for k in 0..20 {
        hub.set_status(Some(window()), format!("s{k}"));
    }
    let mut ids = Vec::new();
    for k in 0..3 {
        hub.message(a, &view_json(&format!(r#"{{"yaw": {k}}}"#)), t0);
        let r = hub.due(t0);
        ids.push(r[0].id);
        hub.result(&reply(r[0].id, 0), t0);
    }
    let out = hub.take_outgoing(a).unwrap();
    assert_eq!(out.len(), 5);
    let renders: Vec<&Outgoing> = out.iter().filter(|o| is_render(o)).collect();
    assert_eq!(renders.len(), 1, "only the newest render waits");
    let Outgoing::Binary(m) = renders[0] else {
        unreachable!()
    };
    assert_eq!(*m.last().unwrap(), ids[2] as u8);
}

fn cloud(points: &[[f32; 3]], rgb: u32) -> PointCloud2 {
    let mut data = Vec::new();
    for p in points {
        for v in [p[0], p[1], p[2], f32::from_bits(rgb), 1.0] {
            data.extend_from_slice(&v.to_le_bytes());
        }
    }
    let field = |name: &str, offset: u32| PointField {
        name: name.into(),
        offset,
        datatype: PointField::FLOAT32,
        count: 1,
    };
    PointCloud2 {
        height: 1,
        width: points.len() as u32,
        fields: vec![
            field("x", 0),
            field("y", 4),
            field("z", 8),
            field("rgb", 12),
            field("opacity", 16),
        ],
        point_step: 20,
        row_step: 20 * points.len() as u32,
        data,
        is_dense: true,
        ..Default::default()
    }
}

/// The cloud of `nodes::cloud` is read point by point, subsampled to the bound, its
/// colours unpacked; a cloud without coordinates or shorter than it says is refused.
#[test]
fn the_cloud_message_carries_subsampled_centres_and_colours() {
    let pts: Vec<[f32; 3]> = (0..10).map(|k| [k as f32, -(k as f32), 0.5]).collect();
    let m = cloud_message(&cloud(&pts, 0x00ff8001), 4).unwrap();
    assert_eq!(m[0], FRAME_KIND_CLOUD);
    let hl = u32::from_le_bytes([m[1], m[2], m[3], m[4]]) as usize;
    let h: serde_json::Value = serde_json::from_slice(&m[5..5 + hl]).unwrap();
    // every third point: 0, 3, 6, 9
    assert_eq!(
        (h["points"].as_u64(), h["of"].as_u64()),
        (Some(4), Some(10))
    );
    let body = &m[5 + hl..];
    assert_eq!(body.len(), 4 * 15);
    let p1 = &body[15..30];
    let x = f32::from_le_bytes([p1[0], p1[1], p1[2], p1[3]]);
    let y = f32::from_le_bytes([p1[4], p1[5], p1[6], p1[7]]);
    assert_eq!((x, y), (3.0, -3.0));
    assert_eq!(&p1[12..15], &[0xff, 0x80, 0x01]);
    let mut short = cloud(&pts, 0);
    short.data.truncate(100);
    assert!(cloud_message(&short, 4)
        .unwrap_err()
        .contains("not readable"));
    let mut no_x = cloud(&pts, 0);
    no_x.fields.remove(0);
    assert!(cloud_message(&no_x, 4).unwrap_err().contains("\"x\""));
}

/// The rig for the page: each camera and bridge with its place and heading (yaw, pitch of
/// its forward axis), the bridges naming their cameras.
#[test]
fn the_rig_message_places_cameras_and_bridges() {
    use crate::bridge::BridgePose;
    use crate::method::RigGeometry;
    let cam = |x: f64, yaw: f64| Pose {
        rotation: look_rotation(yaw, 0.0),
        translation: DVec3::new(x, 1.0, 2.5),
    };
    let rig = RigGeometry {
        poses: vec![cam(0.0, 0.0), cam(10.0, 1.0)],
        erp: crate::geometry::Erp::new(256, 128),
        camera_height_m: Some(2.5),
        bridges: vec![BridgePose {
            segment: 0,
            index: 0,
            fraction: 0.25,
            pose: cam(2.5, 0.25),
            endpoints: [0, 1],
        }],
    };
    let v: serde_json::Value = serde_json::from_str(&rig_message(&rig)).unwrap();
    assert_eq!(v["type"], "rig");
    let c = &v["cameras"];
    assert_eq!(c.as_array().unwrap().len(), 2);
    assert_eq!(
        (c[0]["name"].as_str(), c[1]["name"].as_str()),
        (Some("cam0"), Some("cam1"))
    );
    assert_eq!(c[1]["position"], serde_json::json!([10.0, 1.0, 2.5]));
    assert!((c[1]["yaw"].as_f64().unwrap() - 1.0).abs() < 1e-12);
    assert!(c[1]["pitch"].as_f64().unwrap().abs() < 1e-12);
    let b = &v["bridges"][0];
    assert_eq!(b["between"], serde_json::json!([0, 1]));
    assert_eq!(b["fraction"], 0.25);
    assert_eq!(b["position"], serde_json::json!([2.5, 1.0, 2.5]));
    assert!((b["yaw"].as_f64().unwrap() - 0.25).abs() < 1e-12);
    assert_eq!(b["name"], "0–1 0.25");
}

/// The status for the page: the node's figures, its window in seconds, the measured rate,
/// the live scores when given and the pages open; the window a page may ask for.
#[test]
fn the_status_message_and_the_model_window() {
    use crate::msgs::stitch4d::ReconStatus;
    let s = ReconStatus {
        step: 42,
        gaussians: 7,
        frames_trained: 3,
        frames_received: 4,
        window_start: Time::from_nanos(10_500_000_000),
        window_end: Time::from_nanos(12_250_000_000),
        model_p50_ms: 1.5,
        renders_failed: 2,
        ..Default::default()
    };
    let psnr = LivePsnr {
        trajectory_db: 21.0,
        seen_db: 23.5,
        at_s: 80.0,
    };
    let v: serde_json::Value =
        serde_json::from_str(&status_message(&s, 9.5, Some(psnr), 2)).unwrap();
    assert_eq!(v["type"], "status");
    assert_eq!(
        (v["step"].as_u64(), v["gaussians"].as_u64()),
        (Some(42), Some(7))
    );
    assert_eq!(
        (v["window_start_s"].as_f64(), v["window_end_s"].as_f64()),
        (Some(10.5), Some(12.25))
    );
    assert_eq!(
        (v["steps_per_s"].as_f64(), v["pages"].as_u64()),
        (Some(9.5), Some(2))
    );
    assert_eq!(v["live_psnr"]["seen_db"], 23.5);
    assert_eq!(
        (v["model_p50_ms"].as_f64(), v["renders_failed"].as_u64()),
        (Some(1.5), Some(2))
    );
    let none: serde_json::Value = serde_json::from_str(&status_message(&s, 0.0, None, 0)).unwrap();
    assert!(none["live_psnr"].is_null());
    assert_eq!(
        model_window(&s),
        Some(ModelWindow {
            start_ns: 10_500_000_000,
            end_ns: 12_250_000_000,
            step: 42
        })
    );
    // a window of one frame is a window
    let mut one = s.clone();
    one.window_start = one.window_end.clone();
    assert_eq!(model_window(&one).map(|w| w.start_ns), Some(12_250_000_000));
    // before the first frame, or backwards: none
    let mut empty = s.clone();
    empty.window_end = Time::from_nanos(0);
    empty.window_start = Time::from_nanos(0);
    assert_eq!(model_window(&empty), None);
    let mut backwards = s.clone();
    backwards.window_end = Time::from_nanos(10_000_000_000);
    assert_eq!(model_window(&backwards), None);
}

/// A cloud whose points are exactly as long as its fields is read; big-endian data and a
/// point step shorter than its fields are refused.
#[test]
fn cloud_layouts_are_checked() {
    let pts = [[1.0f32, 2.0, 3.0], [4.0, 5.0, 6.0]];
    let mut xyz = cloud(&pts, 0);
    // x, y, z only, 12 bytes a point
    xyz.fields.truncate(3);
    xyz.point_step = 12;
    xyz.data = pts.iter().flatten().flat_map(|v| v.to_le_bytes()).collect();
    let m = cloud_message(&xyz, 10).unwrap();
    let hl = u32::from_le_bytes([m[1], m[2], m[3], m[4]]) as usize;
    let body = &m[5 + hl..];
    assert_eq!(body.len(), 2 * 15);
    assert_eq!(&body[12..15], &[0x80, 0x80, 0x80], "grey without colours");
    let y1 = f32::from_le_bytes([body[19], body[20], body[21], body[22]]);
    assert_eq!(y1, 5.0);
    let mut short = xyz.clone();
    short.point_step = 11;
    assert!(cloud_message(&short, 10)
        .unwrap_err()
        .contains("not readable"));
    let mut big = xyz.clone();
    big.is_bigendian = true;
    assert!(cloud_message(&big, 10)
        .unwrap_err()
        .contains("not readable"));
}
