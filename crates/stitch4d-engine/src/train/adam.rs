//! Owns the Adam optimiser over the SpacetimeGS parameter groups: the documented
//! learning-rate configuration (SpacetimeGS defaults), the per-group moment state and the
//! row operations (gather / append / remove) that keep that state aligned with the model
//! when densification changes the set of Gaussians.
//!
//! Update rule (Kingma & Ba 2015, as PyTorch `torch.optim.Adam`, which 3DGS and
//! SpacetimeGS use): with step count k per group,
//! m ← β1·m + (1−β1)·g, v ← β2·v + (1−β2)·g²,
//! p ← p − lr·(m/(1−β1ᵏ)) / (√(v/(1−β2ᵏ)) + ε). ε = 1e-15 as in 3DGS/SpacetimeGS.
//!
//! Densification (3DGS `cat_tensors_to_optimizer` / `_prune_optimizer`): appended rows
//! start with zero moments; removed rows drop theirs; the step count stays per group.
//! The opacity reset (3DGS `replace_tensor_to_optimizer`) zeroes that group's moments.

use crate::splat::{Appearance, Gaussians, Gradients, ParamGroup};
use serde::{Deserialize, Serialize};

/// Errors from optimiser use.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum AdamError {
    /// Occurs when a gradient group or a state group does not match the model's length.
    #[error("{what}: expected {expected} values, got {got}")]
    Shape {
        what: String,
        expected: usize,
        got: usize,
    },
    /// Occurs when a gather index is out of range.
    #[error("gather index {index} out of range for {len} rows")]
    Index { index: usize, len: usize },
}

/// Learning rates and Adam constants. Defaults are SpacetimeGS's
/// (`thirdparty/gaussian_splatting/arguments/__init__.py`, `helper_train.py`); the
/// position-like rates are multiplied by the scene extent (3DGS `cameras_extent`).
///
/// YAML example:
/// ```yaml
/// lr_means_init: 1.6e-4
/// lr_opacity: 0.05
/// ```
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AdamConfig {
    /// First-moment decay β1.
    pub beta1: f64,
    /// Second-moment decay β2.
    pub beta2: f64,
    /// Denominator ε (3DGS: 1e-15).
    pub eps: f64,
    /// Means: initial rate × extent (`position_lr_init` 1.6e-4).
    pub lr_means_init: f64,
    /// Means: final rate × extent (`position_lr_final` 1.6e-6), reached at
    /// `lr_means_max_steps` by log-linear interpolation (3DGS `get_expon_lr_func`).
    pub lr_means_final: f64,
    /// Steps of the means decay (`position_lr_max_steps` 30 000).
    pub lr_means_max_steps: u64,
    /// Motion b1..b3: constant rate × extent (SpacetimeGS 1.6e-4·0.5·3.5 = 2.8e-4).
    pub lr_motion: f64,
    /// Rotation q (`rotation_lr` 1e-3).
    pub lr_rotation: f64,
    /// Angular velocity ω (`omega_lr` 1e-4).
    pub lr_omega: f64,
    /// Log-scale (`scaling_lr` 5e-3).
    pub lr_log_scale: f64,
    /// Opacity logit (`opacity_lr` 0.05).
    pub lr_opacity: f64,
    /// Temporal centre μ_t (`trbfc_lr` 1e-4).
    pub lr_t_center: f64,
    /// Temporal log-scale s (`trbfs_lr` 0.03).
    pub lr_t_scale: f64,
    /// Colour / base features (`feature_lr` 2.5e-3): Lite RGB, Full albedo and spec.
    pub lr_features: f64,
    /// Full only: the time feature f_t, feature columns 6..9 (`featuret_lr` 1e-3).
    pub lr_features_t: f64,
    /// Full only: the decoder MLP (`mlp_lr` 1e-4).
    pub lr_mlp: f64,
}

impl Default for AdamConfig {
    fn default() -> Self {
        Self {
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-15,
            lr_means_init: 1.6e-4,
            lr_means_final: 1.6e-6,
            lr_means_max_steps: 30_000,
            lr_motion: 1.6e-4 * 0.5 * 3.5,
            lr_rotation: 1e-3,
            lr_omega: 1e-4,
            lr_log_scale: 5e-3,
            lr_opacity: 0.05,
            lr_t_center: 1e-4,
            lr_t_scale: 0.03,
            lr_features: 2.5e-3,
            lr_features_t: 1e-3,
            lr_mlp: 1e-4,
        }
    }
}

impl AdamConfig {
    /// The learning rate of `group` at optimiser step `step` (0-based) for a scene of
    /// `extent`. For `Features` this is the rate of the base columns; see [`Self::column_lr`].
    pub fn lr(&self, group: ParamGroup, step: u64, extent: f64) -> f64 {
        match group {
            ParamGroup::Means => {
                let t = if self.lr_means_max_steps == 0 {
                    1.0
                } else {
                    (step as f64 / self.lr_means_max_steps as f64).clamp(0.0, 1.0)
                };
                // exp((1−t)·ln a + t·ln b): log-linear decay (3DGS get_expon_lr_func)
                let (a, b) = (self.lr_means_init.max(0.0), self.lr_means_final.max(0.0));
                let lr = if a == 0.0 || b == 0.0 {
                    a * (1.0 - t) + b * t
                } else {
                    ((1.0 - t) * a.ln() + t * b.ln()).exp()
                };
                lr * extent
            }
            ParamGroup::Motion => self.lr_motion * extent,
            ParamGroup::Rotation => self.lr_rotation,
            ParamGroup::Omega => self.lr_omega,
            ParamGroup::LogScale => self.lr_log_scale,
            ParamGroup::Opacity => self.lr_opacity,
            ParamGroup::TCenter => self.lr_t_center,
            ParamGroup::TScale => self.lr_t_scale,
            ParamGroup::Features => self.lr_features,
            ParamGroup::Mlp => self.lr_mlp,
        }
    }

    /// Per-column rate multipliers of a group (length = stride), or `None` when uniform.
    /// Full features: columns 6..9 (f_t) run at `lr_features_t` instead of `lr_features`.
    pub fn column_lr(&self, group: ParamGroup, appearance: Appearance) -> Option<Vec<f64>> {
        if group == ParamGroup::Features && appearance == Appearance::Full {
            let ratio = if self.lr_features > 0.0 {
                self.lr_features_t / self.lr_features
            } else {
                0.0
            };
            let mut cols = vec![1.0; 9];
            for c in cols.iter_mut().skip(6) {
                *c = ratio;
            }
            Some(cols)
        } else {
            None
        }
    }
}

/// Moments and step count of one parameter group.
#[derive(Clone, Debug, PartialEq, Default)]
pub struct GroupState {
    pub m: Vec<f32>,
    pub v: Vec<f32>,
    pub step: u64,
}

/// One Adam update of a flat parameter slice in place. `col_scale` (length `stride`)
/// multiplies `lr` per column of a row (`None`: uniform). The core of [`Adam::step`],
/// usable on any flat parameter vector.
#[allow(clippy::too_many_arguments)]
pub fn adam_update(
    params: &mut [f32],
    grads: &[f32],
    state: &mut GroupState,
    lr: f64,
    col_scale: Option<&[f64]>,
    beta1: f64,
    beta2: f64,
    eps: f64,
) {
    state.step += 1;
    let k = state.step as i32;
    let bc1 = 1.0 - beta1.powi(k);
    let bc2_sqrt = (1.0 - beta2.powi(k)).sqrt();
    let stride = col_scale.map_or(1, |c| c.len().max(1));
    // Element-wise, so chunks (whole rows each, for the column scale) run in parallel
    // with results independent of the thread count; one chunk below ADAM_CHUNK elements
    // (a pool hand-off costs more than the update of a small group).
    let chunk = stride * ADAM_CHUNK.div_ceil(stride);
    let update = |params: &mut [f32], grads: &[f32], m: &mut [f32], v: &mut [f32]| {
        for (i, ((p, &g), (m, v))) in params
            .iter_mut()
            .zip(grads)
            .zip(m.iter_mut().zip(v.iter_mut()))
            .enumerate()
        {
            let g = g as f64;
            let mi = beta1 * *m as f64 + (1.0 - beta1) * g;
            let vi = beta2 * *v as f64 + (1.0 - beta2) * g * g;
            *m = mi as f32;
            *v = vi as f32;
            let lr_i = match col_scale {
                Some(c) => lr * c[i % stride],
                None => lr,
            };
            // (lr/bc1)·m / (√v/√bc2 + ε), in this order of operations (the GPU's too)
            let denom = vi.sqrt() / bc2_sqrt + eps;
            *p = (*p as f64 - lr_i / bc1 * mi / denom) as f32;
        }
    };
    let n = params
        .len()
        .min(grads.len())
        .min(state.m.len())
        .min(state.v.len());
    let (params, grads) = (&mut params[..n], &grads[..n]);
    let (m, v) = (&mut state.m[..n], &mut state.v[..n]);
    if n <= chunk {
        update(params, grads, m, v);
        return;
    }
    use rayon::prelude::*;
    params
        .par_chunks_mut(chunk)
        .zip(grads.par_chunks(chunk))
        .zip(m.par_chunks_mut(chunk).zip(v.par_chunks_mut(chunk)))
        .for_each(|((p, g), (m, v))| update(p, g, m, v));
}

/// Elements per parallel chunk of `adam_update`.
const ADAM_CHUNK: usize = 16_384;

/// Adam over all groups of a [`Gaussians`] model.
#[derive(Clone, Debug, PartialEq)]
pub struct Adam {
    pub config: AdamConfig,
    /// Scene extent that scales the position-like learning rates.
    pub extent: f64,
    /// One state per group, in `ParamGroup::ALL` order.
    pub groups: Vec<GroupState>,
}

fn group_index(g: ParamGroup) -> usize {
    ParamGroup::ALL.iter().position(|x| *x == g).unwrap_or(0)
}

impl Adam {
    /// Zero state sized for `model`.
    pub fn new(config: AdamConfig, extent: f64, model: &Gaussians) -> Self {
        let groups = ParamGroup::ALL
            .iter()
            .map(|&g| {
                let n = model.group(g).len();
                GroupState {
                    m: vec![0.0; n],
                    v: vec![0.0; n],
                    step: 0,
                }
            })
            .collect();
        Self {
            config,
            extent,
            groups,
        }
    }

    pub fn state(&self, g: ParamGroup) -> &GroupState {
        &self.groups[group_index(g)]
    }

    pub fn state_mut(&mut self, g: ParamGroup) -> &mut GroupState {
        &mut self.groups[group_index(g)]
    }

    /// Checks that every state group matches the model's group length.
    pub fn check(&self, model: &Gaussians) -> Result<(), AdamError> {
        if self.groups.len() != ParamGroup::ALL.len() {
            return Err(AdamError::Shape {
                what: "adam groups".into(),
                expected: ParamGroup::ALL.len(),
                got: self.groups.len(),
            });
        }
        for g in ParamGroup::ALL {
            let n = model.group(g).len();
            let s = self.state(g);
            for (what, len) in [("m", s.m.len()), ("v", s.v.len())] {
                if len != n {
                    return Err(AdamError::Shape {
                        what: format!("adam {what} of {}", g.name()),
                        expected: n,
                        got: len,
                    });
                }
            }
        }
        Ok(())
    }

    /// One update of every group whose learning rate is positive (a zero rate freezes a
    /// group, as SpacetimeGS does with ω late in training).
    pub fn step(&mut self, model: &mut Gaussians, grads: &Gradients) -> Result<(), AdamError> {
        self.check(model)?;
        for g in ParamGroup::ALL {
            let n = model.group(g).len();
            if grads.group(g).len() != n {
                return Err(AdamError::Shape {
                    what: format!("gradient of {}", g.name()),
                    expected: n,
                    got: grads.group(g).len(),
                });
            }
        }
        let appearance = model.appearance;
        for g in ParamGroup::ALL {
            let state = &mut self.groups[group_index(g)];
            let lr = self.config.lr(g, state.step, self.extent);
            if lr <= 0.0 || model.group(g).is_empty() {
                continue;
            }
            let cols = self.config.column_lr(g, appearance);
            adam_update(
                model.group_mut(g),
                grads.group(g),
                state,
                lr,
                cols.as_deref(),
                self.config.beta1,
                self.config.beta2,
                self.config.eps,
            );
        }
        Ok(())
    }

    /// Keeps the rows `indices` (in that order, repeats allowed) of every per-Gaussian
    /// group, mirroring `Gaussians::gather`.
    pub fn gather(&mut self, indices: &[usize], appearance: Appearance) -> Result<(), AdamError> {
        for g in ParamGroup::ALL.into_iter().filter(|g| g.per_gaussian()) {
            let s = g.stride(appearance);
            let st = &mut self.groups[group_index(g)];
            let rows = st.m.len() / s.max(1);
            if let Some(&bad) = indices.iter().find(|&&i| i >= rows) {
                return Err(AdamError::Index {
                    index: bad,
                    len: rows,
                });
            }
            let pick = |src: &[f32]| -> Vec<f32> {
                indices
                    .iter()
                    .flat_map(|&i| src[i * s..(i + 1) * s].iter().copied())
                    .collect()
            };
            st.m = pick(&st.m);
            st.v = pick(&st.v);
        }
        Ok(())
    }

    /// Appends `n` rows of zero moments to every per-Gaussian group
    /// (mirrors `Gaussians::append` / `push`).
    pub fn append_zeros(&mut self, n: usize, appearance: Appearance) {
        for g in ParamGroup::ALL.into_iter().filter(|g| g.per_gaussian()) {
            let s = g.stride(appearance);
            let st = &mut self.groups[group_index(g)];
            st.m.resize(st.m.len() + n * s, 0.0);
            st.v.resize(st.v.len() + n * s, 0.0);
        }
    }

    /// Drops the rows whose mask entry is true (mirrors `Gaussians::remove`).
    pub fn remove(
        &mut self,
        remove_mask: &[bool],
        appearance: Appearance,
    ) -> Result<(), AdamError> {
        for g in ParamGroup::ALL.into_iter().filter(|g| g.per_gaussian()) {
            let s = g.stride(appearance);
            let st = &mut self.groups[group_index(g)];
            let rows = st.m.len() / s.max(1);
            if rows != remove_mask.len() {
                return Err(AdamError::Shape {
                    what: format!("remove mask for adam {}", g.name()),
                    expected: rows,
                    got: remove_mask.len(),
                });
            }
            let keep = |src: &[f32]| -> Vec<f32> {
                src.chunks_exact(s)
                    .zip(remove_mask)
                    .filter(|(_, &rm)| !rm)
                    .flat_map(|(r, _)| r.iter().copied())
                    .collect()
            };
            st.m = keep(&st.m);
            st.v = keep(&st.v);
        }
        Ok(())
    }

    /// Zeroes the moments of one group (after a parameter reset such as the opacity reset).
    pub fn reset_group(&mut self, g: ParamGroup) {
        let st = &mut self.groups[group_index(g)];
        st.m.fill(0.0);
        st.v.fill(0.0);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::splat::Gaussian;

    #[test]
    fn first_steps_match_hand_computation() {
        let (b1, b2, eps, lr) = (0.9f64, 0.999f64, 1e-15f64, 0.01f64);
        let mut p = vec![1.0f32, -2.0];
        let mut st = GroupState {
            m: vec![0.0; 2],
            v: vec![0.0; 2],
            step: 0,
        };
        // step 1: m̂ = g, v̂ = g², so Δ = −lr·g/|g| = −lr·sign(g)
        adam_update(&mut p, &[0.5, -4.0], &mut st, lr, None, b1, b2, eps);
        assert!((p[0] - 0.99).abs() < 1e-7 && (p[1] - (-1.99)).abs() < 1e-7);
        assert!((st.m[0] - 0.05).abs() < 1e-8 && (st.v[0] - 0.00025).abs() < 1e-10);
        // step 2 with g = 0.1 on p[0]: m = 0.9·0.05 + 0.1·0.1 = 0.055,
        // v = 0.999·0.00025 + 0.001·0.01 = 0.00025975,
        // m̂ = 0.055/0.19, v̂ = 0.00025975/0.001999
        adam_update(&mut p, &[0.1, 0.0], &mut st, lr, None, b1, b2, eps);
        let mhat = 0.055 / (1.0 - 0.81);
        let vhat: f64 = 0.00025975 / (1.0 - 0.998001);
        let want = 0.99 - lr * mhat / vhat.sqrt();
        assert!((p[0] as f64 - want).abs() < 1e-6, "{} vs {want}", p[0]);
        assert_eq!(st.step, 2);
    }

    #[test]
    fn converges_on_a_quadratic() {
        // f(p) = Σ a_i (p_i − c_i)², ∇ = 2a(p − c)
        let a = [1.0f32, 10.0, 0.1];
        let c = [0.5f32, -1.0, 2.0];
        let mut p = vec![0.0f32; 3];
        let mut st = GroupState {
            m: vec![0.0; 3],
            v: vec![0.0; 3],
            step: 0,
        };
        for k in 0..3000 {
            let g: Vec<f32> = (0..3).map(|i| 2.0 * a[i] * (p[i] - c[i])).collect();
            let lr = if k < 2000 { 0.05 } else { 0.005 };
            adam_update(&mut p, &g, &mut st, lr, None, 0.9, 0.999, 1e-15);
        }
        for i in 0..3 {
            assert!((p[i] - c[i]).abs() < 1e-2, "p[{i}] = {}", p[i]);
        }
    }

    #[test]
    fn means_rate_decays_log_linearly_and_scales_with_extent() {
        let c = AdamConfig::default();
        assert!((c.lr(ParamGroup::Means, 0, 2.0) - 3.2e-4).abs() < 1e-12);
        assert!((c.lr(ParamGroup::Means, 15_000, 1.0) - 1.6e-5).abs() < 1e-12);
        assert!((c.lr(ParamGroup::Means, 90_000, 1.0) - 1.6e-6).abs() < 1e-15);
        assert!((c.lr(ParamGroup::Motion, 5, 1.0) - 2.8e-4).abs() < 1e-12);
        assert_eq!(c.lr(ParamGroup::Opacity, 5, 10.0), 0.05);
        let cols = c.column_lr(ParamGroup::Features, Appearance::Full).unwrap();
        assert_eq!(cols[0], 1.0);
        assert!((cols[7] - 0.4).abs() < 1e-12);
        assert!(c
            .column_lr(ParamGroup::Features, Appearance::Lite)
            .is_none());
        let y: AdamConfig = serde_json::from_str(r#"{"lr_opacity": 0.01}"#).unwrap();
        assert_eq!(y.lr_opacity, 0.01);
        assert_eq!(y.lr_rotation, 1e-3);
        assert!(serde_json::from_str::<AdamConfig>(r#"{"lr_opacty": 0.01}"#).is_err());
    }

    fn model(n: usize) -> Gaussians {
        let mut m = Gaussians::new(Appearance::Full, false);
        for i in 0..n {
            m.push(&Gaussian::isotropic(
                [i as f32, 0.0, 1.0],
                0.1,
                0.0,
                &[0.5; 9],
            ));
        }
        m
    }

    #[test]
    fn model_step_and_row_ops_stay_in_sync() {
        let mut m = model(3);
        let mut adam = Adam::new(AdamConfig::default(), 1.0, &m);
        let mut g = m.zeros_like();
        g.opacity = vec![1.0, -1.0, 0.0];
        g.features[6] = 1.0; // f_t column of Gaussian 0
        g.features[0] = 1.0; // albedo column of Gaussian 0
        let before = m.clone();
        adam.step(&mut m, &g).unwrap();
        assert!((m.opacity[0] - (before.opacity[0] - 0.05)).abs() < 1e-6);
        assert!((m.opacity[1] - (before.opacity[1] + 0.05)).abs() < 1e-6);
        assert_eq!(m.opacity[2], before.opacity[2]);
        assert!((before.features[0] - m.features[0] - 2.5e-3).abs() < 1e-7);
        assert!((before.features[6] - m.features[6] - 1e-3).abs() < 1e-7);
        // the mlp group got a (zero-gradient) update step too
        assert_eq!(adam.state(ParamGroup::Mlp).step, 1);

        // remove Gaussian 1, then gather [1, 0, 0] and append 2 → shapes follow the model
        let mask = [false, true, false];
        m.remove(&mask).unwrap();
        adam.remove(&mask, m.appearance).unwrap();
        adam.check(&m).unwrap();
        assert_eq!(adam.state(ParamGroup::Opacity).m, vec![0.1, 0.0]);
        let idx = [1, 0, 0];
        m = m.gather(&idx).unwrap();
        adam.gather(&idx, m.appearance).unwrap();
        assert_eq!(adam.state(ParamGroup::Opacity).m, vec![0.0, 0.1, 0.1]);
        let extra = model(2);
        m.append(&extra).unwrap();
        adam.append_zeros(2, m.appearance);
        adam.check(&m).unwrap();
        assert_eq!(adam.state(ParamGroup::Features).m.len(), 5 * 9);
        assert!(adam.gather(&[7], m.appearance).is_err());
        let g_bad = model(1).zeros_like();
        assert!(matches!(
            adam.step(&mut m, &g_bad),
            Err(AdamError::Shape { .. })
        ));
    }
}
