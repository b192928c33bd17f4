// Full-appearance decoder backward, one thread per pixel (strided over the image): the
// SpacetimeGS "Sandwich" MLP of finish.wgsl run backward as src/splat/decoder.rs
// `decode_backward`. In place on `v_pix`: planes 0..3 hold ∂L/∂rgb on entry and planes
// 0..9 ∂L/∂(blended features) on exit (each pixel touches only its own entries). The MLP
// weight gradients are summed per workgroup (a fixed-order tree in workgroup memory, one
// weight at a time) into `partials[workgroup · n_w + w]`; the host adds the workgroups
// in order, so the result is deterministic.

// Bindings 1 (state) and 2 (mlp) and the MLP forward are in decoder.wgsl.
@group(0) @binding(3) var<storage, read_write> v_pix: array<f32>;
@group(0) @binding(4) var<storage, read_write> partials: array<f32>;
@group(0) @binding(5) var<uniform> fp: FinishParams;

var<workgroup> red: array<f32, 256>;

@compute @workgroup_size(256)
fn main(@builtin(local_invocation_index) li: u32, @builtin(workgroup_id) wid: vec3<u32>,
        @builtin(num_workgroups) nwg: vec3<u32>) {
    let w = fr.size.x;
    let np = w * fr.size.y;
    let n_in = mlp_inputs();
    let nw1 = 6u * n_in;
    let nw = nw1 + 18u;
    let m0 = fp.mlp_off;
    var vw: array<f32, 90>;
    for (var p = wid.x * 256u + li; p < np; p += nwg.x * 256u) {
        let e = mlp_eval(p, np, m0);
        var v_a: array<f32, 6>;
        var v_feat: array<f32, 9>;
        for (var c = 0u; c < 3u; c++) {
            let r = sigmoid(e.z[c]);
            let vz = v_pix[c * np + p] * r * (1.0 - r);
            v_feat[c] = vz;
            for (var h = 0u; h < 6u; h++) {
                vw[nw1 + c * 6u + h] += vz * e.a[h];
                v_a[h] += vz * mlp[m0 + nw1 + c * 6u + h];
            }
        }
        for (var h = 0u; h < 6u; h++) {
            if (e.hpre[h] > 0.0) {
                let vh = v_a[h];
                for (var k = 0u; k < n_in; k++) {
                    vw[h * n_in + k] += vh * e.x[k];
                    if (k < 6u) {
                        v_feat[3u + k] += vh * mlp[m0 + h * n_in + k];
                    }
                }
            }
        }
        for (var c = 0u; c < 9u; c++) {
            v_pix[c * np + p] = v_feat[c];
        }
    }
    // Per-workgroup sums of the weight gradients (tree, fixed order).
    for (var k = 0u; k < nw; k++) {
        red[li] = vw[k];
        workgroupBarrier();
        for (var off = 128u; off > 0u; off >>= 1u) {
            if (li < off) {
                red[li] += red[li + off];
            }
            workgroupBarrier();
        }
        if (li == 0u) {
            partials[wid.x * nw + k] = red[0];
        }
        workgroupBarrier();
    }
}
