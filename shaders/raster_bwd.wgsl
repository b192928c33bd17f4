// Backward rasterization: one 16×16 workgroup per tile, one thread per pixel, replaying
// the forward blend front to back as the CPU reference does (src/splat/raster_bwd.rs
// `backward_tile`; gsplat `rasterize_to_pixels_bwd` goes back to front, brush front to
// back). Per pixel two scalars replace gsplat's per-channel "colour behind":
// s_out = Σ_c v_c·C_c (fixed) and the running s_acc = Σ_c v_c·Σ_{j≤i} c_j α_j T_j, so
// ∂L/∂α_i = T_i·D − (s_out − s_acc)/(1 − α_i) + v_A·T_final/(1 − α_i), D = Σ_c v_c c_i.
//
// Each batch of splats sums its per-pixel gradients in workgroup memory with
// compare-and-swap float adds (no float atomics needed), then writes one row per
// intersection, at its emission index: [mean (2), conic (3), opacity, depth, features (fd)].
// The host clears the rows first (intersections past every pixel's last contributor keep 0).

@group(0) @binding(1) var<storage, read> ranges: array<u32>;
@group(0) @binding(2) var<storage, read> vals: array<u32>;      // sorted emission indices
@group(0) @binding(3) var<storage, read> isect_gid: array<u32>; // emission index → Gaussian
@group(0) @binding(4) var<storage, read> splats: array<Splat>;
@group(0) @binding(5) var<storage, read> feats: array<f32>;
@group(0) @binding(6) var<storage, read> state: array<f32>;     // raster.wgsl planes
@group(0) @binding(7) var<storage, read> v_pix: array<f32>;     // planes: ∂L/∂features (fd), ∂L/∂depth, ∂L/∂alpha
@group(0) @binding(8) var<storage, read_write> isect_grads: array<f32>;

const BATCH: u32 = 64u;
const ROW: u32 = 16u; // row stride in workgroup memory (7 + 9 at most)
var<workgroup> sh_s: array<Splat, 64>;
var<workgroup> sh_f: array<f32, 576>;       // BATCH × 9
var<workgroup> sh_g: array<atomic<u32>, 1024>; // BATCH × ROW, f32 bits
var<workgroup> max_nc_a: atomic<u32>;
var<workgroup> max_nc: u32;

// sh_g[idx] += v (f32) by a compare-and-swap loop.
fn add_grad(idx: u32, v: f32) {
    if (v == 0.0) {
        return;
    }
    var old = atomicLoad(&sh_g[idx]);
    loop {
        let r = atomicCompareExchangeWeak(&sh_g[idx], old, bitcast<u32>(bitcast<f32>(old) + v));
        if (r.exchanged) {
            break;
        }
        old = r.old_value;
    }
}

@compute @workgroup_size(16, 16)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_id) lid: vec3<u32>,
        @builtin(local_invocation_index) li: u32) {
    let w = fr.size.x;
    let h = fr.size.y;
    let np = w * h;
    let tile = wid.y * fr.size.z + wid.x;
    let px = wid.x * TILE + lid.x;
    let py = wid.y * TILE + lid.y;
    let inside = px < w && py < h;
    let fd = fr.model.y;
    let start = ranges[2u * tile];
    let end = ranges[2u * tile + 1u];

    var t = 1.0;
    var s_acc = 0.0;
    var s_out = 0.0;
    var v_out: array<f32, 10>;
    var v_at = 0.0;
    var nc = 0u;
    if (inside) {
        let p = py * w + px;
        for (var c = 0u; c <= fd; c++) {
            v_out[c] = v_pix[c * np + p];
            s_out += v_out[c] * state[c * np + p];
        }
        v_at = v_pix[(fd + 1u) * np + p] * state[(fd + 1u) * np + p];
        nc = bitcast<u32>(state[(fd + 2u) * np + p]);
    }
    if (li == 0u) {
        atomicStore(&max_nc_a, 0u);
    }
    workgroupBarrier();
    atomicMax(&max_nc_a, nc);
    workgroupBarrier();
    if (li == 0u) {
        max_nc = atomicLoad(&max_nc_a);
    }
    let stop = start + min(workgroupUniformLoad(&max_nc), end - start);
    let krow = 7u + fd;
    for (var b = start; b < stop; b += BATCH) {
        workgroupBarrier();
        let j = b + li;
        if (li < BATCH && j < stop) {
            let g = isect_gid[vals[j]];
            sh_s[li] = splats[g];
            for (var c = 0u; c < fd; c++) {
                sh_f[li * 9u + c] = feats[g * fd + c];
            }
        }
        for (var q = li; q < BATCH * ROW; q += 256u) {
            atomicStore(&sh_g[q], 0u);
        }
        workgroupBarrier();
        let cnt = min(BATCH, stop - b);
        if (inside) {
            for (var k = 0u; k < cnt; k++) {
                if (b - start + k >= nc) {
                    break; // past this pixel's last contributor
                }
                let s = sh_s[k];
                let e = splat_at(s, px, py);
                if (!e.hit) {
                    continue;
                }
                let raw = e.raw;
                let alpha = e.alpha;
                let dx = e.dx;
                let dy = e.dy;
                let wgt = alpha * t;
                let ra = 1.0 / (1.0 - alpha);
                var d = 0.0;
                for (var c = 0u; c < fd; c++) {
                    d += v_out[c] * sh_f[k * 9u + c];
                    add_grad(k * ROW + 7u + c, wgt * v_out[c]);
                }
                d += v_out[fd] * s.depth;
                add_grad(k * ROW + 6u, wgt * v_out[fd]);
                s_acc = s_acc + wgt * d;
                let v_a = t * d + (v_at - (s_out - s_acc)) * ra;
                t = t * (1.0 - alpha);
                if (raw <= MAX_ALPHA) {
                    let v_sigma = -alpha * v_a;
                    add_grad(k * ROW + 0u, v_sigma * (s.conic_a * dx + s.conic_b * dy));
                    add_grad(k * ROW + 1u, v_sigma * (s.conic_b * dx + s.conic_c * dy));
                    add_grad(k * ROW + 2u, 0.5 * dx * dx * v_sigma);
                    add_grad(k * ROW + 3u, dx * dy * v_sigma);
                    add_grad(k * ROW + 4u, 0.5 * dy * dy * v_sigma);
                    add_grad(k * ROW + 5u, raw / s.opacity * v_a);
                }
            }
        }
        workgroupBarrier();
        for (var q = li; q < cnt * krow; q += 256u) {
            let k = q / krow;
            let r = q % krow;
            isect_grads[vals[b + k] * krow + r] = bitcast<f32>(atomicLoad(&sh_g[k * ROW + r]));
        }
    }
}
