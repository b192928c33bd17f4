// Adds one view to the densification statistics kept on the device during a resident
// step (train::densify::DensifyStats::add_view_norms is the reference): for every
// Gaussian visible in the view (radius > 0), Σ‖∂L/∂μ2D‖ += norm·batch·scale, count += 1,
// largest radius = max(largest, radius). The norms are the backward pass's, of the
// batch-scaled loss; `batch` undoes that scaling and `scale` = ½·√(W·H) as on the host.
// params: (n, norm offset in `grads_out`, 0, 0), factors: (batch, scale, 0, 0).

struct DensifyParams {
    dims: vec4<u32>,
    k: vec4<f32>,
};

@group(0) @binding(0) var<uniform> dp: DensifyParams;
@group(0) @binding(1) var<storage, read> radii: array<u32>;
@group(0) @binding(2) var<storage, read> grads_out: array<f32>;
@group(0) @binding(3) var<storage, read_write> grad_accum: array<f32>;
@group(0) @binding(4) var<storage, read_write> counts: array<u32>;
@group(0) @binding(5) var<storage, read_write> max_radius: array<f32>;

@compute @workgroup_size(256)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = flat_id(gid, nwg);
    if (i >= dp.dims.x) {
        return;
    }
    let r = radii[i];
    if (r == 0u) {
        return;
    }
    let norm = grads_out[dp.dims.y + i] * dp.k.x;
    grad_accum[i] = grad_accum[i] + norm * dp.k.y;
    counts[i] = counts[i] + 1u;
    max_radius[i] = max(max_radius[i], f32(r));
}
