// The Full appearance's per-pixel MLP (SpacetimeGS "Sandwich", src/splat/decoder.rs),
// prepended to finish.wgsl (decode) and decode_bwd.wgsl (its backward), so both evaluate
// the same forward: rgb = sigmoid(F[0..3] + W2·ReLU(W1·x)) with x = [F[3..9], ray
// direction, (camera centre)]; weights W1 (6 × n_in) then W2 (3 × 6) at `mlp_off` in `mlp`.

@group(0) @binding(1) var<storage, read> state: array<f32>; // raster.wgsl planes
@group(0) @binding(2) var<storage, read> mlp: array<f32>;   // feat_in; weights at mlp_off

struct FinishParams {
    mlp_off: u32,
    pad0: u32,
    pad1: u32,
    pad2: u32,
}

fn sigmoid(x: f32) -> f32 {
    return 1.0 / (1.0 + exp(-x));
}

// MLP inputs: 9, or 12 with the camera centre.
fn mlp_inputs() -> u32 {
    if (fr.model.z == 1u) {
        return 12u;
    }
    return 9u;
}

// One pixel's MLP forward: inputs, hidden pre-activations and activations, and the
// colour logits z (rgb = sigmoid(z)).
struct MlpEval {
    x: array<f32, 12>,
    hpre: array<f32, 6>,
    a: array<f32, 6>,
    z: vec3<f32>,
}

fn mlp_eval(p: u32, np: u32, m0: u32) -> MlpEval {
    var e: MlpEval;
    for (var c = 0u; c < 6u; c++) {
        e.x[c] = state[(3u + c) * np + p];
    }
    let dn = ray_dir(p % fr.size.x, p / fr.size.x);
    e.x[6] = dn.x;
    e.x[7] = dn.y;
    e.x[8] = dn.z;
    let n_in = mlp_inputs();
    if (n_in == 12u) {
        e.x[9] = fr.centre.x;
        e.x[10] = fr.centre.y;
        e.x[11] = fr.centre.z;
    }
    for (var h = 0u; h < 6u; h++) {
        var s = 0.0;
        for (var k = 0u; k < n_in; k++) {
            s += mlp[m0 + h * n_in + k] * e.x[k];
        }
        e.hpre[h] = s;
        e.a[h] = max(s, 0.0);
    }
    let w2 = m0 + 6u * n_in;
    for (var c = 0u; c < 3u; c++) {
        var s = 0.0;
        for (var h = 0u; h < 6u; h++) {
            s += mlp[w2 + c * 6u + h] * e.a[h];
        }
        e.z[c] = state[c * np + p] + s;
    }
    return e;
}
