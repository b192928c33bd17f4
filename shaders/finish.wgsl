// Output images, one thread per pixel: colour (Lite: the blended RGB; Full: the
// SpacetimeGS "Sandwich" MLP decode of the blended 9 features, as src/splat/decoder.rs),
// alpha = 1 − T, and the un-normalised depth, into one buffer laid out for a single
// readback: colour (3P, interleaved) | alpha (P) | depth (P).

@group(0) @binding(1) var<storage, read> accum: array<f32>; // raster.wgsl `state` planes
@group(0) @binding(2) var<storage, read> mlp: array<f32>;   // feat_in; weights at `mlp_off`
@group(0) @binding(3) var<storage, read_write> out: array<f32>;

struct FinishParams {
    mlp_off: u32,
    pad0: u32,
    pad1: u32,
    pad2: u32,
}
@group(0) @binding(4) var<uniform> fp: FinishParams;

fn sigmoid(x: f32) -> f32 {
    return 1.0 / (1.0 + exp(-x));
}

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
            out[3u * p + c] = accum[c * np + p];
        }
    } else {
        // MLP input x = [spec (3), time feature (3), ray direction (3), (camera centre)].
        var x: array<f32, 12>;
        for (var c = 0u; c < 6u; c++) {
            x[c] = accum[(3u + c) * np + p];
        }
        let dn = ray_dir(p % w, p / w);
        x[6] = dn.x;
        x[7] = dn.y;
        x[8] = dn.z;
        var n_in = 9u;
        if (fr.model.z == 1u) {
            x[9] = fr.centre.x;
            x[10] = fr.centre.y;
            x[11] = fr.centre.z;
            n_in = 12u;
        }
        var hid: array<f32, 6>;
        for (var k = 0u; k < 6u; k++) {
            var s = 0.0;
            for (var m = 0u; m < n_in; m++) {
                s += mlp[fp.mlp_off + k * n_in + m] * x[m];
            }
            hid[k] = max(s, 0.0);
        }
        let w2 = fp.mlp_off + 6u * n_in;
        for (var c = 0u; c < 3u; c++) {
            var s = 0.0;
            for (var k = 0u; k < 6u; k++) {
                s += mlp[w2 + c * 6u + k] * hid[k];
            }
            out[3u * p + c] = sigmoid(accum[c * np + p] + s);
        }
    }
    out[3u * np + p] = 1.0 - accum[(fd + 1u) * np + p];
    out[4u * np + p] = accum[fd * np + p];
}
