// Output images, one thread per pixel: colour (Lite: the blended RGB; Full: the
// SpacetimeGS "Sandwich" MLP decode of the blended 9 features, as src/splat/decoder.rs),
// alpha = 1 − T, and the un-normalised depth, into one buffer laid out for a single
// readback: colour (3P, interleaved) | alpha (P) | depth (P).

// Bindings 1 (state) and 2 (mlp) and the MLP are in decoder.wgsl.
@group(0) @binding(3) var<storage, read_write> out: array<f32>;
@group(0) @binding(4) var<uniform> fp: FinishParams;

@compute @workgroup_size(256)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let p = flat_id(gid, nwg);
    let w = fr.size.x;
    let np = w * fr.size.y;
    if (p >= np) {
        return;
    }
    let fd = fr.model.y;
    if (fd == 3u) {
        for (var c = 0u; c < 3u; c++) {
            out[3u * p + c] = state[c * np + p];
        }
    } else {
        let e = mlp_eval(p, np, fp.mlp_off);
        for (var c = 0u; c < 3u; c++) {
            out[3u * p + c] = sigmoid(e.z[c]);
        }
    }
    out[3u * np + p] = 1.0 - state[(fd + 1u) * np + p];
    out[4u * np + p] = state[fd * np + p];
}
