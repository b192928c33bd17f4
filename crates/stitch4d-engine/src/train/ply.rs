//! Owns PLY export of a Gaussian set (binary little-endian, the 3DGS layout that splat
//! viewers read) and a small reader for checking exported files.
//!
//! # Layouts
//! Every file has one `vertex` element of float properties, in this order:
//! `x y z nx ny nz f_dc_0 f_dc_1 f_dc_2 [f_rest_0..44] opacity scale_0..2 rot_0..3`,
//! the 3DGS `save_ply` layout: positions, zero normals, the degree-0 SH coefficient
//! f_dc = (rgb − 0.5)/C0 with C0 = 0.28209479 (so a viewer's 0.5 + C0·f_dc gives the
//! colour back), optional zero higher-order SH, opacity **logit**, **log** scales and the
//! rotation quaternion (w, x, y, z), unnormalised as stored.
//!
//! - [`PlyMode::Spacetime`] (the model as trained) appends the SpacetimeGS parameters
//!   `trbf_center trbf_scale motion_0..8 omega_0..3` (names as in SpacetimeGS
//!   `oursfull.py::save_ply`) and, for Full appearance, the raw 9 features `feat_0..8`.
//!   Positions are μ (at Δt = 0) and opacity is the base logit o. The decoder MLP is not
//!   in the PLY (it is in the checkpoint).
//! - [`PlyMode::Baked`] evaluates the model at time t into a plain static 3DGS set that any
//!   3DGS viewer opens: position μ(t) = μ + b1Δt + b2Δt² + b3Δt³, rotation
//!   q(t) = normalize(q + Δt·ω), opacity logit(sigmoid(o)·exp(−(Δt/e^s)²)), Δt = t − μ_t
//!   (SpacetimeGS render-time formulas). Gaussians whose opacity at t is below
//!   `min_opacity` are left out. Full appearance is baked to rgb = sigmoid(albedo): the
//!   view-dependent MLP term cannot be expressed in a static viewer and is dropped.
//!
//! Colour of Lite models is the splatted RGB itself; it is not clamped, so the export is
//! invertible.

use crate::splat::{Appearance, Gaussians};
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

/// Degree-0 real spherical-harmonic constant 1/(2√π).
pub const SH_C0: f32 = 0.282_094_8;
/// Number of higher-order SH coefficients of a degree-3 3DGS file (15 per channel × 3).
pub const SH_REST: usize = 45;

/// Errors from PLY export and reading.
#[derive(Debug, thiserror::Error)]
pub enum PlyError {
    /// Occurs when the file cannot be created, written or read.
    #[error("PLY {path}: {source}")]
    Io {
        path: PathBuf,
        source: std::io::Error,
    },
    /// Occurs when a PLY header or body is not what this reader supports.
    #[error("PLY {path}: {detail}")]
    Format { path: PathBuf, detail: String },
    /// Occurs when the model fails validation before export.
    #[error("cannot export an invalid model: {0}")]
    Model(String),
}

/// What to write.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum PlyMode {
    /// The 4D model's parameters plus SpacetimeGS extras.
    Spacetime,
    /// A static 3DGS set evaluated at time `t` (normalised time of the model's window).
    Baked { t: f32, min_opacity: f32 },
}

/// Export options.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PlyOptions {
    pub mode: PlyMode,
    /// Write `f_rest_0..44` as zeros (degree-3 layout; some viewers expect it).
    pub sh_rest_zeros: bool,
}

impl Default for PlyOptions {
    fn default() -> Self {
        Self {
            mode: PlyMode::Spacetime,
            sh_rest_zeros: false,
        }
    }
}

impl PlyOptions {
    /// Baked at `t`, dropping Gaussians below 1/255 opacity, with the degree-3 layout.
    pub fn baked(t: f32) -> Self {
        Self {
            mode: PlyMode::Baked {
                t,
                min_opacity: 1.0 / 255.0,
            },
            sh_rest_zeros: true,
        }
    }
}

fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

fn logit(p: f32) -> f32 {
    let p = p.clamp(1e-7, 1.0 - 1e-7);
    (p / (1.0 - p)).ln()
}

/// The property names of a file written with `opts` for a model of `appearance`.
pub fn property_names(appearance: Appearance, opts: &PlyOptions) -> Vec<String> {
    let mut n: Vec<String> = ["x", "y", "z", "nx", "ny", "nz"]
        .iter()
        .map(|s| s.to_string())
        .collect();
    n.extend((0..3).map(|i| format!("f_dc_{i}")));
    if opts.sh_rest_zeros {
        n.extend((0..SH_REST).map(|i| format!("f_rest_{i}")));
    }
    n.push("opacity".into());
    n.extend((0..3).map(|i| format!("scale_{i}")));
    n.extend((0..4).map(|i| format!("rot_{i}")));
    if opts.mode == PlyMode::Spacetime {
        n.push("trbf_center".into());
        n.push("trbf_scale".into());
        n.extend((0..9).map(|i| format!("motion_{i}")));
        n.extend((0..4).map(|i| format!("omega_{i}")));
        if appearance == Appearance::Full {
            n.extend((0..9).map(|i| format!("feat_{i}")));
        }
    }
    n
}

/// The view-independent base colour of Gaussian `i` in [0, 1].
pub fn base_rgb(model: &Gaussians, i: usize) -> [f32; 3] {
    let fd = model.appearance.feature_dim();
    let feat = &model.features[i * fd..(i + 1) * fd];
    match model.appearance {
        Appearance::Lite => [feat[0], feat[1], feat[2]],
        Appearance::Full => [sigmoid(feat[0]), sigmoid(feat[1]), sigmoid(feat[2])],
    }
}

/// Gaussian `i` as a static Gaussian at model time `t` (SpacetimeGS: polynomial motion,
/// linear rotation change, temporal RBF opacity): position, unit rotation and opacity in
/// [0, 1]; `None` when that opacity is below `min_opacity`. The one evaluation behind
/// baked PLY files and the node's point cloud.
pub fn baked_at(
    model: &Gaussians,
    i: usize,
    t: f32,
    min_opacity: f32,
) -> Option<([f32; 3], [f32; 4], f32)> {
    let mu = &model.means[3 * i..3 * i + 3];
    let b = &model.motion[9 * i..9 * i + 9];
    let q = &model.rotation[4 * i..4 * i + 4];
    let w = &model.omega[4 * i..4 * i + 4];
    let dt = t - model.t_center[i];
    let op = sigmoid(model.opacity[i]) * (-(dt / model.t_scale[i].exp()).powi(2)).exp();
    // 0/0 when Δt = 0 and e^s underflows: the Gaussian is at its temporal peak
    let op = if op.is_nan() {
        sigmoid(model.opacity[i])
    } else {
        op
    };
    if op < min_opacity {
        return None;
    }
    let pos: [f32; 3] =
        std::array::from_fn(|k| mu[k] + b[k] * dt + b[3 + k] * dt * dt + b[6 + k] * dt * dt * dt);
    let mut r: [f32; 4] = std::array::from_fn(|k| q[k] + dt * w[k]);
    let norm = r.iter().map(|v| v * v).sum::<f32>().sqrt();
    if norm > 1e-12 {
        for v in &mut r {
            *v /= norm;
        }
    }
    Some((pos, r, op))
}

/// Appends one Gaussian's row for `opts`; false (nothing appended) when the baked
/// opacity is below the threshold.
fn row(model: &Gaussians, i: usize, opts: &PlyOptions, out: &mut Vec<f32>) -> bool {
    let fd = model.appearance.feature_dim();
    let feat = &model.features[i * fd..(i + 1) * fd];
    let rgb = base_rgb(model, i);
    let mu = &model.means[3 * i..3 * i + 3];
    let b = &model.motion[9 * i..9 * i + 9];
    let q = &model.rotation[4 * i..4 * i + 4];
    let w = &model.omega[4 * i..4 * i + 4];
    let (pos, rot, opacity) = match opts.mode {
        PlyMode::Spacetime => (
            [mu[0], mu[1], mu[2]],
            [q[0], q[1], q[2], q[3]],
            model.opacity[i],
        ),
        PlyMode::Baked { t, min_opacity } => match baked_at(model, i, t, min_opacity) {
            Some((pos, r, op)) => (pos, r, logit(op)),
            None => return false,
        },
    };
    out.extend_from_slice(&pos);
    out.extend_from_slice(&[0.0; 3]);
    out.extend(rgb.iter().map(|c| (c - 0.5) / SH_C0));
    if opts.sh_rest_zeros {
        out.extend(std::iter::repeat_n(0.0, SH_REST));
    }
    out.push(opacity);
    out.extend_from_slice(&model.log_scale[3 * i..3 * i + 3]);
    out.extend_from_slice(&rot);
    if opts.mode == PlyMode::Spacetime {
        out.push(model.t_center[i]);
        out.push(model.t_scale[i]);
        out.extend_from_slice(b);
        out.extend_from_slice(w);
        if model.appearance == Appearance::Full {
            out.extend_from_slice(feat);
        }
    }
    true
}

/// Encodes the PLY file in memory.
pub fn to_bytes(model: &Gaussians, opts: &PlyOptions) -> Result<Vec<u8>, PlyError> {
    model
        .validate()
        .map_err(|e| PlyError::Model(e.to_string()))?;
    let names = property_names(model.appearance, opts);
    let mut body: Vec<f32> = Vec::with_capacity(model.len() * names.len());
    let mut count = 0usize;
    for i in 0..model.len() {
        if row(model, i, opts, &mut body) {
            count += 1;
        }
    }
    let mut header = String::from("ply\nformat binary_little_endian 1.0\n");
    header.push_str("comment stitch4d SpacetimeGS export\n");
    if let PlyMode::Baked { t, .. } = opts.mode {
        header.push_str(&format!("comment baked at normalised time {t}\n"));
    }
    header.push_str(&format!("element vertex {count}\n"));
    for n in &names {
        header.push_str(&format!("property float {n}\n"));
    }
    header.push_str("end_header\n");
    let mut bytes = header.into_bytes();
    bytes.reserve(body.len() * 4);
    for v in body {
        bytes.extend_from_slice(&v.to_le_bytes());
    }
    Ok(bytes)
}

/// Writes the model to `path` (see the module docs for the layout).
pub fn write(path: &Path, model: &Gaussians, opts: &PlyOptions) -> Result<(), PlyError> {
    let bytes = to_bytes(model, opts)?;
    let io = |source| PlyError::Io {
        path: path.to_path_buf(),
        source,
    };
    let f = std::fs::File::create(path).map_err(io)?;
    let mut w = BufWriter::new(f);
    w.write_all(&bytes).map_err(io)?;
    w.flush().map_err(io)
}

/// A read-back PLY vertex table: property names and row-major float values.
#[derive(Clone, Debug, PartialEq)]
pub struct PlyTable {
    pub names: Vec<String>,
    pub rows: usize,
    pub values: Vec<f32>,
}

impl PlyTable {
    /// Column of property `name`, if present.
    pub fn column(&self, name: &str) -> Option<Vec<f32>> {
        let k = self.names.iter().position(|n| n == name)?;
        let w = self.names.len();
        Some((0..self.rows).map(|r| self.values[r * w + k]).collect())
    }
}

/// Reads a binary little-endian PLY whose only element is `vertex` with float properties
/// (what [`write()`] produces).
pub fn read(path: &Path) -> Result<PlyTable, PlyError> {
    let bytes = std::fs::read(path).map_err(|source| PlyError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    parse(&bytes, path)
}

/// Parses PLY bytes; `path` labels errors.
pub fn parse(bytes: &[u8], path: &Path) -> Result<PlyTable, PlyError> {
    let fmt = |detail: String| PlyError::Format {
        path: path.to_path_buf(),
        detail,
    };
    const END: &[u8] = b"end_header\n";
    let end = bytes
        .windows(END.len())
        .position(|w| w == END)
        .ok_or_else(|| fmt("no end_header".into()))?;
    let header = std::str::from_utf8(&bytes[..end]).map_err(|e| fmt(format!("header: {e}")))?;
    let mut lines = header.lines();
    if lines.next() != Some("ply") {
        return Err(fmt("missing 'ply' magic".into()));
    }
    let mut rows = None;
    let mut names = Vec::new();
    for line in lines {
        let parts: Vec<&str> = line.split_whitespace().collect();
        match parts.as_slice() {
            ["format", "binary_little_endian", "1.0"] => {}
            ["format", other, ..] => return Err(fmt(format!("unsupported format {other}"))),
            ["comment", ..] => {}
            ["element", "vertex", n] => {
                rows = Some(n.parse::<usize>().map_err(|e| fmt(format!("count: {e}")))?)
            }
            ["element", other, ..] => return Err(fmt(format!("unsupported element {other}"))),
            ["property", "float", name] => names.push(name.to_string()),
            ["property", ty, ..] => return Err(fmt(format!("unsupported property type {ty}"))),
            _ => return Err(fmt(format!("unexpected header line {line:?}"))),
        }
    }
    let rows = rows.ok_or_else(|| fmt("no vertex element".into()))?;
    let body = &bytes[end + END.len()..];
    let want = rows
        .checked_mul(names.len())
        .and_then(|v| v.checked_mul(4))
        .ok_or_else(|| fmt("size overflow".into()))?;
    if body.len() != want {
        return Err(fmt(format!(
            "body has {} bytes, expected {want}",
            body.len()
        )));
    }
    let values = body
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect();
    Ok(PlyTable {
        names,
        rows,
        values,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::splat::Gaussian;

    fn model(appearance: Appearance) -> Gaussians {
        let mut m = Gaussians::new(appearance, false);
        let mut a = Gaussian::isotropic([1.0, 2.0, 3.0], 0.5, 0.3, &[0.2, 0.4, 0.9, 1.0, 2.0]);
        a.motion = [0.1, 0.0, 0.0, 0.0, 0.2, 0.0, 0.0, 0.0, 0.3];
        a.omega = [0.0, 1.0, 0.0, 0.0];
        a.t_center = 0.25;
        a.t_scale = -1.0;
        m.push(&a);
        let mut b = Gaussian::isotropic([-1.0, 0.0, 0.5], 0.1, -2.0, &[0.5, 0.5, 0.5]);
        b.t_center = 0.9;
        b.t_scale = -3.0; // e^s ≈ 0.05: invisible far from t = 0.9
        m.push(&b);
        m
    }

    #[test]
    fn spacetime_export_has_3dgs_header_and_reads_back() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("m.ply");
        let m = model(Appearance::Lite);
        write(&path, &m, &PlyOptions::default()).unwrap();
        let bytes = std::fs::read(&path).unwrap();
        let text = String::from_utf8_lossy(&bytes[..400]);
        assert!(text.starts_with("ply\nformat binary_little_endian 1.0\n"));
        assert!(text.contains("element vertex 2\nproperty float x\nproperty float y\n"));
        let t = read(&path).unwrap();
        assert_eq!(t.rows, 2);
        let first: Vec<&str> = t.names.iter().take(17).map(|s| s.as_str()).collect();
        assert_eq!(
            first,
            [
                "x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2", "opacity",
                "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3"
            ]
        );
        assert_eq!(t.column("x").unwrap(), vec![1.0, -1.0]);
        let fdc = t.column("f_dc_2").unwrap();
        assert!((0.5 + SH_C0 * fdc[0] - 0.9).abs() < 1e-6);
        assert_eq!(t.column("opacity").unwrap(), vec![0.3, -2.0]);
        assert_eq!(t.column("scale_1").unwrap()[0], 0.5f32.ln());
        assert_eq!(t.column("trbf_center").unwrap(), vec![0.25, 0.9]);
        assert_eq!(t.column("motion_8").unwrap(), vec![0.3, 0.0]);
        assert_eq!(t.column("omega_1").unwrap(), vec![1.0, 0.0]);
        assert!(t.column("feat_0").is_none());
        assert_eq!(t.names.len(), 17 + 2 + 9 + 4);
        // Full appearance carries the raw features
        let full = to_bytes(&model(Appearance::Full), &PlyOptions::default()).unwrap();
        let tf = parse(&full, &path).unwrap();
        assert_eq!(tf.column("feat_4").unwrap()[0], 2.0);
        let c = tf.column("f_dc_0").unwrap()[0];
        assert!((0.5 + SH_C0 * c - sigmoid(0.2)).abs() < 1e-6);
    }

    #[test]
    fn baked_export_moves_and_fades() {
        let m = model(Appearance::Lite);
        let opts = PlyOptions::baked(0.75);
        let t = parse(&to_bytes(&m, &opts).unwrap(), Path::new("b.ply")).unwrap();
        // Gaussian b (t_center 0.9, e^s = e^-3) has opacity ~0.12·exp(−(0.15/0.0498)²) ≈ 1e-5
        assert_eq!(t.rows, 1);
        assert_eq!(t.names.len(), 17 + SH_REST);
        assert!(t.column("trbf_center").is_none());
        let dt = 0.5f32;
        let x = t.column("x").unwrap()[0];
        assert!((x - (1.0 + 0.1 * dt)).abs() < 1e-6);
        let y = t.column("y").unwrap()[0];
        assert!((y - (2.0 + 0.2 * dt * dt)).abs() < 1e-6);
        let z = t.column("z").unwrap()[0];
        assert!((z - (3.0 + 0.3 * dt * dt * dt)).abs() < 1e-6);
        // q(t) = normalize((1, 0.5, 0, 0))
        let r0 = t.column("rot_0").unwrap()[0];
        let r1 = t.column("rot_1").unwrap()[0];
        assert!((r0 - 1.0 / 1.25f32.sqrt()).abs() < 1e-6);
        assert!((r1 - 0.5 / 1.25f32.sqrt()).abs() < 1e-6);
        let want = sigmoid(0.3) * (-(dt / (-1.0f32).exp()).powi(2)).exp();
        let op = sigmoid(t.column("opacity").unwrap()[0]);
        assert!((op - want).abs() < 1e-6, "{op} vs {want}");
        assert!(t.column("f_rest_44").unwrap().iter().all(|v| *v == 0.0));
    }

    #[test]
    fn malformed_files_are_errors() {
        let p = Path::new("bad.ply");
        assert!(parse(b"nope", p).is_err());
        assert!(parse(b"ply\nformat ascii 1.0\nend_header\n", p).is_err());
        let good = to_bytes(&model(Appearance::Lite), &PlyOptions::default()).unwrap();
        assert!(parse(&good[..good.len() - 3], p).is_err());
    }
}
