// Projection: one thread per Gaussian. The time functions and EWA projection
// (gauss.wgsl), then the splat as src/splat/project.rs `project_one` and
// src/splat/raster_fwd.rs (`pixel_box`, feature cull) make it, and the number of 16×16
// tiles the splat's pixel box touches (gsplat `fully_fused_projection` + `isect_tiles`
// counting; 3DGS `preprocessCUDA`).

@group(0) @binding(4) var<storage, read_write> splats: array<Splat>;
@group(0) @binding(5) var<storage, read_write> feat_out: array<f32>;
@group(0) @binding(6) var<storage, read_write> counts: array<u32>;
@group(0) @binding(7) var<storage, read_write> radii: array<u32>;

@compute @workgroup_size(256)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = flat_id(gid, nwg);
    let n = fr.model.x;
    if (i >= n) {
        return;
    }
    counts[i] = 0u;
    radii[i] = 0u;
    let fd = fr.model.y;
    let f = gauss_forward(i, n);
    if (!f.ok) {
        return;
    }
    let s00 = f.s00;
    let s01 = f.s01;
    let s11 = f.s11;
    let z = f.pc.z;
    let fx = fr.intr.x;
    let fy = fr.intr.y;
    let opacity = f.opacity;
    let dt = f.dt;
    let det = s00 * s11 - s01 * s01;
    if (!finite(det) || !(det > 0.0)) {
        return;
    }
    let inv = 1.0 / det;
    let mean = vec2<f32>(fx * f.pc.x / z + fr.intr.z, fy * f.pc.y / z + fr.intr.w);
    // Opacity-aware extent (gsplat): min(3.33, sqrt(2 ln(255 α))) standard deviations.
    let ln_op = log(opacity / MIN_ALPHA);
    let ext = min(sqrt(2.0 * ln_op), GAUSSIAN_EXTEND);
    let rx = ceil(ext * sqrt(s00));
    let ry = ceil(ext * sqrt(s11));
    if (!finite(rx) || !finite(ry) || !finite(mean.x) || !finite(mean.y) || (rx <= 0.0 && ry <= 0.0)) {
        return;
    }
    let w = f32(fr.size.x);
    let h = f32(fr.size.y);
    if (mean.x + rx <= 0.0 || mean.x - rx >= w || mean.y + ry <= 0.0 || mean.y - ry >= h) {
        return;
    }
    let lim = 4.0 * (w + h);
    let rxc = min(rx, lim);
    let ryc = min(ry, lim);
    // Pixel box: pixel centres px + 0.5 inside [m − r, m + r], clipped to the image
    // (`raster_fwd::pixel_box` uses the unclamped radius).
    let x0 = max(ceil(mean.x - rx - 0.5), 0.0);
    let x1 = min(floor(mean.x + rx - 0.5), w - 1.0);
    let y0 = max(ceil(mean.y - ry - 0.5), 0.0);
    let y1 = min(floor(mean.y + ry - 0.5), h - 1.0);
    if (x0 > x1 || y0 > y1) {
        return;
    }
    // Splatted features (Full: the time feature is scaled by Δt); non-finite → culled.
    for (var c = 0u; c < fd; c++) {
        var f = feat_in[fd * i + c];
        if (fd == 9u && c >= 6u) {
            f = f * dt;
        }
        if (!finite(f)) {
            return;
        }
        feat_out[fd * i + c] = f;
    }
    var s: Splat;
    s.mean = mean;
    s.conic_a = s11 * inv;
    s.conic_b = -s01 * inv;
    s.conic_c = s00 * inv;
    s.opacity = opacity;
    s.depth = z;
    s.sigma_cut = ln_op + 1e-3;
    s.bbox = vec4<i32>(i32(x0), i32(y0), i32(x1), i32(y1));
    splats[i] = s;
    radii[i] = u32(max(rxc, ryc));
    let tx0 = u32(x0) / TILE;
    let tx1 = u32(x1) / TILE;
    let ty0 = u32(y0) / TILE;
    let ty1 = u32(y1) / TILE;
    counts[i] = (tx1 - tx0 + 1u) * (ty1 - ty0 + 1u);
}
