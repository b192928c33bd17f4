// Exclusive prefix sum of u32, in place, for arrays of any length: each workgroup scans a
// block of 1024 values (256 threads × 4) and writes the block total; the host scans the
// block totals the same way (recursively) and `add_block_offsets` adds them back
// (the classic reduce-then-scan of Blelloch / Harris, GPU Gems 3 ch. 39, with a
// Hillis–Steele scan inside the block). Integer only: exact, no float atomics.

struct ScanParams {
    n: u32,
    n_blocks: u32,
    pad0: u32,
    pad1: u32,
}

@group(0) @binding(0) var<uniform> sp: ScanParams;
@group(0) @binding(1) var<storage, read_write> data: array<u32>;
@group(0) @binding(2) var<storage, read_write> sums: array<u32>;

var<workgroup> sh: array<u32, 256>;

@compute @workgroup_size(256)
fn scan_blocks(@builtin(local_invocation_index) li: u32, @builtin(workgroup_id) wid: vec3<u32>,
               @builtin(num_workgroups) nwg: vec3<u32>) {
    let block = wid.x + wid.y * nwg.x;
    if (block >= sp.n_blocks) {
        return;
    }
    let base = block * 1024u + li * 4u;
    var v: array<u32, 4>;
    var s = 0u;
    for (var k = 0u; k < 4u; k++) {
        let idx = base + k;
        if (idx < sp.n) {
            v[k] = data[idx];
        }
        s += v[k];
    }
    sh[li] = s;
    workgroupBarrier();
    for (var off = 1u; off < 256u; off <<= 1u) {
        var x = 0u;
        if (li >= off) {
            x = sh[li - off];
        }
        workgroupBarrier();
        sh[li] += x;
        workgroupBarrier();
    }
    var run = sh[li] - s;
    for (var k = 0u; k < 4u; k++) {
        let idx = base + k;
        if (idx < sp.n) {
            data[idx] = run;
        }
        run += v[k];
    }
    if (li == 255u) {
        sums[block] = sh[255];
    }
}

@compute @workgroup_size(256)
fn add_block_offsets(@builtin(local_invocation_index) li: u32, @builtin(workgroup_id) wid: vec3<u32>,
                     @builtin(num_workgroups) nwg: vec3<u32>) {
    let block = wid.x + wid.y * nwg.x;
    if (block >= sp.n_blocks) {
        return;
    }
    let o = sums[block];
    let base = block * 1024u + li * 4u;
    for (var k = 0u; k < 4u; k++) {
        let idx = base + k;
        if (idx < sp.n) {
            data[idx] += o;
        }
    }
}
