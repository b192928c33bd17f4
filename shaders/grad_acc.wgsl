// Adds one backward pass's parameter gradients into the resident step's accumulator
// (the device side of "gradients accumulate over the batch's views"): words
// [0, n_main) straight from `grads_out`, then the decoder MLP's per-workgroup partial
// sums (Full), summed in workgroup order and added at [n_main, n_main + n_mlp).
// params = (n_main, n_mlp, mlp partial groups, 0).

@group(0) @binding(0) var<uniform> p: vec4<u32>;
@group(0) @binding(1) var<storage, read> grads_out: array<f32>;
@group(0) @binding(2) var<storage, read> partials: array<f32>;
@group(0) @binding(3) var<storage, read_write> acc: array<f32>;

@compute @workgroup_size(256)
fn main(@builtin(global_invocation_id) gid: vec3<u32>,
        @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = flat_id(gid, nwg);
    if (i < p.x) {
        acc[i] = acc[i] + grads_out[i];
        return;
    }
    let j = i - p.x;
    if (j >= p.y) {
        return;
    }
    var s = 0.0;
    for (var g = 0u; g < p.z; g = g + 1u) {
        s = s + partials[g * p.y + j];
    }
    acc[i] = acc[i] + s;
}
