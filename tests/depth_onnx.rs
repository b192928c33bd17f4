//! The monocular ONNX depth provider (`depth::mono`) on tiny ONNX models that this test
//! writes itself (a hand-rolled protobuf encoder, no downloaded files): loading and shape
//! handling, per-face metric alignment against a sparse, noisy, outlier-ridden reference,
//! the ground-plane prior, degenerate-fit fallback, typed errors for bad models, and one
//! end-to-end `stitch4d eval --depth mono` run that names the provider in its report.
#![cfg(feature = "onnx")]
#![allow(clippy::unwrap_used)]

mod eval_common;

use glam::{DQuat, DVec3};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use stitch4d::depth::mono::{DegenerateFit, FitFallback, MonoError, MonoParams, OnnxMonoDepth};
use stitch4d::depth::{
    depth_errors, DepthCamera, DepthError, DepthInputs, DepthMap, DepthProvider,
};
use stitch4d::geometry::{CubeFace, Erp, Pose};
use stitch4d::img::ImageF32;
use stitch4d::util::Rng;

// ---------------------------------------------------------------------------------------
// A minimal protobuf writer for the ONNX messages we need (field numbers from onnx.proto).

#[derive(Default)]
struct Pb(Vec<u8>);

impl Pb {
    fn varint(&mut self, mut v: u64) {
        loop {
            let b = (v & 0x7f) as u8;
            v >>= 7;
            if v == 0 {
                self.0.push(b);
                break;
            }
            self.0.push(b | 0x80);
        }
    }
    fn key(&mut self, field: u64, wire: u64) {
        self.varint((field << 3) | wire);
    }
    fn int(mut self, field: u64, v: i64) -> Self {
        self.key(field, 0);
        self.varint(v as u64);
        self
    }
    fn bytes(mut self, field: u64, b: &[u8]) -> Self {
        self.key(field, 2);
        self.varint(b.len() as u64);
        self.0.extend_from_slice(b);
        self
    }
    fn str(self, field: u64, s: &str) -> Self {
        self.bytes(field, s.as_bytes())
    }
    fn msg(self, field: u64, m: Pb) -> Self {
        self.bytes(field, &m.0)
    }
}

/// A FLOAT TensorProto (dims 1, data_type 2, name 8, raw_data 9).
fn tensor(name: &str, dims: &[i64], data: &[f32]) -> Pb {
    let mut t = Pb::default();
    for d in dims {
        t = t.int(1, *d);
    }
    let raw: Vec<u8> = data.iter().flat_map(|v| v.to_le_bytes()).collect();
    t.int(2, 1).str(8, name).bytes(9, &raw)
}

#[derive(Clone, Copy)]
enum Dim {
    Fixed(i64),
    Param(&'static str),
}

/// A ValueInfoProto of a FLOAT tensor (name 1, type 2 → tensor_type 1 → elem_type 1,
/// shape 2 → dim 1 → dim_value 1 | dim_param 2).
fn value_info(name: &str, dims: &[Dim]) -> Pb {
    let mut shape = Pb::default();
    for d in dims {
        let dim = match d {
            Dim::Fixed(v) => Pb::default().int(1, *v),
            Dim::Param(p) => Pb::default().str(2, p),
        };
        shape = shape.msg(1, dim);
    }
    let tt = Pb::default().int(1, 1).msg(2, shape);
    Pb::default().str(1, name).msg(2, Pb::default().msg(1, tt))
}

/// A NodeProto (input 1, output 2, name 3, op_type 4, attribute 5).
fn node(op: &str, inputs: &[&str], outputs: &[&str], attrs: Vec<Pb>) -> Pb {
    let mut n = Pb::default();
    for i in inputs {
        n = n.str(1, i);
    }
    for o in outputs {
        n = n.str(2, o);
    }
    n = n.str(3, &format!("{op}_{}", outputs[0])).str(4, op);
    for a in attrs {
        n = n.msg(5, a);
    }
    n
}

/// An INTS AttributeProto (name 1, type 20 = 7, ints 8) or INT (type 2, i 3).
fn attr_ints(name: &str, v: &[i64]) -> Pb {
    let mut a = Pb::default().str(1, name).int(20, 7);
    for x in v {
        a = a.int(8, *x);
    }
    a
}
fn attr_int(name: &str, v: i64) -> Pb {
    Pb::default().str(1, name).int(20, 2).int(3, v)
}

/// ModelProto (ir_version 1, graph 7, opset_import 8) around a GraphProto (node 1,
/// name 2, initializer 5, input 11, output 12).
fn model(nodes: Vec<Pb>, inits: Vec<Pb>, inputs: Vec<Pb>, outputs: Vec<Pb>) -> Vec<u8> {
    let mut g = Pb::default();
    for n in nodes {
        g = g.msg(1, n);
    }
    g = g.str(2, "tiny");
    for i in inits {
        g = g.msg(5, i);
    }
    for i in inputs {
        g = g.msg(11, i);
    }
    for o in outputs {
        g = g.msg(12, o);
    }
    let opset = Pb::default().str(1, "").int(2, 11);
    Pb::default()
        .int(1, 7)
        .str(2, "stitch4d-test")
        .msg(7, g)
        .msg(8, opset)
        .0
}

/// The disparity the tiny models compute: a 1×1 convolution over the normalised RGB,
/// i.e. an affine function of the grey level with a deliberately "wrong" scale and shift.
const W: [f32; 3] = [0.2, 0.3, 0.1];
const B: f32 = 0.7;

#[derive(Clone, Copy, PartialEq)]
enum Kind {
    /// Fixed input [1,3,56,56], output [1,1,56,56].
    Fixed4,
    /// Symbolic input [1,3,h,w], output [1,h,w] (Squeeze).
    Dynamic3,
    /// Fixed input, output flattened to rank 2.
    Rank2,
    /// Fixed input with one channel.
    OneChannel,
    /// Fixed input, a NaN weight.
    NanOut,
    /// Fixed input, stride-2 convolution: output [1,1,28,28] (resampled by the provider).
    HalfRes,
}

const N: i64 = 56;

fn build(kind: Kind) -> Vec<u8> {
    let c = if kind == Kind::OneChannel { 1 } else { 3 };
    let mut w: Vec<f32> = W[..c as usize].to_vec();
    if kind == Kind::NanOut {
        w[1] = f32::NAN;
    }
    let inits = vec![tensor("w", &[1, c, 1, 1], &w), tensor("b", &[1], &[B])];
    let fixed = [Dim::Fixed(1), Dim::Fixed(c), Dim::Fixed(N), Dim::Fixed(N)];
    let dynamic = [
        Dim::Fixed(1),
        Dim::Fixed(3),
        Dim::Param("h"),
        Dim::Param("w"),
    ];
    let conv = node("Conv", &["image", "w", "b"], &["conv"], vec![]);
    match kind {
        Kind::Dynamic3 => model(
            vec![
                conv,
                node(
                    "Squeeze",
                    &["conv"],
                    &["disp"],
                    vec![attr_ints("axes", &[1])],
                ),
            ],
            inits,
            vec![value_info("image", &dynamic)],
            vec![value_info(
                "disp",
                &[Dim::Fixed(1), Dim::Param("h"), Dim::Param("w")],
            )],
        ),
        Kind::Rank2 => model(
            vec![
                conv,
                node("Flatten", &["conv"], &["disp"], vec![attr_int("axis", 1)]),
            ],
            inits,
            vec![value_info("image", &fixed)],
            vec![value_info("disp", &[Dim::Fixed(1), Dim::Fixed(N * N)])],
        ),
        Kind::HalfRes => model(
            vec![node(
                "Conv",
                &["image", "w", "b"],
                &["disp"],
                vec![attr_ints("strides", &[2, 2])],
            )],
            inits,
            vec![value_info("image", &fixed)],
            vec![value_info(
                "disp",
                &[
                    Dim::Fixed(1),
                    Dim::Fixed(1),
                    Dim::Fixed(N / 2),
                    Dim::Fixed(N / 2),
                ],
            )],
        ),
        _ => model(
            vec![node("Conv", &["image", "w", "b"], &["disp"], vec![])],
            inits,
            vec![value_info("image", &fixed)],
            vec![value_info(
                "disp",
                &[Dim::Fixed(1), Dim::Fixed(1), Dim::Fixed(N), Dim::Fixed(N)],
            )],
        ),
    }
}

fn write_model(dir: &Path, kind: Kind) -> PathBuf {
    let name = match kind {
        Kind::Fixed4 => "fixed4.onnx",
        Kind::Dynamic3 => "dynamic3.onnx",
        Kind::Rank2 => "rank2.onnx",
        Kind::OneChannel => "one_channel.onnx",
        Kind::NanOut => "nan.onnx",
        Kind::HalfRes => "half_res.onnx",
    };
    let p = dir.join(name);
    std::fs::write(&p, build(kind)).unwrap();
    p
}

// ---------------------------------------------------------------------------------------
// A known scene: a box room around the camera, seen as an ERP whose grey level encodes
// the inverse z-depth of the cube face each pixel falls on (what a perfect relative
// depth model would output, up to the affine map the tiny model applies).

const ERP: Erp = Erp {
    width: 128,
    height: 64,
};
/// Camera height above the floor z = 0.
const HEIGHT: f64 = 1.6;
const ROOM_MIN: DVec3 = DVec3::new(-6.0, -4.0, 0.0);
const ROOM_MAX: DVec3 = DVec3::new(9.0, 5.0, 4.6);

/// Tilted (yaw 0.3, pitch 0.2, roll 0.1 rad), so that no cube face looks straight at one
/// plane (a face seeing only a fronto-parallel plane has constant disparity: no scale).
fn pose() -> Pose {
    let rot =
        DQuat::from_rotation_z(0.3) * DQuat::from_rotation_y(0.2) * DQuat::from_rotation_x(0.1);
    Pose::new(rot, DVec3::new(0.5, -0.4, HEIGHT))
}

/// Range from the camera to the room's walls along world direction `d`.
fn room_range(c: DVec3, d: DVec3) -> f64 {
    let mut t = f64::INFINITY;
    for k in 0..3 {
        let (dk, ck) = (d[k], c[k]);
        if dk > 1e-12 {
            t = t.min((ROOM_MAX[k] - ck) / dk);
        } else if dk < -1e-12 {
            t = t.min((ROOM_MIN[k] - ck) / dk);
        }
    }
    t
}

/// Ground-truth ERP range and the encoded grey ERP image.
fn scene() -> (ImageF32, ImageF32) {
    let p = pose();
    let mut range = ImageF32::new(ERP.width, ERP.height, 1);
    let mut img = ImageF32::new(ERP.width, ERP.height, 3);
    for v in 0..ERP.height {
        for u in 0..ERP.width {
            let d_body = ERP.pixel_dir(u, v);
            let r = room_range(p.translation, p.transform_vector(d_body));
            range.set(u, v, 0, r as f32);
            let axis = CubeFace::of_dir(d_body).rotation() * DVec3::X;
            let z = r * d_body.dot(axis);
            let g = (1.4 / z + 0.05) as f32;
            for c in 0..3 {
                img.set(u, v, c, g);
            }
        }
    }
    (range, img)
}

fn inputs(img: &ImageF32, height: Option<f64>) -> DepthInputs {
    DepthInputs {
        frame_index: None,
        earlier: Vec::new(),
        cameras: vec![DepthCamera {
            pose: pose(),
            image: img.clone(),
            dynamic_mask: None,
            height_above_ground: height,
        }],
    }
}

/// A reference that knows the true range on every `stride`-th pixel only (confidence 1
/// there, 0 elsewhere), with ±`noise` relative noise and a fraction of gross outliers
/// (range × 0.3 or × 3), like a sparse, imperfect stereo result.
struct SparseReference {
    truth: ImageF32,
    stride: usize,
    noise: f64,
    outliers: f64,
}

impl DepthProvider for SparseReference {
    fn name(&self) -> String {
        "sparse-reference".into()
    }
    fn estimate_with_confidence(&self, inp: &DepthInputs) -> Result<Vec<DepthMap>, DepthError> {
        let mut rng = Rng::new(7);
        let mut range = self.truth.clone();
        let mut confidence = ImageF32::new(self.truth.width, self.truth.height, 1);
        for i in 0..range.data.len() {
            if i % self.stride != 0 {
                range.data[i] = 50.0;
                continue;
            }
            confidence.data[i] = 1.0;
            let mut f = 1.0 + self.noise * (2.0 * rng.f64() - 1.0);
            if rng.f64() < self.outliers {
                f = if rng.f64() < 0.5 { 0.3 } else { 3.0 };
            }
            range.data[i] *= f as f32;
        }
        Ok(vec![DepthMap { range, confidence }; inp.cameras.len()])
    }
}

fn load(path: &Path, params: MonoParams, reference: SparseReference) -> OnnxMonoDepth {
    OnnxMonoDepth::load(path, params)
        .unwrap()
        .with_reference(Arc::new(reference))
}

fn mono_err(e: DepthError) -> MonoError {
    match e {
        DepthError::Mono(m) => *m,
        other => panic!("expected a mono error, got {other:?}"),
    }
}

#[test]
fn fixed_model_aligns_each_face_to_metric_range_despite_outliers() {
    let dir = tempfile::tempdir().unwrap();
    let (truth, img) = scene();
    let m = load(
        &write_model(dir.path(), Kind::Fixed4),
        MonoParams::default(),
        SparseReference {
            truth: truth.clone(),
            stride: 7,
            noise: 0.03,
            outliers: 0.25,
        },
    );
    assert_eq!(m.input_size(), (56, 56), "fixed input fact wins");
    assert!(m.name().contains("fixed4.onnx"));
    let out = m.estimate_with_confidence(&inputs(&img, None)).unwrap();
    assert_eq!(out.len(), 1);
    assert_eq!((out[0].range.width, out[0].range.height), (128, 64));
    let e = depth_errors(&out[0].range, &truth, None, 1e3).unwrap();
    eprintln!("fixed model, sparse reference with 25 % outliers: {e:?}");
    // Measured 0.0028 / 1.0.
    assert!(e.abs_rel < 0.01, "{e:?}");
    assert!(e.delta1 > 0.999, "{e:?}");
    // The reference itself (where confident) is far worse: the fit ignored its outliers.
    let reference = SparseReference {
        truth: truth.clone(),
        stride: 7,
        noise: 0.03,
        outliers: 0.25,
    }
    .estimate_with_confidence(&inputs(&img, None))
    .unwrap();
    let e_ref = depth_errors(
        &reference[0].range,
        &truth,
        Some(&reference[0].confidence),
        1e3,
    )
    .unwrap();
    assert!(e_ref.abs_rel > 5.0 * e.abs_rel, "{e_ref:?} vs {e:?}");
    let conf = &out[0].confidence.data;
    assert!(conf.iter().all(|c| (0.0..=1.0).contains(c)));
    assert!(conf.iter().sum::<f32>() / conf.len() as f32 > 0.3);
}

#[test]
fn dynamic_model_uses_rounded_input_size_and_reports_fits() {
    let dir = tempfile::tempdir().unwrap();
    let (truth, img) = scene();
    let params = MonoParams {
        input_size: 60,
        ..Default::default()
    };
    let m = load(
        &write_model(dir.path(), Kind::Dynamic3),
        params,
        SparseReference {
            truth: truth.clone(),
            stride: 3,
            noise: 0.0,
            outliers: 0.0,
        },
    );
    assert_eq!(m.input_size(), (56, 56), "60 rounds to 4 × 14");
    let refs = SparseReference {
        truth: truth.clone(),
        stride: 3,
        noise: 0.0,
        outliers: 0.0,
    }
    .estimate_with_confidence(&inputs(&img, None))
    .unwrap();
    let (maps, fits) = m.estimate_aligned(&inputs(&img, None), &refs).unwrap();
    assert_eq!(fits.len(), 1);
    assert_eq!(fits[0].len(), 6);
    // Disparity d = k·g + c with g = 1.4/z + 0.05 (grey), k = Σ w_c/σ_c, c = B − Σ w_c μ_c/σ_c:
    // the exact inverse is 1/z = (d − c − 0.05k)/(1.4k), i.e. s = 1/(1.4k), t = −(c + 0.05k)s.
    let p = MonoParams::default();
    let k: f64 = (0..3).map(|i| (W[i] / p.std[i]) as f64).sum();
    let c = B as f64
        - (0..3)
            .map(|i| (W[i] * p.mean[i] / p.std[i]) as f64)
            .sum::<f64>();
    let s = 1.0 / (1.4 * k);
    let t = -(c + 0.05 * k) * s;
    for f in &fits[0] {
        assert!(f.degenerate.is_none(), "{f:?}");
        assert!((f.scale - s).abs() < 0.03 * s, "{f:?} vs s {s}");
        assert!(
            (f.shift - t).abs() < 0.03 * t.abs().max(0.05),
            "{f:?} vs t {t}"
        );
        assert!(f.inlier_fraction > 0.9, "{f:?}");
    }
    let e = depth_errors(&maps[0].range, &truth, None, 1e3).unwrap();
    eprintln!("dynamic model, clean reference: {e:?}");
    // Measured 0.0011 / 1.0.
    assert!(e.abs_rel < 0.005 && e.delta1 > 0.999, "{e:?}");
}

#[test]
fn lower_resolution_output_is_resampled_to_the_face() {
    let dir = tempfile::tempdir().unwrap();
    let (truth, img) = scene();
    let m = load(
        &write_model(dir.path(), Kind::HalfRes),
        MonoParams::default(),
        SparseReference {
            truth: truth.clone(),
            stride: 3,
            noise: 0.0,
            outliers: 0.0,
        },
    );
    let out = m.estimate(&inputs(&img, None)).unwrap();
    let e = depth_errors(&out[0], &truth, None, 1e3).unwrap();
    eprintln!("half-resolution output: {e:?}");
    assert!(e.abs_rel < 0.02 && e.delta1 > 0.99, "{e:?}");
}

#[test]
fn ground_prior_aligns_the_down_face_and_the_rest_falls_back() {
    let dir = tempfile::tempdir().unwrap();
    let (truth, img) = scene();
    let path = write_model(dir.path(), Kind::Fixed4);
    // No confident reference pixel at all.
    let none = SparseReference {
        truth: truth.clone(),
        stride: usize::MAX,
        noise: 0.0,
        outliers: 0.0,
    };
    let mut refs = none.estimate_with_confidence(&inputs(&img, None)).unwrap();
    refs[0].confidence.data.iter_mut().for_each(|c| *c = 0.0);
    refs[0].range.data.iter_mut().for_each(|r| *r = 42.0);
    let m = OnnxMonoDepth::load(&path, MonoParams::default()).unwrap();
    let (maps, fits) = m
        .estimate_aligned(&inputs(&img, Some(HEIGHT)), &refs)
        .unwrap();
    for f in &fits[0] {
        if f.face == CubeFace::Down {
            assert!(f.degenerate.is_none(), "{f:?}");
        } else {
            // The Down face's 90° frustum sees only floor; side faces see some floor
            // (ground prior) too, but the room is small, so they may or may not fit.
            if let Some(d) = f.degenerate {
                assert!(matches!(d, DegenerateFit::TooFewReference { .. }), "{d:?}");
            }
        }
    }
    assert!(
        fits[0]
            .iter()
            .any(|f| f.face == CubeFace::Up && f.degenerate.is_some()),
        "the ceiling has no reference"
    );
    // Down-face pixels (below 55° depression) are metric; Up-face ones are the reference.
    let (mut down, mut up) = (Vec::new(), Vec::new());
    for v in 0..ERP.height {
        for u in 0..ERP.width {
            match CubeFace::of_dir(ERP.pixel_dir(u, v)) {
                CubeFace::Down => down.push((maps[0].range.get(u, v, 0), truth.get(u, v, 0))),
                CubeFace::Up => up.push(maps[0].range.get(u, v, 0)),
                _ => {}
            }
        }
    }
    let rel = down.iter().map(|(p, g)| (p - g).abs() / g).sum::<f32>() / down.len() as f32;
    assert!(rel < 0.02, "Down-face AbsRel {rel}");
    assert!(up.iter().all(|r| *r == 42.0));
    // With the error policy the same input fails with a typed error naming the face.
    let strict = m
        .with_params(MonoParams {
            fallback: FitFallback::Error,
            ..Default::default()
        })
        .unwrap();
    let e = mono_err(
        strict
            .estimate_aligned(&inputs(&img, Some(HEIGHT)), &refs)
            .unwrap_err(),
    );
    assert!(
        matches!(e, MonoError::Degenerate { camera: 0, .. }),
        "{e:?}"
    );
}

#[test]
fn bad_models_give_typed_errors() {
    let dir = tempfile::tempdir().unwrap();
    let garbage = dir.path().join("garbage.onnx");
    std::fs::write(&garbage, b"not an onnx protobuf \xff\xff\xff").unwrap();
    let e = mono_err(OnnxMonoDepth::load(&garbage, MonoParams::default()).unwrap_err());
    assert!(matches!(e, MonoError::Load { .. }), "{e:?}");
    let e = mono_err(
        OnnxMonoDepth::load(&write_model(dir.path(), Kind::Rank2), MonoParams::default())
            .unwrap_err(),
    );
    assert!(
        matches!(&e, MonoError::Output { detail, .. } if detail.contains("rank is 2")),
        "{e:?}"
    );
    let e = mono_err(
        OnnxMonoDepth::load(
            &write_model(dir.path(), Kind::OneChannel),
            MonoParams::default(),
        )
        .unwrap_err(),
    );
    assert!(
        matches!(&e, MonoError::Input { detail, .. } if detail.contains("1 channels")),
        "{e:?}"
    );
    let (truth, img) = scene();
    let nan = load(
        &write_model(dir.path(), Kind::NanOut),
        MonoParams::default(),
        SparseReference {
            truth,
            stride: 3,
            noise: 0.0,
            outliers: 0.0,
        },
    );
    let e = mono_err(nan.estimate(&inputs(&img, None)).unwrap_err());
    assert!(
        matches!(e, MonoError::NonFiniteOutput { count, .. } if count == 56 * 56),
        "{e:?}"
    );
    // Error messages name the file.
    assert!(e.to_string().contains("nan.onnx"), "{e}");
}

// ---------------------------------------------------------------------------------------
// End to end through the CLI on a tiny generated scene bag.

#[test]
fn cli_eval_with_mono_depth_names_the_provider() {
    let dir = tempfile::tempdir().unwrap();
    let bag = eval_common::tiny_bag(dir.path(), "tiny.mcap", true);
    let model = write_model(dir.path(), Kind::Fixed4);
    let out = dir.path().join("out");
    let exe = env!("CARGO_BIN_EXE_stitch4d");
    let base = |extra: &[&str]| {
        let mut c = std::process::Command::new(exe);
        c.arg("eval")
            .arg(&bag)
            .args(["--profile", "ci", "--depth", "mono"])
            .args(["--method", "stitch4d", "--setting", "full", "--json"])
            .args(["--sheet-views", "0"])
            .arg("--out")
            .arg(&out)
            .args(extra)
            .arg("--no-lpips"); // 16-px views are below LPIPS-Alex's 31 px
        c
    };
    let missing = base(&[]).output().unwrap();
    assert!(!missing.status.success());
    assert!(
        String::from_utf8_lossy(&missing.stderr).contains("--mono-model"),
        "{}",
        String::from_utf8_lossy(&missing.stderr)
    );
    let run = base(&["--mono-model", model.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let json: serde_json::Value = serde_json::from_slice(&run.stdout).unwrap();
    let sc = &json["scenes"][0];
    let provider = sc["depth_provider"].as_str().unwrap();
    assert!(
        provider.contains("onnx-mono") && provider.contains("fixed4.onnx"),
        "{provider}"
    );
    assert!(provider.contains("spherical-sweep-stereo"), "{provider}");
    assert_eq!(sc["depth_upper_bound"], false);
    // The report scores the depth that was used against the bag's ground truth.
    let d = &sc["diagnostics"]["full"];
    let (ar, d1) = (
        d["depth_abs_rel"].as_f64().unwrap(),
        d["depth_delta1"].as_f64().unwrap(),
    );
    eprintln!("tiny bag, mono depth from the 1×1-conv model: AbsRel {ar}, δ1 {d1}");
    assert!(
        ar.is_finite() && ar >= 0.0 && (0.0..=1.0).contains(&d1),
        "{d}"
    );
    let md = std::fs::read_to_string(out.join("report.md")).unwrap();
    assert!(md.contains("onnx-mono"), "report.md names the depth");
}
