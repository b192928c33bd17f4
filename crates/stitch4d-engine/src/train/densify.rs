//! Owns adaptive density control of the Gaussian set: the view-space gradient statistics,
//! clone / split / prune, the periodic opacity reset and the Gaussian budget, keeping the
//! Adam state row-aligned with the model.
//!
//! Algorithm (3DGS `densify_and_prune`, gsplat `DefaultStrategy`, SpacetimeGS
//! `controlgaussians`; constants in [`DensifyConfig`] with their sources):
//! 1. Every view in which Gaussian i is visible adds ‖∂L/∂μ2D‖ to its accumulator, with the
//!    pixel-space gradient scaled by (W/2, H/2) to 3DGS's NDC units (so the threshold
//!    0.0002 means what it means there).
//! 2. Every `every` steps in (`start_iter`, `stop_iter`], at most `max_rounds` times, the
//!    Gaussians whose mean statistic ≥ `grad_threshold` grow: those with max scale ≤
//!    `percent_dense`·extent are **cloned** (an exact copy), the larger ones are **split**
//!    into `split_n` copies whose means are drawn from N(μ, R S Sᵀ Rᵀ) and whose scales are
//!    divided by 0.8·split_n = 1.6. Following SpacetimeGS, every new copy gets a fresh
//!    temporal centre μ_t ~ U(0, 1), so growth can explain other moments of the window.
//! 3. In the same rounds (and until `prune_stop_iter`), Gaussians with sigmoid(o) <
//!    `prune_opacity` are removed, and after the first opacity reset also those larger
//!    than `prune_scale3d`·extent or with a screen radius above `prune_screen_radius`.
//! 4. Every `opacity_reset_every` steps, opacity is clamped to ≤ `opacity_reset_value`
//!    and its Adam moments are zeroed (3DGS `reset_opacity`).
//!
//! New rows start with zero Adam moments; removed rows drop theirs. When growth would
//! exceed `max_gaussians`, the candidates with the largest statistic win.

use super::adam::{Adam, AdamError};
use crate::splat::{Gaussians, ParamGroup, SplatError};
use crate::util::Rng;
use serde::{Deserialize, Serialize};

/// Errors from density control.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum DensifyError {
    /// Occurs when statistics or inputs do not match the number of Gaussians.
    #[error("{what}: expected {expected}, got {got}")]
    Shape {
        what: &'static str,
        expected: usize,
        got: usize,
    },
    /// Occurs when a model row operation fails (gather, append, remove).
    #[error(transparent)]
    Model(#[from] SplatError),
    /// Occurs when an optimiser row operation fails.
    #[error(transparent)]
    Adam(#[from] AdamError),
}

/// Density-control settings.
///
/// YAML example:
/// ```yaml
/// grad_threshold: 0.0002
/// max_gaussians: 500000
/// ```
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DensifyConfig {
    /// First step after which refinement runs (3DGS/SpacetimeGS `densify_from_iter` 500).
    pub start_iter: u64,
    /// Last refinement step (SpacetimeGS `densify_until_iter` 9000; 3DGS 15 000).
    pub stop_iter: u64,
    /// Refinement interval (`densification_interval` 100).
    pub every: u64,
    /// Most clone/split rounds (SpacetimeGS `desicnt` 6); 0 = no limit.
    pub max_rounds: u32,
    /// Mean view-space gradient threshold in NDC units (`densify_grad_threshold` 0.0002).
    pub grad_threshold: f32,
    /// Clone/split boundary as a fraction of the extent (`percent_dense` 0.01).
    pub percent_dense: f32,
    /// Copies per split (3DGS N = 2).
    pub split_n: usize,
    /// Opacity below which Gaussians are pruned (3DGS / gsplat `prune_opa` 0.005).
    pub prune_opacity: f32,
    /// Last step at which the refinement rounds prune; may exceed `stop_iter` to keep
    /// pruning after growth has stopped (SpacetimeGS prunes after its last densification).
    pub prune_stop_iter: u64,
    /// World-size prune threshold × extent after the first reset (gsplat `prune_scale3d` 0.1).
    pub prune_scale3d: f32,
    /// Screen-radius prune threshold in pixels after the first reset (3DGS
    /// `max_screen_size` 20); 0 disables it.
    pub prune_screen_radius: f32,
    /// Opacity reset interval (`opacity_reset_interval` 3000); 0 disables it.
    pub opacity_reset_every: u64,
    /// Opacity after a reset (3DGS 0.01).
    pub opacity_reset_value: f32,
    /// Upper bound on the number of Gaussians.
    pub max_gaussians: usize,
    /// New copies draw μ_t ~ U(0, 1) (SpacetimeGS); false keeps the parent's.
    pub random_t_center: bool,
}

impl Default for DensifyConfig {
    fn default() -> Self {
        Self {
            start_iter: 500,
            stop_iter: 9000,
            every: 100,
            max_rounds: 6,
            grad_threshold: 0.0002,
            percent_dense: 0.01,
            split_n: 2,
            prune_opacity: 0.005,
            prune_stop_iter: 9000,
            prune_scale3d: 0.1,
            prune_screen_radius: 20.0,
            opacity_reset_every: 3000,
            opacity_reset_value: 0.01,
            max_gaussians: 2_000_000,
            random_t_center: true,
        }
    }
}

/// Per-Gaussian accumulators between refinement rounds.
#[derive(Clone, Debug, PartialEq, Default)]
pub struct DensifyStats {
    /// Σ over visible views of ‖∂L/∂μ2D‖ (NDC units).
    pub grad_accum: Vec<f32>,
    /// Number of views in which the Gaussian was visible.
    pub count: Vec<u32>,
    /// Largest screen radius seen (pixels).
    pub max_radius: Vec<f32>,
}

impl DensifyStats {
    pub fn new(n: usize) -> Self {
        Self {
            grad_accum: vec![0.0; n],
            count: vec![0; n],
            max_radius: vec![0.0; n],
        }
    }

    pub fn len(&self) -> usize {
        self.count.len()
    }

    pub fn is_empty(&self) -> bool {
        self.count.is_empty()
    }

    /// Adds one rendered view: `grad_xy` is ∂L/∂(pixel-space mean), two values per
    /// Gaussian; `radii` the screen radius in pixels (≤ 0 = not visible in this view).
    pub fn add_view(
        &mut self,
        grad_xy: &[f32],
        radii: &[f32],
        width: usize,
        height: usize,
    ) -> Result<(), DensifyError> {
        let n = self.len();
        if grad_xy.len() != 2 * n {
            return Err(DensifyError::Shape {
                what: "view-space gradient",
                expected: 2 * n,
                got: grad_xy.len(),
            });
        }
        if radii.len() != n {
            return Err(DensifyError::Shape {
                what: "radii",
                expected: n,
                got: radii.len(),
            });
        }
        let (sx, sy) = (0.5 * width as f32, 0.5 * height as f32);
        for i in 0..n {
            if radii[i] > 0.0 {
                let (gx, gy) = (grad_xy[2 * i] * sx, grad_xy[2 * i + 1] * sy);
                self.grad_accum[i] += (gx * gx + gy * gy).sqrt();
                self.count[i] += 1;
                self.max_radius[i] = self.max_radius[i].max(radii[i]);
            }
        }
        Ok(())
    }

    /// Adds one rendered view from per-Gaussian gradient **norms** in pixel units (what
    /// `splat::ViewStats::mean2d_grad_norm` holds) and integer radii (0 = not visible).
    /// The norm is scaled by ½·√(W·H), which equals gsplat's per-axis (W/2, H/2) scaling
    /// exactly for square views (the 120-view set) and approximately otherwise.
    pub fn add_view_norms(
        &mut self,
        norms: &[f32],
        radii: &[u32],
        width: usize,
        height: usize,
    ) -> Result<(), DensifyError> {
        let n = self.len();
        for (what, got) in [("gradient norms", norms.len()), ("radii", radii.len())] {
            if got != n {
                return Err(DensifyError::Shape {
                    what,
                    expected: n,
                    got,
                });
            }
        }
        let scale = 0.5 * ((width * height) as f32).sqrt();
        for i in 0..n {
            if radii[i] > 0 {
                self.grad_accum[i] += norms[i] * scale;
                self.count[i] += 1;
                self.max_radius[i] = self.max_radius[i].max(radii[i] as f32);
            }
        }
        Ok(())
    }

    /// Mean statistic of Gaussian i (0 if never visible).
    pub fn mean_grad(&self, i: usize) -> f32 {
        if self.count[i] == 0 {
            0.0
        } else {
            self.grad_accum[i] / self.count[i] as f32
        }
    }
}

/// What one refinement step did.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct RefineReport {
    pub cloned: usize,
    pub split: usize,
    pub pruned: usize,
    pub opacity_reset: bool,
    /// Number of Gaussians afterwards.
    pub total: usize,
}

/// Density control state across training.
#[derive(Clone, Debug, PartialEq)]
pub struct Densifier {
    pub config: DensifyConfig,
    pub stats: DensifyStats,
    /// Clone/split rounds done so far.
    pub rounds: u32,
}

fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

fn logit(p: f32) -> f32 {
    let p = p.clamp(1e-7, 1.0 - 1e-7);
    (p / (1.0 - p)).ln()
}

/// Rotation matrix (row-major) of the quaternion (w, x, y, z), normalised first.
fn rotation_matrix(q: &[f32]) -> [[f32; 3]; 3] {
    let n = q.iter().map(|v| v * v).sum::<f32>().sqrt().max(1e-12);
    let (w, x, y, z) = (q[0] / n, q[1] / n, q[2] / n, q[3] / n);
    [
        [
            1.0 - 2.0 * (y * y + z * z),
            2.0 * (x * y - w * z),
            2.0 * (x * z + w * y),
        ],
        [
            2.0 * (x * y + w * z),
            1.0 - 2.0 * (x * x + z * z),
            2.0 * (y * z - w * x),
        ],
        [
            2.0 * (x * z - w * y),
            2.0 * (y * z + w * x),
            1.0 - 2.0 * (x * x + y * y),
        ],
    ]
}

impl Densifier {
    pub fn new(config: DensifyConfig, n: usize) -> Self {
        Self {
            config,
            stats: DensifyStats::new(n),
            rounds: 0,
        }
    }

    fn max_scale(model: &Gaussians, i: usize) -> f32 {
        let s = &model.log_scale[3 * i..3 * i + 3];
        s[0].max(s[1]).max(s[2]).exp()
    }

    /// (refine, opacity reset) due at `iter`: what `step(iter, …)` will do.
    fn due_at(&self, iter: u64) -> (bool, bool) {
        let c = &self.config;
        let in_window = iter > c.start_iter && iter <= c.stop_iter.max(c.prune_stop_iter);
        let refine_due = c.every > 0 && iter.is_multiple_of(c.every) && in_window;
        let reset_due = c.opacity_reset_every > 0 && iter.is_multiple_of(c.opacity_reset_every);
        (refine_due, reset_due)
    }

    /// Whether `step(iter, …)` reads and edits the model and the optimiser at `iter`
    /// (a resident training step must bring them to the host first).
    pub fn due(&self, iter: u64) -> bool {
        let (refine, reset) = self.due_at(iter);
        refine || reset
    }

    /// Runs whatever the schedule asks for at step `iter` (1-based, after the optimiser
    /// step of that iteration). Returns `None` when nothing was due.
    pub fn step(
        &mut self,
        iter: u64,
        model: &mut Gaussians,
        adam: &mut Adam,
        extent: f64,
        rng: &mut Rng,
    ) -> Result<Option<RefineReport>, DensifyError> {
        let (refine_due, reset_due) = self.due_at(iter);
        if !refine_due && !reset_due {
            return Ok(None);
        }
        let mut report = RefineReport::default();
        if refine_due {
            let c = &self.config;
            let grow = iter <= c.stop_iter && (c.max_rounds == 0 || self.rounds < c.max_rounds);
            if grow {
                let (cl, sp) = self.grow(model, adam, extent, rng)?;
                report.cloned = cl;
                report.split = sp;
                self.rounds += 1;
            }
            if iter <= self.config.prune_stop_iter {
                let after_reset =
                    self.config.opacity_reset_every > 0 && iter > self.config.opacity_reset_every;
                report.pruned = self.prune(model, adam, extent, after_reset)?;
            }
            self.stats = DensifyStats::new(model.len());
        }
        if reset_due {
            self.reset_opacity(model, adam);
            report.opacity_reset = true;
        }
        report.total = model.len();
        Ok(Some(report))
    }

    /// Clone and split by the accumulated statistic; returns (cloned, split) counts.
    pub fn grow(
        &mut self,
        model: &mut Gaussians,
        adam: &mut Adam,
        extent: f64,
        rng: &mut Rng,
    ) -> Result<(usize, usize), DensifyError> {
        let n = model.len();
        if self.stats.len() != n {
            return Err(DensifyError::Shape {
                what: "densify statistics",
                expected: n,
                got: self.stats.len(),
            });
        }
        let c = self.config.clone();
        let boundary = c.percent_dense * extent as f32;
        let mut cand: Vec<(usize, f32, bool)> = (0..n)
            .filter_map(|i| {
                let g = self.stats.mean_grad(i);
                (g >= c.grad_threshold).then(|| (i, g, Self::max_scale(model, i) > boundary))
            })
            .collect();
        // budget: a clone adds 1, a split adds split_n − 1
        cand.sort_by(|a, b| b.1.total_cmp(&a.1));
        let mut room = c.max_gaussians.saturating_sub(n);
        let mut clones = Vec::new();
        let mut splits = Vec::new();
        for (i, _, is_split) in cand {
            let cost = if is_split {
                c.split_n.saturating_sub(1)
            } else {
                1
            };
            if cost > room {
                continue;
            }
            room -= cost;
            if is_split {
                splits.push(i);
            } else {
                clones.push(i);
            }
        }
        clones.sort_unstable();
        splits.sort_unstable();
        let appearance = model.appearance;

        // clones: exact copies (fresh temporal centre)
        let mut new = model.gather(&clones)?;
        if c.random_t_center {
            for t in &mut new.t_center {
                *t = rng.f64() as f32;
            }
        }
        // splits: split_n samples from each parent's Gaussian, scales / (0.8·split_n)
        let rep: Vec<usize> = splits
            .iter()
            .flat_map(|&i| std::iter::repeat_n(i, c.split_n))
            .collect();
        let mut parts = model.gather(&rep)?;
        let shrink = (0.8 * c.split_n as f32).ln();
        for (k, &i) in rep.iter().enumerate() {
            let r = rotation_matrix(&model.rotation[4 * i..4 * i + 4]);
            let s: [f32; 3] = std::array::from_fn(|d| model.log_scale[3 * i + d].exp());
            let z: [f32; 3] = std::array::from_fn(|d| rng.normal() as f32 * s[d]);
            for (row, m) in r.iter().zip(parts.means[3 * k..3 * k + 3].iter_mut()) {
                *m += row[0] * z[0] + row[1] * z[1] + row[2] * z[2];
            }
            for ls in &mut parts.log_scale[3 * k..3 * k + 3] {
                *ls -= shrink;
            }
            if c.random_t_center {
                parts.t_center[k] = rng.f64() as f32;
            }
        }
        new.append(&parts)?;
        let added = new.len();
        model.append(&new)?;
        adam.append_zeros(added, appearance);
        // remove split parents
        if !splits.is_empty() {
            let mut mask = vec![false; model.len()];
            for &i in &splits {
                mask[i] = true;
            }
            model.remove(&mask)?;
            adam.remove(&mask, appearance)?;
        }
        self.stats = DensifyStats::new(model.len());
        Ok((clones.len(), splits.len()))
    }

    /// Prunes transparent (and, after the first reset, oversized) Gaussians; never
    /// removes every Gaussian. Returns the number removed. Uses the current statistics
    /// for screen radii when they match the model.
    pub fn prune(
        &mut self,
        model: &mut Gaussians,
        adam: &mut Adam,
        extent: f64,
        size_rules: bool,
    ) -> Result<usize, DensifyError> {
        let c = &self.config;
        let n = model.len();
        let radii_ok = self.stats.len() == n;
        let mask: Vec<bool> = (0..n)
            .map(|i| {
                let transparent = sigmoid(model.opacity[i]) < c.prune_opacity;
                let big_world =
                    size_rules && Self::max_scale(model, i) > c.prune_scale3d * extent as f32;
                let big_screen = size_rules
                    && radii_ok
                    && c.prune_screen_radius > 0.0
                    && self.stats.max_radius[i] > c.prune_screen_radius;
                transparent || big_world || big_screen
            })
            .collect();
        let removed = mask.iter().filter(|m| **m).count();
        if removed == 0 || removed == n {
            return Ok(0);
        }
        model.remove(&mask)?;
        adam.remove(&mask, model.appearance)?;
        if radii_ok {
            let keep = |v: &[f32]| -> Vec<f32> {
                v.iter()
                    .zip(&mask)
                    .filter(|(_, m)| !**m)
                    .map(|(x, _)| *x)
                    .collect()
            };
            self.stats.grad_accum = keep(&self.stats.grad_accum);
            self.stats.max_radius = keep(&self.stats.max_radius);
            self.stats.count = self
                .stats
                .count
                .iter()
                .zip(&mask)
                .filter(|(_, m)| !**m)
                .map(|(x, _)| *x)
                .collect();
        }
        Ok(removed)
    }

    /// Clamps opacity to ≤ `opacity_reset_value` and zeroes its Adam moments.
    pub fn reset_opacity(&self, model: &mut Gaussians, adam: &mut Adam) {
        let cap = logit(self.config.opacity_reset_value);
        for o in model.group_mut(ParamGroup::Opacity) {
            *o = o.min(cap);
        }
        adam.reset_group(ParamGroup::Opacity);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::splat::{Appearance, Gaussian};
    use crate::train::adam::AdamConfig;

    /// Four Gaussians: 0 small + high grad (clone), 1 large + high grad (split),
    /// 2 low grad, 3 transparent.
    fn setup() -> (Gaussians, Adam, Densifier) {
        let mut m = Gaussians::new(Appearance::Lite, false);
        m.push(&Gaussian::isotropic(
            [0.0, 0.0, 0.0],
            0.005,
            2.0,
            &[1.0, 0.0, 0.0],
        ));
        m.push(&Gaussian::isotropic(
            [5.0, 0.0, 0.0],
            0.05,
            2.0,
            &[0.0, 1.0, 0.0],
        ));
        m.push(&Gaussian::isotropic(
            [0.0, 5.0, 0.0],
            0.005,
            2.0,
            &[0.0, 0.0, 1.0],
        ));
        m.push(&Gaussian::isotropic(
            [0.0, 0.0, 5.0],
            0.005,
            -8.0,
            &[1.0, 1.0, 1.0],
        ));
        let mut adam = Adam::new(AdamConfig::default(), 1.0, &m);
        for v in &mut adam.state_mut(ParamGroup::Opacity).m {
            *v = 0.5;
        }
        let mut d = Densifier::new(DensifyConfig::default(), m.len());
        // one 200×100 view: gradient 1e-5 px⁻¹ → NDC 1e-5·(100, 50)
        let g = [4e-6, 0.0, 0.0, 4e-6, 1e-7, 0.0, 0.0, 0.0];
        d.stats
            .add_view(&g, &[3.0, 3.0, 3.0, 0.0], 200, 100)
            .unwrap();
        (m, adam, d)
    }

    #[test]
    fn stats_use_ndc_units_and_skip_invisible() {
        let (_, _, d) = setup();
        assert!((d.stats.mean_grad(0) - 4e-4).abs() < 1e-9);
        assert!((d.stats.mean_grad(1) - 2e-4).abs() < 1e-9);
        assert_eq!(d.stats.count, vec![1, 1, 1, 0]);
        assert_eq!(d.stats.mean_grad(3), 0.0);
        let mut s = DensifyStats::new(2);
        assert!(s.add_view(&[0.0; 3], &[1.0; 2], 10, 10).is_err());
        // norms: a square 100×100 view scales by 50, radius 0 is skipped
        s.add_view_norms(&[1e-5, 1.0], &[2, 0], 100, 100).unwrap();
        assert!((s.mean_grad(0) - 5e-4).abs() < 1e-9);
        assert_eq!(s.count, vec![1, 0]);
        assert!(s.add_view_norms(&[0.0], &[1, 1], 10, 10).is_err());
    }

    #[test]
    fn clone_split_and_keep_adam_in_sync() {
        let (mut m, mut adam, mut d) = setup();
        let mut rng = Rng::new(1);
        let (cl, sp) = d.grow(&mut m, &mut adam, 1.0, &mut rng).unwrap();
        assert_eq!((cl, sp), (1, 1));
        // 4 − 1 parent + 1 clone + 2 halves
        assert_eq!(m.len(), 6);
        adam.check(&m).unwrap();
        // survivors keep their moments in order (0, 2, 3), new rows are zero
        assert_eq!(
            adam.state(ParamGroup::Opacity).m,
            vec![0.5, 0.5, 0.5, 0.0, 0.0, 0.0]
        );
        assert_eq!(&m.means[..3], &[0.0, 0.0, 0.0]);
        assert_eq!(&m.means[3..6], &[0.0, 5.0, 0.0]);
        // the clone (row 3) copies Gaussian 0 except μ_t
        assert_eq!(&m.means[9..12], &[0.0, 0.0, 0.0]);
        assert!((0.0..1.0).contains(&m.t_center[3]));
        // the halves (rows 4, 5) are near Gaussian 1 with scale 0.05/1.6
        for k in [4, 5] {
            let dx = m.means[3 * k] - 5.0;
            assert!(dx.abs() < 0.05 * 5.0 && m.means[3 * k] != 5.0);
            assert!((m.log_scale[3 * k].exp() - 0.05 / 1.6).abs() < 1e-6);
            assert_eq!(&m.features[3 * k..3 * k + 3], &[0.0, 1.0, 0.0]);
        }
        assert_eq!(d.stats.len(), 6);
    }

    #[test]
    fn budget_limits_growth_to_the_strongest() {
        let (mut m, mut adam, mut d) = setup();
        d.config.max_gaussians = 5;
        let (cl, sp) = d.grow(&mut m, &mut adam, 1.0, &mut Rng::new(2)).unwrap();
        // room for 1: Gaussian 0 (4e-4) wins over the split of 1 (2e-4, cost 1)
        assert_eq!((cl, sp), (1, 0));
        assert_eq!(m.len(), 5);
        d.stats = DensifyStats::new(5);
        let (cl, sp) = d.grow(&mut m, &mut adam, 1.0, &mut Rng::new(2)).unwrap();
        assert_eq!((cl, sp), (0, 0));
    }

    #[test]
    fn prune_and_opacity_reset() {
        let (mut m, mut adam, mut d) = setup();
        let removed = d.prune(&mut m, &mut adam, 1.0, false).unwrap();
        assert_eq!(removed, 1);
        assert_eq!(m.len(), 3);
        adam.check(&m).unwrap();
        assert_eq!(d.stats.len(), 3);
        // size rules: Gaussian at 0.05 > 0.1·0.3 extent goes
        let removed = d.prune(&mut m, &mut adam, 0.3, true).unwrap();
        assert_eq!(removed, 1);
        assert!(m.log_scale.iter().all(|s| s.exp() < 0.01));
        d.reset_opacity(&mut m, &mut adam);
        assert!(m.opacity.iter().all(|o| (sigmoid(*o) - 0.01).abs() < 1e-6));
        assert!(adam.state(ParamGroup::Opacity).m.iter().all(|v| *v == 0.0));
    }

    #[test]
    fn schedule_runs_rounds_and_resets() {
        let (mut m, mut adam, mut d) = setup();
        let mut rng = Rng::new(3);
        assert_eq!(d.step(450, &mut m, &mut adam, 1.0, &mut rng).unwrap(), None);
        assert_eq!(d.step(550, &mut m, &mut adam, 1.0, &mut rng).unwrap(), None);
        let r = d
            .step(600, &mut m, &mut adam, 1.0, &mut rng)
            .unwrap()
            .unwrap();
        assert_eq!((r.cloned, r.split, r.pruned, r.total), (1, 1, 1, 5));
        assert_eq!(d.rounds, 1);
        adam.check(&m).unwrap();
        let r = d
            .step(3000, &mut m, &mut adam, 1.0, &mut rng)
            .unwrap()
            .unwrap();
        assert!(r.opacity_reset);
        assert_eq!((r.cloned, r.split), (0, 0));
    }
}
