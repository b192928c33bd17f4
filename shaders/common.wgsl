// stitch4d shared WGSL: constants and helpers every kernel sees (src/gpu/kernels.rs
// prepends this file to each shader). The constants mirror src/splat/consts.rs, so the
// GPU makes the same culling and blending decisions as the CPU reference.

const TILE: u32 = 16u;
const MIN_ALPHA: f32 = 0.00392156862745098; // 1/255 (3DGS / gsplat ALPHA_THRESHOLD)
const MAX_ALPHA: f32 = 0.99;                // 3DGS / gsplat alpha clamp
const T_MIN: f32 = 0.0001;                  // transmittance floor (3DGS / gsplat)
const NEAR_PLANE: f32 = 0.01;               // gsplat near_plane
const FAR_PLANE: f32 = 1e10;                // gsplat far_plane
const BLUR_2D: f32 = 0.3;                   // 3DGS / gsplat eps2d
const GAUSSIAN_EXTEND: f32 = 3.33;          // gsplat GAUSSIAN_EXTEND
const MIN_QUAT_NORM: f32 = 1e-12;

// True unless x is ±inf or NaN (bit test: comparisons with NaN may be optimised away).
fn finite(x: f32) -> bool {
    return (bitcast<u32>(x) & 0x7f800000u) != 0x7f800000u;
}

// Flat index of a 1D job dispatched as a 2D grid of 256-wide workgroups (a grid
// dimension holds at most 65,535 workgroups).
fn flat_id(gid: vec3<u32>, nwg: vec3<u32>) -> u32 {
    return gid.x + gid.y * nwg.x * 256u;
}
