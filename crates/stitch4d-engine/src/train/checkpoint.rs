//! Owns training checkpoints: the Gaussian set, the Adam state, the iteration and the
//! training configuration in one safetensors file, written atomically.
//!
//! # Format (version 1)
//! A safetensors container (little-endian f32 tensors by name + a JSON string map):
//! - `model.<group>`: each parameter group, shape `[n, stride]` (`model.mlp`: `[len]`);
//! - `adam.m.<group>`, `adam.v.<group>`: Adam moments, same shapes;
//! - metadata: `format` = `stitch4d-checkpoint`, `version` = `1`, `iteration`,
//!   `appearance` (`Lite`/`Full`), `ray_origin_input`, `n_gaussians`, `extent` (f64 as
//!   JSON), `adam_config` (JSON), `adam_steps` (JSON map group → step), `config` (the
//!   caller's training config as JSON), `data_crc32`: the CRC-32 of every tensor's bytes
//!   in name order (safetensors has no checksum; a flipped bit in the data would
//!   otherwise load as a different model). Files written before it was added (no key)
//!   load unchecked, with a warning.
//!
//! Group names are `ParamGroup::name()`. f32 values are stored bit-exactly, f64 values
//! through JSON's shortest round-trip form, so a save/load round trip is exact.
//!
//! # Atomicity
//! [`save`] writes `<path>.tmp`, fsyncs it, renames it over `path` and fsyncs the
//! directory (POSIX rename is atomic), so a crash leaves either the old or the new
//! checkpoint, never a torn one; a save that fails (a full disk, a missing directory)
//! removes its temporary file and leaves the previous checkpoint as it was. [`load`]
//! never writes; any damaged file gives a [`CheckpointError`] (the safetensors parser
//! bounds-checks every offset, the CRC covers the data, and every parameter and Adam
//! moment must be finite, second moments ≥ 0). Both crash points are failpoints
//! (`util::failpoint`: `checkpoint.mid_write` after half the bytes, `checkpoint.before_rename`
//! after the fsync), which the fault tests (`tests/checkpoint_faults.rs`) abort at.

use super::adam::{Adam, AdamConfig, GroupState};
use crate::splat::{Appearance, Gaussians, ParamGroup};
use crate::util::failpoint;
use safetensors::tensor::TensorView;
use safetensors::{Dtype, SafeTensors};
use std::collections::HashMap;
use std::io::Write;
use std::path::{Path, PathBuf};

/// Metadata key of the tensor data's CRC-32 (module docs).
const CRC_KEY: &str = "data_crc32";

/// Value of the `format` metadata key.
pub const FORMAT: &str = "stitch4d-checkpoint";
/// Format version written and accepted.
pub const VERSION: u32 = 1;

/// Errors from saving or loading a checkpoint.
#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    /// Occurs when reading, writing, syncing or renaming a file fails.
    #[error("checkpoint {path}: {op}: {source}")]
    Io {
        path: PathBuf,
        op: &'static str,
        source: std::io::Error,
    },
    /// Occurs when the file is not a readable safetensors container (truncated, corrupt).
    #[error("checkpoint {path} is damaged or not a safetensors file: {detail}")]
    Corrupt { path: PathBuf, detail: String },
    /// Occurs when the metadata is missing a key or has a bad value.
    #[error("checkpoint {path}: metadata {key:?}: {detail}")]
    Metadata {
        path: PathBuf,
        key: String,
        detail: String,
    },
    /// Occurs when a tensor is missing or has the wrong dtype or shape.
    #[error("checkpoint {path}: tensor {name:?}: {detail}")]
    Tensor {
        path: PathBuf,
        name: String,
        detail: String,
    },
    /// Occurs when the model or optimiser state is inconsistent before saving.
    #[error("checkpoint state is inconsistent: {0}")]
    Invalid(String),
}

/// Everything needed to resume training.
#[derive(Clone, Debug, PartialEq)]
pub struct Checkpoint {
    pub iteration: u64,
    pub model: Gaussians,
    pub adam: Adam,
    /// The engine's state and configuration (serialised by the caller).
    pub config: serde_json::Value,
}

fn tensor_shape(model: &Gaussians, g: ParamGroup) -> Vec<usize> {
    if g.per_gaussian() {
        vec![model.len(), model.stride(g)]
    } else {
        vec![model.group(g).len()]
    }
}

fn le_bytes(v: &[f32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

/// Serialises a checkpoint into safetensors bytes.
pub fn to_bytes(ck: &Checkpoint) -> Result<Vec<u8>, CheckpointError> {
    ck.model
        .validate()
        .map_err(|e| CheckpointError::Invalid(e.to_string()))?;
    ck.adam
        .check(&ck.model)
        .map_err(|e| CheckpointError::Invalid(e.to_string()))?;
    let mut owned: Vec<(String, Vec<usize>, Vec<u8>)> = Vec::new();
    for g in ParamGroup::ALL {
        let shape = tensor_shape(&ck.model, g);
        let st = ck.adam.state(g);
        owned.push((
            format!("model.{}", g.name()),
            shape.clone(),
            le_bytes(ck.model.group(g)),
        ));
        owned.push((
            format!("adam.m.{}", g.name()),
            shape.clone(),
            le_bytes(&st.m),
        ));
        owned.push((format!("adam.v.{}", g.name()), shape, le_bytes(&st.v)));
    }
    let mut views = Vec::with_capacity(owned.len());
    for (name, shape, data) in &owned {
        let v = TensorView::new(Dtype::F32, shape.clone(), data)
            .map_err(|e| CheckpointError::Invalid(format!("{name}: {e}")))?;
        views.push((name.clone(), v));
    }
    let steps: HashMap<&str, u64> = ParamGroup::ALL
        .iter()
        .map(|g| (g.name(), ck.adam.state(*g).step))
        .collect();
    let mut meta = HashMap::new();
    meta.insert("format".to_string(), FORMAT.to_string());
    meta.insert("version".to_string(), VERSION.to_string());
    meta.insert("iteration".to_string(), ck.iteration.to_string());
    meta.insert("appearance".to_string(), json(&ck.model.appearance)?);
    meta.insert(
        "ray_origin_input".to_string(),
        ck.model.ray_origin_input.to_string(),
    );
    meta.insert("n_gaussians".to_string(), ck.model.len().to_string());
    meta.insert("extent".to_string(), json(&ck.adam.extent)?);
    meta.insert("adam_config".to_string(), json(&ck.adam.config)?);
    meta.insert("adam_steps".to_string(), json(&steps)?);
    meta.insert("config".to_string(), json(&ck.config)?);
    let mut names: Vec<&String> = owned.iter().map(|(n, _, _)| n).collect();
    names.sort();
    let mut crc = crc32fast::Hasher::new();
    for n in names {
        if let Some((_, _, data)) = owned.iter().find(|(m, _, _)| m == n) {
            crc.update(data);
        }
    }
    meta.insert(CRC_KEY.to_string(), crc.finalize().to_string());
    safetensors::serialize(views, Some(meta))
        .map_err(|e| CheckpointError::Invalid(format!("serialise: {e}")))
}

/// A metadata value as JSON text.
fn json<T: serde::Serialize + ?Sized>(v: &T) -> Result<String, CheckpointError> {
    serde_json::to_string(v).map_err(|e| CheckpointError::Invalid(e.to_string()))
}

/// Writes `ck` to `path` atomically (temporary file, fsync, rename, directory fsync).
/// On any error the previous file at `path` is untouched.
pub fn save(path: &Path, ck: &Checkpoint) -> Result<(), CheckpointError> {
    let bytes = to_bytes(ck)?;
    let mut tmp_name = path.as_os_str().to_owned();
    tmp_name.push(".tmp");
    let tmp = PathBuf::from(tmp_name);
    let io = |op: &'static str, p: &Path| {
        let p = p.to_path_buf();
        move |source| CheckpointError::Io {
            path: p,
            op,
            source,
        }
    };
    let written = (|| {
        let mut f = std::fs::File::create(&tmp).map_err(io("create temporary file", &tmp))?;
        let half = bytes.len() / 2;
        f.write_all(&bytes[..half]).map_err(io("write", &tmp))?;
        failpoint("checkpoint.mid_write");
        f.write_all(&bytes[half..]).map_err(io("write", &tmp))?;
        f.sync_all().map_err(io("fsync", &tmp))?;
        failpoint("checkpoint.before_rename");
        std::fs::rename(&tmp, path).map_err(io("rename into place", path))
    })();
    if let Err(e) = written {
        // the previous checkpoint at `path` is untouched; leave no half-written file
        let _ = std::fs::remove_file(&tmp);
        return Err(e);
    }
    // Persist the rename itself; best effort where directories cannot be opened.
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        if let Ok(d) = std::fs::File::open(dir) {
            let _ = d.sync_all();
        }
    }
    Ok(())
}

/// Reads and validates a checkpoint file.
pub fn load(path: &Path) -> Result<Checkpoint, CheckpointError> {
    let bytes = std::fs::read(path).map_err(|source| CheckpointError::Io {
        path: path.to_path_buf(),
        op: "read",
        source,
    })?;
    from_bytes(&bytes, path)
}

/// Parses checkpoint bytes; `path` only labels errors.
pub fn from_bytes(bytes: &[u8], path: &Path) -> Result<Checkpoint, CheckpointError> {
    let p = || path.to_path_buf();
    let st = SafeTensors::deserialize(bytes).map_err(|e| CheckpointError::Corrupt {
        path: p(),
        detail: e.to_string(),
    })?;
    let (_, header) = SafeTensors::read_metadata(bytes).map_err(|e| CheckpointError::Corrupt {
        path: p(),
        detail: e.to_string(),
    })?;
    let empty = HashMap::new();
    let meta = header.metadata().as_ref().unwrap_or(&empty);
    let get = |key: &str| -> Result<&String, CheckpointError> {
        meta.get(key).ok_or_else(|| CheckpointError::Metadata {
            path: p(),
            key: key.to_string(),
            detail: "missing".into(),
        })
    };
    let bad = |key: &str, detail: String| CheckpointError::Metadata {
        path: p(),
        key: key.to_string(),
        detail,
    };
    fn parse_json<T: serde::de::DeserializeOwned>(s: &str) -> Result<T, String> {
        serde_json::from_str(s).map_err(|e| e.to_string())
    }
    if get("format")? != FORMAT {
        return Err(bad("format", format!("expected {FORMAT:?}")));
    }
    let version: u32 = get("version")?
        .parse()
        .map_err(|e| bad("version", format!("{e}")))?;
    if version != VERSION {
        return Err(bad(
            "version",
            format!("{version} unsupported (expected {VERSION})"),
        ));
    }
    let iteration: u64 = get("iteration")?
        .parse()
        .map_err(|e| bad("iteration", format!("{e}")))?;
    let appearance: Appearance =
        parse_json(get("appearance")?).map_err(|e| bad("appearance", e))?;
    let ray_origin_input: bool = get("ray_origin_input")?
        .parse()
        .map_err(|e| bad("ray_origin_input", format!("{e}")))?;
    let n: usize = get("n_gaussians")?
        .parse()
        .map_err(|e| bad("n_gaussians", format!("{e}")))?;
    let extent: f64 = parse_json(get("extent")?).map_err(|e| bad("extent", e))?;
    let adam_config: AdamConfig =
        parse_json(get("adam_config")?).map_err(|e| bad("adam_config", e))?;
    let steps: HashMap<String, u64> =
        parse_json(get("adam_steps")?).map_err(|e| bad("adam_steps", e))?;
    let config: serde_json::Value = parse_json(get("config")?).map_err(|e| bad("config", e))?;
    match meta.get(CRC_KEY) {
        Some(want) => {
            let want: u32 = want.parse().map_err(|e| bad(CRC_KEY, format!("{e}")))?;
            let mut names = st.names();
            names.sort();
            let mut crc = crc32fast::Hasher::new();
            for n in names {
                if let Ok(t) = st.tensor(n) {
                    crc.update(t.data());
                }
            }
            let got = crc.finalize();
            if got != want {
                return Err(CheckpointError::Corrupt {
                    path: p(),
                    detail: format!(
                        "tensor data CRC-32 {got:08x}, the file records {want:08x}: the data was changed after it was written"
                    ),
                });
            }
        }
        None => tracing::warn!(
            "checkpoint {} has no {CRC_KEY} (written before checksums): its data is not verified",
            path.display()
        ),
    }

    let mut model = Gaussians::new(appearance, ray_origin_input);
    let mlp_len = model.mlp_len();
    let mut groups = Vec::with_capacity(ParamGroup::ALL.len());
    let read = |name: &str, shape: &[usize]| -> Result<Vec<f32>, CheckpointError> {
        let terr = |detail: String| CheckpointError::Tensor {
            path: p(),
            name: name.to_string(),
            detail,
        };
        let t = st.tensor(name).map_err(|_| terr("missing".into()))?;
        if t.dtype() != Dtype::F32 {
            return Err(terr(format!("dtype {:?}, expected F32", t.dtype())));
        }
        if t.shape() != shape {
            return Err(terr(format!("shape {:?}, expected {shape:?}", t.shape())));
        }
        Ok(t.data()
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .collect())
    };
    for g in ParamGroup::ALL {
        let shape = if g.per_gaussian() {
            vec![n, g.stride(appearance)]
        } else {
            vec![mlp_len]
        };
        let values = read(&format!("model.{}", g.name()), &shape)?;
        model.group_vec_replace(g, values);
        let m = read(&format!("adam.m.{}", g.name()), &shape)?;
        let v = read(&format!("adam.v.{}", g.name()), &shape)?;
        for (name, values, nonneg) in [("m", &m, false), ("v", &v, true)] {
            if let Some(k) = values
                .iter()
                .position(|x| !x.is_finite() || (nonneg && *x < 0.0))
            {
                return Err(CheckpointError::Tensor {
                    path: p(),
                    name: format!("adam.{name}.{}", g.name()),
                    detail: format!(
                        "value {} at index {k} ({})",
                        values[k],
                        if nonneg {
                            "second moments must be finite and ≥ 0"
                        } else {
                            "moments must be finite"
                        }
                    ),
                });
            }
        }
        let step = *steps
            .get(g.name())
            .ok_or_else(|| bad("adam_steps", format!("no step for {}", g.name())))?;
        groups.push(GroupState { m, v, step });
    }
    model.validate().map_err(|e| CheckpointError::Tensor {
        path: p(),
        name: "model".into(),
        detail: e.to_string(),
    })?;
    let adam = Adam {
        config: adam_config,
        extent,
        groups,
    };
    Ok(Checkpoint {
        iteration,
        model,
        adam,
        config,
    })
}

/// Replacing a group's vector wholesale (the model exposes only slices of fixed length).
trait ReplaceGroup {
    fn group_vec_replace(&mut self, g: ParamGroup, values: Vec<f32>);
}

impl ReplaceGroup for Gaussians {
    fn group_vec_replace(&mut self, g: ParamGroup, values: Vec<f32>) {
        match g {
            ParamGroup::Means => self.means = values,
            ParamGroup::Motion => self.motion = values,
            ParamGroup::Rotation => self.rotation = values,
            ParamGroup::Omega => self.omega = values,
            ParamGroup::LogScale => self.log_scale = values,
            ParamGroup::Opacity => self.opacity = values,
            ParamGroup::TCenter => self.t_center = values,
            ParamGroup::TScale => self.t_scale = values,
            ParamGroup::Features => self.features = values,
            ParamGroup::Mlp => self.mlp = values,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::splat::Gaussian;
    use crate::util::Rng;

    fn sample(appearance: Appearance, n: usize, seed: u64) -> Checkpoint {
        let mut rng = Rng::new(seed);
        let mut model = Gaussians::new(appearance, appearance == Appearance::Full);
        model.init_mlp(&mut rng);
        for _ in 0..n {
            let mut g = Gaussian::isotropic(
                [
                    rng.normal() as f32,
                    rng.normal() as f32,
                    rng.normal() as f32,
                ],
                0.1,
                rng.normal() as f32,
                &[rng.f64() as f32; 9],
            );
            g.motion[4] = rng.normal() as f32 * 1e-3;
            g.t_center = rng.f64() as f32;
            model.push(&g);
        }
        let mut adam = Adam::new(AdamConfig::default(), 3.7, &model);
        let mut grads = model.zeros_like();
        for g in ParamGroup::ALL {
            for v in grads.group_mut(g) {
                *v = rng.normal() as f32;
            }
        }
        adam.step(&mut model, &grads).unwrap();
        adam.step(&mut model, &grads).unwrap();
        Checkpoint {
            iteration: 1234,
            model,
            adam,
            config: serde_json::json!({"batch": 4, "lr_scale": 0.1}),
        }
    }

    fn bits(v: &[f32]) -> Vec<u32> {
        v.iter().map(|x| x.to_bits()).collect()
    }

    #[test]
    fn round_trip_is_bitwise_exact() {
        let dir = tempfile::tempdir().unwrap();
        for (app, n) in [
            (Appearance::Full, 17),
            (Appearance::Lite, 5),
            (Appearance::Lite, 0),
        ] {
            let ck = sample(app, n, n as u64);
            let path = dir.path().join("ck.safetensors");
            save(&path, &ck).unwrap();
            let back = load(&path).unwrap();
            assert_eq!(back.iteration, ck.iteration);
            assert_eq!(back.config, ck.config);
            assert_eq!(back.adam.config, ck.adam.config);
            assert_eq!(back.adam.extent.to_bits(), ck.adam.extent.to_bits());
            for g in ParamGroup::ALL {
                assert_eq!(bits(back.model.group(g)), bits(ck.model.group(g)));
                assert_eq!(bits(&back.adam.state(g).m), bits(&ck.adam.state(g).m));
                assert_eq!(bits(&back.adam.state(g).v), bits(&ck.adam.state(g).v));
                assert_eq!(back.adam.state(g).step, ck.adam.state(g).step);
            }
            assert_eq!(back, ck);
        }
        assert!(!dir.path().join("ck.safetensors.tmp").exists());
    }

    /// A checkpoint of an optimiser that has not stepped yet (every moment exactly 0: a
    /// second moment of 0 is valid, only a negative one is not) loads as saved.
    #[test]
    fn zero_moments_are_valid() {
        let dir = tempfile::tempdir().unwrap();
        let mut ck = sample(Appearance::Lite, 4, 9);
        ck.adam = Adam::new(ck.adam.config.clone(), ck.adam.extent, &ck.model);
        for g in ParamGroup::ALL {
            assert!(ck.adam.state(g).v.iter().all(|&v| v == 0.0));
        }
        let path = dir.path().join("fresh.safetensors");
        save(&path, &ck).unwrap();
        assert_eq!(load(&path).unwrap(), ck);
    }

    #[test]
    fn damaged_files_are_errors_and_keep_the_good_checkpoint() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("ck.safetensors");
        let ck = sample(Appearance::Full, 6, 1);
        save(&path, &ck).unwrap();
        let good = std::fs::read(&path).unwrap();
        // every truncation length is an error, never a panic
        for cut in (0..good.len()).step_by(97).chain([good.len() - 1]) {
            let r = from_bytes(&good[..cut], &path);
            assert!(r.is_err(), "truncated at {cut} loaded");
        }
        // flipped header bytes
        let mut bad = good.clone();
        for b in bad.iter_mut().skip(8).take(40) {
            *b ^= 0x5a;
        }
        assert!(matches!(
            from_bytes(&bad, &path),
            Err(CheckpointError::Corrupt { .. })
        ));
        // a save that fails (inconsistent state) leaves the previous file intact
        let mut broken = ck.clone();
        broken.adam.state_mut(ParamGroup::Opacity).m.pop();
        assert!(matches!(
            save(&path, &broken),
            Err(CheckpointError::Invalid(_))
        ));
        assert_eq!(std::fs::read(&path).unwrap(), good);
        // a save into a missing directory fails with the path named
        let err = save(&dir.path().join("nope/ck.safetensors"), &ck).unwrap_err();
        assert!(err.to_string().contains("nope"));
        assert_eq!(load(&path).unwrap(), ck);
    }

    /// `bytes` with tensor `name`'s f32 at `index` set to `value`, the CRC recomputed
    /// (`fix_crc`) so that only the value itself is wrong, or left as it was.
    fn with_value(bytes: &[u8], name: &str, index: usize, value: f32, fix_crc: bool) -> Vec<u8> {
        let st = SafeTensors::deserialize(bytes).unwrap();
        let (_, hdr) = SafeTensors::read_metadata(bytes).unwrap();
        let mut meta = hdr.metadata().clone().unwrap();
        let mut owned: Vec<(String, Vec<usize>, Vec<u8>)> = st
            .tensors()
            .into_iter()
            .map(|(n, t)| (n, t.shape().to_vec(), t.data().to_vec()))
            .collect();
        let t = owned.iter_mut().find(|t| t.0 == name).unwrap();
        t.2[index * 4..index * 4 + 4].copy_from_slice(&value.to_le_bytes());
        if fix_crc {
            owned.sort_by(|a, b| a.0.cmp(&b.0));
            let mut crc = crc32fast::Hasher::new();
            for t in &owned {
                crc.update(&t.2);
            }
            meta.insert(CRC_KEY.into(), crc.finalize().to_string());
        }
        let views: Vec<(String, TensorView)> = owned
            .iter()
            .map(|(n, sh, d)| {
                (
                    n.clone(),
                    TensorView::new(Dtype::F32, sh.clone(), d).unwrap(),
                )
            })
            .collect();
        safetensors::serialize(views, Some(meta)).unwrap()
    }

    /// A well-formed file whose tensors hold NaN or ±Inf (a parameter, a first moment), or a
    /// negative second moment, is refused naming the tensor — even with a correct CRC;
    /// a changed value with the CRC left as written is refused as changed data; a file
    /// without the CRC key (written before it) still loads.
    #[test]
    fn non_finite_values_and_changed_data_inside_valid_tensors_are_refused() {
        let path = Path::new("x.safetensors");
        let ck = sample(Appearance::Full, 4, 3);
        let bytes = to_bytes(&ck).unwrap();
        assert_eq!(from_bytes(&bytes, path).unwrap(), ck);
        for (name, index, value) in [
            ("model.means", 5, f32::NAN),
            ("model.opacity", 3, f32::INFINITY),
            ("model.mlp", 0, f32::NEG_INFINITY),
            ("adam.m.rotation", 2, f32::NAN),
            ("adam.v.features", 7, f32::INFINITY),
            ("adam.v.log_scale", 1, -1e-3),
        ] {
            let bad = with_value(&bytes, name, index, value, true);
            let err = from_bytes(&bad, path).unwrap_err();
            let want = if name.starts_with("model.") {
                "model"
            } else {
                name
            };
            assert!(
                matches!(&err, CheckpointError::Tensor { name: n, .. } if n == want),
                "{name}[{index}] = {value}: {err}"
            );
        }
        // one finite value changed, the CRC as written: the data is not what was saved
        let flipped = with_value(&bytes, "model.means", 1, 12.5, false);
        let err = from_bytes(&flipped, path).unwrap_err();
        assert!(
            matches!(&err, CheckpointError::Corrupt { detail, .. } if detail.contains("CRC-32")),
            "{err}"
        );
        // a bit flipped in the file's data region (past the header), not via the parser
        let header = 8 + u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
        let mut raw = bytes.clone();
        let mid = header + (raw.len() - header) / 2;
        raw[mid] ^= 0x10;
        assert!(matches!(
            from_bytes(&raw, path),
            Err(CheckpointError::Corrupt { .. })
        ));
        // a file from before the checksum: no key, same data → loads
        let st = SafeTensors::deserialize(&bytes).unwrap();
        let (_, hdr) = SafeTensors::read_metadata(&bytes).unwrap();
        let mut meta = hdr.metadata().clone().unwrap();
        meta.remove(CRC_KEY);
        let old = safetensors::serialize(st.tensors(), Some(meta)).unwrap();
        assert_eq!(from_bytes(&old, path).unwrap(), ck);
    }

    #[test]
    fn wrong_shapes_and_metadata_are_named() {
        let path = Path::new("x.safetensors");
        let ck = sample(Appearance::Lite, 3, 2);
        let bytes = to_bytes(&ck).unwrap();
        // rewrite with a lying n_gaussians
        let st = SafeTensors::deserialize(&bytes).unwrap();
        let (_, hdr) = SafeTensors::read_metadata(&bytes).unwrap();
        let mut meta = hdr.metadata().clone().unwrap();
        meta.insert("n_gaussians".into(), "4".into());
        let views: Vec<(String, TensorView)> = st.tensors();
        let rewritten = safetensors::serialize(views, Some(meta.clone())).unwrap();
        let err = from_bytes(&rewritten, path).unwrap_err();
        assert!(
            matches!(&err, CheckpointError::Tensor { name, .. } if name == "model.means"),
            "{err}"
        );
        meta.insert("n_gaussians".into(), "3".into());
        meta.insert("version".into(), "9".into());
        let rewritten = safetensors::serialize(st.tensors(), Some(meta)).unwrap();
        let err = from_bytes(&rewritten, path).unwrap_err();
        assert!(
            matches!(&err, CheckpointError::Metadata { key, .. } if key == "version"),
            "{err}"
        );
    }
}
