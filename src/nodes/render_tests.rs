//! Render serving against a hand-made model: what it renders (a red Gaussian ahead of the
//! camera appears where projection puts it, in pinhole and equirectangular renders, with
//! depth), and how it refuses (every invalid field named, no model, time out of range,
//! queue full, deadline passed).

use super::render::*;
use crate::msgs::builtin_interfaces::Time;
use crate::msgs::convert::image_to_f32;
use crate::msgs::geometry_msgs::{Point, Pose as PoseMsg, Quaternion};
use crate::msgs::stitch4d::{RenderRequest, RenderResult};
use crate::recon::{Snapshot, SnapshotCell, TimeMap, TrainedModel};
use crate::splat::{Appearance, CpuBackend, Gaussian, Gaussians};
use std::time::{Duration, Instant};

const S: i64 = 1_000_000_000;

/// One opaque red Gaussian 5 m ahead of the origin (body +x), scale 0.3 m, on a model
/// covering scene time [100 s, 110 s] (model time [0, 1]).
fn snapshot(model: bool) -> SnapshotCell {
    snapshot_over(model, (0.0, 1.0))
}

/// [`snapshot`] with the model spanning `range` in model time.
fn snapshot_over(model: bool, range: (f32, f32)) -> SnapshotCell {
    let mut g = Gaussians::<f32>::new(Appearance::Lite, false);
    g.push(&Gaussian::isotropic(
        [5.0, 0.0, 0.0],
        0.3,
        6.0,
        &[1.0, 0.0, 0.0],
    ));
    SnapshotCell::new(Snapshot {
        step: 42,
        time_range: Some(range),
        frames: 10,
        model: model.then_some(TrainedModel::Joint(g)),
    })
}

fn server(model: bool, limits: RenderLimits) -> RenderServer<CpuBackend<f32>> {
    let tm = TimeMap::clip(100 * S, 110 * S);
    RenderServer::new(
        snapshot(model),
        fixed_time_map(tm),
        CpuBackend::new(),
        limits,
    )
    .unwrap()
}

/// A pinhole request at the origin looking along +x (identity pose), 32×24, f = 20,
/// centred principal point in the ROS convention, scene time 105 s.
fn pinhole() -> RenderRequest {
    RenderRequest {
        id: 1,
        scene_time: Time::from_nanos(105 * S as u64),
        pose: PoseMsg {
            position: Point::default(),
            orientation: Quaternion {
                x: 0.0,
                y: 0.0,
                z: 0.0,
                w: 1.0,
            },
        },
        projection: RenderRequest::PROJECTION_PINHOLE,
        width: 32,
        height: 24,
        fx: 20.0,
        fy: 20.0,
        cx: 15.5,
        cy: 11.5,
        want_depth: true,
        deadline_ms: 0,
        image_format: String::new(),
        jpeg_quality: 0,
    }
}

fn ok(r: &RenderResult) {
    assert_eq!(r.status, RenderResult::STATUS_OK, "{}", r.message);
}

#[test]
fn a_gaussian_ahead_renders_red_at_the_principal_point_with_its_depth() {
    let mut s = server(true, RenderLimits::default());
    let r = s.serve(pinhole(), Instant::now());
    ok(&r);
    assert_eq!(
        (r.image.width, r.image.height, r.image.encoding.as_str()),
        (32, 24, "rgb8")
    );
    assert_eq!(r.model_step, 42);
    assert_eq!(r.id, 1);
    let img = image_to_f32(&r.image).unwrap();
    // Pixel (15, 11)/(16, 12) straddle the centre: red; a corner: black background.
    let c = img.get(16, 12, 0);
    // (σ ≈ 1.2 px at 5 m, pixel centres 0.5 px off the principal point in x and y)
    assert!(c > 0.7 && img.get(16, 12, 1) < 0.05, "centre {c}");
    assert!(img.get(0, 0, 0) < 0.05, "corner must be background");
    let d = image_to_f32(&r.depth).unwrap();
    let z = d.get(16, 12, 0);
    assert!(
        (z - 5.0).abs() < 0.35,
        "depth at centre {z}, the Gaussian is 5 m ahead"
    );
    // Turned around (yaw 180°) it sees nothing.
    let mut back = pinhole();
    back.pose.orientation = Quaternion {
        x: 0.0,
        y: 0.0,
        z: 1.0,
        w: 0.0,
    };
    let r = s.serve(back, Instant::now());
    ok(&r);
    let img = image_to_f32(&r.image).unwrap();
    assert!(
        img.data.iter().all(|&v| v < 0.05),
        "behind the camera nothing may show"
    );
}

#[test]
fn the_principal_point_convention_is_ros() {
    // Shift cx by +4 px: the red blob moves 4 px right (ROS cx = centre − 0.5).
    let mut s = server(true, RenderLimits::default());
    let mut req = pinhole();
    req.cx += 4.0;
    let img = image_to_f32(&s.serve(req, Instant::now()).image).unwrap();
    let row: Vec<f32> = (0..32)
        .map(|x| img.get(x, 12, 0) - img.get(x, 12, 1))
        .collect();
    let (mut m, mut w) = (0.0f64, 0.0f64);
    for (x, v) in row.iter().enumerate() {
        m += (x as f64 + 0.5) * *v as f64;
        w += *v as f64;
    }
    let centroid = m / w;
    assert!(
        (centroid - 20.0).abs() < 0.5,
        "blob centroid x {centroid}, expected 20 (16 + 4)"
    );
}

#[test]
fn an_equirectangular_render_puts_the_gaussian_at_the_centre_column() {
    let mut s = server(true, RenderLimits::default());
    let mut req = pinhole();
    req.projection = RenderRequest::PROJECTION_EQUIRECTANGULAR;
    req.width = 64;
    req.height = 32;
    let r = s.serve(req, Instant::now());
    ok(&r);
    let img = image_to_f32(&r.image).unwrap();
    // Body +x is the centre column (φ = 0 at u = W/2), the horizon the middle row.
    assert!(
        img.get(32, 16, 0) > 0.5 || img.get(31, 15, 0) > 0.5,
        "centre must be red"
    );
    assert!(
        img.get(0, 16, 0) < 0.05,
        "the back (u = 0) must be background"
    );
    let d = image_to_f32(&r.depth).unwrap();
    let range = d.get(32, 16, 0).max(d.get(31, 15, 0));
    assert!((range - 5.0).abs() < 0.5, "range {range}");
}

#[test]
fn invalid_requests_are_refused_naming_the_field() {
    let mut s = server(true, RenderLimits::default());
    type Mutation = Box<dyn Fn(&mut RenderRequest)>;
    let cases: Vec<(&str, Mutation)> = vec![
        ("width and height", Box::new(|r| r.width = 0)),
        ("exceeds the limits", Box::new(|r| r.width = 100_000)),
        ("pose.position", Box::new(|r| r.pose.position.x = f64::NAN)),
        ("unit quaternion", Box::new(|r| r.pose.orientation.w = 2.0)),
        (
            "unit quaternion",
            Box::new(|r| r.pose.orientation.x = f64::INFINITY),
        ),
        ("focal lengths", Box::new(|r| r.fx = 0.0)),
        ("focal lengths", Box::new(|r| r.fy = f64::NAN)),
        ("principal point", Box::new(|r| r.cx = 1e9)),
        ("projection 7", Box::new(|r| r.projection = 7)),
        (
            "twice the height",
            Box::new(|r| {
                r.projection = RenderRequest::PROJECTION_EQUIRECTANGULAR;
                r.width = 50;
                r.height = 32;
            }),
        ),
    ];
    for (what, mutate) in cases {
        let mut req = pinhole();
        mutate(&mut req);
        let r = s
            .submit(req, Instant::now())
            .expect("invalid requests are answered at once");
        assert_eq!(
            r.status,
            RenderResult::STATUS_INVALID_REQUEST,
            "{what}: {}",
            r.message
        );
        assert!(r.message.contains(what), "{what}: {}", r.message);
        assert!(r.image.data.is_empty());
    }
    assert_eq!(s.queued(), 0, "invalid requests take no queue slot");
    assert_eq!(s.counts().invalid, 10);
}

#[test]
fn no_model_and_times_outside_the_model_are_refused() {
    let mut s = server(false, RenderLimits::default());
    let r = s.serve(pinhole(), Instant::now());
    assert_eq!(r.status, RenderResult::STATUS_NO_MODEL, "{}", r.message);
    // counted as what it was
    assert_eq!((s.counts().no_model, s.counts().failed()), (1, 1));
    let mut s = server(true, RenderLimits::default());
    for sec in [50u64, 111, 10_000] {
        let mut req = pinhole();
        req.scene_time = Time::from_nanos(sec * S as u64);
        let r = s.serve(req, Instant::now());
        assert_eq!(
            r.status,
            RenderResult::STATUS_TIME_OUT_OF_RANGE,
            "{sec} s: {}",
            r.message
        );
        assert!(r.message.contains("[100.000, 110.000]"), "{}", r.message);
    }
    assert_eq!(s.counts().time_out_of_range, 3);
    // Within the 5 % margin (110.4 s) is served.
    let mut req = pinhole();
    req.scene_time = Time::from_nanos(110_400_000_000);
    ok(&s.serve(req, Instant::now()));
}

/// The margin is a fraction of the model's own time range, not of the clip's: a model
/// spanning model time [0.2, 0.6] (scene 102–106 s) takes 5 % of 0.4 = 0.02 (0.2 s) on
/// either side — 106.15 s and 101.85 s are served, 106.3 s and 101.7 s refused (an
/// unscaled margin of 0.05 would serve them).
#[test]
fn the_time_margin_scales_with_the_models_time_range() {
    let mut s = RenderServer::new(
        snapshot_over(true, (0.2, 0.6)),
        fixed_time_map(TimeMap::clip(100 * S, 110 * S)),
        CpuBackend::new(),
        RenderLimits::default(),
    )
    .unwrap();
    let at = |ms: u64| {
        let mut req = pinhole();
        req.scene_time = Time::from_nanos(ms * 1_000_000);
        req
    };
    for ms in [106_150, 101_850, 104_000] {
        ok(&s.serve(at(ms), Instant::now()));
    }
    for ms in [106_300, 101_700] {
        let r = s.serve(at(ms), Instant::now());
        assert_eq!(
            r.status,
            RenderResult::STATUS_TIME_OUT_OF_RANGE,
            "{ms} ms: {}",
            r.message
        );
        assert!(r.message.contains("[102.000, 106.000]"), "{}", r.message);
    }
}

/// `image_format` "jpeg" / "png": the reply carries the render compressed (the raw image
/// empty), PNG decodes to exactly the raw reply's pixels, JPEG close to them and smaller;
/// unknown formats and out-of-place qualities are refused naming the field, at submit.
#[test]
fn compressed_replies_carry_the_same_render() {
    use crate::msgs::convert::compressed_to_rgb;
    let mut s = server(true, RenderLimits::default());
    let raw = s.serve(pinhole(), Instant::now());
    ok(&raw);
    assert!(raw.compressed_image.data.is_empty());
    let raw_img = image_to_f32(&raw.image).unwrap();
    let ask = |s: &mut RenderServer<CpuBackend<f32>>, fmt: &str, q: u8| {
        let mut req = pinhole();
        req.image_format = fmt.into();
        req.jpeg_quality = q;
        s.serve(req, Instant::now())
    };
    let png = ask(&mut s, "png", 0);
    ok(&png);
    assert!(png.image.data.is_empty() && png.image.width == 0);
    assert_eq!(png.compressed_image.format, "rgb8; png compressed rgb8");
    assert_eq!(compressed_to_rgb(&png.compressed_image).unwrap(), raw_img);
    // depth stays raw beside a compressed colour image
    assert_eq!(png.depth.encoding, "32FC1");
    let jpg = ask(&mut s, "jpeg", 95);
    ok(&jpg);
    let back = compressed_to_rgb(&jpg.compressed_image).unwrap();
    let p = crate::metrics::psnr(&back, &raw_img).unwrap();
    assert!(p > 30.0, "jpeg at 95 vs raw: {p:.1} dB");
    assert!(jpg.compressed_image.data.len() < raw.image.data.len());
    for (fmt, q, field) in [
        ("webp", 0, "image_format"),
        ("png", 80, "jpeg_quality"),
        ("jpeg", 101, "jpeg_quality"),
    ] {
        let mut req = pinhole();
        req.image_format = fmt.into();
        req.jpeg_quality = q;
        let r = s.submit(req, Instant::now()).expect("refused at once");
        assert_eq!(r.status, RenderResult::STATUS_INVALID_REQUEST, "{fmt} {q}");
        assert!(r.message.contains(field), "{fmt} {q}: {}", r.message);
    }
}

#[test]
fn a_flood_is_bounded_by_the_queue_and_old_requests_miss_their_deadline() {
    let limits = RenderLimits {
        queue: 3,
        ..Default::default()
    };
    let mut s = server(true, limits);
    let now = Instant::now();
    let mut busy = 0;
    for id in 0..100 {
        let mut req = pinhole();
        req.id = id;
        if let Some(r) = s.submit(req, now) {
            assert_eq!(r.status, RenderResult::STATUS_BUSY);
            assert_eq!(r.id, id);
            busy += 1;
        }
    }
    assert_eq!((s.queued(), busy), (3, 97));
    let ids: Vec<u64> = std::iter::from_fn(|| s.serve_next())
        .map(|r| {
            ok(&r);
            r.id
        })
        .collect();
    assert_eq!(ids, [0, 1, 2], "served oldest first");
    // A request that arrived 3 s ago with a 1 s deadline is not rendered.
    let mut late = pinhole();
    late.deadline_ms = 1000;
    let arrived = Instant::now()
        .checked_sub(Duration::from_secs(3))
        .expect("the machine has been up for 3 s");
    let r = s.serve(late, arrived);
    assert_eq!(
        r.status,
        RenderResult::STATUS_DEADLINE_EXCEEDED,
        "{}",
        r.message
    );
    assert!(r.message.contains("deadline of 1000 ms"), "{}", r.message);
    let c = s.counts();
    assert_eq!((c.ok, c.busy), (3, 97));
    assert_eq!(c.deadline_exceeded, 1);
}

/// The edges of the node's bounds: a queue of N takes N requests and answers the N+1-th
/// BUSY; a request is rendered just inside its deadline and refused just past it (its own
/// `deadline_ms` and the node's default alike); a pose quaternion within the 1e-3 norm
/// tolerance either side of 1 is served, one just outside it refused naming the field.
#[test]
fn bounds_hold_at_their_edges() {
    let limits = RenderLimits {
        queue: 2,
        default_deadline_ms: 300,
        ..Default::default()
    };
    let mut s = server(true, limits);
    let now = Instant::now();
    assert!(s.submit(pinhole(), now).is_none());
    assert!(s.submit(pinhole(), now).is_none());
    let r = s
        .submit(pinhole(), now)
        .expect("the third is refused at once");
    assert_eq!(r.status, RenderResult::STATUS_BUSY, "{}", r.message);
    while s.serve_next().is_some() {}
    let ago = |ms: u64| {
        Instant::now()
            .checked_sub(Duration::from_millis(ms))
            .expect("the machine has been up for a second")
    };
    for (deadline, inside, past) in [(200u32, 100u64, 300u64), (0, 200, 400)] {
        let mut req = pinhole();
        req.deadline_ms = deadline;
        ok(&s.serve(req.clone(), ago(inside)));
        let r = s.serve(req, ago(past));
        assert_eq!(
            r.status,
            RenderResult::STATUS_DEADLINE_EXCEEDED,
            "deadline {deadline}: {}",
            r.message
        );
        assert!(r.waited_ms >= past as f64, "{}", r.waited_ms);
    }
    for (norm, served) in [
        (1.0009, true),
        (0.9991, true),
        (1.0011, false),
        (0.9989, false),
    ] {
        let mut req = pinhole();
        req.pose.orientation.w = norm;
        let r = s.serve(req, Instant::now());
        if served {
            ok(&r);
        } else {
            assert_eq!(
                r.status,
                RenderResult::STATUS_INVALID_REQUEST,
                "norm {norm}"
            );
            assert!(r.message.contains("unit quaternion"), "{}", r.message);
        }
    }
}

#[test]
fn bad_limits_are_refused() {
    let tm = TimeMap::clip(0, S);
    for l in [
        RenderLimits {
            queue: 0,
            ..Default::default()
        },
        RenderLimits {
            time_margin: f64::NAN,
            ..Default::default()
        },
        RenderLimits {
            budget_mb: 0,
            ..Default::default()
        },
    ] {
        assert!(RenderServer::new(
            snapshot(true),
            fixed_time_map(tm),
            CpuBackend::<f32>::new(),
            l
        )
        .is_err());
    }
}

#[test]
fn the_gpu_backend_serves_the_same_renders_as_the_cpu_reference() {
    let Some(ctx) = crate::gpu::shared_test_context() else {
        return;
    };
    let tm = TimeMap::clip(100 * S, 110 * S);
    let mut gpu = RenderServer::new(
        snapshot(true),
        fixed_time_map(tm),
        crate::gpu::GpuBackend::new(ctx),
        RenderLimits::default(),
    )
    .unwrap();
    let mut cpu = server(true, RenderLimits::default());
    let mut erp = pinhole();
    erp.projection = RenderRequest::PROJECTION_EQUIRECTANGULAR;
    erp.width = 64;
    erp.height = 32;
    for req in [pinhole(), erp] {
        let (g, c) = (
            gpu.serve(req.clone(), Instant::now()),
            cpu.serve(req, Instant::now()),
        );
        ok(&g);
        ok(&c);
        // rgb8 colour: equal up to one code value; depth (metres, float) within 1 mm.
        for (a, b, tol) in [
            (&g.image, &c.image, 1.5 / 255.0),
            (&g.depth, &c.depth, 1e-3),
        ] {
            let (a, b) = (image_to_f32(a).unwrap(), image_to_f32(b).unwrap());
            assert_eq!((a.width, a.height), (b.width, b.height));
            let worst = a
                .data
                .iter()
                .zip(&b.data)
                .map(|(x, y)| (x - y).abs())
                .fold(0.0f32, f32::max);
            assert!(worst <= tol, "max difference {worst} (tolerance {tol})");
        }
    }
}

/// A render in tiles is the render in one pass: every pixel sees the same rays (the crop's
/// principal point moved by its offset). Many Gaussians across the tile seams, a size that
/// is not a multiple of the tile, colour and depth compared pixel by pixel.
#[test]
fn a_render_in_tiles_is_the_render_in_one_pass() {
    use crate::geometry::{Pinhole, PinholeCamera, Pose};
    use crate::recon::model::render_options;
    use crate::splat::Backend;
    let mut g = Gaussians::<f32>::new(Appearance::Lite, false);
    let mut rng = crate::util::Rng::new(7);
    for _ in 0..400 {
        let p = [
            5.0 + 10.0 * rng.f64() as f32,
            -6.0 + 12.0 * rng.f64() as f32,
            -4.0 + 8.0 * rng.f64() as f32,
        ];
        let c = [rng.f64() as f32, rng.f64() as f32, rng.f64() as f32];
        g.push(&Gaussian::isotropic(
            p,
            0.05 + 0.4 * rng.f64() as f32,
            3.0,
            &c,
        ));
    }
    let (w, h) = (RENDER_TILE * 2 + 37, RENDER_TILE + 11);
    // the identity body pose looks along +x (the convention of the tests above)
    let cam = PinholeCamera {
        intrinsics: Pinhole {
            width: w,
            height: h,
            fx: 600.0,
            fy: 600.0,
            cx: w as f64 / 2.0,
            cy: h as f64 / 2.0 + 3.0,
        },
        pose: Pose::new(glam::DQuat::IDENTITY, glam::DVec3::ZERO),
    };
    let opts = render_options(Appearance::Lite);
    let mut b = CpuBackend::<f32>::new();
    let (rgb, depth) = render_tiled(&mut b, &g, &cam, 0.5, &opts, true).unwrap();
    let depth = depth.unwrap();
    let whole = b.forward(&g, &cam, 0.5, &opts).unwrap();
    let (mut worst_c, mut worst_d, mut covered) = (0i32, 0f32, 0usize);
    for i in 0..w * h {
        for c in 0..3 {
            let v = (whole.color[i * 3 + c].clamp(0.0, 1.0) * 255.0 + 0.5) as u8;
            worst_c = worst_c.max((v as i32 - rgb[i * 3 + c] as i32).abs());
        }
        let d = f32::from_le_bytes(depth[i * 4..i * 4 + 4].try_into().unwrap());
        let a = whole.alpha[i];
        // float rounding of the moved principal point: the opacity test may flip only
        // right at its threshold
        let edge = (a - crate::splat::MIN_SURFACE_ALPHA).abs() < 1e-4;
        if a >= crate::splat::MIN_SURFACE_ALPHA && !d.is_nan() {
            covered += 1;
            worst_d = worst_d.max((d - whole.depth[i] / a).abs());
        } else if !edge {
            assert!(
                d.is_nan() && a < crate::splat::MIN_SURFACE_ALPHA,
                "pixel {i}: depth {d} at opacity {a}"
            );
        }
    }
    assert!(
        covered > w * h / 10,
        "the Gaussians cover the seams: {covered} px"
    );
    eprintln!(
        "tiled vs one pass: colour {worst_c} levels, depth {worst_d} m, {covered} px covered"
    );
    assert!(worst_c <= 1, "colour differs by {worst_c} levels");
    assert!(worst_d < 1e-3, "depth differs by {worst_d} m");
}

/// The node's render budget: a request that alone needs more than the budget is refused
/// at once as invalid, naming the budget (queue untouched); one that fits only once the
/// replies the writers hold are replaced is BUSY when its render would start, and served
/// once they are gone; the estimate grows with pixels and depth and covers a panorama's
/// faces and float buffers.
#[test]
fn renders_over_the_node_budget_are_refused_with_the_reason() {
    let mb = 1u64 << 20;
    let pin = |w: usize, h: usize| {
        RenderView::Pinhole(crate::geometry::PinholeCamera {
            intrinsics: crate::geometry::Pinhole {
                width: w,
                height: h,
                fx: 100.0,
                fy: 100.0,
                cx: 0.0,
                cy: 0.0,
            },
            pose: crate::geometry::Pose::IDENTITY,
        })
    };
    // the calibration: 2048² with depth ≈ 114 MB (measured peak +111 MB); without depth less
    let big = render_bytes(&pin(2048, 2048), true);
    assert!((100 * mb..130 * mb).contains(&big), "{}", big / mb);
    assert!(render_bytes(&pin(2048, 2048), false) < big);
    assert!(render_bytes(&pin(64, 64), true) < mb);
    let erp = RenderView::Erp {
        erp: crate::geometry::Erp::new(2896, 1448),
        pose: crate::geometry::Pose::IDENTITY,
    };
    // the largest panorama inside the default limits fits the default budget beside the
    // replies held after it (29 MB + 12.6 MB)
    let pano = render_bytes(&erp, true);
    assert!(pano > big, "{}", pano / mb);
    assert!(
        pano + 42 * mb <= RenderLimits::default().budget_mb * mb,
        "{}",
        pano / mb
    );

    let limits = RenderLimits {
        budget_mb: 1,
        ..Default::default()
    };
    let mut s = server(true, limits);
    // 32×24 with depth fits 1 MB; 512² does not, whatever is held
    ok(&s.serve(pinhole(), Instant::now()));
    let too_big = RenderRequest {
        width: 512,
        height: 512,
        cx: 255.5,
        cy: 255.5,
        ..pinhole()
    };
    let r = s.submit(too_big.clone(), Instant::now()).unwrap();
    assert_eq!(r.status, RenderResult::STATUS_INVALID_REQUEST);
    assert!(r.message.contains("render budget of 1 MB"), "{}", r.message);
    assert_eq!(s.queued(), 0, "refused before it takes a queue slot");
    // held replies leave too little: BUSY at the render's start, served once replaced
    let held = s.held_replies();
    held.store(mb - 1000, std::sync::atomic::Ordering::Relaxed);
    assert!(s.submit(pinhole(), Instant::now()).is_none(), "queued");
    let r = s.serve_next().unwrap();
    assert_eq!(r.status, RenderResult::STATUS_BUSY, "{}", r.message);
    assert!(r.message.contains("still holds 1 MB"), "{}", r.message);
    held.store(0, std::sync::atomic::Ordering::Relaxed);
    ok(&s.serve(pinhole(), Instant::now()));
    assert_eq!(s.counts().busy, 1);
    assert_eq!(s.counts().invalid, 1);
}

/// The node's two lanes share one render memory: a render running on one lane counts
/// against the budget of the other (BUSY naming it), and its share comes back when it
/// ends; a large request is one of more pixels than one tile.
#[test]
fn two_lanes_share_the_render_memory_and_split_by_size() {
    let mb = 1u64 << 20;
    let limits = RenderLimits {
        budget_mb: 1,
        ..Default::default()
    };
    let mut quick = server(true, limits);
    let mut large = quick.lane(CpuBackend::new());
    assert!(std::sync::Arc::ptr_eq(&quick.memory(), &large.memory()));
    assert!(std::sync::Arc::ptr_eq(
        &quick.held_replies(),
        &large.held_replies()
    ));
    // a render running on the large lane that leaves too little for the small one
    let running = large.memory().reserve(mb - 1000, mb).ok().unwrap();
    let r = quick.serve(pinhole(), Instant::now());
    assert_eq!(r.status, RenderResult::STATUS_BUSY, "{}", r.message);
    assert!(
        r.message.contains("1 MB of renders running"),
        "{}",
        r.message
    );
    // nothing more may be reserved past the budget meanwhile
    assert!(large.memory().reserve(2000, mb).is_err());
    drop(running);
    let r = quick.serve(pinhole(), Instant::now());
    assert_eq!(r.status, RenderResult::STATUS_OK, "{}", r.message);
    // the lane's own render gave its share back: the whole budget is free again
    let all = large.memory().reserve(mb, mb);
    assert!(all.is_ok(), "a render's reservation outlived it");
    drop(all);
    let r = large.serve(pinhole(), Instant::now());
    assert_eq!(r.status, RenderResult::STATUS_OK, "{}", r.message);
    assert_eq!((quick.counts().ok, quick.counts().busy), (1, 1));
    assert_eq!((large.counts().ok, large.counts().busy), (1, 0));

    let sized = |w: u32, h: u32| RenderRequest {
        width: w,
        height: h,
        ..pinhole()
    };
    assert!(!is_large_render(&sized(512, 512)), "one tile");
    assert!(is_large_render(&sized(513, 512)));
    assert!(is_large_render(&sized(1024, 512)));
    assert!(!is_large_render(&sized(64, 64)));
}

/// Every refusal counts as failed, each kind once; the node's total adds each lane's.
#[test]
fn failed_renders_are_the_sum_of_every_refusal() {
    let c = RenderCounts {
        ok: 100,
        invalid: 1,
        no_model: 20,
        time_out_of_range: 300,
        deadline_exceeded: 4000,
        busy: 50000,
    };
    assert_eq!(c.failed(), 54321);
    let mut total = c;
    total.add(&c);
    assert_eq!((total.ok, total.failed()), (200, 2 * 54321));
}

/// Each limit that must be positive is checked on its own; a time margin of 0 is allowed,
/// a negative or non-finite one is not.
#[test]
fn render_limits_are_checked_one_by_one() {
    assert!(RenderLimits::default().validate().is_ok());
    let zeroed: [fn(&mut RenderLimits); 4] = [
        |l| l.max_side = 0,
        |l| l.max_pixels = 0,
        |l| l.queue = 0,
        |l| l.budget_mb = 0,
    ];
    for z in zeroed {
        let mut l = RenderLimits::default();
        z(&mut l);
        assert!(l.validate().unwrap_err().contains("must be > 0"), "{l:?}");
    }
    for (m, ok) in [
        (0.0, true),
        (-0.01, false),
        (f64::NAN, false),
        (f64::INFINITY, false),
    ] {
        let l = RenderLimits {
            time_margin: m,
            ..Default::default()
        };
        assert_eq!(l.validate().is_ok(), ok, "time_margin {m}");
    }
}
