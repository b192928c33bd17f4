//! Owns the SpacetimeGS 4D Gaussian parameter container (`Gaussians`) and its layout:
//! one flat `Vec` per parameter group with a fixed stride per Gaussian, plus the shared
//! per-model MLP decoder weights of the "full" appearance. Gradients have the identical
//! shape (`Gradients` is the same struct), so optimisers can walk groups in lock step.
//!
//! # Parameterisation (SpacetimeGS, Li et al. CVPR'24, `oursfull.py` / `ourslite.py`)
//!
//! Time `t` is normalised per time window: `t ∈ [0, 1]` spans one model's window
//! (SpacetimeGS uses `t = frame / duration`). For Gaussian i write `Δt = t − μ_t`.
//!
//! | group | stride | meaning |
//! |---|---|---|
//! | `Means` | 3 | μ, world position at `Δt = 0` |
//! | `Motion` | 9 | b1 (3), b2 (3), b3 (3): `μ(t) = μ + b1·Δt + b2·Δt² + b3·Δt³` |
//! | `Rotation` | 4 | q = (w, x, y, z), unnormalised |
//! | `Omega` | 4 | ω (w, x, y, z): `q(t) = normalize(q + Δt·ω)` |
//! | `LogScale` | 3 | `scale = exp(log_scale)` (constant in time) |
//! | `Opacity` | 1 | logit o: `opacity(t) = sigmoid(o)·exp(−(Δt / e^s)²)` |
//! | `TCenter` | 1 | μ_t, temporal centre (normalised time) |
//! | `TScale` | 1 | s, log temporal scale |
//! | `Features` | 3 (Lite) / 9 (Full) | Lite: RGB splatted directly. Full: `[albedo(3), spec(3), f_t(3)]`; the splatted 9-vector is `[albedo, spec, Δt·f_t]` |
//! | `Mlp` | — (shared) | Full only: `W1` (6 × n_in, row-major) then `W2` (3 × 6, row-major), no bias |
//!
//! Full decoding ("Sandwich" in SpacetimeGS), per pixel after blending the 9 channels F:
//! `rgb = sigmoid(F[0..3] + W2·ReLU(W1·x))`, with the MLP input
//! `x = [F[3..6] (spec), F[6..9] (time feature), d (world ray direction, unit), o (camera
//! centre, world; only when `ray_origin_input`)]`, so `n_in` is 9 or 12. Note SpacetimeGS
//! orders the rays as (origin, direction); an importer must permute W1's columns.
//!
//! Gradients of Δt: SpacetimeGS detaches Δt in the motion, rotation and time-feature
//! terms (only the opacity RBF trains μ_t). The rasterizer offers both (see
//! `RenderOptions::detach_dt` in `splat::backend`); the detached variant only drops the
//! non-opacity terms from ∂L/∂μ_t, every other group's gradient is the same.

use super::Real;
use super::SplatError;

/// Hidden width of the Full decoder MLP (SpacetimeGS: 1×1 conv to 6 channels).
pub const MLP_HIDDEN: usize = 6;

/// How a Gaussian's colour is represented.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum Appearance {
    /// Plain RGB splatted as colour (SpacetimeGS "lite").
    Lite,
    /// 9 features splatted, decoded per pixel by the shared MLP (SpacetimeGS "full").
    Full,
}

impl Appearance {
    /// Number of splatted feature channels per Gaussian.
    pub fn feature_dim(self) -> usize {
        match self {
            Appearance::Lite => 3,
            Appearance::Full => 9,
        }
    }
}

/// One group of parameters (one optimiser parameter group).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
pub enum ParamGroup {
    Means,
    Motion,
    Rotation,
    Omega,
    LogScale,
    Opacity,
    TCenter,
    TScale,
    Features,
    Mlp,
}

impl ParamGroup {
    pub const ALL: [ParamGroup; 10] = [
        ParamGroup::Means,
        ParamGroup::Motion,
        ParamGroup::Rotation,
        ParamGroup::Omega,
        ParamGroup::LogScale,
        ParamGroup::Opacity,
        ParamGroup::TCenter,
        ParamGroup::TScale,
        ParamGroup::Features,
        ParamGroup::Mlp,
    ];

    /// Values per Gaussian; 0 for `Mlp`, which is shared by the whole model.
    pub fn stride(self, appearance: Appearance) -> usize {
        match self {
            ParamGroup::Means => 3,
            ParamGroup::Motion => 9,
            ParamGroup::Rotation => 4,
            ParamGroup::Omega => 4,
            ParamGroup::LogScale => 3,
            ParamGroup::Opacity => 1,
            ParamGroup::TCenter => 1,
            ParamGroup::TScale => 1,
            ParamGroup::Features => appearance.feature_dim(),
            ParamGroup::Mlp => 0,
        }
    }

    /// Whether the group holds one row per Gaussian (everything except `Mlp`).
    pub fn per_gaussian(self) -> bool {
        self != ParamGroup::Mlp
    }

    /// Stable lower-case name (checkpoint keys, logs).
    pub fn name(self) -> &'static str {
        match self {
            ParamGroup::Means => "means",
            ParamGroup::Motion => "motion",
            ParamGroup::Rotation => "rotation",
            ParamGroup::Omega => "omega",
            ParamGroup::LogScale => "log_scale",
            ParamGroup::Opacity => "opacity",
            ParamGroup::TCenter => "t_center",
            ParamGroup::TScale => "t_scale",
            ParamGroup::Features => "features",
            ParamGroup::Mlp => "mlp",
        }
    }
}

/// One Gaussian's parameters by value (for `push`/`get`; only the first
/// `feature_dim` entries of `features` are used).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Gaussian<F> {
    pub mean: [F; 3],
    pub motion: [F; 9],
    pub rotation: [F; 4],
    pub omega: [F; 4],
    pub log_scale: [F; 3],
    pub opacity: F,
    pub t_center: F,
    pub t_scale: F,
    pub features: [F; 9],
}

impl<F: Real> Gaussian<F> {
    /// A static, axis-aligned Gaussian at `mean` with isotropic `scale`, opacity
    /// `sigmoid(opacity_logit)`, temporal centre 0.5 and temporal scale e^0 = 1 (so it is
    /// nearly constant over a [0, 1] window), features `features` (rest zero).
    pub fn isotropic(mean: [F; 3], scale: F, opacity_logit: F, features: &[F]) -> Self {
        let z = F::zero();
        let mut f = [z; 9];
        for (d, s) in f.iter_mut().zip(features) {
            *d = *s;
        }
        Self {
            mean,
            motion: [z; 9],
            rotation: [F::one(), z, z, z],
            omega: [z; 4],
            log_scale: [scale.ln(); 3],
            opacity: opacity_logit,
            t_center: F::lit(0.5),
            t_scale: z,
            features: f,
        }
    }
}

/// The SpacetimeGS model: per-Gaussian groups as flat vectors plus the shared MLP.
/// `F` is `f32` for training and rendering, `f64` for gradient checks.
///
/// Invariant (checked by `validate`): every per-Gaussian group has `len() * stride`
/// values; `mlp` has `mlp_len()` values for Full and is empty for Lite.
#[derive(Clone, Debug, PartialEq)]
pub struct Gaussians<F = f32> {
    pub appearance: Appearance,
    /// Full only: the MLP input includes the camera centre (n_in = 12 instead of 9).
    pub ray_origin_input: bool,
    pub means: Vec<F>,
    pub motion: Vec<F>,
    pub rotation: Vec<F>,
    pub omega: Vec<F>,
    pub log_scale: Vec<F>,
    pub opacity: Vec<F>,
    pub t_center: Vec<F>,
    pub t_scale: Vec<F>,
    pub features: Vec<F>,
    pub mlp: Vec<F>,
}

/// Gradients have exactly the model's shape; `Gaussians::zeros_like` makes one.
pub type Gradients<F = f32> = Gaussians<F>;

impl<F: Real> Gaussians<F> {
    /// An empty model. Full models get zero MLP weights; call `init_mlp` for a
    /// trainable start.
    pub fn new(appearance: Appearance, ray_origin_input: bool) -> Self {
        let mut g = Self {
            appearance,
            ray_origin_input: ray_origin_input && appearance == Appearance::Full,
            means: Vec::new(),
            motion: Vec::new(),
            rotation: Vec::new(),
            omega: Vec::new(),
            log_scale: Vec::new(),
            opacity: Vec::new(),
            t_center: Vec::new(),
            t_scale: Vec::new(),
            features: Vec::new(),
            mlp: Vec::new(),
        };
        g.mlp = vec![F::zero(); g.mlp_len()];
        g
    }

    /// A zero-valued copy of the shape (the gradient buffer for this model).
    pub fn zeros_like(&self) -> Self {
        let mut g = self.clone();
        g.fill_zero();
        g
    }

    /// Sets every value (including the MLP) to zero, keeping the shape.
    pub fn fill_zero(&mut self) {
        for grp in ParamGroup::ALL {
            self.group_mut(grp).fill(F::zero());
        }
    }

    /// MLP input width: 9 (spec, time feature, direction) or 12 (+ ray origin).
    pub fn mlp_inputs(&self) -> usize {
        if self.ray_origin_input {
            12
        } else {
            9
        }
    }

    /// Number of MLP weights: `6·n_in + 3·6` for Full, 0 for Lite.
    pub fn mlp_len(&self) -> usize {
        match self.appearance {
            Appearance::Lite => 0,
            Appearance::Full => MLP_HIDDEN * self.mlp_inputs() + 3 * MLP_HIDDEN,
        }
    }

    /// Uniform ±1/√fan_in initialisation of W1 and W2 (PyTorch's conv default bound,
    /// as SpacetimeGS leaves the MLP at its default init), deterministic from `rng`.
    pub fn init_mlp(&mut self, rng: &mut crate::util::Rng) {
        let n_in = self.mlp_inputs();
        let w1 = MLP_HIDDEN * n_in;
        let b1 = 1.0 / (n_in as f64).sqrt();
        let b2 = 1.0 / (MLP_HIDDEN as f64).sqrt();
        for (k, w) in self.mlp.iter_mut().enumerate() {
            let b = if k < w1 { b1 } else { b2 };
            *w = F::lit(rng.range(-b, b));
        }
    }

    /// Number of Gaussians.
    pub fn len(&self) -> usize {
        self.opacity.len()
    }

    pub fn is_empty(&self) -> bool {
        self.opacity.is_empty()
    }

    /// Values per Gaussian of a group (0 for `Mlp`).
    pub fn stride(&self, g: ParamGroup) -> usize {
        g.stride(self.appearance)
    }

    pub fn group(&self, g: ParamGroup) -> &[F] {
        match g {
            ParamGroup::Means => &self.means,
            ParamGroup::Motion => &self.motion,
            ParamGroup::Rotation => &self.rotation,
            ParamGroup::Omega => &self.omega,
            ParamGroup::LogScale => &self.log_scale,
            ParamGroup::Opacity => &self.opacity,
            ParamGroup::TCenter => &self.t_center,
            ParamGroup::TScale => &self.t_scale,
            ParamGroup::Features => &self.features,
            ParamGroup::Mlp => &self.mlp,
        }
    }

    pub fn group_mut(&mut self, g: ParamGroup) -> &mut [F] {
        self.group_vec_mut(g).as_mut_slice()
    }

    fn group_vec_mut(&mut self, g: ParamGroup) -> &mut Vec<F> {
        match g {
            ParamGroup::Means => &mut self.means,
            ParamGroup::Motion => &mut self.motion,
            ParamGroup::Rotation => &mut self.rotation,
            ParamGroup::Omega => &mut self.omega,
            ParamGroup::LogScale => &mut self.log_scale,
            ParamGroup::Opacity => &mut self.opacity,
            ParamGroup::TCenter => &mut self.t_center,
            ParamGroup::TScale => &mut self.t_scale,
            ParamGroup::Features => &mut self.features,
            ParamGroup::Mlp => &mut self.mlp,
        }
    }

    /// Checks only the layout invariant (O(1)); what the rasterizer runs per call.
    pub fn validate_shape(&self) -> Result<(), SplatError> {
        let n = self.len();
        for g in ParamGroup::ALL {
            let want = if g.per_gaussian() {
                n * self.stride(g)
            } else {
                self.mlp_len()
            };
            let got = self.group(g).len();
            if got != want {
                return Err(SplatError::Shape {
                    what: g.name().to_string(),
                    expected: want,
                    got,
                });
            }
        }
        Ok(())
    }

    /// Checks the layout invariant and that every value is finite (O(n); for loading and
    /// debugging — the rasterizer itself culls Gaussians with non-finite values).
    pub fn validate(&self) -> Result<(), SplatError> {
        let n = self.len();
        for g in ParamGroup::ALL {
            let want = if g.per_gaussian() {
                n * self.stride(g)
            } else {
                self.mlp_len()
            };
            let got = self.group(g).len();
            if got != want {
                return Err(SplatError::Shape {
                    what: g.name().to_string(),
                    expected: want,
                    got,
                });
            }
            if let Some(k) = self.group(g).iter().position(|v| !v.is_finite()) {
                return Err(SplatError::NonFinite {
                    what: g.name().to_string(),
                    index: k,
                });
            }
        }
        Ok(())
    }

    /// Appends one Gaussian.
    pub fn push(&mut self, p: &Gaussian<F>) {
        let fd = self.appearance.feature_dim();
        self.means.extend_from_slice(&p.mean);
        self.motion.extend_from_slice(&p.motion);
        self.rotation.extend_from_slice(&p.rotation);
        self.omega.extend_from_slice(&p.omega);
        self.log_scale.extend_from_slice(&p.log_scale);
        self.opacity.push(p.opacity);
        self.t_center.push(p.t_center);
        self.t_scale.push(p.t_scale);
        self.features.extend_from_slice(&p.features[..fd]);
    }

    /// Gaussian `i` by value (panics if `i >= len()`, like slice indexing).
    pub fn get(&self, i: usize) -> Gaussian<F> {
        let fd = self.appearance.feature_dim();
        let z = F::zero();
        let mut features = [z; 9];
        features[..fd].copy_from_slice(&self.features[i * fd..(i + 1) * fd]);
        let arr3 = |v: &[F]| [v[3 * i], v[3 * i + 1], v[3 * i + 2]];
        let arr4 = |v: &[F]| [v[4 * i], v[4 * i + 1], v[4 * i + 2], v[4 * i + 3]];
        let mut motion = [z; 9];
        motion.copy_from_slice(&self.motion[9 * i..9 * i + 9]);
        Gaussian {
            mean: arr3(&self.means),
            motion,
            rotation: arr4(&self.rotation),
            omega: arr4(&self.omega),
            log_scale: arr3(&self.log_scale),
            opacity: self.opacity[i],
            t_center: self.t_center[i],
            t_scale: self.t_scale[i],
            features,
        }
    }

    /// A new model holding the Gaussians at `indices` (in that order, repeats allowed),
    /// with this model's MLP. Indices out of range are an error.
    pub fn gather(&self, indices: &[usize]) -> Result<Self, SplatError> {
        let n = self.len();
        if let Some(&bad) = indices.iter().find(|&&i| i >= n) {
            return Err(SplatError::Index { index: bad, len: n });
        }
        let mut out = Self::new(self.appearance, self.ray_origin_input);
        out.mlp = self.mlp.clone();
        for g in ParamGroup::ALL.into_iter().filter(|g| g.per_gaussian()) {
            let s = self.stride(g);
            let src = self.group(g);
            let dst = out.group_vec_mut(g);
            dst.reserve(indices.len() * s);
            for &i in indices {
                dst.extend_from_slice(&src[i * s..(i + 1) * s]);
            }
        }
        Ok(out)
    }

    /// Removes every Gaussian whose `remove_mask` entry is true (order of the rest kept).
    pub fn remove(&mut self, remove_mask: &[bool]) -> Result<(), SplatError> {
        let n = self.len();
        if remove_mask.len() != n {
            return Err(SplatError::Shape {
                what: "remove mask".into(),
                expected: n,
                got: remove_mask.len(),
            });
        }
        for g in ParamGroup::ALL.into_iter().filter(|g| g.per_gaussian()) {
            let s = g.stride(self.appearance);
            let v = self.group_vec_mut(g);
            let mut w = 0;
            for (i, &rm) in remove_mask.iter().enumerate() {
                if !rm {
                    v.copy_within(i * s..(i + 1) * s, w * s);
                    w += 1;
                }
            }
            v.truncate(w * s);
        }
        Ok(())
    }

    /// Appends all Gaussians of `other` (same appearance); keeps this model's MLP.
    pub fn append(&mut self, other: &Self) -> Result<(), SplatError> {
        if other.appearance != self.appearance {
            return Err(SplatError::Appearance);
        }
        for g in ParamGroup::ALL.into_iter().filter(|g| g.per_gaussian()) {
            let src = other.group(g).to_vec();
            self.group_vec_mut(g).extend_from_slice(&src);
        }
        Ok(())
    }

    /// The same model in another float type (f32 ↔ f64).
    pub fn cast<G: Real>(&self) -> Gaussians<G> {
        let c = |v: &Vec<F>| v.iter().map(|x| G::lit(x.as_f64())).collect::<Vec<G>>();
        Gaussians {
            appearance: self.appearance,
            ray_origin_input: self.ray_origin_input,
            means: c(&self.means),
            motion: c(&self.motion),
            rotation: c(&self.rotation),
            omega: c(&self.omega),
            log_scale: c(&self.log_scale),
            opacity: c(&self.opacity),
            t_center: c(&self.t_center),
            t_scale: c(&self.t_scale),
            features: c(&self.features),
            mlp: c(&self.mlp),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(k: f32) -> Gaussian<f32> {
        let mut g = Gaussian::isotropic([k, 2.0 * k, 3.0], 0.1, 0.5, &[k; 9]);
        g.motion[4] = k;
        g.omega[2] = -k;
        g
    }

    #[test]
    fn push_get_gather_remove_keep_rows_aligned() {
        let mut m = Gaussians::<f32>::new(Appearance::Full, true);
        assert_eq!(m.mlp.len(), 6 * 12 + 18);
        for k in 0..5 {
            m.push(&sample(k as f32));
        }
        m.validate().unwrap();
        assert_eq!(m.len(), 5);
        assert_eq!(m.get(3), sample(3.0));
        let g = m.gather(&[4, 1, 1]).unwrap();
        assert_eq!(g.len(), 3);
        assert_eq!(g.get(0), sample(4.0));
        assert_eq!(g.get(2), sample(1.0));
        assert_eq!(g.mlp, m.mlp);
        assert!(m.gather(&[5]).is_err());
        m.remove(&[true, false, true, false, false]).unwrap();
        assert_eq!(m.len(), 3);
        assert_eq!(m.get(0), sample(1.0));
        assert_eq!(m.get(2), sample(4.0));
        m.validate().unwrap();
        assert!(m.remove(&[true]).is_err());
        let before = m.len();
        let other = m.clone();
        m.append(&other).unwrap();
        assert_eq!(m.len(), 2 * before);
        assert_eq!(m.get(before + 1), sample(3.0));
        let z = m.zeros_like();
        assert!(z.group(ParamGroup::Motion).iter().all(|&v| v == 0.0));
        assert_eq!(z.group(ParamGroup::Features).len(), m.len() * 9);
    }

    #[test]
    fn strides_and_validation() {
        let mut m = Gaussians::<f64>::new(Appearance::Lite, true);
        assert!(!m.ray_origin_input, "Lite has no MLP input");
        assert_eq!(m.mlp_len(), 0);
        m.push(&Gaussian::isotropic([0.0; 3], 1.0, 0.0, &[0.2, 0.3, 0.4]));
        for g in ParamGroup::ALL {
            if g.per_gaussian() {
                assert_eq!(m.group(g).len(), m.stride(g), "{g:?}");
            }
        }
        assert_eq!(m.stride(ParamGroup::Features), 3);
        m.validate().unwrap();
        m.means.push(1.0);
        assert!(matches!(m.validate(), Err(SplatError::Shape { .. })));
        m.means.pop();
        m.opacity[0] = f64::NAN;
        assert!(matches!(m.validate(), Err(SplatError::NonFinite { .. })));
        let f: Gaussians<f32> = m.cast();
        assert!(f.opacity[0].is_nan());
    }
}
