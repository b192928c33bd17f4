// Per-tile ranges of the sorted intersection list (gsplat `isect_offset_encode`): the
// first index k of each tile's run sets start, the last sets end. Tiles without
// intersections keep the zeros the host cleared them to.

struct RangeParams {
    n: u32,
    pad0: u32,
    pad1: u32,
    pad2: u32,
}

@group(0) @binding(0) var<uniform> rp: RangeParams;
@group(0) @binding(1) var<storage, read> key_hi: array<u32>;
@group(0) @binding(2) var<storage, read_write> ranges: array<u32>; // 2 per tile: start, end

@compute @workgroup_size(256)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let k = flat_id(gid, nwg);
    if (k >= rp.n) {
        return;
    }
    let tile = key_hi[k];
    if (k == 0u || key_hi[k - 1u] != tile) {
        ranges[2u * tile] = k;
    }
    if (k + 1u == rp.n || key_hi[k + 1u] != tile) {
        ranges[2u * tile + 1u] = k + 1u;
    }
}
