// stitch4d frame bindings: the per-render uniform and the projected splat layout, shared by
// the project, emit, raster and finish kernels (prepended after common.wgsl).

// One frame's camera, time, model layout and background (host: src/gpu/raster.rs `FrameUniform`).
struct Frame {
    rot0: vec4<f32>,   // rows of the world → optical rotation R_cw
    rot1: vec4<f32>,
    rot2: vec4<f32>,
    trans: vec4<f32>,  // t_cw (xyz) and the normalised time t (w)
    centre: vec4<f32>, // camera centre in the world (xyz)
    intr: vec4<f32>,   // fx, fy, cx, cy
    lim: vec4<f32>,    // Jacobian clamp: x/z ∈ [−lim.x, lim.y], y/z ∈ [−lim.z, lim.w]
    size: vec4<u32>,   // width, height, tiles_x, tiles_y
    model: vec4<u32>,  // n Gaussians, feature dim (3 | 9), ray-origin MLP input (0 | 1), n_isect
    bg0: vec4<f32>,    // background features 0..3
    bg1: vec4<f32>,    // 4..7
    bg2: vec4<f32>,    // 8
}

// A projected Gaussian (48 bytes): what the tile rasterizer reads.
struct Splat {
    mean: vec2<f32>,
    conic_a: f32,
    conic_b: f32,
    conic_c: f32,
    opacity: f32,
    depth: f32,
    sigma_cut: f32,  // ln(255·opacity) + 1e-3: beyond it α < 1/255 for certain
    bbox: vec4<i32>, // inclusive pixel box x0, y0, x1, y1 (clipped to the image)
}

@group(0) @binding(0) var<uniform> fr: Frame;

fn bg_feature(c: u32) -> f32 {
    if (c < 4u) { return fr.bg0[c]; }
    if (c < 8u) { return fr.bg1[c - 4u]; }
    return fr.bg2[c - 8u];
}
