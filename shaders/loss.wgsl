// The training loss of one view on the device (src/train/loss.rs is the reference):
// L = Σ_i c·w_i·[(1−λ)·|r_i − t_i| + λ·(1 − S_i)], c = β·scale/N, with the 3DGS SSIM map
// S (11×11 Gaussian window, σ = 1.5, zero padding, src/metrics.rs), and its gradient
// ∂L/∂r written straight into the backward pass's pixel-gradient planes, so neither the
// render nor its gradient crosses to the host. Four passes over the samples (sample
// index = channel·P + pixel, P = W·H, three channels):
//   stats_h: horizontal window sums of r, t, r², t², r·t            → tmp[0..5)
//   stats_v: vertical sums → μr, μt, Σrr, Σtt, Σrt; S and the loss term (one partial sum
//            per workgroup); u·∂S/∂μr, u·∂S/∂Σrr, u·∂S/∂Σrt with u = −λ·c·w   → tmp2[0..3)
//   grad_h:  horizontal sums of those three maps                    → tmp[0..3)
//   grad_v:  vertical sums; ∂L/∂r = G∗a + 2r·G∗b + t·G∗d + c·w·(1−λ)·sign(r − t) → v_pix
// The window is symmetric, so the filter is its own adjoint (see ssim_backward_planar).
//   reduce:  one workgroup adds the view's partial sums to the step's loss (word 0 of
//            `partials` for views, word 1 for the inter term; the partials follow from
//            word 2) — no float atomics anywhere.
// And the inter-location term (src/train/seam.rs inter_loss is the reference):
//   inter_grad: L = w/M·Σ|∇A − ∇B| over the forward differences in x and y of two
//            renders A (`target_rgb`) and B (`render`); each sample gathers ±w/M·sign of
//            the (up to four) differences it takes part in (the transpose of the forward
//            difference, no scatter), times k.y (+1: ∂L/∂A, −1: ∂L/∂B), into v_pix;
//            with k.z = 1 also the value's partial sums (each sample's right and down
//            differences).

struct LossParams {
    // width, height, weight mode (0 none, 1 one weight per pixel, 3 one per sample),
    // workgroups of the sample passes (= partial sums)
    dims: vec4<u32>,
    // λ, c, C1, C2 (inter_grad: scale weight/M, sign of the gradient, write the value)
    k: vec4<f32>,
    // the loss word `reduce` adds this view's partial sums to (0 views, 1 inter)
    slot: vec4<u32>,
};

@group(0) @binding(0) var<uniform> lp: LossParams;
// The forward's output: colour interleaved (3P) | alpha | depth.
@group(0) @binding(1) var<storage, read> render: array<f32>;
// Target RGB, interleaved (3P).
@group(0) @binding(2) var<storage, read> target_rgb: array<f32>;
// Weights (P or 3P, interleaved; unused when mode 0).
@group(0) @binding(3) var<storage, read> weights: array<f32>;
@group(0) @binding(4) var<storage, read_write> tmp: array<f32>;
@group(0) @binding(5) var<storage, read_write> tmp2: array<f32>;
// Backward upstream planes: ∂L/∂colour channel c at c·P + pixel (others left zero).
@group(0) @binding(6) var<storage, read_write> v_pix: array<f32>;
@group(0) @binding(7) var<storage, read_write> partials: array<f32>;

const RADIUS: i32 = 5;
// TAPS (the normalised window of metrics::ssim_taps) is prepended by src/gpu/kernels.rs.

var<workgroup> part: array<f32, 256>;

// The sum of `v` over the 256 invocations of a workgroup (tree reduction in workgroup
// memory; call from uniform control flow: it has barriers). Every invocation gets it.
fn workgroup_sum(li: u32, v: f32) -> f32 {
    part[li] = v;
    workgroupBarrier();
    for (var step = 128u; step > 0u; step = step / 2u) {
        if (li < step) {
            part[li] = part[li] + part[li + step];
        }
        workgroupBarrier();
    }
    return part[0];
}

fn rv(i: u32) -> f32 {
    let np = lp.dims.x * lp.dims.y;
    let c = i / np;
    return render[3u * (i - c * np) + c];
}

fn tv(i: u32) -> f32 {
    let np = lp.dims.x * lp.dims.y;
    let c = i / np;
    return target_rgb[3u * (i - c * np) + c];
}

fn weight(i: u32) -> f32 {
    let np = lp.dims.x * lp.dims.y;
    let c = i / np;
    let p = i - c * np;
    switch lp.dims.z {
        case 1u: { return weights[p]; }
        case 3u: { return weights[3u * p + c]; }
        default: { return 1.0; }
    }
}

// Sample index of (channel plane of i, x + dx, y) or -1 outside the image.
fn at_x(i: u32, dx: i32) -> i32 {
    let w = lp.dims.x;
    let x = i32(i % w) + dx;
    if (x < 0 || x >= i32(w)) {
        return -1;
    }
    return i32(i) + dx;
}

fn at_y(i: u32, dy: i32) -> i32 {
    let w = lp.dims.x;
    let h = lp.dims.y;
    let y = i32((i / w) % h) + dy;
    if (y < 0 || y >= i32(h)) {
        return -1;
    }
    return i32(i) + dy * i32(w);
}

fn samples() -> u32 {
    return 3u * lp.dims.x * lp.dims.y;
}

@compute @workgroup_size(256)
fn stats_h(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = flat_id(gid, nwg);
    let ns = samples();
    if (i >= ns) {
        return;
    }
    var s = array<f32, 5>(0.0, 0.0, 0.0, 0.0, 0.0);
    for (var k = 0; k < 11; k++) {
        let j = at_x(i, k - RADIUS);
        if (j < 0) {
            continue;
        }
        let x = rv(u32(j));
        let y = tv(u32(j));
        let g = TAPS[k];
        s[0] += g * x;
        s[1] += g * y;
        s[2] += g * (x * x);
        s[3] += g * (y * y);
        s[4] += g * (x * y);
    }
    for (var q = 0u; q < 5u; q++) {
        tmp[q * ns + i] = s[q];
    }
}

@compute @workgroup_size(256)
fn stats_v(@builtin(global_invocation_id) gid: vec3<u32>,
           @builtin(local_invocation_index) li: u32,
           @builtin(workgroup_id) wid: vec3<u32>,
           @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = flat_id(gid, nwg);
    let ns = samples();
    var term = 0.0;
    if (i < ns) {
        var s = array<f32, 5>(0.0, 0.0, 0.0, 0.0, 0.0);
        for (var k = 0; k < 11; k++) {
            let j = at_y(i, k - RADIUS);
            if (j < 0) {
                continue;
            }
            let g = TAPS[k];
            for (var q = 0u; q < 5u; q++) {
                s[q] += g * tmp[q * ns + u32(j)];
            }
        }
        let mx = s[0];
        let my = s[1];
        let c1 = lp.k.z;
        let c2 = lp.k.w;
        let a1 = 2.0 * mx * my + c1;
        let a2 = 2.0 * (s[4] - mx * my) + c2;
        let b1 = mx * mx + my * my + c1;
        let b2 = (s[2] - mx * mx) + (s[3] - my * my) + c2;
        let ssim = a1 * a2 / (b1 * b2);
        let lambda = lp.k.x;
        let cw = lp.k.y * weight(i);
        let d = rv(i) - tv(i);
        term = cw * ((1.0 - lambda) * abs(d) + lambda * (1.0 - ssim));
        let us = -lambda * cw * ssim;
        tmp2[i] = us * 2.0 * (my / a1 - my / a2 - mx / b1 + mx / b2);
        tmp2[ns + i] = -us / b2;
        tmp2[2u * ns + i] = 2.0 * us / a2;
    }
    // One partial sum per workgroup (tree reduction in workgroup memory).
    let total = workgroup_sum(li, term);
    if (li == 0u) {
        partials[2u + wid.x + wid.y * nwg.x] = total;
    }
}

@compute @workgroup_size(256)
fn grad_h(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = flat_id(gid, nwg);
    let ns = samples();
    if (i >= ns) {
        return;
    }
    var s = array<f32, 3>(0.0, 0.0, 0.0);
    for (var k = 0; k < 11; k++) {
        let j = at_x(i, k - RADIUS);
        if (j < 0) {
            continue;
        }
        let g = TAPS[k];
        for (var q = 0u; q < 3u; q++) {
            s[q] += g * tmp2[q * ns + u32(j)];
        }
    }
    for (var q = 0u; q < 3u; q++) {
        tmp[q * ns + i] = s[q];
    }
}

@compute @workgroup_size(256)
fn grad_v(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = flat_id(gid, nwg);
    let ns = samples();
    if (i >= ns) {
        return;
    }
    var s = array<f32, 3>(0.0, 0.0, 0.0);
    for (var k = 0; k < 11; k++) {
        let j = at_y(i, k - RADIUS);
        if (j < 0) {
            continue;
        }
        let g = TAPS[k];
        for (var q = 0u; q < 3u; q++) {
            s[q] += g * tmp[q * ns + u32(j)];
        }
    }
    let x = rv(i);
    let y = tv(i);
    let d = x - y;
    let l1 = lp.k.y * weight(i) * (1.0 - lp.k.x) * sign(d);
    v_pix[i] = s[0] + 2.0 * x * s[1] + y * s[2] + l1;
}

@compute @workgroup_size(256)
fn reduce(@builtin(local_invocation_index) li: u32) {
    var s = 0.0;
    for (var j = li; j < lp.dims.w; j += 256u) {
        s += partials[2u + j];
    }
    let total = workgroup_sum(li, s);
    if (li == 0u) {
        let at = lp.slot.x;
        partials[at] = partials[at] + total;
    }
}

// The difference of forward differences of A and B between interleaved samples a → b.
fn inter_d(a: u32, b: u32) -> f32 {
    return (target_rgb[b] - target_rgb[a]) - (render[b] - render[a]);
}

@compute @workgroup_size(256)
fn inter_grad(@builtin(global_invocation_id) gid: vec3<u32>,
              @builtin(local_invocation_index) li: u32,
              @builtin(workgroup_id) wid: vec3<u32>,
              @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = flat_id(gid, nwg);
    let ns = samples();
    let w = lp.dims.x;
    let h = lp.dims.y;
    let np = w * h;
    var term = 0.0;
    if (i < ns) {
        let c = i / np;
        let p = i - c * np;
        let x = p % w;
        let y = p / w;
        let s = lp.k.x;
        let me = 3u * p + c;
        var g = 0.0;
        if (x > 0u) {
            g += s * sign(inter_d(me - 3u, me));
        }
        if (x + 1u < w) {
            let d = inter_d(me, me + 3u);
            g -= s * sign(d);
            term += abs(d);
        }
        if (y > 0u) {
            g += s * sign(inter_d(me - 3u * w, me));
        }
        if (y + 1u < h) {
            let d = inter_d(me, me + 3u * w);
            g -= s * sign(d);
            term += abs(d);
        }
        v_pix[i] = lp.k.y * g;
        term = term * s * lp.k.z;
    }
    let total = workgroup_sum(li, term);
    if (li == 0u) {
        partials[2u + wid.x + wid.y * nwg.x] = total;
    }
}
