//! GPU parity tests against the CPU reference. They need a wgpu adapter (lavapipe in CI:
//! Debian `mesa-vulkan-drivers`, installed by tests/setup_and_test.sh); without one they
//! print a loud SKIP line, or fail when `STITCH4D_REQUIRE_GPU=1` (set by the CI script).

use super::sort::sort_triples;
use super::*;
use crate::geometry::{Pinhole, PinholeCamera, Pose};
use crate::splat::bench::{bench_camera, bench_scene};
use crate::splat::{Appearance, Backend, CpuBackend, Gaussians, RenderOptions, RenderOutput};
use crate::util::Rng;
use std::sync::{Arc, OnceLock};

/// The shared test device (`group_limit` 65,535) or, with `small_grid`, one whose jobs
/// go 2D beyond 3 workgroups. None (after a loud SKIP line) when no adapter exists.
pub(crate) fn gpu(small_grid: bool) -> Option<Arc<GpuContext>> {
    if !small_grid {
        return shared_test_context();
    }
    static SMALL: OnceLock<Result<Arc<GpuContext>, GpuError>> = OnceLock::new();
    test_context_or_skip(
        SMALL.get_or_init(|| GpuContext::with_group_limit(AdapterPreference::AllowCpu, 3)),
    )
}

#[test]
fn radix_sort_is_stable_and_equals_a_cpu_stable_sort() {
    for small in [false, true] {
        let Some(ctx) = gpu(small) else { return };
        for (seed, n) in [
            (1u64, 0usize),
            (2, 1),
            (3, 255),
            (4, 257),
            (5, 5000),
            (6, 70_000),
        ] {
            let mut rng = Rng::new(seed);
            let hi: Vec<u32> = (0..n).map(|_| rng.below(37) as u32).collect();
            // Many duplicates (stability matters) and some full-range words.
            let lo: Vec<u32> = (0..n)
                .map(|_| {
                    if rng.chance(0.5) {
                        rng.below(50) as u32
                    } else {
                        rng.next_u64() as u32
                    }
                })
                .collect();
            let val: Vec<u32> = (0..n as u32).collect();
            let got = sort_triples(&ctx, &hi, &lo, &val, 6).expect("gpu sort");
            let mut want: Vec<(u32, u32, u32)> = (0..n).map(|i| (hi[i], lo[i], val[i])).collect();
            want.sort_by_key(|&(h, l, _)| (h, l)); // stable
            assert_eq!(got, want, "n = {n}, small grid = {small}");
        }
    }
}

/// Differences between a GPU and a CPU render.
#[derive(Debug)]
struct Diff {
    color_max: f32,
    color_mean: f32,
    alpha_max: f32,
    depth_max_rel: f32,
    depth_mean_rel: f32,
    /// Colour values differing by more than 1e-3.
    color_over_1e3: usize,
    radii_mismatch: usize,
}

fn diff(g: &RenderOutput<f32>, c: &RenderOutput<f32>) -> Diff {
    assert_eq!((g.width, g.height), (c.width, c.height));
    assert_eq!(g.color.len(), c.color.len());
    assert_eq!(g.radii.len(), c.radii.len());
    let d: Vec<f32> = g
        .color
        .iter()
        .zip(&c.color)
        .map(|(a, b)| (a - b).abs())
        .collect();
    Diff {
        color_max: d.iter().cloned().fold(0.0, f32::max),
        color_mean: d.iter().sum::<f32>() / d.len().max(1) as f32,
        alpha_max: g
            .alpha
            .iter()
            .zip(&c.alpha)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f32::max),
        depth_max_rel: g
            .depth
            .iter()
            .zip(&c.depth)
            .map(|(a, b)| (a - b).abs() / b.abs().max(1.0))
            .fold(0.0, f32::max),
        depth_mean_rel: g
            .depth
            .iter()
            .zip(&c.depth)
            .map(|(a, b)| (a - b).abs() / b.abs().max(1.0))
            .sum::<f32>()
            / g.depth.len().max(1) as f32,
        color_over_1e3: d.iter().filter(|v| **v > 1e-3).count(),
        radii_mismatch: g
            .radii
            .iter()
            .zip(&c.radii)
            .filter(|(a, b)| a.abs_diff(**b) > 1)
            .count(),
    }
}

/// Adds Gaussians the projection must cull or handle: behind the camera, beside it,
/// far off-screen, degenerate (tiny, huge, flat) scales, a zero quaternion, NaN and
/// infinite parameters, and a few large splats covering many tiles.
fn add_hostile(m: &mut Gaussians<f32>, seed: u64) {
    let mut rng = Rng::new(seed);
    let fd = m.appearance.feature_dim();
    let base = m.len();
    for k in 0..400 {
        let mut g = m.get(rng.below(base));
        match k % 10 {
            0 => g.mean = [-(rng.range(0.5, 5.0) as f32), g.mean[1], g.mean[2]], // behind (camera looks +x)
            1 => g.mean = [0.005, g.mean[1] * 0.001, g.mean[2] * 0.001], // inside the near plane
            2 => g.mean = [g.mean[0], g.mean[1] + 1e4, g.mean[2]],       // far off-screen
            3 => g.log_scale = [-30.0, -30.0, -30.0],                    // vanishing
            4 => g.log_scale = [3.0, -12.0, 1.0],                        // flat, large
            5 => g.rotation = [0.0; 4],
            6 => g.omega = [0.0; 4],
            7 => g.opacity = f32::NAN,
            8 => g.features[rng.below(fd)] = f32::INFINITY,
            _ => g.log_scale = [-0.5, -0.7, -0.6], // big splats: dozens of tiles
        }
        if k % 10 == 6 {
            g.rotation = [0.0; 4]; // zero quaternion and zero ω: |q(t)| = 0
        }
        m.push(&g);
    }
}

fn compare(
    ctx: &Arc<GpuContext>,
    m: &Gaussians<f32>,
    cam: &PinholeCamera,
    t: f64,
    opts: &RenderOptions<f32>,
) -> Diff {
    let mut gpu = GpuBackend::new(ctx.clone());
    let mut cpu = CpuBackend::<f32>::new();
    let c = cpu.forward(m, cam, t, opts).expect("cpu forward").clone();
    let g = gpu.forward(m, cam, t, opts).expect("gpu forward").clone();
    assert_eq!(g.stats.visible, c.stats.visible, "visible Gaussians");
    assert_eq!(
        g.stats.intersections, c.stats.intersections,
        "tile intersections"
    );
    let d = diff(&g, &c);
    eprintln!(
        "GPU vs CPU ({}x{}, {} Gaussians): {d:?}",
        g.width,
        g.height,
        m.len()
    );
    d
}

/// Stated tolerances (f32 both sides; the CPU evaluates e^{−σ} incrementally with a
/// polynomial exp, the GPU with the device's exp): every colour within 2e-3 and the mean
/// within 1e-5 (none beyond 1e-3); alpha within 1e-3; depth within 3e-3 relative (max; 1e-5 mean); radii
/// within 1 px. The maxima come from rare threshold decisions (α within rounding of
/// 1/255 or T of 1e-4) that the two exps settle differently: one splat more or less on a
/// pixel, worth at most ~α/255·z in depth.
fn assert_parity(d: &Diff) {
    assert!(d.color_max <= 2e-3, "{d:?}");
    assert!(d.color_mean <= 1e-5, "{d:?}");
    assert!(d.alpha_max <= 1e-3, "{d:?}");
    assert!(d.depth_max_rel <= 3e-3, "{d:?}");
    assert!(d.depth_mean_rel <= 1e-5, "{d:?}");
    assert_eq!(d.radii_mismatch, 0, "{d:?}");
    assert_eq!(d.color_over_1e3, 0, "{d:?}");
}

#[test]
fn forward_matches_the_cpu_reference_lite() {
    let Some(ctx) = gpu(false) else { return };
    let mut m = bench_scene(20_000, Appearance::Lite, 7);
    add_hostile(&mut m, 8);
    // Not a multiple of the tile size; non-square.
    let cam = bench_camera(200, 136);
    for t in [0.5, 0.1] {
        assert_parity(&compare(&ctx, &m, &cam, t, &RenderOptions::default()));
    }
    let opts = RenderOptions {
        background: vec![0.2, 0.5, 0.9],
        ..Default::default()
    };
    assert_parity(&compare(&ctx, &m, &cam, 0.5, &opts));
}

#[test]
fn forward_matches_the_cpu_reference_full() {
    let Some(ctx) = gpu(false) else { return };
    for origin in [false, true] {
        let lite = bench_scene(10_000, Appearance::Full, 11);
        let mut m = lite.clone();
        m.ray_origin_input = origin;
        if origin {
            // 12 MLP inputs instead of 9.
            let mut rng = Rng::new(12);
            m.mlp = vec![0.0; m.mlp_len()];
            m.init_mlp(&mut rng);
        }
        add_hostile(&mut m, 13);
        let cam = PinholeCamera {
            intrinsics: Pinhole::from_fov(96, 80, 75.0),
            pose: Pose::new(
                glam::DQuat::from_rotation_z(0.3),
                glam::DVec3::new(0.5, -0.2, 0.1),
            ),
        };
        let opts = RenderOptions {
            background: (0..9).map(|c| 0.1 * c as f32 - 0.3).collect(),
            ..Default::default()
        };
        assert_parity(&compare(&ctx, &m, &cam, 0.45, &opts));
    }
}

#[test]
fn forward_with_multi_row_dispatch_grids_matches() {
    // Every job of more than 3 workgroups runs as a 2D grid here (as jobs beyond 65,535
    // workgroups do on a real device), and the scans need several levels.
    let Some(ctx) = gpu(true) else { return };
    let mut m = bench_scene(30_000, Appearance::Lite, 21);
    add_hostile(&mut m, 22);
    let cam = bench_camera(160, 160);
    assert_parity(&compare(&ctx, &m, &cam, 0.5, &RenderOptions::default()));
}

#[test]
fn empty_model_renders_the_background_and_bad_input_is_refused() {
    let Some(ctx) = gpu(false) else { return };
    let m = Gaussians::<f32>::new(Appearance::Lite, false);
    let cam = bench_camera(40, 24);
    let opts = RenderOptions {
        background: vec![0.25, 0.5, 0.75],
        ..Default::default()
    };
    let mut b = GpuBackend::new(ctx.clone());
    let out = b
        .forward(&m, &cam, 0.5, &opts)
        .expect("empty forward")
        .clone();
    assert_eq!(out.stats.intersections, 0);
    for p in 0..40 * 24 {
        assert_eq!(&out.color[3 * p..3 * p + 3], &[0.25, 0.5, 0.75]);
        assert_eq!(out.alpha[p], 0.0);
        assert_eq!(out.depth[p], 0.0);
    }
    let scene = bench_scene(100, Appearance::Lite, 1);
    let err = b
        .forward(&scene, &cam, f64::NAN, &opts)
        .expect_err("NaN time");
    assert!(err.to_string().contains("not finite"), "{err}");
    let bad_bg = RenderOptions {
        background: vec![0.0; 5],
        ..Default::default()
    };
    assert!(b.forward(&scene, &cam, 0.5, &bad_bg).is_err());
    // The backend still renders after refusing bad input; backward needs a matching
    // forward.
    b.forward(&scene, &cam, 0.5, &opts)
        .expect("forward after errors");
    let mut grads = scene.zeros_like();
    let up = vec![0.0f32; 40 * 24 * 3];
    let pg = crate::splat::PixelGrads {
        color: &up,
        alpha: None,
        depth: None,
    };
    b.backward(&scene, &pg, &mut grads).expect("Lite backward");
    let other = bench_scene(99, Appearance::Lite, 1);
    let err = b
        .backward(&other, &pg, &mut other.zeros_like())
        .expect_err("wrong model");
    assert!(err.to_string().contains("matching forward"), "{err}");
    let full = bench_scene(100, Appearance::Full, 1);
    b.forward(&full, &cam, 0.5, &RenderOptions::default())
        .expect("Full forward");
    let err = b
        .backward(&scene, &pg, &mut grads)
        .expect_err("a Lite model after a Full forward");
    assert!(err.to_string().contains("matching forward"), "{err}");
}

/// Per parameter group: ‖g_gpu − g_cpu‖ / ‖g_cpu‖ and max |Δ| / max |g_cpu|.
fn grad_diffs(g: &Gaussians<f32>, c: &Gaussians<f32>) -> Vec<(crate::splat::ParamGroup, f64, f64)> {
    use crate::splat::ParamGroup;
    ParamGroup::ALL
        .into_iter()
        .filter(|p| p.per_gaussian() || g.appearance == Appearance::Full)
        .map(|p| {
            let (a, b) = (g.group(p), c.group(p));
            let num: f64 = a.iter().zip(b).map(|(x, y)| ((x - y) as f64).powi(2)).sum();
            let den: f64 = b.iter().map(|y| (*y as f64).powi(2)).sum();
            let mx = b.iter().fold(0f64, |m, y| m.max(y.abs() as f64));
            let md = a
                .iter()
                .zip(b)
                .fold(0f64, |m, (x, y)| m.max((x - y).abs() as f64));
            (p, (num / den.max(1e-30)).sqrt(), md / mx.max(1e-30))
        })
        .collect()
}

#[test]
fn backward_matches_the_cpu_reference() {
    let Some(ctx) = gpu(false) else { return };
    let cases = [
        (Appearance::Lite, false, true, false),
        (Appearance::Lite, false, false, true),
        (Appearance::Full, false, true, false),
        (Appearance::Full, true, false, true),
    ];
    for (appearance, origin, detach, small) in cases {
        let ctx = if small {
            gpu(true).unwrap_or(ctx.clone())
        } else {
            ctx.clone()
        };
        let mut m = bench_scene(8_000, appearance, 31);
        if origin {
            m.ray_origin_input = true;
            m.mlp = vec![0.0; m.mlp_len()];
            m.init_mlp(&mut Rng::new(34));
        }
        add_hostile(&mut m, 32);
        let cam = bench_camera(120, 88);
        let np = 120 * 88;
        let mut rng = Rng::new(33);
        let dc: Vec<f32> = (0..3 * np).map(|_| rng.range(-1.0, 1.0) as f32).collect();
        let da: Vec<f32> = (0..np).map(|_| rng.range(-0.2, 0.2) as f32).collect();
        let dd: Vec<f32> = (0..np).map(|_| rng.range(-0.05, 0.05) as f32).collect();
        let up = crate::splat::PixelGrads {
            color: &dc,
            alpha: Some(&da),
            depth: Some(&dd),
        };
        let fd = appearance.feature_dim();
        let opts = RenderOptions {
            background: (0..fd).map(|c| 0.1 * (c + 1) as f32).collect(),
            detach_dt: detach,
            jacobian_clamp_of: None,
        };
        let mut cpu = CpuBackend::<f32>::new();
        let mut gpub = GpuBackend::new(ctx.clone());
        let mut gc = m.zeros_like();
        let mut gg = m.zeros_like();
        cpu.forward(&m, &cam, 0.45, &opts).expect("cpu forward");
        let sc = cpu.backward(&m, &up, &mut gc).expect("cpu backward");
        gpub.forward(&m, &cam, 0.45, &opts).expect("gpu forward");
        let sg = gpub.backward(&m, &up, &mut gg).expect("gpu backward");
        for (name, gr) in [("cpu", &gc), ("gpu", &gg)] {
            for p in crate::splat::ParamGroup::ALL {
                assert!(
                    gr.group(p).iter().all(|v| v.is_finite()),
                    "{name} {p:?}: non-finite gradient"
                );
            }
        }
        let case = format!("{appearance:?}, origin {origin}, detach {detach}, small grid {small}");
        for (p, rel, max) in grad_diffs(&gg, &gc) {
            eprintln!("{case} {p:?}: relative L2 {rel:.2e}, max {max:.2e}");
            // Measured ≤ 1e-4 for every group (f32 both sides, different exps and
            // summation orders).
            assert!(
                rel <= 3e-4 && max <= 1e-3,
                "{case} {p:?}: relative L2 {rel:.2e}, max {max:.2e}"
            );
        }
        let nd = sg
            .mean2d_grad_norm
            .iter()
            .zip(&sc.mean2d_grad_norm)
            .filter(|(a, b)| (*a - *b).abs() > 1e-3 * b.abs().max(1e-3))
            .count();
        assert!(nd * 1000 <= m.len(), "{case}: {nd} mean2d norms differ");
    }
}

/// A resident training step (`train::resident`) equals the host step on the same device:
/// the batch's gradients summed on the device, Adam there, then pulled back — parameters
/// and moments within a few f32 ulps of `Adam::step` (f64 inside) on the host; the host
/// gradients untouched; the model uploaded once, not per view or per step; misuse refused.
#[test]
fn a_resident_step_equals_the_host_step() {
    use crate::splat::{ParamGroup, PixelGrads};
    use crate::train::adam::{Adam, AdamConfig};
    use crate::train::resident::ResidentStep;
    let Some(ctx) = gpu(false) else { return };
    for appearance in [Appearance::Lite, Appearance::Full] {
        let m0 = bench_scene(3_000, appearance, 51);
        let mut adam0 = Adam::new(AdamConfig::default(), 4.0, &m0);
        let mut rng = Rng::new(52);
        // warm moments and step counts, so bias corrections and rates are not trivial
        for st in adam0.groups.iter_mut() {
            for x in st.m.iter_mut() {
                *x = rng.range(-1e-3, 1e-3) as f32;
            }
            for x in st.v.iter_mut() {
                *x = rng.range(1e-8, 1e-6) as f32;
            }
            st.step = 7;
        }
        let cam = bench_camera(96, 64);
        let np = 96 * 64;
        let ups: Vec<Vec<f32>> = (0..2)
            .map(|_| (0..3 * np).map(|_| rng.range(-1.0, 1.0) as f32).collect())
            .collect();
        let opts = RenderOptions::default();
        // host: two views' gradients read back and summed, Adam on the host
        let mut hb = GpuBackend::new(ctx.clone());
        let mut g = m0.zeros_like();
        let mut norms_host = Vec::new();
        for up in &ups {
            hb.forward(&m0, &cam, 0.4, &opts).expect("host forward");
            norms_host.push(
                hb.backward(&m0, &PixelGrads::color_only(up), &mut g)
                    .expect("host backward"),
            );
        }
        let (mut mh, mut ah) = (m0.clone(), adam0.clone());
        ah.step(&mut mh, &g).expect("host adam");
        // resident
        let mut rb = GpuBackend::new(ctx.clone());
        assert!(
            rb.finish_step(&m0, &mut adam0.clone()).is_err(),
            "finish before begin"
        );
        let (mut mr, mut ar) = (m0.clone(), adam0.clone());
        let mut untouched = m0.zeros_like();
        let mut stats = crate::train::densify::DensifyStats::new(m0.len());
        assert!(rb.begin_step(&mr, &ar, &stats).expect("begin"));
        assert!(
            rb.begin_step(&mr, &ar, &stats).is_err(),
            "a second begin in one step"
        );
        let model_bytes = rb.traffic().uploaded;
        for (up, nh) in ups.iter().zip(&norms_host) {
            rb.forward(&mr, &cam, 0.4, &opts).expect("resident forward");
            let nr = rb
                .backward(&mr, &PixelGrads::color_only(up), &mut untouched)
                .expect("resident backward");
            assert_eq!(nr, *nh, "{appearance:?}: mean2d norms");
        }
        let pixel_bytes = (rb.traffic().uploaded - model_bytes) as usize;
        let fd = appearance.feature_dim();
        assert_eq!(
            pixel_bytes,
            2 * (fd + 2) * np * 4,
            "only pixel gradients go up"
        );
        for p in ParamGroup::ALL {
            assert!(
                untouched.group(p).iter().all(|v| *v == 0.0),
                "{p:?} touched"
            );
        }
        rb.finish_step(&mr, &mut ar).expect("resident adam");
        assert!(
            rb.backward(&mr, &PixelGrads::color_only(&ups[0]), &mut untouched)
                .is_err(),
            "a backward after its step ended"
        );
        let before_pull = rb.traffic().read_back;
        rb.pull(&mut mr, &mut ar, &mut stats).expect("pull");
        assert_eq!(
            rb.traffic().read_back - before_pull,
            model_bytes,
            "one pull reads parameters, moments and statistics once"
        );
        // f32 on the device vs f64 inside the host update: a few ulps of the value plus
        // 1e-4 of the group's largest step (where m's two terms cancel, the f32 rounding
        // is large relative to that element's own step). Measured on lavapipe: parameters
        // within 1–2 ulps of their values (motion, starting at 0: 4e-6 of its largest step).
        let close = |a: &[f32], b: &[f32], start: &[f32], what: &str| {
            let largest = b
                .iter()
                .zip(start)
                .fold(0f32, |m, (y, s)| m.max((y - s).abs()));
            let worst = a.iter().zip(b).fold(0f32, |m, (x, y)| m.max((x - y).abs()));
            eprintln!("{appearance:?} {what}: max |resident − host| = {worst:.2e}, largest step {largest:.2e}");
            for (i, ((x, y), s)) in a.iter().zip(b).zip(start).enumerate() {
                let tol = 4.0 * f32::EPSILON * y.abs() + 1e-4 * largest + 1e-30;
                assert!(
                    (x - y).abs() <= tol,
                    "{appearance:?} {what}[{i}]: resident {x}, host {y} (from {s})"
                );
            }
        };
        for p in ParamGroup::ALL {
            close(mr.group(p), mh.group(p), m0.group(p), &format!("{p:?}"));
            let (sr, sh, s0) = (ar.state(p), ah.state(p), adam0.state(p));
            close(&sr.m, &sh.m, &s0.m, &format!("{p:?} m"));
            close(&sr.v, &sh.v, &s0.v, &format!("{p:?} v"));
            assert_eq!(sr.step, sh.step, "{p:?} step count");
        }
        // a second step: nothing is uploaded again but the pixel gradients
        let up_before = rb.traffic().uploaded;
        assert!(rb.begin_step(&mr, &ar, &stats).expect("second begin"));
        rb.forward(&mr, &cam, 0.4, &opts).expect("forward");
        rb.backward(&mr, &PixelGrads::color_only(&ups[1]), &mut untouched)
            .expect("backward");
        rb.abort_step();
        assert_eq!(
            (rb.traffic().uploaded - up_before) as usize,
            (fd + 2) * np * 4,
            "the resident model is not uploaded again"
        );
        // after an abort the next step starts cleanly, and a changed model is refused
        let mut grown = mr.clone();
        grown
            .append(&mr.gather(&[0]).expect("one row"))
            .expect("append");
        assert!(
            rb.begin_step(&grown, &ar, &stats).is_err(),
            "a model of another size"
        );
        rb.release();
        let mut ag = ar.clone();
        ag.append_zeros(1, appearance);
        assert!(
            rb.begin_step(&grown, &ag, &stats).is_err(),
            "statistics of another size"
        );
        let grown_stats = crate::train::densify::DensifyStats::new(grown.len());
        assert!(rb
            .begin_step(&grown, &ag, &grown_stats)
            .expect("after release, uploads again"));
    }
}

/// The loss on the device (`ResidentStep::view_step` inside a resident step:
/// `shaders/loss.wgsl`, targets cached on the device, densification statistics there)
/// equals the host loss (`train::loss::view_loss` on the read-back render, its pixel
/// gradients uploaded) on the same device: the batch's summed parameter gradients, the
/// loss value and the statistics — with no weights, a 1-channel and a 3-channel weight
/// map, β ≠ 1, odd image sizes and 2D workgroup grids. Per view only the 4-byte
/// intersection count comes back, per step the 4-byte loss; targets go up once. Bad
/// targets are refused with the host's errors and the backend steps on after.
#[test]
fn the_on_device_loss_equals_the_host_loss() {
    use crate::img::ImageF32;
    use crate::splat::ParamGroup;
    use crate::train::adam::{Adam, AdamConfig};
    use crate::train::densify::DensifyStats;
    use crate::train::loss::LossError;
    use crate::train::resident::{ResidentStep, ViewStepError, ViewTarget};
    for small in [false, true] {
        let Some(ctx) = gpu(small) else { return };
        for appearance in [Appearance::Lite, Appearance::Full] {
            let m0 = bench_scene(2_000, appearance, 61);
            let adam0 = Adam::new(AdamConfig::default(), 4.0, &m0);
            let (w, h) = (77, 53);
            let cam = bench_camera(w, h);
            let mut rng = Rng::new(62);
            let mut image = |c: usize, lo: f64| {
                let data = (0..w * h * c).map(|_| rng.range(lo, 1.0) as f32).collect();
                Arc::new(ImageF32::from_vec(w, h, c, data).expect("image"))
            };
            let targets = [image(3, 0.0), image(3, 0.0), image(3, 0.0)];
            let (w1, w3) = (image(1, 0.0), image(3, 0.0));
            let weights = [None, Some(&w1), Some(&w3)];
            let betas = [1.0f32, 0.7, 1.3];
            let view = |i: usize| ViewTarget {
                image: &targets[i],
                weight_map: weights[i],
                view_weight: betas[i],
                lambda: 0.2,
                // the third view stays out of the densification statistics on both paths
                densify: i != 2,
            };
            let opts = RenderOptions::default();
            let times = [0.3, 0.5, 0.7];
            let batch = 3;
            // host loss on the GPU backend (outside a resident step view_step is the host path)
            let mut hb = GpuBackend::new(ctx.clone());
            let mut gh = m0.zeros_like();
            let mut sh = DensifyStats::new(m0.len());
            let mut loss_h = 0.0;
            for (i, t) in times.iter().enumerate() {
                loss_h += hb
                    .view_step(&m0, &mut gh, &mut sh, &cam, *t, &opts, &view(i), batch)
                    .expect("host view step")
                    .expect("host loss value");
            }
            // device loss
            let mut rb = GpuBackend::new(ctx.clone());
            let (mut mr, mut ar) = (m0.clone(), adam0.clone());
            let mut sr = DensifyStats::new(m0.len());
            let mut untouched = m0.zeros_like();
            assert!(rb.begin_step(&mr, &ar, &sr).expect("begin"));
            let t0 = rb.traffic();
            for (i, t) in times.iter().enumerate() {
                let l = rb
                    .view_step(
                        &mr,
                        &mut untouched,
                        &mut sr,
                        &cam,
                        *t,
                        &opts,
                        &view(i),
                        batch,
                    )
                    .expect("device view step");
                assert!(l.is_none(), "the loss stays on the device");
            }
            let t1 = rb.traffic();
            let gd = rb.resident_gradient_sum(&mr).expect("gradient sum");
            let case = format!("{appearance:?}, small grid {small}");
            let target_bytes = (3 * 3 + 1 + 3) * w * h * 4;
            assert_eq!(
                (t1.uploaded - t0.uploaded) as usize,
                target_bytes,
                "{case}: only targets go up"
            );
            assert_eq!(
                t1.read_back - t0.read_back,
                3 * 4,
                "{case}: per view the count only"
            );
            for (p, rel, max) in grad_diffs(&gd, &gh) {
                eprintln!("{case} {p:?}: relative L2 {rel:.2e}, max {max:.2e}");
                // measured ≤ 7e-7 relative L2 and ≤ 1e-6 max (f32 on both sides)
                assert!(
                    rel <= 1e-5 && max <= 1e-5,
                    "{case} {p:?}: relative L2 {rel:.2e}, max {max:.2e}"
                );
            }
            for p in ParamGroup::ALL {
                assert!(
                    untouched.group(p).iter().all(|v| *v == 0.0),
                    "{case}: host {p:?} touched"
                );
            }
            let loss_d = rb.finish_step(&mr, &mut ar).expect("finish").views;
            eprintln!("{case}: loss device {loss_d:.7} host {loss_h:.7}");
            assert!(
                (loss_d - loss_h).abs() <= 1e-5 * loss_h.abs(),
                "{case}: loss {loss_d} vs {loss_h}"
            );
            assert_eq!(
                rb.traffic().read_back - t1.read_back,
                8,
                "{case}: the two loss sums only"
            );
            rb.pull(&mut mr, &mut ar, &mut sr).expect("pull");
            assert_eq!(sr.count, sh.count, "{case}: views seen");
            assert_eq!(sr.max_radius, sh.max_radius, "{case}: radii");
            for (i, (a, b)) in sr.grad_accum.iter().zip(&sh.grad_accum).enumerate() {
                assert!(
                    (a - b).abs() <= 1e-3 * b.abs() + 1e-9,
                    "{case}: norm sum {i}: {a} vs {b}"
                );
            }
            // a second step uploads nothing: the model and the targets are resident
            assert!(rb.begin_step(&mr, &ar, &sr).expect("second begin"));
            let t2 = rb.traffic();
            for (i, t) in times.iter().enumerate() {
                rb.view_step(
                    &mr,
                    &mut untouched,
                    &mut sr,
                    &cam,
                    *t,
                    &opts,
                    &view(i),
                    batch,
                )
                .expect("second step view");
            }
            assert_eq!(
                rb.traffic().uploaded,
                t2.uploaded,
                "{case}: nothing goes up again"
            );
            // bad targets: the host's errors, and the step goes on
            let small_img = Arc::new(ImageF32::new(w - 1, h, 3));
            let mut negative = ImageF32::new(w, h, 1);
            negative.data[5] = -0.5;
            let negative = Arc::new(negative);
            let two = Arc::new(ImageF32::new(w, h, 2));
            let bad = [
                ViewTarget {
                    image: &small_img,
                    ..view(0)
                },
                ViewTarget {
                    weight_map: Some(&negative),
                    ..view(0)
                },
                ViewTarget {
                    weight_map: Some(&two),
                    ..view(0)
                },
                ViewTarget {
                    view_weight: f32::NAN,
                    ..view(0)
                },
                ViewTarget {
                    lambda: 1.5,
                    ..view(0)
                },
            ];
            for b in &bad {
                let e = rb
                    .view_step(&mr, &mut untouched, &mut sr, &cam, 0.5, &opts, b, batch)
                    .expect_err("bad target");
                assert!(
                    matches!(
                        e,
                        ViewStepError::Loss(LossError::Shape { .. } | LossError::BadWeight(_))
                    ),
                    "{case}: {e}"
                );
            }
            rb.finish_step(&mr, &mut ar)
                .expect("the step finishes after refused views");
        }
    }
}

/// The inter-location term on the device (`ResidentStep::inter_step` in a resident step:
/// `shaders/loss.wgsl` inter_grad on the two renders kept on the device) equals the host
/// term (`train::seam::inter_loss` on read-back renders, gradients uploaded) on the same
/// device: summed parameter gradients and the value, Lite and Full, normal and 2D grids;
/// only the three forwards' 4-byte counts come back, nothing goes up; two cameras of
/// different sizes are refused with the host's error.
#[test]
fn the_on_device_inter_term_equals_the_host_one() {
    use crate::geometry::Pose;
    use crate::train::adam::{Adam, AdamConfig};
    use crate::train::densify::DensifyStats;
    use crate::train::resident::{ResidentStep, ViewStepError};
    use crate::train::seam::SeamError;
    for small in [false, true] {
        let Some(ctx) = gpu(small) else { return };
        for appearance in [Appearance::Lite, Appearance::Full] {
            let m0 = bench_scene(2_000, appearance, 71);
            let adam0 = Adam::new(AdamConfig::default(), 4.0, &m0);
            let c1 = bench_camera(61, 47);
            let mut c2 = bench_camera(61, 47);
            c2.pose = Pose::new(
                glam::DQuat::from_rotation_y(0.05),
                glam::DVec3::new(0.3, 0.0, 0.1),
            );
            let opts = RenderOptions::default();
            let (t, weight) = (0.45, 0.3);
            let mut hb = GpuBackend::new(ctx.clone());
            let mut gh = m0.zeros_like();
            let vh = hb
                .inter_step(&m0, &mut gh, &c1, &c2, t, &opts, weight)
                .expect("host inter")
                .expect("host value");
            let mut rb = GpuBackend::new(ctx.clone());
            let (mr, mut ar) = (m0.clone(), adam0.clone());
            let stats = DensifyStats::new(m0.len());
            let mut untouched = m0.zeros_like();
            assert!(rb.begin_step(&mr, &ar, &stats).expect("begin"));
            let t0 = rb.traffic();
            let v = rb
                .inter_step(&mr, &mut untouched, &c1, &c2, t, &opts, weight)
                .expect("device inter");
            assert!(v.is_none(), "the value stays on the device");
            let t1 = rb.traffic();
            let case = format!("{appearance:?}, small grid {small}");
            assert_eq!(t1.uploaded, t0.uploaded, "{case}: nothing goes up");
            assert_eq!(
                t1.read_back - t0.read_back,
                3 * 4,
                "{case}: three counts come back"
            );
            let gd = rb.resident_gradient_sum(&mr).expect("gradient sum");
            for (p, rel, max) in grad_diffs(&gd, &gh) {
                eprintln!("{case} inter {p:?}: relative L2 {rel:.2e}, max {max:.2e}");
                assert!(
                    rel <= 1e-5 && max <= 1e-5,
                    "{case} {p:?}: relative L2 {rel:.2e}, max {max:.2e}"
                );
            }
            let bad = bench_camera(60, 47);
            let e = rb
                .inter_step(&mr, &mut untouched, &c1, &bad, t, &opts, weight)
                .expect_err("sizes differ");
            assert!(
                matches!(e, ViewStepError::Seam(SeamError::Shape { .. })),
                "{case}: {e}"
            );
            let losses = rb.finish_step(&mr, &mut ar).expect("finish");
            eprintln!("{case}: inter device {:.7} host {vh:.7}", losses.inter);
            assert!(
                (losses.inter - vh).abs() <= 1e-5 * vh.abs(),
                "{case}: inter {} vs {vh}",
                losses.inter
            );
            assert_eq!(losses.views, 0.0, "{case}: no view losses");
        }
    }
}
