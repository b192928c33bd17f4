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

// One splat at the centre of pixel (px, py), with the CPU reference's decisions
// (src/splat/raster_fwd.rs): inside its pixel box, 0 ≤ σ ≤ sigma_cut and α ≥ 1/255.
// `raw` = o·e^{−σ} before the 0.99 clamp; `dx`, `dy` = mean − pixel centre. Shared by the
// forward and backward rasterizers so they decide alike.
struct SplatHit {
    hit: bool,
    raw: f32,
    alpha: f32,
    dx: f32,
    dy: f32,
}

fn splat_at(s: Splat, px: u32, py: u32) -> SplatHit {
    var r: SplatHit;
    r.hit = false;
    let ipx = i32(px);
    let ipy = i32(py);
    if (ipx < s.bbox.x || ipx > s.bbox.z || ipy < s.bbox.y || ipy > s.bbox.w) {
        return r;
    }
    r.dx = s.mean.x - (f32(px) + 0.5);
    r.dy = s.mean.y - (f32(py) + 0.5);
    let half_a = 0.5 * s.conic_a;
    let sigma = half_a * r.dx * r.dx + (s.conic_b * r.dy) * r.dx + 0.5 * s.conic_c * r.dy * r.dy;
    if (!(sigma >= 0.0 && sigma <= s.sigma_cut)) {
        return r;
    }
    r.raw = s.opacity * exp(-sigma);
    r.alpha = min(r.raw, MAX_ALPHA);
    r.hit = r.alpha >= MIN_ALPHA;
    return r;
}

// Unit world-space ray through the centre of pixel (px, py) (`Cam::ray_dir`).
fn ray_dir(px: u32, py: u32) -> vec3<f32> {
    let o = vec3<f32>((f32(px) + 0.5 - fr.intr.z) / fr.intr.x, (f32(py) + 0.5 - fr.intr.w) / fr.intr.y, 1.0);
    // world = R_cwᵀ · optical
    let d = fr.rot0.xyz * o.x + fr.rot1.xyz * o.y + fr.rot2.xyz * o.z;
    return d / sqrt(d.x * d.x + d.y * d.y + d.z * d.z);
}
