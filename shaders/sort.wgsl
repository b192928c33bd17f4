// Stable LSD radix sort of (key_hi, key_lo, value) triples, 4 bits per pass, sorting by
// key_lo first and key_hi last (so the result is ordered by (hi, lo), stable in the input
// order). One pass = `histogram` (per 1024-element block, digit counts stored digit-major:
// hist[digit · n_blocks + block]), an exclusive scan of hist (scan.wgsl), then `scatter`.
// The scatter ranks each element among the equal digits before it in its block with one
// workgroup scan of packed counters (16 digits × 16-bit fields in 8 words; a block has
// 1024 elements, so no field overflows): stable and exact, integer atomics only in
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

// Elements per thread; a block is 256 × ELEMS consecutive elements, each thread owning
// ELEMS consecutive ones (so the workgroup scan is amortised over ELEMS elements).
const ELEMS: u32 = 4u;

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
    let base = block * 256u * ELEMS + li * ELEMS;
    for (var e = 0u; e < ELEMS; e++) {
        if (base + e < sp.n) {
            atomicAdd(&wh[digit_of(base + e)], 1u);
        }
    }
    workgroupBarrier();
    if (li < 16u) {
        hist[li * sp.n_blocks + block] = atomicLoad(&wh[li]);
    }
}

// Adds `inc` to the 16-bit field of digit d in the packed pair (f0, f1).
fn bump(f: ptr<function, array<vec4<u32>, 2>>, d: u32, inc: u32) {
    let w = d >> 1u;
    (*f)[w >> 2u][w & 3u] += inc << (16u * (d & 1u));
}

fn field(f: array<vec4<u32>, 2>, d: u32) -> u32 {
    let w = d >> 1u;
    return (f[w >> 2u][w & 3u] >> (16u * (d & 1u))) & 0xffffu;
}

@compute @workgroup_size(256)
fn scatter(@builtin(local_invocation_index) li: u32, @builtin(workgroup_id) wid: vec3<u32>,
           @builtin(num_workgroups) nwg: vec3<u32>) {
    let block = wid.x + wid.y * nwg.x;
    if (block >= sp.n_blocks) {
        return;
    }
    let base = block * 256u * ELEMS + li * ELEMS;
    var d: array<u32, 4>;
    var own: array<vec4<u32>, 2>;
    for (var e = 0u; e < ELEMS; e++) {
        if (base + e < sp.n) {
            d[e] = digit_of(base + e);
            bump(&own, d[e], 1u);
        }
    }
    sc[2u * li] = own[0];
    sc[2u * li + 1u] = own[1];
    workgroupBarrier();
    // Inclusive Hillis–Steele scan of the packed per-thread counts.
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
    // Exclusive prefix of this thread, then the thread's own elements in order.
    var run: array<vec4<u32>, 2>;
    run[0] = sc[2u * li] - own[0];
    run[1] = sc[2u * li + 1u] - own[1];
    for (var e = 0u; e < ELEMS; e++) {
        let i = base + e;
        if (i < sp.n) {
            let pos = hist[d[e] * sp.n_blocks + block] + field(run, d[e]);
            bump(&run, d[e], 1u);
            hi_out[pos] = hi_in[i];
            lo_out[pos] = lo_in[i];
            val_out[pos] = val_in[i];
        }
    }
}
