//! Owns the engine's settings: batch sampling, the loss list, the set layout, the sliding
//! window, snapshots, and the time mapping from stamps to model time.

use super::ReconError;
use crate::splat::{Appearance, RenderOptions};
use crate::train::adam::AdamConfig;
use crate::train::densify::DensifyConfig;
use crate::train::init::InitConfig;
use serde::{Deserialize, Serialize};

/// One term of the step loss.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "term", rename_all = "kebab-case", deny_unknown_fields)]
pub enum LossTerm {
    /// Per batch view: β·[(1−λ)·L1 + λ·(1−SSIM)] with the view's confidence map as the
    /// per-pixel weight (`train::loss::view_loss`), averaged over the batch. Exactly one
    /// per engine: it is what draws the batch.
    Photometric { lambda_ssim: f64 },
    /// Stitch4D's inter-location term: one camera pair straddling a location boundary,
    /// weight·γ(δ)·‖∇Î₁ − ∇Î₂‖₁ (`train::seam::inter_loss`). Needs a [`super::Rig`] with
    /// boundaries; without one it adds nothing.
    Inter(InterTerm),
}

/// Settings of the L_inter term (see `method::SeamConfig` for the method's defaults).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InterTerm {
    /// λ_inter.
    pub weight: f64,
    /// τ_inter (metres) of γ(δ) = exp(−δ²/2τ_inter²).
    pub tau_m: f64,
    /// Pairs sit at δ ~ U(0, max_offset_m) on both sides of the boundary.
    pub max_offset_m: f64,
    /// One pair every n steps.
    pub every: u64,
    /// Side (pixels) of the two square renders.
    pub view_size: usize,
    /// Their field of view (degrees).
    pub fov_deg: f64,
}

/// How many Gaussian sets the engine optimises.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum SetLayout {
    /// One shared set trained on every observation (the Stitch4D method and its joint
    /// ablations, `stitch4d train`).
    Joint,
    /// One set per listed location, each trained only on that location's *real*
    /// observations and initialised from its points (the per-location baseline). Set k is
    /// seeded with `seed + location + 1`; one engine step steps every set once.
    PerLocation(Vec<usize>),
}

/// The sliding time window of a live stream.
///
/// Bound: the pool holds the frames with time ≥ newest − `span` (at a constant frame
/// rate f per model unit, at most ⌊span·f⌋ + 1 frames, each with its observations), and
/// the Gaussians are capped by `densify.max_gaussians` (frames added after the start add
/// Gaussians only up to that cap), so memory is bounded by
/// `max_gaussians` × 4 B × (floats per Gaussian) × 3 (model + two Adam moments) plus the
/// pool's images, independent of the stream's length.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct WindowConfig {
    /// Window length in model time units (`None`: keep everything, the offline default).
    pub span: Option<f32>,
    /// A Gaussian's temporal support ends where its temporal opacity
    /// exp(−((t−μ_t)/e^{s_t})²) falls below this; it is pruned once that point is before
    /// the window start.
    pub support_opacity: f32,
    /// Temporal scale e^{s_t} of the Gaussians created while a window is set (initial
    /// ones and those added for new frames), as a fraction of `span`: a new Gaussian
    /// covers about its own part of the window and, unless training widens it (static
    /// content seen in every frame does), expires ≈ (1 + 2.35·fraction)·span after its
    /// frame. Without a window `init.t_scale_init` applies (SpacetimeGS: 0, i.e. one
    /// model unit, the whole clip).
    pub t_scale_fraction: f32,
}

impl Default for WindowConfig {
    fn default() -> Self {
        Self {
            span: None,
            support_opacity: 1.0 / 255.0,
            t_scale_fraction: 0.5,
        }
    }
}

/// Everything the engine needs besides its data (one serde struct, stored in checkpoints).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EngineConfig {
    pub layout: SetLayout,
    pub appearance: Appearance,
    /// Views per step.
    pub batch_size: usize,
    /// Probability that a batch slot draws a real view when the frame has both kinds.
    pub real_fraction: f64,
    /// A step schedule of that probability (`None`: `real_fraction` throughout).
    pub real_fraction_ramp: Option<RealFractionRamp>,
    pub losses: Vec<LossTerm>,
    /// Lite background RGB (Full renders use a zero feature background).
    pub background: [f32; 3],
    /// SpacetimeGS's Δt.detach() in motion/rotation/time-feature terms.
    pub detach_dt: bool,
    /// Seed of each set's batch, pair, initialisation and densification stream.
    pub seed: u64,
    /// Initial points: `max_points`, `later_frames_keep`, `init_opacity`, `t_scale_init`
    /// are used here (the rest is the feeder's unprojection).
    pub init: InitConfig,
    pub adam: AdamConfig,
    pub densify: DensifyConfig,
    /// Scene extent (metres) override; `None`: 3DGS's camera rule over the observations
    /// present at initialisation, `extent_fallback_m` when they share one centre.
    pub extent: Option<f64>,
    pub extent_fallback_m: f64,
    /// Steps averaged for `SetStats::loss_start` / `loss_end`.
    pub stats_window: u64,
    pub window: WindowConfig,
    /// Publish a snapshot every n steps (0: only on `Engine::publish`).
    pub snapshot_every: u64,
    /// Whether bridge (synthesized) views' gradients count towards the densification
    /// statistics (`false`: only real views decide where Gaussians are cloned and split).
    pub densify_from_bridges: bool,
    /// How a step picks its frame on a stream (off by default: uniform over the pool).
    pub recent: RecentSampling,
}

/// Steps shared between new and old frames on a stream: a frame no step has trained yet
/// is trained first (bounded latency to the model), then with probability `fraction` a
/// step trains one of the newest `frames` frames of the pool, otherwise any frame. With
/// uniform sampling alone, the k-th frame of a long stream gets 1/k of the steps on its
/// arrival, so the newest frames — the ones a live viewer looks at — are the least
/// trained (issue 30). `fraction` 0 (the default, every offline run) draws exactly as
/// before: one `below(pool)` per step.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RecentSampling {
    pub fraction: f64,
    pub frames: usize,
}

impl Default for RecentSampling {
    fn default() -> Self {
        Self {
            fraction: 0.0,
            frames: 10,
        }
    }
}

impl Default for EngineConfig {
    fn default() -> Self {
        Self {
            layout: SetLayout::Joint,
            appearance: Appearance::Lite,
            batch_size: 2,
            real_fraction: 1.0,
            real_fraction_ramp: None,
            losses: vec![LossTerm::Photometric {
                lambda_ssim: crate::train::loss::DEFAULT_LAMBDA_SSIM,
            }],
            background: [0.0; 3],
            detach_dt: true,
            seed: 0,
            init: InitConfig::default(),
            adam: AdamConfig::default(),
            densify: DensifyConfig::default(),
            extent: None,
            extent_fallback_m: 1.0,
            stats_window: 50,
            window: WindowConfig::default(),
            snapshot_every: 0,
            densify_from_bridges: true,
            recent: RecentSampling::default(),
        }
    }
}

/// The real-view probability moves linearly from `real_fraction` at step `start` to `end`
/// at step `stop` and stays there: bridge views shape the geometry early, the real
/// views get the late, detail-sharpening steps (issue 11's "bridge weight annealed over
/// training").
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct RealFractionRamp {
    pub start: u64,
    pub stop: u64,
    pub end: f64,
}

impl RealFractionRamp {
    /// What is wrong with the ramp (an end outside [0, 1], start not before stop), if
    /// anything.
    pub fn problem(&self) -> Option<String> {
        if !(0.0..=1.0).contains(&self.end) {
            return Some(format!("real_fraction_ramp.end {} not in [0, 1]", self.end));
        }
        (self.start >= self.stop).then(|| {
            format!(
                "real_fraction_ramp.start {} must be < stop {}",
                self.start, self.stop
            )
        })
    }
}

impl EngineConfig {
    /// The probability that a batch slot of step `it` (0-based) draws a real view.
    pub fn real_fraction_at(&self, it: u64) -> f64 {
        match self.real_fraction_ramp {
            None => self.real_fraction,
            Some(r) if it <= r.start => self.real_fraction,
            Some(r) if it >= r.stop => r.end,
            Some(r) => {
                let t = (it - r.start) as f64 / (r.stop - r.start) as f64;
                self.real_fraction + (r.end - self.real_fraction) * t
            }
        }
    }

    /// Checks ranges and the loss list (typed error naming the field).
    pub fn validate(&self) -> Result<(), ReconError> {
        let bad = |s: String| Err(ReconError::Config(s));
        if self.batch_size == 0 {
            return bad("batch_size must be ≥ 1".into());
        }
        if !(0.0..=1.0).contains(&self.real_fraction) {
            return bad(format!(
                "real_fraction {} not in [0, 1]",
                self.real_fraction
            ));
        }
        if let Some(e) = self.real_fraction_ramp.and_then(|r| r.problem()) {
            return bad(e);
        }
        let photometric = self
            .losses
            .iter()
            .filter(|l| matches!(l, LossTerm::Photometric { .. }))
            .count();
        if photometric != 1 {
            return bad(format!(
                "losses need exactly one photometric term, got {photometric}"
            ));
        }
        for l in &self.losses {
            match l {
                LossTerm::Photometric { lambda_ssim } => {
                    if !(0.0..=1.0).contains(lambda_ssim) {
                        return bad(format!(
                            "photometric lambda_ssim {lambda_ssim} not in [0, 1]"
                        ));
                    }
                }
                LossTerm::Inter(t) => {
                    for (n, v) in [
                        ("weight", t.weight),
                        ("tau_m", t.tau_m),
                        ("max_offset_m", t.max_offset_m),
                    ] {
                        if !(v.is_finite() && v >= 0.0) {
                            return bad(format!("inter.{n} = {v} must be finite and ≥ 0"));
                        }
                    }
                    if t.view_size < 2 {
                        return bad(format!("inter.view_size {} < 2", t.view_size));
                    }
                    if !(t.fov_deg > 0.0 && t.fov_deg < 180.0) {
                        return bad(format!("inter.fov_deg {} not in (0, 180)", t.fov_deg));
                    }
                }
            }
        }
        if let SetLayout::PerLocation(l) = &self.layout {
            if l.is_empty() {
                return bad("per-location layout without locations".into());
            }
        }
        if let Some(e) = self.extent {
            if !(e.is_finite() && e > 0.0) {
                return bad(format!("extent {e} must be > 0"));
            }
        }
        if !(self.extent_fallback_m.is_finite() && self.extent_fallback_m > 0.0) {
            return bad(format!(
                "extent_fallback_m {} must be > 0",
                self.extent_fallback_m
            ));
        }
        if let Some(s) = self.window.span {
            if !(s.is_finite() && s > 0.0) {
                return bad(format!("window.span {s} must be > 0"));
            }
        }
        let tf = self.window.t_scale_fraction;
        if !(tf.is_finite() && tf > 0.0) {
            return bad(format!("window.t_scale_fraction {tf} must be > 0"));
        }
        let so = self.window.support_opacity;
        if !(so > 0.0 && so < 1.0) {
            return bad(format!("window.support_opacity {so} not in (0, 1)"));
        }
        Ok(())
    }

    /// λ of the photometric term.
    pub fn lambda_ssim(&self) -> f64 {
        self.losses
            .iter()
            .find_map(|l| match l {
                LossTerm::Photometric { lambda_ssim } => Some(*lambda_ssim),
                _ => None,
            })
            .unwrap_or(crate::train::loss::DEFAULT_LAMBDA_SSIM)
    }

    /// How the engine renders: Lite on `background`, Full with the decoder's background.
    pub fn render_options(&self) -> RenderOptions<f32> {
        RenderOptions {
            background: match self.appearance {
                Appearance::Lite => self.background.to_vec(),
                Appearance::Full => Vec::new(),
            },
            detach_dt: self.detach_dt,
            jacobian_clamp_of: None,
        }
    }

    /// The initial-point settings with the temporal scale of a windowed stream applied
    /// (see [`WindowConfig::t_scale_fraction`]).
    pub fn init_for_new_gaussians(&self) -> InitConfig {
        let mut init = self.init.clone();
        if let Some(span) = self.window.span {
            init.t_scale_init = (span * self.window.t_scale_fraction).ln();
        }
        init
    }

    /// The L_inter term, if configured.
    pub fn inter(&self) -> Option<&InterTerm> {
        self.losses.iter().find_map(|l| match l {
            LossTerm::Inter(t) => Some(t),
            _ => None,
        })
    }
}

/// Stamps (absolute nanoseconds, as in ROS headers) → model time:
/// `t = (stamp − origin_ns) / unit_ns`. Fixed when a stream starts (module docs).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct TimeMap {
    pub origin_ns: i64,
    /// Nanoseconds per model time unit (> 0).
    pub unit_ns: i64,
}

impl TimeMap {
    /// A recorded clip from `first_ns` to `last_ns` spans model time [0, 1] (a clip of one
    /// instant: unit 1 s).
    pub fn clip(first_ns: i64, last_ns: i64) -> Self {
        let span = last_ns.saturating_sub(first_ns);
        Self {
            origin_ns: first_ns,
            unit_ns: if span > 0 { span } else { 1_000_000_000 },
        }
    }

    /// A live stream starting at `first_ns`, one model unit per `unit_s` seconds.
    pub fn live(first_ns: i64, unit_s: f64) -> Self {
        Self {
            origin_ns: first_ns,
            unit_ns: ((unit_s * 1e9).round() as i64).max(1),
        }
    }

    /// Model time of `stamp_ns` (f64 arithmetic on the difference, so absolute stamps of
    /// ~1.8e18 ns lose nothing).
    pub fn model_time(&self, stamp_ns: i64) -> f64 {
        (stamp_ns as i128 - self.origin_ns as i128) as f64 / self.unit_ns as f64
    }

    /// The stamp (ns, as f64) of model time `t`: the inverse of [`Self::model_time`].
    pub fn stamp_ns(&self, t: f64) -> f64 {
        self.origin_ns as f64 + t * self.unit_ns as f64
    }

    /// Seconds per model unit.
    pub fn unit_s(&self) -> f64 {
        self.unit_ns as f64 * 1e-9
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The ramp holds `real_fraction` up to `start`, moves linearly to `end` at `stop`
    /// and holds it; without a ramp the value is constant; bad ramps are named.
    #[test]
    fn the_real_fraction_ramp_is_linear_between_its_steps() {
        let mut c = EngineConfig {
            real_fraction: 0.6,
            ..EngineConfig::default()
        };
        assert_eq!(c.real_fraction_at(0), 0.6);
        assert_eq!(c.real_fraction_at(10_000), 0.6);
        c.real_fraction_ramp = Some(RealFractionRamp {
            start: 100,
            stop: 300,
            end: 1.0,
        });
        for (it, want) in [
            (0, 0.6),
            (100, 0.6),
            (150, 0.7),
            (200, 0.8),
            (300, 1.0),
            (999, 1.0),
        ] {
            assert!((c.real_fraction_at(it) - want).abs() < 1e-12, "step {it}");
        }
        assert!(c.validate().is_ok());
        for (ramp, want) in [
            ((100, 300, 1.5), "real_fraction_ramp.end 1.5 not in [0, 1]"),
            ((100, 300, f64::NAN), "real_fraction_ramp.end NaN"),
            (
                (300, 300, 1.0),
                "real_fraction_ramp.start 300 must be < stop 300",
            ),
        ] {
            c.real_fraction_ramp = Some(RealFractionRamp {
                start: ramp.0,
                stop: ramp.1,
                end: ramp.2,
            });
            let e = c.validate().expect_err(want).to_string();
            assert!(e.contains(want), "{e}");
        }
    }

    #[test]
    fn clip_maps_to_unit_interval_and_live_keeps_the_unit() {
        let base = 1_765_000_000_000_000_000i64;
        let m = TimeMap::clip(base, base + 900_000_000);
        assert_eq!(m.model_time(base), 0.0);
        assert_eq!(m.model_time(base + 900_000_000), 1.0);
        assert!((m.model_time(base + 100_000_000) - 1.0 / 9.0).abs() < 1e-15);
        let l = TimeMap::live(base, 10.0);
        assert!((l.model_time(base + 25_000_000_000) - 2.5).abs() < 1e-12);
        assert!((l.model_time(base - 10_000_000_000) + 1.0).abs() < 1e-12);
        assert_eq!(TimeMap::clip(base, base).unit_ns, 1_000_000_000);
    }

    #[test]
    fn validate_names_the_field() {
        let mut c = EngineConfig::default();
        c.validate().unwrap();
        c.losses.clear();
        let e = c.validate().unwrap_err().to_string();
        assert!(e.contains("exactly one photometric"), "{e}");
        let mut c = EngineConfig::default();
        c.window.span = Some(f32::NAN);
        assert!(c
            .validate()
            .unwrap_err()
            .to_string()
            .contains("window.span"));
        let c = EngineConfig {
            layout: SetLayout::PerLocation(vec![]),
            ..EngineConfig::default()
        };
        assert!(c.validate().is_err());
    }

    /// Each range check names its field; the values at the edges of every range pass.
    #[test]
    fn every_range_check_names_its_field_and_its_edges_pass() {
        type Edit = fn(&mut EngineConfig);
        fn inter(c: &mut EngineConfig) -> &mut InterTerm {
            if c.inter().is_none() {
                c.losses.push(LossTerm::Inter(InterTerm {
                    weight: 0.1,
                    tau_m: 2.0,
                    max_offset_m: 1.0,
                    every: 1,
                    view_size: 16,
                    fov_deg: 60.0,
                }));
            }
            c.losses
                .iter_mut()
                .find_map(|l| match l {
                    LossTerm::Inter(t) => Some(t),
                    _ => None,
                })
                .expect("just added")
        }
        fn lambda(c: &mut EngineConfig, v: f64) {
            c.losses[0] = LossTerm::Photometric { lambda_ssim: v };
        }
        let bad: Vec<(Edit, &str)> = vec![
            (|c| c.batch_size = 0, "batch_size must be ≥ 1"),
            (
                |c| c.real_fraction = -0.01,
                "real_fraction -0.01 not in [0, 1]",
            ),
            (
                |c| c.real_fraction = 1.01,
                "real_fraction 1.01 not in [0, 1]",
            ),
            (|c| c.real_fraction = f64::NAN, "real_fraction NaN"),
            (|c| c.losses.clear(), "exactly one photometric term, got 0"),
            (
                |c| c.losses.push(c.losses[0].clone()),
                "exactly one photometric term, got 2",
            ),
            (|c| lambda(c, -0.1), "lambda_ssim -0.1 not in [0, 1]"),
            (|c| lambda(c, 1.1), "lambda_ssim 1.1 not in [0, 1]"),
            (|c| inter(c).weight = f64::NAN, "inter.weight = NaN"),
            (|c| inter(c).weight = -1.0, "inter.weight = -1"),
            (|c| inter(c).tau_m = f64::INFINITY, "inter.tau_m = inf"),
            (|c| inter(c).tau_m = -0.5, "inter.tau_m = -0.5"),
            (|c| inter(c).max_offset_m = -2.0, "inter.max_offset_m = -2"),
            (|c| inter(c).view_size = 1, "inter.view_size 1 < 2"),
            (
                |c| inter(c).fov_deg = 0.0,
                "inter.fov_deg 0 not in (0, 180)",
            ),
            (
                |c| inter(c).fov_deg = 180.0,
                "inter.fov_deg 180 not in (0, 180)",
            ),
            (
                |c| c.layout = SetLayout::PerLocation(vec![]),
                "per-location layout without locations",
            ),
            (|c| c.extent = Some(0.0), "extent 0 must be > 0"),
            (|c| c.extent = Some(f64::NAN), "extent NaN must be > 0"),
            (
                |c| c.extent_fallback_m = 0.0,
                "extent_fallback_m 0 must be > 0",
            ),
            (
                |c| c.extent_fallback_m = f64::INFINITY,
                "extent_fallback_m inf must be > 0",
            ),
            (|c| c.window.span = Some(0.0), "window.span 0 must be > 0"),
            (|c| c.window.span = Some(f32::INFINITY), "window.span inf"),
            (
                |c| c.window.t_scale_fraction = 0.0,
                "window.t_scale_fraction 0",
            ),
            (
                |c| c.window.t_scale_fraction = f32::NAN,
                "window.t_scale_fraction NaN",
            ),
            (
                |c| c.window.support_opacity = 0.0,
                "window.support_opacity 0 not in (0, 1)",
            ),
            (
                |c| c.window.support_opacity = 1.0,
                "window.support_opacity 1 not in (0, 1)",
            ),
        ];
        for (edit, needle) in bad {
            let mut c = EngineConfig::default();
            edit(&mut c);
            let e = c.validate().expect_err(needle).to_string();
            assert!(e.contains(needle), "want {needle:?}, got {e:?}");
        }
        let edges: Vec<Edit> = vec![
            |c| c.batch_size = 1,
            |c| c.real_fraction = 0.0,
            |c| c.real_fraction = 1.0,
            |c| lambda(c, 0.0),
            |c| lambda(c, 1.0),
            |c| {
                let t = inter(c);
                (t.weight, t.tau_m, t.max_offset_m) = (0.0, 0.0, 0.0);
                t.view_size = 2;
                t.fov_deg = 179.9;
            },
            |c| c.layout = SetLayout::PerLocation(vec![0]),
            |c| c.extent = Some(1e-3),
            |c| c.extent_fallback_m = 1e-3,
            |c| c.window.span = Some(1e-3),
            |c| c.window.t_scale_fraction = 1e-3,
            |c| c.window.support_opacity = 0.999,
        ];
        for (i, edit) in edges.into_iter().enumerate() {
            let mut c = EngineConfig::default();
            edit(&mut c);
            c.validate().unwrap_or_else(|e| panic!("edge {i}: {e}"));
        }
    }

    /// The derived settings: the photometric λ (wherever it sits in the list), the render
    /// background by appearance, the windowed temporal scale, the L_inter term.
    #[test]
    fn derived_settings_follow_the_config() {
        let term = InterTerm {
            weight: 0.2,
            tau_m: 3.0,
            max_offset_m: 1.5,
            every: 2,
            view_size: 8,
            fov_deg: 70.0,
        };
        let mut c = EngineConfig {
            losses: vec![
                LossTerm::Inter(term.clone()),
                LossTerm::Photometric { lambda_ssim: 0.35 },
            ],
            background: [0.1, 0.2, 0.3],
            detach_dt: false,
            ..EngineConfig::default()
        };
        assert_eq!(c.lambda_ssim(), 0.35);
        assert_eq!(c.inter(), Some(&term));
        let lite = c.render_options();
        assert_eq!(lite.background, [0.1, 0.2, 0.3]);
        assert!(!lite.detach_dt);
        c.appearance = Appearance::Full;
        assert!(c.render_options().background.is_empty());
        assert!(EngineConfig::default().render_options().detach_dt);
        c.losses.clear();
        assert_eq!(c.lambda_ssim(), crate::train::loss::DEFAULT_LAMBDA_SSIM);
        assert_eq!(c.inter(), None);
        c.init.t_scale_init = -0.7;
        assert_eq!(c.init_for_new_gaussians().t_scale_init, -0.7, "no window");
        c.window.span = Some(3.0);
        c.window.t_scale_fraction = 0.5;
        let got = c.init_for_new_gaussians();
        assert_eq!(got.t_scale_init, 1.5f32.ln());
        assert_eq!(
            got.max_points, c.init.max_points,
            "the rest is the config's"
        );
    }

    /// Stamps and model times are inverse maps; a unit of model time is `unit_s` seconds.
    #[test]
    fn stamps_and_model_times_invert() {
        let base = 1_765_000_000_000_000_000i64;
        let l = TimeMap::live(base, 10.0);
        assert_eq!(l.unit_s(), 10.0);
        assert_eq!(l.stamp_ns(2.5), base as f64 + 25e9);
        assert_eq!(l.stamp_ns(0.0), base as f64);
        let m = TimeMap::clip(base, base + 900_000_000);
        assert!((m.unit_s() - 0.9).abs() < 1e-15);
        for t in [0.0, 0.25, 1.0, -3.0] {
            let s = m.stamp_ns(t);
            // an f64 stamp near 1.8e18 ns resolves 256 ns: 3e-7 of this 0.9 s unit
            assert!((m.model_time(s as i64) - t).abs() < 1e-6, "t {t}");
        }
        assert_eq!(TimeMap::live(base, 0.0).unit_ns, 1, "never a zero unit");
        assert_eq!(TimeMap::clip(base, base - 5).unit_ns, 1_000_000_000);
    }
}
