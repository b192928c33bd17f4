//! Owns the rasterizer's numeric constants, each with its source. They are pinned here so
//! that the CPU reference and any GPU backend agree bit for bit on culling decisions.

/// Tile side in pixels. 3DGS / gsplat / SpacetimeGS compile their kernels only for 16×16
/// tiles (`BLOCK_X = BLOCK_Y = 16`); a GPU backend maps one workgroup to one tile.
pub const TILE_SIZE: usize = 16;

/// Near plane on optical z (gsplat `near_plane = 0.01`, 3DGS `in_frustum` uses 0.2; we
/// follow gsplat). Gaussians with z below it are culled.
pub const NEAR_PLANE: f64 = 0.01;

/// Far plane on optical z (gsplat `far_plane = 1e10`).
pub const FAR_PLANE: f64 = 1e10;

/// Screen-space dilation added to the 2D covariance diagonal (3DGS / gsplat `eps2d =
/// 0.3`): a low-pass filter so every splat covers at least about one pixel.
pub const BLUR_2D: f64 = 0.3;

/// Upper clamp on per-splat alpha (3DGS, SpacetimeGS, gsplat since `c5ff586b`: 0.99;
/// brush uses 0.999). Keeps 1 − α ≥ 0.01, so the backward division is bounded.
pub const MAX_ALPHA: f64 = 0.99;

/// Splats with alpha below this are skipped (3DGS / gsplat `ALPHA_THRESHOLD = 1/255`:
/// invisible in an 8-bit image).
pub const MIN_ALPHA: f64 = 1.0 / 255.0;

/// A pixel stops blending when the transmittance would drop below this (3DGS / gsplat
/// `T < 1e-4`); the splat that would cross it is not blended.
pub const TRANSMITTANCE_MIN: f64 = 1e-4;

/// Cap on the opacity-aware extent in standard deviations (gsplat `GAUSSIAN_EXTEND`
/// = 3.33, StopThePop supplementary B.2): `extend = min(3.33, sqrt(2·ln(255·opacity)))`.
pub const GAUSSIAN_EXTEND: f64 = 3.33;

/// Margin of the view-space x/z, y/z clamp used for the EWA Jacobian, as a fraction of
/// tan(fov/2) beyond the image edge (gsplat `persp_proj`: `lim = (W − cx)/fx + 0.3·tan_fovx`).
/// Splats far outside the image would otherwise get huge, badly conditioned Jacobians.
pub const JACOBIAN_CLAMP_MARGIN: f64 = 0.3;

/// Floor on |q(t)| before normalising; a zero quaternion is treated as identity-free
/// degenerate and culled instead of producing NaNs.
pub const MIN_QUAT_NORM: f64 = 1e-12;
