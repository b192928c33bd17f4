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
