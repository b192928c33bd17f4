// stitch4d per-Gaussian forward (prepended to project.wgsl and project_bwd.wgsl): the
// SpacetimeGS time functions at t and the EWA projection's intermediates, exactly as
// src/splat/project.rs `forward_one`; the backward pass recomputes them from here.
//
// Parameter buffers are structure-of-arrays, one group after the other (host layout in
// src/gpu/raster.rs): geom = means (3n) | motion (9n) | rotation (4n) | omega (4n);
// gpar = log_scale (3n) | opacity (n) | t_center (n) | t_scale (n); feat_in = features
// (fd·n) | MLP weights.

@group(0) @binding(1) var<storage, read> geom: array<f32>;
@group(0) @binding(2) var<storage, read> gpar: array<f32>;
@group(0) @binding(3) var<storage, read> feat_in: array<f32>;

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

// Intermediates of one Gaussian's forward (`Fwd` in project.rs); ok = false: culled.
struct GaussFwd {
    ok: bool,
    dt: f32,
    sig: f32,
    opacity: f32,
    qnorm: f32,
    qn: vec4<f32>,
    rot: mat3x3<f32>,  // R(qn), column-major
    scale: vec3<f32>,
    pc: vec3<f32>,
    cov: mat3x3<f32>,  // Σ_c (symmetric)
    j0: vec3<f32>,     // rows of the EWA Jacobian
    j1: vec3<f32>,
    clamped: vec2<bool>,
    s00: f32,
    s01: f32,
    s11: f32,
}

// The world → optical rotation R_cw as a matrix.
fn view_rot() -> mat3x3<f32> {
    return transpose(mat3x3<f32>(fr.rot0.xyz, fr.rot1.xyz, fr.rot2.xyz));
}

fn gauss_forward(i: u32, n: u32) -> GaussFwd {
    var f: GaussFwd;
    f.ok = false;
    let t = fr.trans.w;
    f.dt = t - gpar[4u * n + i];
    let dt = f.dt;
    f.sig = 1.0 / (1.0 + exp(-gpar[3u * n + i]));
    let rr = dt * exp(-gpar[5u * n + i]);
    f.opacity = f.sig * exp(-(rr * rr));
    // NaN opacity must cull (min() may ignore NaN, which would make the splat opaque).
    if (!finite(f.opacity) || f.opacity < MIN_ALPHA) {
        return f;
    }
    let dt2 = dt * dt;
    let dt3 = dt2 * dt;
    var p: vec3<f32>;
    for (var k = 0u; k < 3u; k++) {
        let m = 3u * n + 9u * i;
        p[k] = geom[3u * i + k] + geom[m + k] * dt + geom[m + 3u + k] * dt2 + geom[m + 6u + k] * dt3;
    }
    // View transform (rows of R_cw).
    f.pc = vec3<f32>(
        fr.trans.x + (fr.rot0.x * p.x + fr.rot0.y * p.y + fr.rot0.z * p.z),
        fr.trans.y + (fr.rot1.x * p.x + fr.rot1.y * p.y + fr.rot1.z * p.z),
        fr.trans.z + (fr.rot2.x * p.x + fr.rot2.y * p.y + fr.rot2.z * p.z));
    let z = f.pc.z;
    if (z < NEAR_PLANE || z > FAR_PLANE) {
        return f;
    }
    var qraw: vec4<f32>;
    for (var k = 0u; k < 4u; k++) {
        qraw[k] = geom[12u * n + 4u * i + k] + dt * geom[16u * n + 4u * i + k];
    }
    f.qnorm = sqrt(qraw.x * qraw.x + qraw.y * qraw.y + qraw.z * qraw.z + qraw.w * qraw.w);
    if (f.qnorm < MIN_QUAT_NORM) {
        return f;
    }
    f.qn = qraw * (1.0 / f.qnorm);
    f.rot = quat_to_mat(f.qn);
    f.scale = vec3<f32>(exp(gpar[3u * i]), exp(gpar[3u * i + 1u]), exp(gpar[3u * i + 2u]));
    // M = R S (columns scaled); Σ_c = (W M)(W M)ᵀ.
    let mm = mat3x3<f32>(f.rot[0] * f.scale.x, f.rot[1] * f.scale.y, f.rot[2] * f.scale.z);
    let wm = view_rot() * mm;
    f.cov = wm * transpose(wm);
    // EWA Jacobian with gsplat's clamp of x/z and y/z.
    let iz = 1.0 / z;
    let ux = f.pc.x * iz;
    let uy = f.pc.y * iz;
    let cux = min(max(ux, -fr.lim.x), fr.lim.y);
    let cuy = min(max(uy, -fr.lim.z), fr.lim.w);
    f.clamped = vec2<bool>(cux != ux, cuy != uy);
    let fx = fr.intr.x;
    let fy = fr.intr.y;
    f.j0 = vec3<f32>(fx * iz, 0.0, -fx * cux * iz);
    f.j1 = vec3<f32>(0.0, fy * iz, -fy * cuy * iz);
    let js0 = f.cov * f.j0; // Σ_c symmetric: rows of J Σ_c are Σ_c J rows
    let js1 = f.cov * f.j1;
    f.s00 = dot(js0, f.j0) + BLUR_2D;
    f.s01 = dot(js0, f.j1);
    f.s11 = dot(js1, f.j1) + BLUR_2D;
    f.ok = true;
    return f;
}
