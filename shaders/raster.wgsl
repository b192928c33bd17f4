// Forward rasterization: one 16×16 workgroup per tile, one thread per pixel. The tile's
// depth-sorted splats are loaded in batches into workgroup memory and blended front to
// back (gsplat `rasterize_to_pixels_fwd`, 3DGS `renderCUDA`), with the CPU reference's
// decisions (src/splat/raster_fwd.rs): a pixel considers a splat only inside its pixel
// box, skips σ < 0, σ > sigma_cut and α < 1/255, clamps α to 0.99, and stops before the
// splat that would take T to ≤ 1e-4. The workgroup stops when every pixel has.
//
// Output: planes of P pixels in `state`: fd blended features with background, the
// un-normalised depth, the final transmittance T, and (as bits) n_contrib = 1 + the list
// index of the last splat blended (0: none) — what the backward pass replays.

@group(0) @binding(1) var<storage, read> ranges: array<u32>;
@group(0) @binding(2) var<storage, read> vals: array<u32>;      // sorted emission indices
@group(0) @binding(3) var<storage, read> isect_gid: array<u32>; // emission index → Gaussian
@group(0) @binding(4) var<storage, read> splats: array<Splat>;
@group(0) @binding(5) var<storage, read> feats: array<f32>;
@group(0) @binding(6) var<storage, read_write> state: array<f32>;

const BATCH: u32 = 128u;
var<workgroup> sh_s: array<Splat, 128>;
var<workgroup> sh_f: array<f32, 1152>; // BATCH × 9
var<workgroup> done_count: atomic<u32>;
var<workgroup> done_snapshot: u32;

@compute @workgroup_size(16, 16)
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_id) lid: vec3<u32>,
        @builtin(local_invocation_index) li: u32) {
    let w = fr.size.x;
    let h = fr.size.y;
    let tile = wid.y * fr.size.z + wid.x;
    let px = wid.x * TILE + lid.x;
    let py = wid.y * TILE + lid.y;
    let inside = px < w && py < h;
    let fd = fr.model.y;
    let start = ranges[2u * tile];
    let end = ranges[2u * tile + 1u];

    var t = 1.0;
    var acc: array<f32, 10>;
    var last = 0u;
    var done = !inside;
    if (li == 0u) {
        atomicStore(&done_count, 0u);
    }
    workgroupBarrier();
    if (done) {
        atomicAdd(&done_count, 1u);
    }
    for (var b = start; b < end; b += BATCH) {
        workgroupBarrier();
        if (li == 0u) {
            done_snapshot = atomicLoad(&done_count);
        }
        if (workgroupUniformLoad(&done_snapshot) >= 256u) {
            break;
        }
        let j = b + li;
        if (li < BATCH && j < end) {
            let g = isect_gid[vals[j]];
            sh_s[li] = splats[g];
            for (var c = 0u; c < fd; c++) {
                sh_f[li * 9u + c] = feats[g * fd + c];
            }
        }
        workgroupBarrier();
        let cnt = min(BATCH, end - b);
        if (!done) {
            for (var k = 0u; k < cnt; k++) {
                let s = sh_s[k];
                let e = splat_at(s, px, py);
                if (!e.hit) {
                    continue;
                }
                let alpha = e.alpha;
                let t_next = t * (1.0 - alpha);
                if (t_next <= T_MIN) {
                    done = true;
                    atomicAdd(&done_count, 1u);
                    break;
                }
                let wgt = alpha * t;
                for (var c = 0u; c < fd; c++) {
                    acc[c] += sh_f[k * 9u + c] * wgt;
                }
                acc[fd] += s.depth * wgt;
                t = t_next;
                last = b - start + k + 1u;
            }
        }
    }
    if (inside) {
        let np = w * h;
        let p = py * w + px;
        for (var c = 0u; c < fd; c++) {
            state[c * np + p] = acc[c] + t * bg_feature(c);
        }
        state[fd * np + p] = acc[fd];
        state[(fd + 1u) * np + p] = t;
        state[(fd + 2u) * np + p] = bitcast<f32>(last);
    }
}
