// Adam (Kingma & Ba 2015, as torch.optim.Adam, which 3DGS and SpacetimeGS use; the CPU
// reference is train::adam::adam_update) over one resident parameter buffer whose words
// fall into segments, one per parameter group, each with its own rate.
//
// Segment table (vec4<u32> rows; floats as their bits):
//   row 0:           (n_segments, beta1, beta2, eps)
//   rows 1 + 5s ..:  (start, end, grad_base, col_stride) — words
//                    [start, end) of `params`; their gradients start at `grads[grad_base]`;
//                    (lr / (1 − beta1^k), sqrt(1 − beta2^k), 0, 0);
//                    12 column multipliers of the rate (used when col_stride > 1).
// Words outside every segment (groups with a zero rate) are left alone.

@group(0) @binding(0) var<storage, read> table: array<vec4<u32>>;
@group(0) @binding(1) var<storage, read_write> params: array<f32>;
@group(0) @binding(2) var<storage, read> grads: array<f32>;
@group(0) @binding(3) var<storage, read_write> m1: array<f32>;
@group(0) @binding(4) var<storage, read_write> m2: array<f32>;

@compute @workgroup_size(256)
fn main(@builtin(global_invocation_id) gid: vec3<u32>,
        @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = flat_id(gid, nwg);
    let head = table[0];
    let n_seg = head.x;
    let beta1 = bitcast<f32>(head.y);
    let beta2 = bitcast<f32>(head.z);
    let eps = bitcast<f32>(head.w);
    for (var s = 0u; s < n_seg; s = s + 1u) {
        let a = table[1u + 5u * s];
        if (i < a.x || i >= a.y) {
            continue;
        }
        let r = bitcast<vec4<f32>>(table[2u + 5u * s]);
        let g = grads[a.z + (i - a.x)];
        let m = beta1 * m1[i] + (1.0 - beta1) * g;
        let v = beta2 * m2[i] + (1.0 - beta2) * g * g;
        m1[i] = m;
        m2[i] = v;
        var lr = r.x;
        if (a.w > 1u) {
            let c = (i - a.x) % a.w;
            lr = lr * bitcast<f32>(table[3u + 5u * s + c / 4u][c % 4u]);
        }
        params[i] = params[i] - lr * m / (sqrt(v) / r.y + eps);
        return;
    }
}
