//! Owns the CPU forward pass: projection of every Gaussian, tile binning (CSR by counting
//! sort, then a per-tile depth sort), front-to-back blending per 16×16 tile, and the Full
//! decoder pass. Follows gsplat `_torch_impl` / `RasterizeToPixels3DGSFwd.cu` semantics:
//!
//! `σ = ½(a·dx² + c·dy²) + b·dx·dy` with `d = mean − pixel centre`, `α = min(0.99, o·e^{−σ})`,
//! skip when `σ < 0` or `α < 1/255`; `T_next = T(1 − α)`; if `T_next ≤ 1e-4` the pixel
//! stops and that splat is not blended; otherwise `C += c·α·T`, `T = T_next`.
//!
//! Speed: tiles are walked splat-outer, pixel-inner, and each splat only visits the pixels
//! of its opacity-aware box inside the tile. That is exact, not an approximation: outside
//! the box `σ ≥ extend²/2 = ln(255·o)`, so `α < 1/255` there and gsplat would skip it too.
//! Within the box each row is further cut to the ellipse `σ ≤ ln(255·o) + 1e-3`
//! (`SpanConsts::span`), again only a loop bound.
//!
//! Numerics: `e^{−σ}` is evaluated incrementally along each row (`RowEval`), the rows'
//! start values incrementally down the tile (`RowWalker`, exact again every 8 rows) and,
//! in f32, with a polynomial exp (`fast_exp_f32`); f32 alphas are within ~1e-5 relative
//! of `o·exp(−σ)`, f64 alphas within rounding. Accept/reject decisions use σ itself,
//! computed exactly. A GPU parity test should allow for that (e.g. rtol 1e-4 on colours).
//! Alternating binaries (`stitch4d bench --gaussians 100000 --size 512 --runs 11`, 2
//! threads, quiet rounds) the row walk took the forward from 67.3 / 64.1 to 58.3 / 58.3 ms
//! (blend 51.5 / 48.4 → 43.0 / 43.1).

use super::backend::{CpuBackend, FwdState, RenderOptions};
use super::consts::*;
use super::decoder;
use super::model::{Appearance, Gaussians};
use super::project::{features_at, project_one, Cam, Splat2D};
use super::{Real, SplatError};
use crate::geometry::PinholeCamera;
use rayon::prelude::*;
use std::time::Instant;

/// Fewest Gaussians (or intersections) per parallel task of the per-Gaussian loops, and
/// fewest pixels per task of the per-pixel output loop: below these a pool hand-off
/// costs more than the work it moves (a 64² training view of 30k Gaussians otherwise
/// splits each loop into hundreds of tasks of microseconds).
pub(crate) const PAR_MIN_GAUSSIANS: usize = 1024;
pub(crate) const PAR_MIN_PIXELS: usize = 2048;

/// Pixel index range of one splat's box clipped to the image, or `None` when empty.
fn pixel_box(s: &Splat2D<impl Real>, w: usize, h: usize) -> Option<[i32; 4]> {
    let (mx, my) = (s.mean[0].as_f64(), s.mean[1].as_f64());
    let [rx, ry] = s.extent;
    // Pixel centre px + 0.5 inside [m − r, m + r].
    let x0 = ((mx - rx - 0.5).ceil()).max(0.0);
    let x1 = ((mx + rx - 0.5).floor()).min(w as f64 - 1.0);
    let y0 = ((my - ry - 0.5).ceil()).max(0.0);
    let y1 = ((my + ry - 0.5).floor()).min(h as f64 - 1.0);
    if x0 > x1 || y0 > y1 {
        return None;
    }
    Some([x0 as i32, y0 as i32, x1 as i32, y1 as i32])
}

/// Per-row constants of a splat at pixel row `py`: (dy, b·dy, ½c·dy²) with
/// `dy = mean_y − (py + 0.5)`.
#[inline(always)]
pub(crate) fn row_consts<F: Real>(s: &Splat2D<F>, py: usize) -> (F, F, F) {
    let half = F::lit(0.5);
    let dy = s.mean[1] - (F::from_i32(py as i32) + half);
    (dy, s.conic[1] * dy, half * s.conic[2] * dy * dy)
}

/// Incremental evaluation of one splat along a row, column by column: `e^{−σ}` at the
/// next column is `e^{−σ}·e^{−Δ}` with `Δ = σ(dx − 1) − σ(dx) = −a·dx + ½a − b·dy`, and Δ
/// grows by `a` per column, so a row costs two exps instead of one per pixel (σ itself is
/// still evaluated exactly for the accept test). Relative drift over a ≤ 16-pixel tile row
/// is ~1e-6 in f32. Forward and backward step it identically, so they agree bit for bit.
pub(crate) struct RowEval<F> {
    dx: F,
    e: F,
    r: F,
    q: F,
    half_a: F,
    bdy: F,
    cdy: F,
    o: F,
    cut: F,
}

impl<F: Real> RowEval<F> {
    /// Starts at column `sx0`; `q = e^{−a}` is per splat.
    #[inline(always)]
    pub(crate) fn new(s: &Splat2D<F>, rc: (F, F, F), sx0: usize, q: F) -> Self {
        let half = F::lit(0.5);
        let a = s.conic[0];
        let dx = s.mean[0] - (F::from_i32(sx0 as i32) + half);
        let half_a = half * a;
        let sigma = half_a * dx * dx + rc.1 * dx + rc.2;
        let lo = if sigma > F::zero() { sigma } else { F::zero() };
        let e = lo.exp_neg_sigma();
        let delta = half_a - a * dx - rc.1;
        Self {
            dx,
            e,
            r: (-delta).exp_fast(),
            q,
            half_a,
            bdy: rc.1,
            cdy: rc.2,
            o: s.opacity,
            cut: s.sigma_cut,
        }
    }

    /// (raw α = o·e^{−σ}, dx, σ ∈ [0, cut]) at the current column, then steps right.
    #[inline(always)]
    pub(crate) fn step(&mut self) -> (F, F, bool) {
        let dx = self.dx;
        let sigma = self.half_a * dx * dx + self.bdy * dx + self.cdy;
        let ok = sigma >= F::zero() && sigma <= self.cut;
        let out = (self.o * self.e, dx, ok);
        self.e *= self.r;
        self.r *= self.q;
        self.dx -= F::one();
        out
    }
}

impl<F: Real> RowEval<F> {
    /// As `new`, from the values `e = e^{−σ}` and `r = e^{−Δ}` at column `x0 ≤ sx0` of the
    /// same row (a `RowWalker`'s), stepped to `sx0` by the same recurrence.
    #[inline(always)]
    pub(crate) fn from_start(
        s: &Splat2D<F>,
        rc: (F, F, F),
        (x0, sx0): (usize, usize),
        (mut e, mut r): (F, F),
        q: F,
    ) -> Self {
        for _ in x0..sx0 {
            e *= r;
            r *= q;
        }
        let half = F::lit(0.5);
        Self {
            dx: s.mean[0] - (F::from_i32(sx0 as i32) + half),
            e,
            r,
            q,
            half_a: half * s.conic[0],
            bdy: rc.1,
            cdy: rc.2,
            o: s.opacity,
            cut: s.sigma_cut,
        }
    }
}

/// σ at a row's start column above which `RowWalker` does not step that row (e^{−60} ≈
/// 9e-27 is still a normal f32 with full precision; beyond ~87 it would not be).
const WALK_MAX_SIGMA: f64 = 60.0;

/// The rows of one splat over one tile, stepped row to row at the fixed column `x0` (the
/// splat's first column in the tile): σ is quadratic in dy, so e^{−σ} at (x0, next row) is
/// this row's times `ry = e^{−Δy}`, `Δy = ½c − c·dy − b·dx` grows by c per row (ry ×= e^{−c}),
/// and the column ratio r = e^{−Δx} of `RowEval` grows by e^{−b} per row. A row then costs
/// no exp (`RowEval::new` costs two) plus one step per column from x0 to its span start.
/// σ along the x0 column is convex in the row, so the walk starts at the first row with
/// σ ≤ `WALK_MAX_SIGMA` and, once σ exceeds it again, every later row starts afresh
/// (`RowEval::new`). Drift: O(k²) ulps after k stepped rows, hence the resynchronisation
/// (`Real::WALK_RESYNC_ROWS`). Forward and backward walk the same rows in the same order, so
/// they stay bit for bit equal.
pub(crate) struct RowWalker<F> {
    x0: usize,
    pub q: F,
    qb: F,
    qc: F,
    e: F,
    r: F,
    ry: F,
    /// 0: not started, 1: walking, 2: done (σ passed the bound after its minimum).
    phase: u8,
    /// Rows stepped since the last exact start. After `Real::WALK_RESYNC_ROWS` the start
    /// values are recomputed: the error of the stepped factors compounds quadratically
    /// with the rows (never resynchronised, the GPU-parity ω gradients of a Full scene
    /// moved to 1e-3 relative, ≤ 1e-4 before the walk; every 8 rows, 5e-5).
    stepped: u8,
}

impl<F: Real> RowWalker<F> {
    #[inline(always)]
    pub(crate) fn new(s: &Splat2D<F>, x0: usize) -> Self {
        Self {
            x0,
            q: (-s.conic[0]).exp_fast(),
            qb: (-s.conic[1]).exp_fast(),
            qc: (-s.conic[2]).exp_fast(),
            e: F::zero(),
            r: F::zero(),
            ry: F::zero(),
            phase: 0,
            stepped: 0,
        }
    }

    /// The `RowEval` of the row with constants `rc` from its span start `sx0`; call it for
    /// every row of the tile in order (also rows whose span is then skipped: use
    /// `skip_row`), so the walk stays in step.
    #[inline(always)]
    pub(crate) fn row(&mut self, s: &Splat2D<F>, rc: (F, F, F), sx0: usize) -> RowEval<F> {
        match self.advance(s, rc) {
            Some(start) => RowEval::from_start(s, rc, (self.x0, sx0), start, self.q),
            None => RowEval::new(s, rc, sx0, self.q),
        }
    }

    /// Moves past a row without evaluating it.
    #[inline(always)]
    pub(crate) fn skip_row(&mut self, s: &Splat2D<F>, rc: (F, F, F)) {
        let _ = self.advance(s, rc);
    }

    /// (e, r) at (x0, this row) when walking, then steps to the next row.
    #[inline(always)]
    fn advance(&mut self, s: &Splat2D<F>, rc: (F, F, F)) -> Option<(F, F)> {
        if self.phase == 2 {
            return None;
        }
        let half = F::lit(0.5);
        let [a, b, c] = s.conic;
        let dx = s.mean[0] - (F::from_i32(self.x0 as i32) + half);
        let sigma = half * a * dx * dx + rc.1 * dx + rc.2;
        let inside = sigma <= F::lit(WALK_MAX_SIGMA);
        if self.phase == 1 && self.stepped >= F::WALK_RESYNC_ROWS {
            self.phase = 0;
        }
        if self.phase == 0 {
            if !inside {
                return None;
            }
            self.stepped = 0;
            let lo = if sigma > F::zero() { sigma } else { F::zero() };
            self.e = lo.exp_neg_sigma();
            self.r = (-(half * a - a * dx - rc.1)).exp_fast();
            self.ry = (-(half * c - c * rc.0 - b * dx)).exp_fast();
            self.phase = 1;
        } else if !inside {
            self.phase = 2;
            return None;
        }
        let out = (self.e, self.r);
        self.stepped += 1;
        self.e *= self.ry;
        self.ry *= self.qc;
        self.r *= self.qb;
        Some(out)
    }
}

/// Per-splat constants of `SpanConsts::span` (hoisted out of the row loop: the division
/// and the degenerate-conic test are per splat, not per row).
#[derive(Clone, Copy)]
pub(crate) struct SpanConsts<F> {
    /// ½a (the dx² coefficient).
    qa: F,
    /// ½/qa = 1/a.
    inv: F,
    /// qa is NaN or ≤ 0: no bound, the whole box row is visited.
    unbounded: bool,
    mean_x: F,
    half_c: F,
    b: F,
    cut: F,
}

impl<F: Real> SpanConsts<F> {
    #[inline(always)]
    pub(crate) fn new(s: &Splat2D<F>) -> Self {
        let half = F::lit(0.5);
        let qa = half * s.conic[0];
        Self {
            qa,
            inv: half / qa,
            unbounded: qa.is_nan() || qa <= F::zero(),
            mean_x: s.mean[0],
            half_c: half * s.conic[2],
            b: s.conic[1],
            cut: s.sigma_cut,
        }
    }

    /// The columns of a row with `dy = mean_y − (py + 0.5)` (clipped to `[lo, hi]`)
    /// where the splat's σ can be ≤ its `sigma_cut`: the roots of
    /// `½a·dx² + b·dy·dx + ½c·dy² = cut` in `dx = mean_x − x`, rounded outward
    /// (floor/ceil) so rounding cannot drop a pixel. Only a loop bound: every pixel inside
    /// still gets the exact per-pixel test, and pixels outside have σ > cut, hence
    /// α < 1/255 and would be skipped. Forward and backward call it with the same inputs,
    /// so they visit the same pixels.
    #[inline(always)]
    pub(crate) fn span(&self, dy: F, lo: usize, hi: usize) -> Option<(usize, usize)> {
        let half = F::lit(0.5);
        if self.unbounded {
            return Some((lo, hi));
        }
        let qb = self.b * dy;
        let qc = self.half_c * dy * dy - self.cut;
        let disc = qb * qb - F::lit(4.0) * self.qa * qc;
        if disc < F::zero() {
            return None;
        }
        let sq = disc.sqrt();
        let r1 = (-qb - sq) * self.inv;
        let r2 = (-qb + sq) * self.inv;
        // x + 0.5 = mean − dx, dx ∈ [r1, r2]; floor/ceil by casts (no libm calls). Clamping
        // to [lo, hi] first (integers, so floor/ceil commute with it) keeps the casts in i32
        // range: a 32-bit truncation is cheaper than the saturating f64 → usize cast.
        let (lo_f, hi_f) = (lo as f64, hi as f64);
        let xmin = (self.mean_x - r2 - half).as_f64();
        let xmax = (self.mean_x - r1 - half).as_f64();
        if !(xmax >= lo_f && xmin <= hi_f) {
            return None;
        }
        // floor(max(xmin, lo)): non-negative, so truncation is floor.
        let x0 = xmin.max(lo_f) as i32 as usize;
        // ceil(min(xmax, hi)).
        let xm = xmax.min(hi_f);
        let t = xm as i32;
        let x1 = if (t as f64) < xm {
            t.wrapping_add(1)
        } else {
            t
        } as usize;
        Some((x0, x1.min(hi)))
    }
}

impl<F: Real> CpuBackend<F> {
    pub(crate) fn forward_impl(
        &mut self,
        model: &Gaussians<F>,
        camera: &PinholeCamera,
        t: f64,
        opts: &RenderOptions<F>,
    ) -> Result<(), SplatError> {
        super::check_render_inputs(model, camera, t, opts)?;
        let fd = model.appearance.feature_dim();
        let cam = Cam::<F>::from_pinhole_clamped(camera, opts.jacobian_clamp_of.as_ref());
        let (w, h) = (cam.width, cam.height);
        let n = model.len();
        let tf = F::lit(t);
        let st = &mut self.st;
        st.valid = false;
        st.cam = Some(cam);
        st.t = tf;
        st.n = n;
        st.appearance = Some(model.appearance);
        st.ray_origin = model.ray_origin_input;
        st.detach_dt = opts.detach_dt;
        st.background.clear();
        st.background.extend_from_slice(&opts.background);
        st.background.resize(fd, F::zero());

        // 1. Projection (parallel over Gaussians).
        let t0 = Instant::now();
        st.splats.resize(n, Splat2D::default());
        st.visible.resize(n, false);
        st.bbox.resize(n, [0; 4]);
        st.feats.resize(n * fd, F::zero());
        st.splats
            .par_iter_mut()
            .zip(st.visible.par_iter_mut())
            .zip(st.bbox.par_iter_mut())
            .zip(st.feats.par_chunks_mut(fd.max(1)))
            .enumerate()
            .with_min_len(PAR_MIN_GAUSSIANS)
            .for_each(|(i, (((s, vis), bb), f))| {
                *vis = false;
                if let Some(p) = project_one(model, i, &cam, tf) {
                    if let Some(b) = pixel_box(&p, w, h) {
                        features_at(model, i, tf, f);
                        // Non-finite features would poison every pixel they touch: cull.
                        if f.iter().all(|v| v.is_finite()) {
                            *s = p;
                            *bb = b;
                            *vis = true;
                        }
                    }
                }
            });
        let projection_ms = t0.elapsed().as_secs_f64() * 1e3;

        // 2. Binning: count per tile, prefix sum, scatter, sort each tile by depth.
        let t1 = Instant::now();
        let tiles_x = w.div_ceil(TILE_SIZE);
        let tiles_y = h.div_ceil(TILE_SIZE);
        let n_tiles = tiles_x * tiles_y;
        st.tile_offsets.clear();
        st.tile_offsets.resize(n_tiles + 1, 0);
        let visible = bin_intersections(st, tiles_x, n_tiles);
        let n_isect = st.tile_offsets[n_tiles];
        st.isect.resize(n_isect, 0);
        st.isect
            .par_iter_mut()
            .zip(st.keys.par_iter())
            .with_min_len(PAR_MIN_GAUSSIANS)
            .for_each(|(d, k)| *d = (*k & 0xFFFF_FFFF) as u32);
        // Gather per-intersection copies (independent loads, parallel).
        st.p_splats.resize(n_isect, Splat2D::default());
        st.p_bbox.resize(n_isect, [0; 4]);
        st.p_feats.resize(n_isect * fd, F::zero());
        {
            let (splats, bbox, feats, isect) = (&st.splats, &st.bbox, &st.feats, &st.isect);
            st.p_splats
                .par_iter_mut()
                .zip(st.p_bbox.par_iter_mut())
                .zip(st.p_feats.par_chunks_mut(fd))
                .zip(isect.par_iter())
                .with_min_len(PAR_MIN_GAUSSIANS)
                .for_each(|(((ps, pb), pf), &gid)| {
                    let g = gid as usize;
                    *ps = splats[g];
                    *pb = bbox[g];
                    pf.copy_from_slice(&feats[g * fd..(g + 1) * fd]);
                });
        }
        let sort_ms = t1.elapsed().as_secs_f64() * 1e3;

        // 3. Blend, one tile row per task.
        let t2 = Instant::now();
        let ch = fd + 1;
        st.accum.clear();
        st.accum.resize(w * h * ch, F::zero());
        st.t_final.clear();
        st.t_final.resize(w * h, F::one());
        st.n_contrib.clear();
        st.n_contrib.resize(w * h, 0);
        let rows = TILE_SIZE * w;
        let splats = &st.p_splats;
        let bbox = &st.p_bbox;
        let feats = &st.p_feats;
        let isect = &st.isect;
        let offs = &st.tile_offsets;
        let bg = &st.background;
        let evals: u64 = st
            .accum
            .par_chunks_mut(rows * ch)
            .zip(st.t_final.par_chunks_mut(rows))
            .zip(st.n_contrib.par_chunks_mut(rows))
            .enumerate()
            .map(|(ty, ((acc, tr), nc))| {
                let mut evals = 0u64;
                for tx in 0..tiles_x {
                    let tile = ty * tiles_x + tx;
                    let (a, b) = (offs[tile], offs[tile + 1]);
                    let list = &isect[a..b];
                    let args = (
                        list,
                        &splats[a..b],
                        &bbox[a..b],
                        &feats[a * fd..b * fd],
                        tx,
                        ty,
                        w,
                        h,
                    );
                    evals += match fd {
                        3 => blend_tile::<F, 3, 4>(args, acc, tr, nc),
                        _ => blend_tile::<F, 9, 10>(args, acc, tr, nc),
                    };
                }
                // Background and final layout for this strip.
                for (p, trp) in tr.iter().enumerate() {
                    for c in 0..fd {
                        acc[p * ch + c] += *trp * bg[c];
                    }
                }
                evals
            })
            .sum();
        let blend_ms = t2.elapsed().as_secs_f64() * 1e3;

        // 4. Outputs (Full: decode per pixel).
        let t3 = Instant::now();
        let out = &mut self.out;
        out.width = w;
        out.height = h;
        out.color.resize(w * h * 3, F::zero());
        out.alpha.resize(w * h, F::zero());
        out.depth.resize(w * h, F::zero());
        let acc = &st.accum;
        let appearance = model.appearance;
        let origin = model.ray_origin_input.then_some(cam.centre);
        out.color
            .par_chunks_mut(w * 3)
            .zip(out.alpha.par_chunks_mut(w))
            .zip(out.depth.par_chunks_mut(w))
            .enumerate()
            .with_min_len(PAR_MIN_PIXELS.div_ceil(w.max(1)))
            .for_each(|(y, ((col, al), de))| {
                for x in 0..w {
                    let p = y * w + x;
                    let a = &acc[p * ch..(p + 1) * ch];
                    match appearance {
                        Appearance::Lite => col[3 * x..3 * x + 3].copy_from_slice(&a[..3]),
                        Appearance::Full => {
                            let dir = cam.ray_dir(x, y);
                            decoder::decode(
                                &model.mlp,
                                &a[..9],
                                &dir,
                                origin.as_ref(),
                                &mut col[3 * x..3 * x + 3],
                            );
                        }
                    }
                    al[x] = F::one() - st.t_final[p];
                    de[x] = a[fd];
                }
            });
        out.radii.clear();
        out.radii.extend((0..n).map(|i| {
            if st.visible[i] {
                st.splats[i].radius[0].max(st.splats[i].radius[1]).max(0) as u32
            } else {
                0
            }
        }));
        out.stats = super::backend::RenderStats {
            projection_ms,
            sort_ms,
            blend_ms,
            decode_ms: t3.elapsed().as_secs_f64() * 1e3,
            visible,
            intersections: n_isect,
            gaussian_pixel_evals: evals,
        };
        self.totals.add_forward(&out.stats);
        st.valid = true;
        Ok(())
    }
}

/// Gaussians per binning chunk: each chunk counts and scatters its own Gaussians, so the
/// two passes run in parallel while each tile still receives its keys in Gaussian order.
const BIN_CHUNK: usize = 8192;

/// Tile binning: the CSR `tile_offsets` (n_tiles + 1) and, per tile, the sorted keys
/// `depth_bits << 32 | gaussian id` of every visible Gaussian whose pixel box touches it.
/// Returns the number of visible Gaussians.
///
/// Parallel counting sort: chunks of `BIN_CHUNK` Gaussians histogram their tiles in
/// parallel; a serial prefix sum over (tile, chunk) gives every chunk a private write range
/// inside each tile; the chunks scatter in parallel (relaxed atomic stores into disjoint
/// slots — safe code, no contention, plain moves on x86); each tile is then copied out and
/// sorted in parallel. Keys are unique per tile (the id), so the result is independent of
/// the thread count and equal to a serial counting sort.
fn bin_intersections<F: Real>(st: &mut FwdState<F>, tiles_x: usize, n_tiles: usize) -> usize {
    let FwdState {
        visible,
        bbox,
        splats,
        tile_offsets,
        keys,
        bin_slots: slots,
        ..
    } = st;
    let (visible, bbox, splats) = (&visible[..], &bbox[..], &splats[..]);
    use std::sync::atomic::{AtomicU64, Ordering};
    let n = visible.len();
    let n_chunks = n.div_ceil(BIN_CHUNK).max(1);
    // Calls `visit(tile)` for every tile Gaussian i's pixel box touches (plain nested
    // loops: an iterator adapter here cost ~2× the instructions).
    let for_tiles = |i: usize, visit: &mut dyn FnMut(usize)| {
        let [x0, y0, x1, y1] = bbox[i];
        let (tx0, tx1) = (x0 as usize / TILE_SIZE, x1 as usize / TILE_SIZE);
        let (ty0, ty1) = (y0 as usize / TILE_SIZE, y1 as usize / TILE_SIZE);
        for ty in ty0..=ty1 {
            let row = ty * tiles_x;
            for tx in tx0..=tx1 {
                visit(row + tx);
            }
        }
    };
    // 1. Per-chunk tile histograms (parallel) and visible counts.
    let hists: Vec<(Vec<u32>, usize)> = (0..n_chunks)
        .into_par_iter()
        .map(|c| {
            let mut h = vec![0u32; n_tiles];
            let mut vis = 0usize;
            let start = c * BIN_CHUNK;
            let end = (start + BIN_CHUNK).min(n);
            for (i, &v) in visible[start..end].iter().enumerate() {
                if v {
                    vis += 1;
                    for_tiles(start + i, &mut |tile| h[tile] += 1);
                }
            }
            (h, vis)
        })
        .collect();
    // 2. Prefix sum over (tile, chunk): chunk c's slots in tile k start at cursor[c][k].
    tile_offsets.clear();
    tile_offsets.resize(n_tiles + 1, 0);
    let mut cursors: Vec<Vec<usize>> = vec![vec![0; n_tiles]; n_chunks];
    let mut total = 0usize;
    for k in 0..n_tiles {
        tile_offsets[k] = total;
        for (c, (h, _)) in hists.iter().enumerate() {
            cursors[c][k] = total;
            total += h[k] as usize;
        }
    }
    tile_offsets[n_tiles] = total;
    // 3. Parallel scatter into disjoint slots.
    // Every slot below `total` is written before it is read, so stale values are fine.
    slots.truncate(total);
    slots.resize_with(total, || AtomicU64::new(0));
    let slots = &*slots;
    cursors.par_iter_mut().enumerate().for_each(|(c, cur)| {
        for i in c * BIN_CHUNK..((c + 1) * BIN_CHUNK).min(n) {
            if visible[i] {
                // Depth > 0, so its f32 bit pattern sorts like the value; the id breaks ties.
                let key = ((splats[i].depth.as_f64() as f32).to_bits() as u64) << 32 | i as u64;
                for_tiles(i, &mut |tile| {
                    slots[cur[tile]].store(key, Ordering::Relaxed);
                    cur[tile] += 1;
                });
            }
        }
    });
    // 4. Copy out and sort each tile (parallel over tiles).
    keys.clear();
    keys.resize(total, 0);
    let mut parts: Vec<(usize, &mut [u64])> = Vec::with_capacity(n_tiles);
    let mut rest: &mut [u64] = keys;
    for k in 0..n_tiles {
        let (a, b) = rest.split_at_mut(tile_offsets[k + 1] - tile_offsets[k]);
        parts.push((tile_offsets[k], a));
        rest = b;
    }
    parts.into_par_iter().for_each(|(off, s)| {
        for (j, d) in s.iter_mut().enumerate() {
            *d = slots[off + j].load(Ordering::Relaxed);
        }
        s.sort_unstable();
    });
    hists.iter().map(|(_, v)| v).sum()
}

type TileArgs<'a, F> = (
    &'a [u32],
    &'a [Splat2D<F>],
    &'a [[i32; 4]],
    &'a [F],
    usize,
    usize,
    usize,
    usize,
);

/// Blends one tile's depth-sorted splats (FD feature channels, CH = FD + 1 with depth)
/// into tile-local structure-of-arrays state, then writes it to the tile row's strip
/// buffers `acc`, `tr`, `nc` (full width). Returns the number of (splat, pixel)
/// evaluations. The per-pixel body uses selects instead of branches (see `RowEval`) so
/// the row loop can vectorise; the decisions are exactly gsplat's.
fn blend_tile<F: Real, const FD: usize, const CH: usize>(
    (list, splats, bbox, feats, tx, ty, w, h): TileArgs<F>,
    acc: &mut [F],
    tr: &mut [F],
    nc: &mut [u32],
) -> u64 {
    const N: usize = TILE_SIZE * TILE_SIZE;
    let px0 = tx * TILE_SIZE;
    let py0 = ty * TILE_SIZE;
    let px1 = (px0 + TILE_SIZE).min(w) - 1;
    let py1 = (py0 + TILE_SIZE).min(h) - 1;
    let n_pix = (px1 - px0 + 1) * (py1 - py0 + 1);
    let mut done = [false; N];
    // Per tile row, bit x set = pixel x is done: lets a splat skip whole row segments of
    // saturated pixels without evaluating them (they would contribute nothing).
    let mut done_bits = [0u32; TILE_SIZE];
    let mut t_loc = [F::one(); N];
    let mut acc_loc = [[F::zero(); N]; CH];
    let mut last = [0u32; N];
    let mut n_done = 0usize;
    let max_alpha = F::lit(MAX_ALPHA);
    let min_alpha = F::lit(MIN_ALPHA);
    let t_min = F::lit(TRANSMITTANCE_MIN);
    let zero = F::zero();
    let one = F::one();
    let mut evals = 0u64;
    // `splats`, `bbox`, `feats` are this tile's packed copies, in list order.
    for k in 0..list.len() {
        let g = k;
        let s = &splats[g];
        let [bx0, by0, bx1, by1] = bbox[g];
        let x0 = (bx0 as usize).max(px0);
        let x1 = (bx1 as usize).min(px1);
        let y0 = (by0 as usize).max(py0);
        let y1 = (by1 as usize).min(py1);
        let mut f = [zero; CH];
        f[..FD].copy_from_slice(&feats[g * FD..(g + 1) * FD]);
        f[FD] = s.depth;
        let k1 = k as u32 + 1;
        let mut walk = RowWalker::new(s, x0);
        let spc = SpanConsts::new(s);
        for py in y0..=y1 {
            let rc = row_consts(s, py);
            let Some((sx0, sx1)) = spc.span(rc.0, x0, x1) else {
                walk.skip_row(s, rc);
                continue;
            };
            let ry = (py - py0) & (TILE_SIZE - 1);
            // Wrapping shifts: the span is ≤ 16 bits, and the dev profile would otherwise
            // add overflow-check branches per row.
            let len = (sx1 - sx0 + 1) as u32;
            let span_bits =
                (1u64.wrapping_shl(len).wrapping_sub(1)).wrapping_shl((sx0 - px0) as u32) as u32;
            if done_bits[ry] & span_bits == span_bits {
                walk.skip_row(s, rc);
                continue;
            }
            evals += (sx1 + 1 - sx0) as u64;
            let mut re = walk.row(s, rc, sx0);
            let l0 = (py - py0) * TILE_SIZE + (sx0 - px0);
            let l1 = l0 + (sx1 - sx0);
            for li in l0..=l1 {
                let li = li & (N - 1); // in range already; the mask drops bounds checks
                let (raw, _, ok) = re.step();
                let alpha = raw.min(max_alpha);
                let live = ok && alpha >= min_alpha && !done[li];
                let t = t_loc[li];
                let t_next = t * (one - alpha);
                let stop = live && t_next <= t_min;
                let blend = live && !stop;
                let wgt = if blend { alpha * t } else { zero };
                for c in 0..CH {
                    acc_loc[c][li] += f[c] * wgt;
                }
                t_loc[li] = if blend { t_next } else { t };
                last[li] = if blend { k1 } else { last[li] };
                if stop {
                    // Rare (once per pixel), so a predictable branch.
                    done[li] = true;
                    done_bits[ry] |= 1 << (li & (TILE_SIZE - 1));
                    n_done += 1;
                }
            }
        }
        if n_done == n_pix {
            break;
        }
    }
    for py in py0..=py1 {
        for px in px0..=px1 {
            let li = (py - py0) * TILE_SIZE + (px - px0);
            let p = (py - py0) * w + px;
            for c in 0..CH {
                acc[p * CH + c] = acc_loc[c][li];
            }
            tr[p] = t_loc[li];
            nc[p] = last[li];
        }
    }
    evals
}
