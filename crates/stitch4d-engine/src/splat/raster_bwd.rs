//! Owns the CPU backward pass: per-pixel decoder backward (Full), per-tile rasterizer
//! backward, the reduction of per-intersection gradients to per-Gaussian splat gradients,
//! and the projection / time-chain backward into every parameter group.
//!
//! Rasterizer backward (gsplat `RasterizeToPixels3DGSBwd.cu`, replayed front to back as in
//! brush): for splat i at a pixel with transmittance `T_i` before it and output `C`,
//! - `∂C_c/∂c_i = α_i·T_i` (colour/feature channels and the depth channel `z_i`),
//! - `∂C_c/∂α_i = c_i·T_i − R_c/(1 − α_i)`, where `R_c = C_c − Σ_{j≤i} c_j·α_j·T_j` is
//!   everything behind i including `T_final·bg_c`,
//! - `∂alpha/∂α_i = T_final/(1 − α_i)`,
//! - unless α was clamped to 0.99: `∂α/∂o = e^{−σ}`, `∂α/∂σ = −α`,
//!   `∂σ/∂conic = (½dx², dx·dy, ½dy²)`, `∂σ/∂mean = (a·dx + b·dy, b·dx + c·dy)`.
//!
//! Race freedom: every (tile, splat) intersection owns one gradient row; tiles run in
//! parallel, then rows are summed per Gaussian in a fixed order, so results do not depend
//! on the thread count.

use super::backend::{BackwardTimings, CpuBackend, PixelGrads, ViewStats};
use super::consts::*;
use super::decoder;
use super::model::{Appearance, Gaussians, Gradients};
use super::project::{backward_one, GaussGrad, Splat2D, Splat2DGrad};
use super::raster_fwd::{row_consts, RowWalker, SpanConsts, PAR_MIN_GAUSSIANS};
use super::{Real, SplatError};
use rayon::prelude::*;
use std::time::Instant;

impl<F: Real> CpuBackend<F> {
    pub(crate) fn backward_impl(
        &mut self,
        model: &Gaussians<F>,
        up: &PixelGrads<F>,
        grads: &mut Gradients<F>,
    ) -> Result<ViewStats<F>, SplatError> {
        let st = &self.st;
        let Some(cam) = st.cam else {
            return Err(SplatError::NoForward("no forward pass yet".into()));
        };
        if !st.valid
            || st.n != model.len()
            || st.appearance != Some(model.appearance)
            || st.ray_origin != model.ray_origin_input
        {
            return Err(SplatError::NoForward(format!(
                "last forward had {} Gaussians ({:?}), backward got {} ({:?})",
                st.n,
                st.appearance,
                model.len(),
                model.appearance
            )));
        }
        let (w, h) = (cam.width, cam.height);
        let np = w * h;
        super::check_backward_inputs(model, up, grads, np)?;
        let fd = model.appearance.feature_dim();
        let ch = fd + 1;
        let n = model.len();
        let bw = &mut self.bw;
        let clock = Instant::now();
        let lap = || clock.elapsed().as_secs_f64() * 1e3;
        let mut timings = BackwardTimings::default();

        // 1. Per-pixel gradients of the blended channels (decoder backward for Full).
        bw.v_feat_pix.clear();
        bw.v_feat_pix.resize(np * fd, F::zero());
        bw.v_alpha_pix.clear();
        match up.alpha {
            Some(a) => bw.v_alpha_pix.extend_from_slice(a),
            None => bw.v_alpha_pix.resize(np, F::zero()),
        }
        bw.v_depth_pix.clear();
        match up.depth {
            Some(d) => bw.v_depth_pix.extend_from_slice(d),
            None => bw.v_depth_pix.resize(np, F::zero()),
        }
        match model.appearance {
            Appearance::Lite => bw.v_feat_pix.copy_from_slice(up.color),
            Appearance::Full => {
                let origin = model.ray_origin_input.then_some(cam.centre);
                let acc = &st.accum;
                let nw = model.mlp.len();
                let per_row = bw
                    .v_feat_pix
                    .par_chunks_mut(w * fd)
                    .enumerate()
                    .map(|(y, vrow)| {
                        let mut vw = vec![F::zero(); nw];
                        for x in 0..w {
                            let p = y * w + x;
                            let dir = cam.ray_dir(x, y);
                            decoder::decode_backward(
                                &model.mlp,
                                &acc[p * ch..p * ch + 9],
                                &dir,
                                origin.as_ref(),
                                &up.color[3 * p..3 * p + 3],
                                &mut vrow[x * 9..x * 9 + 9],
                                &mut vw,
                            );
                        }
                        vw
                    })
                    .collect::<Vec<_>>();
                // Sum the per-row partials in row order: bit-identical for any thread count.
                let mut v_mlp = vec![F::zero(); nw];
                for part in &per_row {
                    for (x, y) in v_mlp.iter_mut().zip(part) {
                        *x += *y;
                    }
                }
                for (g, v) in grads.mlp.iter_mut().zip(&v_mlp) {
                    *g += *v;
                }
            }
        }

        timings.pixel_ms = lap();

        // 2. Per-tile rasterizer backward into per-intersection rows.
        let k_row = 7 + fd;
        let tiles_x = w.div_ceil(TILE_SIZE);
        let tiles_y = h.div_ceil(TILE_SIZE);
        let n_tiles = tiles_x * tiles_y;
        let n_isect = st.isect.len();
        bw.isect_grads.clear();
        bw.isect_grads.resize(n_isect * k_row, F::zero());
        {
            let mut slices: Vec<(usize, &mut [F])> = Vec::with_capacity(n_tiles);
            let mut rest: &mut [F] = &mut bw.isect_grads;
            for k in 0..n_tiles {
                let len = (st.tile_offsets[k + 1] - st.tile_offsets[k]) * k_row;
                let (a, b) = rest.split_at_mut(len);
                slices.push((k, a));
                rest = b;
            }
            let ctx = TileCtx {
                splats: &st.p_splats,
                bbox: &st.p_bbox,
                feats: &st.p_feats,
                w,
                h,
                accum: &st.accum,
                t_final: &st.t_final,
                n_contrib: &st.n_contrib,
                v_feat: &bw.v_feat_pix,
                v_alpha: &bw.v_alpha_pix,
                v_depth: &bw.v_depth_pix,
            };
            let isect = &st.isect;
            let offs = &st.tile_offsets;
            let tile_list = |tile: usize| (offs[tile], &isect[offs[tile]..offs[tile + 1]]);
            match fd {
                3 => {
                    slices
                        .into_par_iter()
                        .for_each_init(Scratch::<F, 4>::new, |sc, (tile, out)| {
                            let (tx, ty) = (tile % tiles_x, tile / tiles_x);
                            backward_tile::<F, 3, 4>(&ctx, tile_list(tile), tx, ty, sc, out)
                        })
                }
                _ => slices.into_par_iter().for_each_init(
                    Scratch::<F, 10>::new,
                    |sc, (tile, out)| {
                        let (tx, ty) = (tile % tiles_x, tile / tiles_x);
                        backward_tile::<F, 9, 10>(&ctx, tile_list(tile), tx, ty, sc, out)
                    },
                ),
            }
        }

        timings.raster_ms = lap() - timings.pixel_ms;

        // 3. Sum intersection rows per Gaussian (fixed order: deterministic).
        bw.splat_grads.clear();
        bw.splat_grads.resize(n, Splat2DGrad::default());
        bw.feat_grads.clear();
        bw.feat_grads.resize(n * fd, F::zero());
        for (row, &gid) in bw.isect_grads.chunks_exact(k_row).zip(&st.isect) {
            let g = gid as usize;
            let sg = &mut bw.splat_grads[g];
            sg.mean[0] += row[0];
            sg.mean[1] += row[1];
            sg.conic[0] += row[2];
            sg.conic[1] += row[3];
            sg.conic[2] += row[4];
            sg.opacity += row[5];
            sg.depth += row[6];
            for (d, s) in bw.feat_grads[g * fd..(g + 1) * fd]
                .iter_mut()
                .zip(&row[7..])
            {
                *d += *s;
            }
        }

        let t3 = lap();
        timings.reduce_ms = t3 - timings.raster_ms - timings.pixel_ms;

        // 4. Projection and time backward per visible Gaussian (parallel), then
        // accumulated in Gaussian order. Only the visible ones: a small view sees a
        // fraction of the model, and the others have no gradient to add.
        let t = st.t;
        let detach = st.detach_dt;
        let visible = &st.visible;
        bw.visible_ids.clear();
        bw.visible_ids
            .extend((0..n).filter(|&i| visible[i]).map(|i| i as u32));
        bw.param_grads.clear();
        bw.param_grads
            .resize(bw.visible_ids.len(), GaussGrad::default());
        let sg = &bw.splat_grads;
        let fg = &bw.feat_grads;
        bw.param_grads
            .par_iter_mut()
            .zip(bw.visible_ids.par_iter())
            .with_min_len(PAR_MIN_GAUSSIANS / 4)
            .for_each(|(out, &i)| {
                let i = i as usize;
                backward_one(
                    model,
                    i,
                    &cam,
                    t,
                    &sg[i],
                    &fg[i * fd..(i + 1) * fd],
                    detach,
                    out,
                );
            });
        for (pg, &i) in bw.param_grads.iter().zip(&bw.visible_ids) {
            pg.add_to(grads, i as usize);
        }
        let mean2d_grad_norm = sg
            .iter()
            .zip(visible)
            .map(|(s, &v)| {
                if v {
                    (s.mean[0] * s.mean[0] + s.mean[1] * s.mean[1]).sqrt()
                } else {
                    F::zero()
                }
            })
            .collect();
        timings.project_ms = lap() - t3;
        self.bw_timings = timings;
        self.totals.add_backward(&timings);
        Ok(ViewStats { mean2d_grad_norm })
    }
}

/// Read-only inputs shared by all tiles in the backward pass.
struct TileCtx<'a, F> {
    splats: &'a [Splat2D<F>],
    bbox: &'a [[i32; 4]],
    feats: &'a [F],
    w: usize,
    h: usize,
    accum: &'a [F],
    t_final: &'a [F],
    n_contrib: &'a [u32],
    v_feat: &'a [F],
    v_alpha: &'a [F],
    v_depth: &'a [F],
}

/// Per-thread tile-local copies of the per-pixel inputs (contiguous, small).
///
/// Instead of the per-channel "colour behind" of gsplat, each pixel keeps two scalars:
/// `s_out = Σ_c v_c·C_c` (fixed) and the running `s_acc = Σ_c v_c·Σ_{j≤i} c_j α_j T_j`, so
/// `Σ_c v_c·R_c = s_out − s_acc` and the α gradient costs one dot product per splat-pixel:
/// `∂L/∂α_i = T_i·D − (s_out − s_acc)/(1 − α_i) + v_A·T_final/(1 − α_i)` with
/// `D = Σ_c v_c c_i` and `s_acc` already including splat i.
/// Pixels per tile; tile-local indices are masked with `N − 1` so the compiler can drop
/// bounds checks in the hot loops.
const N: usize = TILE_SIZE * TILE_SIZE;
const _: () = assert!(N.is_power_of_two());

struct Scratch<F, const CH: usize> {
    t: [F; N],
    s_acc: [F; N],
    s_out: [F; N],
    v_out: [[F; CH]; N],
    v_at: [F; N],
    nc: [u32; N],
}

impl<F: Real, const CH: usize> Scratch<F, CH> {
    fn new() -> Box<Self> {
        Box::new(Self {
            t: [F::one(); N],
            s_acc: [F::zero(); N],
            s_out: [F::zero(); N],
            v_out: [[F::zero(); CH]; N],
            v_at: [F::zero(); N],
            nc: [0; N],
        })
    }
}

/// Backward of one tile: replays the blend front to back, writing one gradient row
/// `[mean(2), conic(3), opacity, depth, features(FD)]` per splat of the tile list.
fn backward_tile<F: Real, const FD: usize, const CH: usize>(
    c: &TileCtx<F>,
    (off, list): (usize, &[u32]),
    tx: usize,
    ty: usize,
    sc: &mut Box<Scratch<F, CH>>,
    out: &mut [F],
) {
    let k_row = 7 + FD;
    let px0 = tx * TILE_SIZE;
    let py0 = ty * TILE_SIZE;
    let px1 = (px0 + TILE_SIZE).min(c.w) - 1;
    let py1 = (py0 + TILE_SIZE).min(c.h) - 1;
    let mut max_nc = 0u32;
    for py in py0..=py1 {
        for px in px0..=px1 {
            let p = py * c.w + px;
            let li = ((py - py0) * TILE_SIZE + (px - px0)) & (N - 1);
            sc.t[li] = F::one();
            sc.s_acc[li] = F::zero();
            let v = &mut sc.v_out[li];
            v[..FD].copy_from_slice(&c.v_feat[p * FD..(p + 1) * FD]);
            v[FD] = c.v_depth[p];
            let o = &c.accum[p * CH..(p + 1) * CH];
            sc.s_out[li] = (0..CH).map(|k| v[k] * o[k]).sum::<F>();
            sc.v_at[li] = c.v_alpha[p] * c.t_final[p];
            sc.nc[li] = c.n_contrib[p];
            max_nc = max_nc.max(c.n_contrib[p]);
        }
    }
    let max_alpha = F::lit(MAX_ALPHA);
    let min_alpha = F::lit(MIN_ALPHA);
    let half = F::lit(0.5);
    let one = F::one();
    // Packed per-intersection data: entry `off + k` is the k-th splat of this tile.
    for k in 0..list.len().min(max_nc as usize) {
        let g = off + k;
        let s = &c.splats[g];
        let mut f = [F::zero(); CH];
        f[..FD].copy_from_slice(&c.feats[g * FD..(g + 1) * FD]);
        f[FD] = s.depth;
        let [bx0, by0, bx1, by1] = c.bbox[g];
        let x0 = (bx0 as usize).max(px0);
        let x1 = (bx1 as usize).min(px1);
        let y0 = (by0 as usize).max(py0);
        let y1 = (by1 as usize).min(py1);
        let [ca, cb, cc] = s.conic;
        // Register accumulators: mean(2), conic(3), opacity, channels (CH).
        let mut g_geo = [F::zero(); 6];
        let mut g_ch = [F::zero(); CH];
        let kk = k as u32;
        let inv_o = one / s.opacity;
        // The forward's walk over the same rows (skipped rows included), so the alphas
        // are bit for bit the forward's.
        let mut walk = RowWalker::new(s, x0);
        let spc = SpanConsts::new(s);
        for py in y0..=y1 {
            let rc = row_consts(s, py);
            let Some((sx0, sx1)) = spc.span(rc.0, x0, x1) else {
                walk.skip_row(s, rc);
                continue;
            };
            let dy = rc.0;
            let mut re = walk.row(s, rc, sx0);
            // Tile-local indices of the span, stepped directly (no per-pixel index
            // arithmetic: the dev profile keeps overflow checks on every `*` and `+`).
            let l0 = (py - py0) * TILE_SIZE + (sx0 - px0);
            for li in l0..=l0 + (sx1 - sx0) {
                let li = li & (N - 1); // in range already; the mask drops bounds checks
                                       // Step before any `continue` so the row state stays in sync with forward.
                let (raw, dx, ok) = re.step();
                if kk >= sc.nc[li] {
                    continue;
                }
                let alpha = raw.min(max_alpha);
                if !(ok && alpha >= min_alpha) {
                    continue;
                }
                let t = sc.t[li];
                let wgt = alpha * t;
                let ra = one / (one - alpha);
                let vo = &sc.v_out[li];
                let mut d = F::zero();
                for ci in 0..CH {
                    d += vo[ci] * f[ci];
                    g_ch[ci] += wgt * vo[ci];
                }
                let s_acc = sc.s_acc[li] + wgt * d;
                sc.s_acc[li] = s_acc;
                let v_a = t * d + (sc.v_at[li] - (sc.s_out[li] - s_acc)) * ra;
                sc.t[li] = t * (one - alpha);
                if raw <= max_alpha {
                    let v_sigma = -alpha * v_a;
                    g_geo[0] += v_sigma * (ca * dx + cb * dy);
                    g_geo[1] += v_sigma * (cb * dx + cc * dy);
                    g_geo[2] += half * dx * dx * v_sigma;
                    g_geo[3] += dx * dy * v_sigma;
                    g_geo[4] += half * dy * dy * v_sigma;
                    g_geo[5] += raw * inv_o * v_a;
                }
            }
        }
        let row = &mut out[k * k_row..(k + 1) * k_row];
        row[..6].copy_from_slice(&g_geo);
        row[6] = g_ch[FD];
        row[7..7 + FD].copy_from_slice(&g_ch[..FD]);
    }
}
