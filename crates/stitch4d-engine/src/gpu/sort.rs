//! Owns the GPU prefix sum (`ScanPlan`) and the stable radix sort of intersection keys
//! (`RadixSort`), both recorded into a caller's command encoder (no readback). The
//! kernels are `shaders/scan.wgsl` and `shaders/sort.wgsl`; `sort_triples` runs a sort
//! on its own for tests.

use super::context::{GpuContext, GpuError};
use wgpu::util::DeviceExt;

/// Elements per scan workgroup (256 threads × 4).
const SCAN_BLOCK: u32 = 1024;
/// Elements per sort workgroup (256 threads × 4, `ELEMS` in sort.wgsl).
const SORT_BLOCK: u32 = 1024;

pub(crate) fn storage(ctx: &GpuContext, label: &str, bytes: u64) -> wgpu::Buffer {
    ctx.device.create_buffer(&wgpu::BufferDescriptor {
        label: Some(label),
        size: bytes.max(16).next_multiple_of(4),
        usage: wgpu::BufferUsages::STORAGE
            | wgpu::BufferUsages::COPY_SRC
            | wgpu::BufferUsages::COPY_DST,
        mapped_at_creation: false,
    })
}

pub(crate) fn uniform<const N: usize>(
    ctx: &GpuContext,
    label: &str,
    words: [u32; N],
) -> wgpu::Buffer {
    ctx.device
        .create_buffer_init(&wgpu::util::BufferInitDescriptor {
            label: Some(label),
            contents: bytemuck::cast_slice(&words),
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
        })
}

/// Levels of block sums needed to scan `cap` values (three levels cover 10⁹ values).
fn scan_levels(cap: u32) -> Vec<u32> {
    let mut blocks = Vec::new();
    let mut len = cap;
    loop {
        let b = len.div_ceil(SCAN_BLOCK).max(1);
        blocks.push(b);
        if b == 1 {
            return blocks;
        }
        len = b;
    }
}

/// Buffers and parameters of an exclusive scan of up to `cap` u32 values: one level of
/// block sums per factor of 1024. `set_len` chooses the length of the next scan.
pub(crate) struct ScanPlan {
    cap: u32,
    /// Per level: (params uniform, block-sums buffer, blocks of the current length).
    levels: Vec<(wgpu::Buffer, wgpu::Buffer, u32)>,
}

impl ScanPlan {
    pub fn with_capacity(ctx: &GpuContext, cap: u32) -> Self {
        let levels = scan_levels(cap)
            .into_iter()
            .map(|blocks| {
                (
                    uniform(ctx, "scan params", [0; 4]),
                    storage(ctx, "scan sums", blocks as u64 * 4),
                    1,
                )
            })
            .collect();
        Self { cap, levels }
    }

    pub fn capacity(&self) -> u32 {
        self.cap
    }

    /// Sets the length of the next scan (≤ capacity) and writes the level parameters.
    pub fn set_len(&mut self, ctx: &GpuContext, n: u32) {
        let mut len = n.min(self.cap);
        for (params, _, blocks) in &mut self.levels {
            let b = len.div_ceil(SCAN_BLOCK).max(1);
            *blocks = b;
            ctx.queue
                .write_buffer(params, 0, bytemuck::cast_slice(&[len, b, 0u32, 0u32]));
            len = b;
        }
    }

    /// Records the exclusive scan of `data[..len]` in place (length from `set_len`).
    pub fn encode(&self, ctx: &GpuContext, enc: &mut wgpu::CommandEncoder, data: &wgpu::Buffer) {
        let k = &ctx.kernels;
        // Down: scan each level's blocks, writing block sums into the next level's data.
        let mut binds = Vec::with_capacity(self.levels.len());
        for (li, (params, sums, blocks)) in self.levels.iter().enumerate() {
            let src = if li == 0 {
                data
            } else {
                &self.levels[li - 1].1
            };
            let b = k.scan_blocks.bind(&ctx.device, &[params, src, sums]);
            k.scan_blocks.dispatch(enc, &b, ctx.grid(*blocks));
            binds.push(k.add_block_offsets.bind(&ctx.device, &[params, src, sums]));
            if *blocks == 1 {
                break;
            }
        }
        // Up: add the scanned block sums back, coarsest level first (a level of one block
        // needs no adding).
        for li in (0..binds.len()).rev() {
            let blocks = self.levels[li].2;
            if blocks > 1 {
                k.add_block_offsets
                    .dispatch(enc, &binds[li], ctx.grid(blocks));
            }
        }
    }
}

/// Most radix passes: 8 for the depth word, up to 8 for the tile word.
const MAX_PASSES: usize = 16;

/// A stable LSD radix sort of up to `cap` (hi, lo, value) triples by (hi, lo), sorting
/// all 32 bits of lo and the low `hi_bits` of hi. Holds the ping-pong buffers, the
/// digit histogram and its scan, and the per-pass parameters (`prepare` sets them).
pub(crate) struct RadixSort {
    cap: u32,
    n: u32,
    n_blocks: u32,
    n_passes: usize,
    params: Vec<wgpu::Buffer>,
    hist: wgpu::Buffer,
    hist_scan: ScanPlan,
    /// Second set of (hi, lo, value) buffers.
    pub alt: [wgpu::Buffer; 3],
}

impl RadixSort {
    pub fn with_capacity(ctx: &GpuContext, cap: u32) -> Self {
        let blocks = cap.div_ceil(SORT_BLOCK).max(1);
        let bytes = cap as u64 * 4;
        Self {
            cap,
            n: 0,
            n_blocks: 1,
            n_passes: 0,
            params: (0..MAX_PASSES)
                .map(|_| uniform(ctx, "sort params", [0; 4]))
                .collect(),
            hist: storage(ctx, "sort histogram", 16 * blocks as u64 * 4),
            hist_scan: ScanPlan::with_capacity(ctx, 16 * blocks),
            alt: [
                storage(ctx, "sort hi alt", bytes),
                storage(ctx, "sort lo alt", bytes),
                storage(ctx, "sort value alt", bytes),
            ],
        }
    }

    pub fn capacity(&self) -> u32 {
        self.cap
    }

    /// Sets up the next sort of `n` (≤ capacity) triples whose hi words use `hi_bits` bits.
    pub fn prepare(&mut self, ctx: &GpuContext, n: u32, hi_bits: u32) {
        self.n = n.min(self.cap);
        self.n_blocks = self.n.div_ceil(SORT_BLOCK).max(1);
        let mut passes = Vec::new();
        for shift in (0..32).step_by(4) {
            passes.push((0u32, shift));
        }
        for shift in (0..hi_bits.min(32)).step_by(4) {
            passes.push((1u32, shift));
        }
        self.n_passes = passes.len();
        for ((word, shift), buf) in passes.into_iter().zip(&self.params) {
            ctx.queue.write_buffer(
                buf,
                0,
                bytemuck::cast_slice(&[self.n, self.n_blocks, shift, word]),
            );
        }
        self.hist_scan.set_len(ctx, 16 * self.n_blocks);
    }

    /// Records the sort of `keys` = (hi, lo, value) buffers; returns whether the result
    /// is in `keys` (false: in `self.alt`).
    pub fn encode(
        &self,
        ctx: &GpuContext,
        enc: &mut wgpu::CommandEncoder,
        keys: [&wgpu::Buffer; 3],
    ) -> bool {
        if self.n == 0 {
            return true;
        }
        let k = &ctx.kernels;
        let alt = [&self.alt[0], &self.alt[1], &self.alt[2]];
        let mut in_keys = true;
        for params in &self.params[..self.n_passes] {
            let (src, dst) = if in_keys { (keys, alt) } else { (alt, keys) };
            let bufs = [
                params, src[0], src[1], src[2], &self.hist, dst[0], dst[1], dst[2],
            ];
            let hb = k.histogram.bind(&ctx.device, &bufs);
            k.histogram.dispatch(enc, &hb, ctx.grid(self.n_blocks));
            self.hist_scan.encode(ctx, enc, &self.hist);
            let sb = k.scatter.bind(&ctx.device, &bufs);
            k.scatter.dispatch(enc, &sb, ctx.grid(self.n_blocks));
            in_keys = !in_keys;
        }
        in_keys
    }
}

/// Number of bits needed to hold every tile id below `n_tiles`.
pub(crate) fn bits_for(n_tiles: u32) -> u32 {
    32 - n_tiles.saturating_sub(1).leading_zeros()
}

/// Sorts (hi, lo, value) triples on the GPU by (hi, lo), stably (for tests and benches).
pub fn sort_triples(
    ctx: &GpuContext,
    hi: &[u32],
    lo: &[u32],
    val: &[u32],
    hi_bits: u32,
) -> Result<Vec<(u32, u32, u32)>, GpuError> {
    let n = hi.len();
    if lo.len() != n || val.len() != n {
        return Err(GpuError::Submit {
            stage: "radix sort".into(),
            reason: format!(
                "slices of different lengths: {n}, {}, {}",
                lo.len(),
                val.len()
            ),
        });
    }
    let n32 = u32::try_from(n).map_err(|_| GpuError::TooLarge {
        what: "sort input".into(),
        bytes: n as u64 * 4,
        limit: u32::MAX as u64,
    })?;
    let mk = |label, data: &[u32]| {
        let b = storage(ctx, label, data.len() as u64 * 4);
        ctx.queue.write_buffer(&b, 0, bytemuck::cast_slice(data));
        b
    };
    let bytes = n as u64 * 4;
    let staging = ctx.device.create_buffer(&wgpu::BufferDescriptor {
        label: Some("sort readback"),
        size: (3 * bytes).max(16),
        usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
        mapped_at_creation: false,
    });
    ctx.scoped("radix sort", || {
        let keys = [mk("hi", hi), mk("lo", lo), mk("val", val)];
        let mut sorter = RadixSort::with_capacity(ctx, n32);
        sorter.prepare(ctx, n32, hi_bits);
        let mut enc = ctx.device.create_command_encoder(&Default::default());
        let in_keys = sorter.encode(ctx, &mut enc, [&keys[0], &keys[1], &keys[2]]);
        let res = if in_keys {
            [&keys[0], &keys[1], &keys[2]]
        } else {
            [&sorter.alt[0], &sorter.alt[1], &sorter.alt[2]]
        };
        for (j, b) in res.iter().enumerate() {
            if bytes > 0 {
                enc.copy_buffer_to_buffer(b, 0, &staging, j as u64 * bytes, bytes);
            }
        }
        ctx.queue.submit([enc.finish()]);
    })?;
    let raw = ctx.read_back(&staging, 3 * bytes, "radix sort readback")?;
    let words: Vec<u32> = bytemuck::pod_collect_to_vec(&raw);
    Ok((0..n)
        .map(|i| (words[i], words[n + i], words[2 * n + i]))
        .collect())
}
