//! Owns the wgpu backend: the same `splat::Backend<f32>` interface as the CPU reference,
//! running the WGSL kernels of `shaders/` on any Vulkan/Metal/DX12 adapter, and on Mesa's
//! lavapipe (a Vulkan CPU device) in CI.
//!
//! Files: `context` (adapter choice, device, error capture, readback), `kernels` (pipelines
//! and bind group layouts), `sort` (prefix sum and stable radix sort), `raster`
//! (`GpuBackend`: projection → tile keys → sort → ranges → blend → output).
//!
//! Portability: only WebGPU default limits (8 storage buffers per kernel, 16 KiB of
//! workgroup memory, ≤ 65,535 workgroups per grid dimension: large jobs use 2D grids) and
//! no float atomics (integer atomics in workgroup memory only), so the kernels run on
//! devices without them. Status: forward and backward (Lite and Full) match the CPU
//! reference, and a training iteration is GPU-resident (`resident`: model, Adam moments,
//! gradient sum, losses and densification statistics stay on the device; per render only
//! the intersection count comes back, per step the losses).
//!
//! `SplatBackend` wraps the choice between the CPU and GPU backends (`--backend
//! cpu|gpu|auto`) behind one `Backend` implementation for the commands.

mod context;
mod kernels;
mod raster;
mod resident;
pub mod sort;
mod targets;
#[cfg(test)]
mod tests;

pub use context::{AdapterPreference, AdapterSummary, GpuContext, GpuError};
pub use raster::{GpuBackend, Traffic};

use crate::geometry::PinholeCamera;
use crate::splat::{
    Backend, BackwardTimings, CpuBackend, Gaussians, Gradients, PixelGrads, RenderOptions,
    RenderOutput, SplatError, StageTotals, ViewStats,
};
use crate::train::adam::Adam;
use crate::train::densify::DensifyStats;
use crate::train::resident::{DeviceLosses, ResidentStep, ViewStepError, ViewTarget};

/// The GPU context shared by the GPU tests of every crate (one device per test
/// process); `None` after a loud SKIP line when no adapter exists (a failure instead when
/// `STITCH4D_REQUIRE_GPU=1`, which CI sets). Public for the tests of the crates above.
#[doc(hidden)]
pub fn shared_test_context() -> Option<std::sync::Arc<GpuContext>> {
    static FULL: std::sync::OnceLock<Result<std::sync::Arc<GpuContext>, GpuError>> =
        std::sync::OnceLock::new();
    let made = FULL.get_or_init(|| {
        GpuContext::with_group_limit(AdapterPreference::AllowCpu, kernels::MAX_GROUPS_PER_DIM)
    });
    test_context_or_skip(made)
}

/// `Some` context, or the SKIP line (or the panic under `STITCH4D_REQUIRE_GPU=1`).
#[doc(hidden)]
pub fn test_context_or_skip(
    made: &Result<std::sync::Arc<GpuContext>, GpuError>,
) -> Option<std::sync::Arc<GpuContext>> {
    match made {
        Ok(c) => Some(c.clone()),
        Err(e) => {
            if std::env::var("STITCH4D_REQUIRE_GPU").as_deref() == Ok("1") {
                panic!("STITCH4D_REQUIRE_GPU=1 but no GPU adapter: {e}");
            }
            eprintln!("SKIP GPU test: {e}");
            None
        }
    }
}

/// `--backend` of the commands that render.
#[cfg_attr(feature = "clap", derive(clap::ValueEnum))]
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum BackendChoice {
    /// The CPU reference rasterizer (rayon over tiles).
    #[default]
    Cpu,
    /// The wgpu backend on the best adapter, a CPU adapter such as lavapipe included;
    /// an error when there is none.
    Gpu,
    /// A hardware GPU when one is present, else the CPU reference (never lavapipe).
    Auto,
}

/// The backend a command renders with: the CPU reference or the GPU.
#[derive(Debug)]
pub enum SplatBackend {
    Cpu(Box<CpuBackend<f32>>),
    Gpu(Box<GpuBackend>),
}

/// Makes backends of one `BackendChoice`, all sharing one GPU context (device and
/// compiled kernels, opened once): what a command that renders or trains in many places
/// (the protocol: every method, every evaluation) passes down.
#[derive(Clone, Debug, Default)]
pub struct BackendFactory {
    ctx: Option<std::sync::Arc<GpuContext>>,
}

impl BackendFactory {
    /// The CPU reference.
    pub fn cpu() -> Self {
        Self { ctx: None }
    }

    /// Opens the backend `choice` names (auto: a hardware GPU, else the CPU reference);
    /// logs which one and which adapter.
    pub fn open(choice: BackendChoice) -> Result<Self, GpuError> {
        let ctx = match choice {
            BackendChoice::Cpu => None,
            BackendChoice::Gpu => Some(GpuContext::new(AdapterPreference::AllowCpu)?),
            BackendChoice::Auto => match GpuContext::new(AdapterPreference::HardwareOnly) {
                Ok(ctx) => Some(ctx),
                Err(e) => {
                    tracing::info!("backend auto: CPU reference ({e})");
                    None
                }
            },
        };
        Ok(Self { ctx })
    }

    /// A new backend (its own buffers; the GPU context is shared).
    pub fn make(&self) -> SplatBackend {
        match &self.ctx {
            None => SplatBackend::Cpu(Box::new(CpuBackend::new())),
            Some(c) => SplatBackend::Gpu(Box::new(GpuBackend::new(c.clone()))),
        }
    }

    /// "cpu" or "gpu (<adapter>)".
    pub fn name(&self) -> String {
        match &self.ctx {
            None => "cpu".into(),
            Some(c) => format!("gpu ({})", c.adapter().name),
        }
    }
}

impl SplatBackend {
    /// Opens the backend `choice` names (see `BackendFactory::open`).
    pub fn open(choice: BackendChoice) -> Result<Self, GpuError> {
        Ok(BackendFactory::open(choice)?.make())
    }

    /// Short name for tables: "cpu" or "gpu (<adapter>)".
    pub fn name(&self) -> String {
        match self {
            Self::Cpu(_) => "cpu".into(),
            Self::Gpu(g) => format!("gpu ({})", g.context().adapter().name),
        }
    }

    /// Host ↔ device bytes moved so far (`None` on the CPU, which moves none).
    pub fn traffic(&self) -> Option<Traffic> {
        match self {
            Self::Cpu(_) => None,
            Self::Gpu(g) => Some(g.traffic()),
        }
    }
}

impl Backend<f32> for SplatBackend {
    fn forward(
        &mut self,
        model: &Gaussians<f32>,
        camera: &PinholeCamera,
        t: f64,
        opts: &RenderOptions<f32>,
    ) -> Result<&RenderOutput<f32>, SplatError> {
        match self {
            Self::Cpu(b) => b.forward(model, camera, t, opts),
            Self::Gpu(b) => b.forward(model, camera, t, opts),
        }
    }

    fn backward(
        &mut self,
        model: &Gaussians<f32>,
        upstream: &PixelGrads<f32>,
        grads: &mut Gradients<f32>,
    ) -> Result<ViewStats<f32>, SplatError> {
        match self {
            Self::Cpu(b) => b.backward(model, upstream, grads),
            Self::Gpu(b) => b.backward(model, upstream, grads),
        }
    }

    fn backward_timings(&self) -> Option<BackwardTimings> {
        match self {
            Self::Cpu(b) => b.backward_timings(),
            Self::Gpu(b) => b.backward_timings(),
        }
    }

    fn stage_totals(&self) -> Option<StageTotals> {
        match self {
            Self::Cpu(b) => b.stage_totals(),
            Self::Gpu(b) => b.stage_totals(),
        }
    }

    fn swap_saved_forward(&mut self) -> bool {
        match self {
            Self::Cpu(b) => b.swap_saved_forward(),
            Self::Gpu(b) => b.swap_saved_forward(),
        }
    }
}

impl ResidentStep for SplatBackend {
    fn begin_step(
        &mut self,
        model: &Gaussians<f32>,
        adam: &Adam,
        stats: &DensifyStats,
    ) -> Result<bool, SplatError> {
        match self {
            Self::Cpu(b) => b.begin_step(model, adam, stats),
            Self::Gpu(b) => b.begin_step(model, adam, stats),
        }
    }

    fn view_step(
        &mut self,
        model: &Gaussians<f32>,
        grads: &mut Gradients<f32>,
        stats: &mut DensifyStats,
        camera: &PinholeCamera,
        t: f64,
        opts: &RenderOptions<f32>,
        target: &ViewTarget,
        batch: usize,
    ) -> Result<Option<f64>, ViewStepError> {
        match self {
            Self::Cpu(b) => b.view_step(model, grads, stats, camera, t, opts, target, batch),
            Self::Gpu(b) => b.view_step(model, grads, stats, camera, t, opts, target, batch),
        }
    }

    fn inter_step(
        &mut self,
        model: &Gaussians<f32>,
        grads: &mut Gradients<f32>,
        c1: &PinholeCamera,
        c2: &PinholeCamera,
        t: f64,
        opts: &RenderOptions<f32>,
        weight: f64,
    ) -> Result<Option<f64>, ViewStepError> {
        match self {
            Self::Cpu(b) => b.inter_step(model, grads, c1, c2, t, opts, weight),
            Self::Gpu(b) => b.inter_step(model, grads, c1, c2, t, opts, weight),
        }
    }

    fn finish_step(
        &mut self,
        model: &Gaussians<f32>,
        adam: &mut Adam,
    ) -> Result<DeviceLosses, SplatError> {
        match self {
            Self::Cpu(b) => b.finish_step(model, adam),
            Self::Gpu(b) => b.finish_step(model, adam),
        }
    }

    fn abort_step(&mut self) {
        match self {
            Self::Cpu(b) => b.abort_step(),
            Self::Gpu(b) => b.abort_step(),
        }
    }

    fn pull(
        &mut self,
        model: &mut Gaussians<f32>,
        adam: &mut Adam,
        stats: &mut DensifyStats,
    ) -> Result<(), SplatError> {
        match self {
            Self::Cpu(b) => b.pull(model, adam, stats),
            Self::Gpu(b) => b.pull(model, adam, stats),
        }
    }

    fn release(&mut self) {
        match self {
            Self::Cpu(b) => b.release(),
            Self::Gpu(b) => b.release(),
        }
    }
}
