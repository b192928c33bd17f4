//! Owns the rasterizer interface every backend implements (`Backend`), its inputs and
//! outputs (`RenderOptions`, `RenderOutput`, `PixelGrads`, `ViewStats`) and the CPU
//! reference backend's workspace (`CpuBackend`), whose buffers are reused between calls.
//!
//! Output semantics (pinned; a GPU backend must match them):
//! - `color`: 3 channels. Lite: `Σ_i c_i·α_i·T_i + T_final·bg`. Full: the 9 feature
//!   channels are blended the same way (bg is a 9-vector in feature space, zero by
//!   default, as SpacetimeGS passes its background to the feature rasterizer), then decoded
//!   per pixel by the MLP, so an empty pixel shows the MLP's colour for its ray.
//! - `alpha`: `1 − T_final`.
//! - `depth`: expected optical z, **not** normalised: `Σ_i z_i·α_i·T_i` (divide by alpha
//!   for the normalised version; background contributes 0).
//!
//! `backward` uses the state saved by the preceding `forward` (same model, camera, time).
//! For a batch of views, run forward → backward per view (gradients accumulate into the
//! same `Gradients`), or keep one `CpuBackend` per view in flight.

use super::model::{Appearance, Gaussians, Gradients};
use super::project::{Cam, Splat2D, Splat2DGrad};
use super::{Real, SplatError};
use crate::geometry::PinholeCamera;
use crate::img::ImageF32;

/// Per-render settings.
#[derive(Clone, Debug, PartialEq)]
pub struct RenderOptions<F> {
    /// Background in the splatted feature space: RGB for Lite, 9 features for Full. Empty
    /// means zeros.
    pub background: Vec<F>,
    /// SpacetimeGS's `Δt.detach()`: μ_t receives gradient only through the temporal
    /// opacity. `false` gives the exact gradient of the rendered image.
    pub detach_dt: bool,
    /// The image whose frustum sets the projection Jacobian's clamp (gsplat clamps x/z and
    /// y/z to 1.3 × the half field of view), when the camera is a crop of it: a large
    /// render done in tiles then projects every splat exactly as in one pass. `None`: the
    /// camera's own image.
    pub jacobian_clamp_of: Option<crate::geometry::Pinhole>,
}

impl<F: Real> Default for RenderOptions<F> {
    fn default() -> Self {
        Self {
            background: Vec::new(),
            detach_dt: true,
            jacobian_clamp_of: None,
        }
    }
}

/// Timings and counts of one forward pass (for benches and logging).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct RenderStats {
    pub projection_ms: f64,
    pub sort_ms: f64,
    pub blend_ms: f64,
    pub decode_ms: f64,
    pub visible: usize,
    pub intersections: usize,
    /// (Gaussian, pixel) pairs whose alpha was evaluated while blending.
    pub gaussian_pixel_evals: u64,
}

/// Images of one render (interleaved, row-major) plus per-Gaussian visibility.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct RenderOutput<F> {
    pub width: usize,
    pub height: usize,
    /// 3 channels per pixel.
    pub color: Vec<F>,
    pub alpha: Vec<F>,
    /// Un-normalised expected depth `Σ w_i z_i`.
    pub depth: Vec<F>,
    /// Per Gaussian: max(r_x, r_y) of its screen-space extent in pixels; 0 = not visible.
    pub radii: Vec<u32>,
    pub stats: RenderStats,
}

impl<F: Real> RenderOutput<F> {
    fn image(&self, data: &[F], ch: usize) -> ImageF32 {
        ImageF32 {
            width: self.width,
            height: self.height,
            channels: ch,
            data: data.iter().map(|v| v.as_f64() as f32).collect(),
        }
    }
    pub fn color_image(&self) -> ImageF32 {
        self.image(&self.color, 3)
    }
    pub fn alpha_image(&self) -> ImageF32 {
        self.image(&self.alpha, 1)
    }
    pub fn depth_image(&self) -> ImageF32 {
        self.image(&self.depth, 1)
    }
}

/// Upstream gradients of the three output images (same layouts as `RenderOutput`).
#[derive(Clone, Copy, Debug)]
pub struct PixelGrads<'a, F> {
    /// ∂L/∂color, 3 per pixel.
    pub color: &'a [F],
    /// ∂L/∂alpha, 1 per pixel (None = 0).
    pub alpha: Option<&'a [F]>,
    /// ∂L/∂depth, 1 per pixel (None = 0).
    pub depth: Option<&'a [F]>,
}

impl<'a, F> PixelGrads<'a, F> {
    /// Gradients of the colour image only (alpha and depth contribute nothing).
    pub fn color_only(color: &'a [F]) -> Self {
        Self {
            color,
            alpha: None,
            depth: None,
        }
    }
}

/// Per-view statistics of a backward pass that densification needs.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ViewStats<F> {
    /// Per Gaussian: ‖∂L/∂mean2d‖ in pixel units (gsplat's `means2d` gradient norm before
    /// its (W/2, H/2) scaling); 0 for Gaussians not visible in this view.
    pub mean2d_grad_norm: Vec<F>,
}

/// A differentiable rasterizer. `forward` renders and keeps what `backward` needs;
/// `backward` adds (accumulates) the gradients of every parameter group into `grads`.
pub trait Backend<F: Real> {
    fn forward(
        &mut self,
        model: &Gaussians<F>,
        camera: &PinholeCamera,
        t: f64,
        opts: &RenderOptions<F>,
    ) -> Result<&RenderOutput<F>, SplatError>;

    fn backward(
        &mut self,
        model: &Gaussians<F>,
        upstream: &PixelGrads<F>,
        grads: &mut Gradients<F>,
    ) -> Result<ViewStats<F>, SplatError>;

    /// Stage timings of the last `backward`, where the backend measures them (for
    /// `stitch4d bench`; the default is `None`).
    fn backward_timings(&self) -> Option<BackwardTimings> {
        None
    }

    /// Wall time of every stage summed over all passes since the backend was made, where
    /// the backend measures them (`stitch4d bench-step` splits a training step with the
    /// differences; the default is `None`).
    fn stage_totals(&self) -> Option<StageTotals> {
        None
    }

    /// Exchanges the saved state of the last forward with a second one set aside, so a
    /// pass can render two views and run `backward` of both without rendering either
    /// again (the L_inter pair, `train::resident::host_inter_step`): forward A, swap,
    /// forward B, backward B, swap, backward A. `false` (the default): the backend keeps
    /// one state only and did nothing, so the caller renders A again.
    fn swap_saved_forward(&mut self) -> bool {
        false
    }
}

/// Wall time (ms) of the rasterizer's stages summed over every forward and backward pass
/// of one backend: a caller takes the difference of two readings to time what ran in
/// between.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct StageTotals {
    pub forwards: u64,
    pub backwards: u64,
    /// Forward: per-Gaussian projection (time functions, EWA, culling).
    pub projection_ms: f64,
    /// Forward: tile binning, depth sort and the gather into intersection order.
    pub sort_ms: f64,
    /// Forward: the per-tile blend and (Full) the decoder pass.
    pub blend_ms: f64,
    /// Backward: per-pixel upstream gradients and the per-tile replay.
    pub raster_bwd_ms: f64,
    /// Backward: the per-Gaussian sum of intersection rows.
    pub reduce_ms: f64,
    /// Backward: projection and time backward, accumulated into the gradients.
    pub project_bwd_ms: f64,
    /// Forward counts summed over the passes: visible Gaussians, tile intersections and
    /// (Gaussian, pixel) alpha evaluations.
    pub visible: u64,
    pub intersections: u64,
    pub gaussian_pixel_evals: u64,
}

impl StageTotals {
    /// `self − earlier`, stage by stage.
    pub fn since(&self, earlier: &StageTotals) -> StageTotals {
        StageTotals {
            forwards: self.forwards.saturating_sub(earlier.forwards),
            backwards: self.backwards.saturating_sub(earlier.backwards),
            projection_ms: self.projection_ms - earlier.projection_ms,
            sort_ms: self.sort_ms - earlier.sort_ms,
            blend_ms: self.blend_ms - earlier.blend_ms,
            raster_bwd_ms: self.raster_bwd_ms - earlier.raster_bwd_ms,
            reduce_ms: self.reduce_ms - earlier.reduce_ms,
            project_bwd_ms: self.project_bwd_ms - earlier.project_bwd_ms,
            visible: self.visible.saturating_sub(earlier.visible),
            intersections: self.intersections.saturating_sub(earlier.intersections),
            gaussian_pixel_evals: self
                .gaussian_pixel_evals
                .saturating_sub(earlier.gaussian_pixel_evals),
        }
    }

    /// Forward plus backward stage time.
    pub fn total_ms(&self) -> f64 {
        self.projection_ms
            + self.sort_ms
            + self.blend_ms
            + self.raster_bwd_ms
            + self.reduce_ms
            + self.project_bwd_ms
    }

    pub(crate) fn add_forward(&mut self, s: &RenderStats) {
        self.forwards += 1;
        self.projection_ms += s.projection_ms;
        self.sort_ms += s.sort_ms;
        self.blend_ms += s.blend_ms + s.decode_ms;
        self.visible += s.visible as u64;
        self.intersections += s.intersections as u64;
        self.gaussian_pixel_evals += s.gaussian_pixel_evals;
    }

    /// Adds `o` stage by stage (a sum over steps or sets).
    pub fn add(&mut self, o: &StageTotals) {
        self.forwards += o.forwards;
        self.backwards += o.backwards;
        self.projection_ms += o.projection_ms;
        self.sort_ms += o.sort_ms;
        self.blend_ms += o.blend_ms;
        self.raster_bwd_ms += o.raster_bwd_ms;
        self.reduce_ms += o.reduce_ms;
        self.project_bwd_ms += o.project_bwd_ms;
        self.visible += o.visible;
        self.intersections += o.intersections;
        self.gaussian_pixel_evals += o.gaussian_pixel_evals;
    }

    pub(crate) fn add_backward(&mut self, b: &BackwardTimings) {
        self.backwards += 1;
        self.raster_bwd_ms += b.pixel_ms + b.raster_ms;
        self.reduce_ms += b.reduce_ms;
        self.project_bwd_ms += b.project_ms;
    }
}

/// Wall time of the stages of one backward pass, ms.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct BackwardTimings {
    /// Per-pixel upstream gradients (copy, or the Full decoder backward).
    pub pixel_ms: f64,
    /// Per-tile replay of the blend writing per-intersection gradient rows.
    pub raster_ms: f64,
    /// Summing intersection rows per Gaussian (serial, fixed order).
    pub reduce_ms: f64,
    /// Projection and time backward per Gaussian, and accumulation into the gradients.
    pub project_ms: f64,
}

/// The CPU reference backend: rayon over tile rows (forward) and tiles (backward).
/// Every buffer lives here and is reused, so steady-state rendering does not allocate
/// per pixel or per Gaussian.
#[derive(Debug, Default)]
pub struct CpuBackend<F> {
    pub(crate) st: FwdState<F>,
    pub(crate) out: RenderOutput<F>,
    pub(crate) bw: BwdBuffers<F>,
    pub(crate) bw_timings: BackwardTimings,
    pub(crate) totals: StageTotals,
    /// The forward state set aside by `swap_saved_forward`.
    pub(crate) st_aside: FwdState<F>,
}

/// Saved forward state (inputs and per-pixel results the backward pass replays).
#[derive(Debug, Default)]
pub(crate) struct FwdState<F> {
    pub valid: bool,
    pub cam: Option<Cam<F>>,
    pub t: F,
    pub n: usize,
    pub appearance: Option<Appearance>,
    pub ray_origin: bool,
    pub detach_dt: bool,
    pub background: Vec<F>,
    /// Per Gaussian projected splat (meaningful where `visible`).
    pub splats: Vec<Splat2D<F>>,
    pub visible: Vec<bool>,
    /// Per Gaussian inclusive pixel box (x0, y0, x1, y1).
    pub bbox: Vec<[i32; 4]>,
    /// Per Gaussian splatted features (feature_dim each).
    pub feats: Vec<F>,
    /// CSR tile → intersection range; `isect` holds Gaussian ids sorted by depth per tile.
    pub tile_offsets: Vec<usize>,
    pub isect: Vec<u32>,
    pub keys: Vec<u64>,
    /// Binning scatter target (kept so steady-state frames do not allocate it).
    pub bin_slots: Vec<std::sync::atomic::AtomicU64>,
    /// Splat data gathered into intersection order (contiguous per tile), so the blend
    /// and backward loops stream memory instead of chasing Gaussian ids.
    pub p_splats: Vec<Splat2D<F>>,
    pub p_bbox: Vec<[i32; 4]>,
    pub p_feats: Vec<F>,
    /// Per pixel: blended features with background (C) then depth (1).
    pub accum: Vec<F>,
    pub t_final: Vec<F>,
    /// Per pixel: 1 + the tile-list index of the last blended splat (0 = none).
    pub n_contrib: Vec<u32>,
}

#[derive(Debug, Default)]
pub(crate) struct BwdBuffers<F> {
    pub v_feat_pix: Vec<F>,
    pub v_alpha_pix: Vec<F>,
    pub v_depth_pix: Vec<F>,
    pub isect_grads: Vec<F>,
    pub splat_grads: Vec<Splat2DGrad<F>>,
    pub feat_grads: Vec<F>,
    /// Per visible Gaussian (in id order): its parameter gradients, and its id.
    pub param_grads: Vec<super::project::GaussGrad<F>>,
    pub visible_ids: Vec<u32>,
}

impl<F: Real> CpuBackend<F> {
    pub fn new() -> Self {
        Self {
            st: FwdState::default(),
            out: RenderOutput::default(),
            bw: BwdBuffers::default(),
            bw_timings: BackwardTimings::default(),
            totals: StageTotals::default(),
            st_aside: FwdState::default(),
        }
    }

    /// The last forward's output.
    pub fn output(&self) -> &RenderOutput<F> {
        &self.out
    }
}

impl<F: Real> Backend<F> for CpuBackend<F> {
    fn forward(
        &mut self,
        model: &Gaussians<F>,
        camera: &PinholeCamera,
        t: f64,
        opts: &RenderOptions<F>,
    ) -> Result<&RenderOutput<F>, SplatError> {
        self.forward_impl(model, camera, t, opts)?;
        Ok(&self.out)
    }

    fn backward(
        &mut self,
        model: &Gaussians<F>,
        upstream: &PixelGrads<F>,
        grads: &mut Gradients<F>,
    ) -> Result<ViewStats<F>, SplatError> {
        self.backward_impl(model, upstream, grads)
    }

    fn backward_timings(&self) -> Option<BackwardTimings> {
        Some(self.bw_timings)
    }

    fn stage_totals(&self) -> Option<StageTotals> {
        Some(self.totals)
    }

    fn swap_saved_forward(&mut self) -> bool {
        std::mem::swap(&mut self.st, &mut self.st_aside);
        true
    }
}

/// Convenience: renders one view with a fresh CPU backend (allocates; use a kept
/// `CpuBackend` in loops).
pub fn render<F: Real>(
    model: &Gaussians<F>,
    camera: &PinholeCamera,
    t: f64,
    opts: &RenderOptions<F>,
) -> Result<RenderOutput<F>, SplatError> {
    let mut b = CpuBackend::new();
    b.forward(model, camera, t, opts)?;
    Ok(b.out)
}
