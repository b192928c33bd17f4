//! Owns what training measured per optimised set: the views drawn by location and kind
//! with the β range applied, L_inter pairs, and the loss at the start and end of the run —
//! so a test or a reader of the report can check each method's definition.

use serde::Serialize;

/// What a method's training measured.
#[derive(Clone, Debug, Default, Serialize)]
pub struct TrainStats {
    pub iterations: u64,
    /// Wall-clock training time (reported in `timings.json`, not in `report.json`).
    #[serde(skip)]
    pub seconds: f64,
    pub gaussians: usize,
    pub inter_pairs: u64,
    /// Views in the pool(s) the method trained on.
    pub real_views: usize,
    pub bridge_views: usize,
    /// One entry per optimised set (one for joint methods, one per location for
    /// `per-location`): what it was trained on, so a test or a reader of the report can
    /// check each method's definition.
    pub sets: Vec<SetStats>,
}

/// What one optimised Gaussian set was trained on.
#[derive(Clone, Debug, Default, Serialize, PartialEq)]
pub struct SetStats {
    /// The location whose set this is (`None`: the one joint set).
    pub location: Option<usize>,
    pub steps: u64,
    /// Views drawn into batches, grouped by the view's `SampleView::location` (a real
    /// camera index, or `num_cameras + bridge index`) and kind, ascending.
    pub drawn: Vec<DrawnViews>,
    /// L_inter pairs rendered.
    pub inter_pairs: u64,
    /// Mean step loss over the first and over the last [`loss_window`] steps.
    pub loss_start: f64,
    pub loss_end: f64,
}

/// Batch draws of one (location, kind) group, with the range of the β weight applied to
/// their reconstruction loss.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct DrawnViews {
    pub location: usize,
    pub bridge: bool,
    pub count: u64,
    pub beta_min: f64,
    pub beta_max: f64,
}

/// Steps averaged for [`SetStats::loss_start`] / `loss_end`: a tenth of the run, 1 to 50.
pub fn loss_window(steps: u64) -> u64 {
    (steps / 10).clamp(1, 50)
}

impl SetStats {
    pub(crate) fn record_draw(&mut self, location: usize, bridge: bool, beta: f64) {
        let key = (location, bridge);
        match self
            .drawn
            .binary_search_by(|d| (d.location, d.bridge).cmp(&key))
        {
            Ok(i) => {
                let d = &mut self.drawn[i];
                d.count += 1;
                d.beta_min = d.beta_min.min(beta);
                d.beta_max = d.beta_max.max(beta);
            }
            Err(i) => self.drawn.insert(
                i,
                DrawnViews {
                    location,
                    bridge,
                    count: 1,
                    beta_min: beta,
                    beta_max: beta,
                },
            ),
        }
    }
}

/// Where one engine step's wall time went (ms, summed over the sets): what `stitch4d
/// bench-step` reports per phase. The rasterizer stages come from the backend's own
/// stage clock (`Backend::stage_totals`; all zero on a backend without one, whose render
/// time then shows in the `*_rest_ms` fields).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct StepPhases {
    /// Zeroing the gradient buffer, or the device's `begin_step`.
    pub begin_ms: f64,
    /// Drawing the frame and the batch views.
    pub sample_ms: f64,
    /// The batch views' rasterizer stages (forward and backward).
    pub views: crate::splat::StageTotals,
    /// The rest of the batch views' time: the loss (L1, D-SSIM, confidence, β), image
    /// copies, gradient scaling and the densification statistics of each view.
    pub views_rest_ms: f64,
    /// The L_inter pair's rasterizer stages (three forwards, two backwards).
    pub inter: crate::splat::StageTotals,
    /// The rest of the L_inter pair's time (its loss and copies).
    pub inter_rest_ms: f64,
    /// The Adam update of every group (host, or `finish_step` on a device).
    pub adam_ms: f64,
    /// The densification schedule (clone, split, prune, opacity reset when due).
    pub densify_ms: f64,
    /// Pruning Gaussians whose temporal support left the window.
    pub prune_ms: f64,
    /// Publishing a snapshot (when due).
    pub snapshot_ms: f64,
    /// The whole step.
    pub total_ms: f64,
}

impl StepPhases {
    /// Adds `o` phase by phase (a sum over steps or sets).
    pub fn add(&mut self, o: &StepPhases) {
        self.begin_ms += o.begin_ms;
        self.sample_ms += o.sample_ms;
        self.views.add(&o.views);
        self.views_rest_ms += o.views_rest_ms;
        self.inter.add(&o.inter);
        self.inter_rest_ms += o.inter_rest_ms;
        self.adam_ms += o.adam_ms;
        self.densify_ms += o.densify_ms;
        self.prune_ms += o.prune_ms;
        self.snapshot_ms += o.snapshot_ms;
        self.total_ms += o.total_ms;
    }

    /// The phases as named rows (ms), in step order; the last row is the time no phase
    /// accounts for (the step's own bookkeeping), so the rows sum to `total_ms`.
    pub fn rows(&self) -> Vec<(&'static str, f64)> {
        let v = &self.views;
        let i = &self.inter;
        let mut rows = vec![
            ("gradient zeroing", self.begin_ms),
            ("view sampling", self.sample_ms),
            ("views: projection", v.projection_ms),
            ("views: binning + sort", v.sort_ms),
            ("views: raster forward", v.blend_ms),
            ("views: loss + copies", self.views_rest_ms),
            ("views: raster backward", v.raster_bwd_ms),
            ("views: reduce", v.reduce_ms),
            ("views: projection backward", v.project_bwd_ms),
            ("L_inter: projection", i.projection_ms),
            ("L_inter: binning + sort", i.sort_ms),
            ("L_inter: raster forward", i.blend_ms),
            ("L_inter: raster backward", i.raster_bwd_ms),
            ("L_inter: reduce", i.reduce_ms),
            ("L_inter: projection backward", i.project_bwd_ms),
            ("L_inter: loss + copies", self.inter_rest_ms),
            ("Adam", self.adam_ms),
            ("densification", self.densify_ms),
            ("window pruning", self.prune_ms),
            ("snapshot", self.snapshot_ms),
        ];
        let accounted: f64 = rows.iter().map(|r| r.1).sum();
        rows.push(("other", self.total_ms - accounted));
        rows
    }
}
