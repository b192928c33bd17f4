// Intersection emission: one thread per Gaussian writes one (tile, depth) key per tile its
// pixel box touches, at its exclusive-scan offset (gsplat `isect_tiles`). Keys are two
// words: hi = tile id, lo = the f32 bits of the depth (depth > 0, so the bits sort like the
// value); the value is the emission index. Offsets are in Gaussian order and the radix sort
// is stable, so equal depths keep id order, as the CPU's (depth, id) key does.

@group(0) @binding(1) var<storage, read> splats: array<Splat>;
@group(0) @binding(2) var<storage, read> offsets: array<u32>; // n + 1, exclusive scan of counts
@group(0) @binding(3) var<storage, read_write> key_hi: array<u32>;
@group(0) @binding(4) var<storage, read_write> key_lo: array<u32>;
@group(0) @binding(5) var<storage, read_write> vals: array<u32>;
@group(0) @binding(6) var<storage, read_write> isect_gid: array<u32>;

@compute @workgroup_size(256)
fn main(@builtin(global_invocation_id) gid: vec3<u32>, @builtin(num_workgroups) nwg: vec3<u32>) {
    let i = flat_id(gid, nwg);
    if (i >= fr.model.x) {
        return;
    }
    var o = offsets[i];
    let end = offsets[i + 1u];
    if (o == end) {
        return;
    }
    let s = splats[i];
    let tx0 = u32(s.bbox.x) / TILE;
    let ty0 = u32(s.bbox.y) / TILE;
    let tx1 = u32(s.bbox.z) / TILE;
    let ty1 = u32(s.bbox.w) / TILE;
    let d = bitcast<u32>(s.depth);
    for (var ty = ty0; ty <= ty1; ty++) {
        for (var tx = tx0; tx <= tx1; tx++) {
            key_hi[o] = ty * fr.size.z + tx;
            key_lo[o] = d;
            vals[o] = o;
            isect_gid[o] = i;
            o++;
        }
    }
}
