// Stable LSD radix sort of (key_hi, key_lo, value) triples, 4 bits per pass, sorting by
// key_lo first and key_hi last (so the result is ordered by (hi, lo), stable in the input
// order). One pass = `histogram` (per 256-element block, digit counts stored digit-major:
// hist[digit · n_blocks + block]), an exclusive scan of hist (scan.wgsl), then `scatter`.
// The scatter ranks each element among the equal digits before it in its block with one
// workgroup scan of packed counters (16 digits × 16-bit fields in 8 words; a block has
// 256 elements, so no field overflows): stable and exact, integer atomics only in
// workgroup memory. (Satish, Harris & Garland, "Designing efficient sorting algorithms
// for manycore GPUs", IPDPS 2009: per-block histogram, global scan, stable scatter.)

struct SortParams {
    n: u32,
    n_blocks: u32,
    shift: u32,
    word: u32, // 0: digit from key_lo, 1: from key_hi
}

@group(0) @binding(0) var<uniform> sp: SortParams;
@group(0) @binding(1) var<storage, read> hi_in: array<u32>;
@group(0) @binding(2) var<storage, read> lo_in: array<u32>;
@group(0) @binding(3) var<storage, read> val_in: array<u32>;
@group(0) @binding(4) var<storage, read_write> hist: array<u32>;
@group(0) @binding(5) var<storage, read_write> hi_out: array<u32>;
@group(0) @binding(6) var<storage, read_write> lo_out: array<u32>;
@group(0) @binding(7) var<storage, read_write> val_out: array<u32>;

var<workgroup> wh: array<atomic<u32>, 16>;
var<workgroup> sc: array<vec4<u32>, 512>;

fn digit_of(i: u32) -> u32 {
    var k = lo_in[i];
    if (sp.word == 1u) {
        k = hi_in[i];
    }
    return (k >> sp.shift) & 15u;
}

@compute @workgroup_size(256)
fn histogram(@builtin(local_invocation_index) li: u32, @builtin(workgroup_id) wid: vec3<u32>,
             @builtin(num_workgroups) nwg: vec3<u32>) {
    let block = wid.x + wid.y * nwg.x;
    if (block >= sp.n_blocks) {
        return;
    }
    if (li < 16u) {
        atomicStore(&wh[li], 0u);
    }
    workgroupBarrier();
    let i = block * 256u + li;
    if (i < sp.n) {
        atomicAdd(&wh[digit_of(i)], 1u);
    }
    workgroupBarrier();
    if (li < 16u) {
        hist[li * sp.n_blocks + block] = atomicLoad(&wh[li]);
    }
}

@compute @workgroup_size(256)
fn scatter(@builtin(local_invocation_index) li: u32, @builtin(workgroup_id) wid: vec3<u32>,
           @builtin(num_workgroups) nwg: vec3<u32>) {
    let block = wid.x + wid.y * nwg.x;
    if (block >= sp.n_blocks) {
        return;
    }
    let i = block * 256u + li;
    let valid = i < sp.n;
    var d = 0u;
    var f0 = vec4<u32>(0u);
    var f1 = vec4<u32>(0u);
    if (valid) {
        d = digit_of(i);
        let bit = 1u << (16u * (d & 1u));
        let w = d >> 1u;
        if (w < 4u) {
            f0[w] = bit;
        } else {
            f1[w - 4u] = bit;
        }
    }
    sc[2u * li] = f0;
    sc[2u * li + 1u] = f1;
    workgroupBarrier();
    // Inclusive Hillis–Steele scan of the packed counters.
    for (var off = 1u; off < 256u; off <<= 1u) {
        var a0 = vec4<u32>(0u);
        var a1 = vec4<u32>(0u);
        if (li >= off) {
            a0 = sc[2u * (li - off)];
            a1 = sc[2u * (li - off) + 1u];
        }
        workgroupBarrier();
        sc[2u * li] += a0;
        sc[2u * li + 1u] += a1;
        workgroupBarrier();
    }
    if (valid) {
        let w = d >> 1u;
        var packed: vec4<u32>;
        var word: u32;
        if (w < 4u) {
            packed = sc[2u * li];
            word = packed[w];
        } else {
            packed = sc[2u * li + 1u];
            word = packed[w - 4u];
        }
        let rank = ((word >> (16u * (d & 1u))) & 0xffffu) - 1u;
        let pos = hist[d * sp.n_blocks + block] + rank;
        hi_out[pos] = hi_in[i];
        lo_out[pos] = lo_in[i];
        val_out[pos] = val_in[i];
    }
}
