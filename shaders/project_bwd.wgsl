// Projection backward: one thread per Gaussian. Sums the Gaussian's intersection rows
// (contiguous at its emission offsets, in tile order: a fixed order), then runs the chain
// rule back through the EWA projection and the SpacetimeGS time functions into every
// parameter group, exactly as src/splat/project.rs `backward_one` (gsplat
// `fully_fused_projection_bwd`, 3DGS `preprocessCUDA` backward, SpacetimeGS time terms).
//
// Output (one buffer, zeroed per Gaussian here): ∂L/∂geom (20n, the geom layout) |
// ∂L/∂gpar (6n) | ∂L/∂features (fd·n) | ‖∂L/∂mean2d‖ (n). fr.model.w = 1: Δt detached.

@group(0) @binding(4) var<storage, read> offsets: array<u32>;
@group(0) @binding(5) var<storage, read> isect_grads: array<f32>;
@group(0) @binding(6) var<storage, read_write> out: array<f32>;

// Row-major 3×3 matrices as three row vectors (index [row][col] as in project.rs).
struct M3 {
    r: array<vec3<f32>, 3>,
}

fn rows_of(m: mat3x3<f32>) -> M3 {
    var o: M3;
    for (var r = 0u; r < 3u; r++) {
        o.r[r] = vec3<f32>(m[0][r], m[1][r], m[2][r]);
    }
    return o;
}

fn mul(a: M3, b: M3) -> M3 {
    var o: M3;
    for (var i = 0u; i < 3u; i++) {
        for (var j = 0u; j < 3u; j++) {
            o.r[i][j] = a.r[i][0] * b.r[0][j] + a.r[i][1] * b.r[1][j] + a.r[i][2] * b.r[2][j];
        }
    }
    return o;
}

fn tr(a: M3) -> M3 {
    var o: M3;
    for (var i = 0u; i < 3u; i++) {
        for (var j = 0u; j < 3u; j++) {
            o.r[i][j] = a.r[j][i];
        }
    }
    return o;
}

// ∂L/∂q from ∂L/∂R for quat_to_mat (project.rs `quat_to_mat_vjp`).
fn quat_vjp(q: vec4<f32>, g: M3) -> vec4<f32> {
    let w = q.x; let x = q.y; let y = q.z; let z = q.w;
    let gw = 2.0 * (-z * g.r[0][1] + y * g.r[0][2] + z * g.r[1][0] - x * g.r[1][2] - y * g.r[2][0] + x * g.r[2][1]);
    let gx = 2.0 * (y * g.r[0][1] + z * g.r[0][2] + y * g.r[1][0] - 2.0 * x * g.r[1][1] - w * g.r[1][2]
        + z * g.r[2][0] + w * g.r[2][1] - 2.0 * x * g.r[2][2]);
    let gy = 2.0 * (-2.0 * y * g.r[0][0] + x * g.r[0][1] + w * g.r[0][2] + x * g.r[1][0] + z * g.r[1][2]
        - w * g.r[2][0] + z * g.r[2][1] - 2.0 * y * g.r[2][2]);
    let gz = 2.0 * (-2.0 * z * g.r[0][0] - w * g.r[0][1] + x * g.r[0][2] + w * g.r[1][0] - 2.0 * z * g.r[1][1]
        + y * g.r[1][2] + x * g.r[2][0] + y * g.r[2][1]);
    return vec4<f32>(gw, gx, gy, gz);
}

@compute @workgroup_size(256)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = flat_id(gid, nwg);
    let n = fr.model.x;
    if (i >= n) {
        return;
    }
    let fd = fr.model.y;
    let krow = 7u + fd;
    let o_gpar = 20u * n;
    let o_feat = 26u * n;
    let o_norm = (26u + fd) * n;
    for (var k = 0u; k < 3u; k++) { out[3u * i + k] = 0.0; }             // means
    for (var k = 0u; k < 9u; k++) { out[3u * n + 9u * i + k] = 0.0; }    // motion
    for (var k = 0u; k < 4u; k++) { out[12u * n + 4u * i + k] = 0.0; }   // rotation
    for (var k = 0u; k < 4u; k++) { out[16u * n + 4u * i + k] = 0.0; }   // omega
    for (var k = 0u; k < 3u; k++) { out[o_gpar + 3u * i + k] = 0.0; }    // log_scale
    out[o_gpar + 3u * n + i] = 0.0;
    out[o_gpar + 4u * n + i] = 0.0;
    out[o_gpar + 5u * n + i] = 0.0;
    for (var k = 0u; k < fd; k++) { out[o_feat + fd * i + k] = 0.0; }
    out[o_norm + i] = 0.0;
    let a0 = offsets[i];
    let a1 = offsets[i + 1u];
    if (a0 == a1) {
        return; // not visible in this view
    }
    // The splat's upstream gradient: the sum of its rows, in order.
    var v: array<f32, 16>;
    for (var o = a0; o < a1; o++) {
        for (var r = 0u; r < krow; r++) {
            v[r] += isect_grads[o * krow + r];
        }
    }
    out[o_norm + i] = sqrt(v[0] * v[0] + v[1] * v[1]);
    let f = gauss_forward(i, n);
    if (!f.ok) {
        return;
    }
    let dt = f.dt;
    // Features.
    var v_dt_other = 0.0;
    for (var k = 0u; k < fd; k++) {
        let vf = v[7u + k];
        if (fd == 9u && k >= 6u) {
            out[o_feat + fd * i + k] = dt * vf;
            v_dt_other += feat_in[fd * i + k] * vf;
        } else {
            out[o_feat + fd * i + k] = vf;
        }
    }
    // Opacity α = sig · tfac.
    let v_op = v[5];
    out[o_gpar + 3u * n + i] = v_op * f.opacity * (1.0 - f.sig);
    let es = exp(-gpar[5u * n + i]);
    let rr = dt * es;
    let v_dt_opa = v_op * f.opacity * (-2.0 * rr * es);
    out[o_gpar + 5u * n + i] = v_op * f.opacity * 2.0 * rr * rr;

    // Conic → Σ2D: v_Σ = −C G C with G the symmetric gradient (G01 = G10 = v_b / 2).
    let inv = 1.0 / (f.s00 * f.s11 - f.s01 * f.s01);
    let c00 = f.s11 * inv;
    let c01 = -f.s01 * inv;
    let c11 = f.s00 * inv;
    let g00 = v[2];
    let g01 = 0.5 * v[3];
    let g11 = v[4];
    // cg = C G
    let cg00 = c00 * g00 + c01 * g01;
    let cg01 = c00 * g01 + c01 * g11;
    let cg10 = c01 * g00 + c11 * g01;
    let cg11 = c01 * g01 + c11 * g11;
    // vs = −(C G) C
    let vs00 = -(cg00 * c00 + cg01 * c01);
    let vs01 = -(cg00 * c01 + cg01 * c11);
    let vs10 = -(cg10 * c00 + cg11 * c01);
    let vs11 = -(cg10 * c01 + cg11 * c11);
    // Σ2D = J Σc Jᵀ: v_Σc = Jᵀ vs J; v_J = 2 vs J Σc.
    var jm: array<vec3<f32>, 2>;
    jm[0] = f.j0;
    jm[1] = f.j1;
    var vsm2: array<vec2<f32>, 2>;
    vsm2[0] = vec2<f32>(vs00, vs01);
    vsm2[1] = vec2<f32>(vs10, vs11);
    var v_cov_c: M3;
    for (var a = 0u; a < 3u; a++) {
        for (var bb = 0u; bb < 3u; bb++) {
            var s = 0.0;
            for (var p = 0u; p < 2u; p++) {
                for (var q = 0u; q < 2u; q++) {
                    s += jm[p][a] * vsm2[p][q] * jm[q][bb];
                }
            }
            v_cov_c.r[a][bb] = s;
        }
    }
    let covr = rows_of(f.cov);
    var jsc: array<vec3<f32>, 2>;
    for (var p = 0u; p < 2u; p++) {
        for (var bb = 0u; bb < 3u; bb++) {
            jsc[p][bb] = jm[p][0] * covr.r[0][bb] + jm[p][1] * covr.r[1][bb] + jm[p][2] * covr.r[2][bb];
        }
    }
    var v_j: array<vec3<f32>, 2>;
    for (var a = 0u; a < 2u; a++) {
        for (var bb = 0u; bb < 3u; bb++) {
            v_j[a][bb] = 2.0 * (vsm2[a][0] * jsc[0][bb] + vsm2[a][1] * jsc[1][bb]);
        }
    }
    // J and mean2d → p_c.
    let x = f.pc.x;
    let y = f.pc.y;
    let z = f.pc.z;
    let fx = fr.intr.x;
    let fy = fr.intr.y;
    let iz = 1.0 / z;
    let iz2 = iz * iz;
    var v_pc = vec3<f32>(0.0);
    v_pc.x += fx * iz * v[0];
    v_pc.y += fy * iz * v[1];
    v_pc.z += -fx * x * iz2 * v[0] - fy * y * iz2 * v[1] + v[6];
    v_pc.z += -fx * iz2 * v_j[0][0] - fy * iz2 * v_j[1][1];
    let u = -jm[0][2] * z / fx;
    let wv = -jm[1][2] * z / fy;
    v_pc.z += fx * u * iz2 * v_j[0][2] + fy * wv * iz2 * v_j[1][2];
    if (!f.clamped.x) {
        let dj_du = -fx * iz * v_j[0][2];
        v_pc.x += dj_du * iz;
        v_pc.z += dj_du * (-x * iz2);
    }
    if (!f.clamped.y) {
        let dj_dw = -fy * iz * v_j[1][2];
        v_pc.y += dj_dw * iz;
        v_pc.z += dj_dw * (-y * iz2);
    }
    // p_c = W p + t → v_p = Wᵀ v_pc.
    var wr: M3;
    wr.r[0] = fr.rot0.xyz;
    wr.r[1] = fr.rot1.xyz;
    wr.r[2] = fr.rot2.xyz;
    var v_p: vec3<f32>;
    for (var bb = 0u; bb < 3u; bb++) {
        v_p[bb] = wr.r[0][bb] * v_pc.x + wr.r[1][bb] * v_pc.y + wr.r[2][bb] * v_pc.z;
    }
    // Σc = W Σ Wᵀ → v_Σ = Wᵀ v_Σc W; Σ = M Mᵀ → v_M = 2 v_Σ M.
    let v_sigma = mul(tr(wr), mul(v_cov_c, wr));
    let rot = rows_of(f.rot);
    var mm = rot;
    for (var r = 0u; r < 3u; r++) {
        for (var cc = 0u; cc < 3u; cc++) {
            mm.r[r][cc] *= f.scale[cc];
        }
    }
    let vsm = mul(v_sigma, mm);
    var v_rot: M3;
    var v_scale = vec3<f32>(0.0);
    for (var a = 0u; a < 3u; a++) {
        for (var bb = 0u; bb < 3u; bb++) {
            let vm = 2.0 * vsm.r[a][bb];
            v_rot.r[a][bb] = vm * f.scale[bb];
            v_scale[bb] += vm * rot.r[a][bb];
        }
    }
    for (var k = 0u; k < 3u; k++) {
        out[o_gpar + 3u * i + k] = v_scale[k] * f.scale[k];
    }
    // R(qn), qn = qraw/|qraw|, qraw = q + Δt ω.
    let v_qn = quat_vjp(f.qn, v_rot);
    let dq = dot(f.qn, v_qn);
    for (var k = 0u; k < 4u; k++) {
        let vq = (v_qn[k] - f.qn[k] * dq) / f.qnorm;
        out[12u * n + 4u * i + k] = vq;
        out[16u * n + 4u * i + k] = dt * vq;
        v_dt_other += geom[16u * n + 4u * i + k] * vq;
    }
    // Motion: p = μ + b1Δt + b2Δt² + b3Δt³.
    let m = 3u * n + 9u * i;
    for (var k = 0u; k < 3u; k++) {
        out[3u * i + k] = v_p[k];
        out[m + k] = dt * v_p[k];
        out[m + 3u + k] = dt * dt * v_p[k];
        out[m + 6u + k] = dt * dt * dt * v_p[k];
        v_dt_other += v_p[k] * (geom[m + k] + 2.0 * geom[m + 3u + k] * dt + 3.0 * geom[m + 6u + k] * dt * dt);
    }
    // μ_t: Δt = t − μ_t.
    var v_dt = v_dt_opa;
    if (fr.model.w == 0u) {
        v_dt = v_dt_opa + v_dt_other;
    }
    out[o_gpar + 4u * n + i] = -v_dt;
}
