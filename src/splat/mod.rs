//! Owns the SpacetimeGS 4D Gaussian model (`model`) and the differentiable CPU reference
//! rasterizer: EWA projection, 16×16 tile binning, per-tile depth sort, front-to-back
//! blending, the Full-appearance MLP decoder, and the analytic backward pass. The CPU
//! backend is the reference a GPU backend is tested against (same `Backend` trait).
//!
//! The core is generic over the float type (`Real`: `f32` for speed, `f64` for the
//! finite-difference gradient checks), so the test path runs the same code as training.

pub mod consts;
pub mod model;

pub use model::{Appearance, Gaussian, Gaussians, Gradients, ParamGroup, MLP_HIDDEN};

/// Errors from model validation and rendering.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum SplatError {
    /// Occurs when a buffer (parameter group, gradient image, mask) has the wrong length.
    #[error("{what}: expected {expected} values, got {got}")]
    Shape {
        what: String,
        expected: usize,
        got: usize,
    },
    /// Occurs when a parameter is NaN or infinite.
    #[error("{what}: non-finite value at flat index {index}")]
    NonFinite { what: String, index: usize },
    /// Occurs when an index (gather) is out of range.
    #[error("index {index} out of range for {len} Gaussians")]
    Index { index: usize, len: usize },
    /// Occurs when two models with different appearance are combined.
    #[error("appearance mismatch between models")]
    Appearance,
    /// Occurs when camera intrinsics are invalid.
    #[error("bad camera: {0}")]
    Camera(String),
    /// Occurs when `backward` is called without a matching `forward` before it.
    #[error("backward called without a matching forward pass: {0}")]
    NoForward(String),
}

/// The float type the rasterizer is generic over (`f32` and `f64`).
pub trait Real:
    num_traits::Float
    + Send
    + Sync
    + Copy
    + Default
    + std::fmt::Debug
    + std::ops::AddAssign
    + std::ops::SubAssign
    + std::ops::MulAssign
    + std::iter::Sum
    + 'static
{
    /// Converts a literal / f64 value (rounds for f32).
    fn lit(x: f64) -> Self;
    /// Widens to f64.
    fn as_f64(self) -> f64;
}

impl Real for f32 {
    #[inline(always)]
    fn lit(x: f64) -> Self {
        x as f32
    }
    #[inline(always)]
    fn as_f64(self) -> f64 {
        self as f64
    }
}

impl Real for f64 {
    #[inline(always)]
    fn lit(x: f64) -> Self {
        x
    }
    #[inline(always)]
    fn as_f64(self) -> f64 {
        self
    }
}
