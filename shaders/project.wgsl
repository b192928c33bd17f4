// Projection: one thread per Gaussian. Evaluates the SpacetimeGS time functions at t and
// the EWA projection to a 2D splat, exactly as src/splat/project.rs (`forward_one`,
// `project_one`) and src/splat/raster_fwd.rs (`pixel_box`, feature cull) do, and counts
// the 16×16 tiles the splat's pixel box touches (gsplat `fully_fused_projection` +
// `isect_tiles` counting; 3DGS `preprocessCUDA`).
//
// Parameter buffers are structure-of-arrays, one group after the other (host layout in
// src/gpu/raster.rs): geom = means (3n) | motion (9n) | rotation (4n) | omega (4n);
// gpar = log_scale (3n) | opacity (n) | t_center (n) | t_scale (n); feat_in = features
// (fd·n) | MLP weights.

@group(0) @binding(1) var<storage, read> geom: array<f32>;
@group(0) @binding(2) var<storage, read> gpar: array<f32>;
@group(0) @binding(3) var<storage, read> feat_in: array<f32>;
@group(0) @binding(4) var<storage, read_write> splats: array<Splat>;
@group(0) @binding(5) var<storage, read_write> feat_out: array<f32>;
@group(0) @binding(6) var<storage, read_write> counts: array<u32>;
@group(0) @binding(7) var<storage, read_write> radii: array<u32>;

fn quat_to_mat(q: vec4<f32>) -> mat3x3<f32> {
    // q = (w, x, y, z); WGSL matrices are column-major, so build from columns.
    let w = q.x; let x = q.y; let y = q.z; let z = q.w;
    let r00 = 1.0 - 2.0 * (y * y + z * z);
    let r01 = 2.0 * (x * y - w * z);
    let r02 = 2.0 * (x * z + w * y);
    let r10 = 2.0 * (x * y + w * z);
    let r11 = 1.0 - 2.0 * (x * x + z * z);
    let r12 = 2.0 * (y * z - w * x);
    let r20 = 2.0 * (x * z - w * y);
    let r21 = 2.0 * (y * z + w * x);
    let r22 = 1.0 - 2.0 * (x * x + y * y);
    return mat3x3<f32>(vec3<f32>(r00, r10, r20), vec3<f32>(r01, r11, r21), vec3<f32>(r02, r12, r22));
}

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
    let t = fr.trans.w;

    // Time functions.
    let dt = t - gpar[4u * n + i];
    let sig = 1.0 / (1.0 + exp(-gpar[3u * n + i]));
    let rr = dt * exp(-gpar[5u * n + i]);
    let opacity = sig * exp(-(rr * rr));
    if (opacity < MIN_ALPHA) {
        return;
    }
    let dt2 = dt * dt;
    let dt3 = dt2 * dt;
    var p: vec3<f32>;
    for (var k = 0u; k < 3u; k++) {
        let m = 3u * n + 9u * i;
        p[k] = geom[3u * i + k] + geom[m + k] * dt + geom[m + 3u + k] * dt2 + geom[m + 6u + k] * dt3;
    }
    // View transform (rows of R_cw).
    let pc = vec3<f32>(
        fr.trans.x + (fr.rot0.x * p.x + fr.rot0.y * p.y + fr.rot0.z * p.z),
        fr.trans.y + (fr.rot1.x * p.x + fr.rot1.y * p.y + fr.rot1.z * p.z),
        fr.trans.z + (fr.rot2.x * p.x + fr.rot2.y * p.y + fr.rot2.z * p.z));
    let z = pc.z;
    if (z < NEAR_PLANE || z > FAR_PLANE) {
        return;
    }
    var qraw: vec4<f32>;
    for (var k = 0u; k < 4u; k++) {
        qraw[k] = geom[12u * n + 4u * i + k] + dt * geom[16u * n + 4u * i + k];
    }
    let qnorm = sqrt(qraw.x * qraw.x + qraw.y * qraw.y + qraw.z * qraw.z + qraw.w * qraw.w);
    if (qnorm < MIN_QUAT_NORM) {
        return;
    }
    let rot = quat_to_mat(qraw * (1.0 / qnorm));
    let scale = vec3<f32>(exp(gpar[3u * i]), exp(gpar[3u * i + 1u]), exp(gpar[3u * i + 2u]));
    // M = R S (columns scaled); Σ_c = (W M)(W M)ᵀ.
    let mm = mat3x3<f32>(rot[0] * scale.x, rot[1] * scale.y, rot[2] * scale.z);
    let wmat = transpose(mat3x3<f32>(fr.rot0.xyz, fr.rot1.xyz, fr.rot2.xyz));
    let wm = wmat * mm;
    let cov = wm * transpose(wm);
    // EWA Jacobian with gsplat's clamp of x/z and y/z.
    let iz = 1.0 / z;
    let ux = pc.x * iz;
    let uy = pc.y * iz;
    let cux = min(max(ux, -fr.lim.x), fr.lim.y);
    let cuy = min(max(uy, -fr.lim.z), fr.lim.w);
    let fx = fr.intr.x;
    let fy = fr.intr.y;
    let j0 = vec3<f32>(fx * iz, 0.0, -fx * cux * iz);
    let j1 = vec3<f32>(0.0, fy * iz, -fy * cuy * iz);
    let js0 = cov * j0; // Σ_c symmetric: (J Σ)ᵀ rows = Σ J rows
    let js1 = cov * j1;
    let s00 = dot(js0, j0) + BLUR_2D;
    let s01 = dot(js0, j1);
    let s11 = dot(js1, j1) + BLUR_2D;
    let det = s00 * s11 - s01 * s01;
    if (!finite(det) || !(det > 0.0)) {
        return;
    }
    let inv = 1.0 / det;
    let mean = vec2<f32>(fx * pc.x / z + fr.intr.z, fy * pc.y / z + fr.intr.w);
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
