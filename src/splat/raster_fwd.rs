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

use super::backend::{CpuBackend, RenderOptions};
use super::consts::*;
use super::decoder;
use super::model::{Appearance, Gaussians};
use super::project::{features_at, project_one, Cam, Splat2D};
use super::{Real, SplatError};
use crate::geometry::PinholeCamera;
use rayon::prelude::*;
use std::time::Instant;

/// Pixel index range of one splat's box clipped to the image, or `None` when empty.
fn pixel_box(s: &Splat2D<impl Real>, w: usize, h: usize) -> Option<[i32; 4]> {
    let (mx, my) = (s.mean[0].as_f64(), s.mean[1].as_f64());
    let (rx, ry) = (s.radius[0] as f64, s.radius[1] as f64);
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

/// α of a splat at a pixel centre before the 0.99 clamp (`o·e^{−σ}`), or `None` when
/// σ < 0 (not PSD numerically). Shared by forward and backward so both make identical
/// decisions.
#[inline(always)]
pub(crate) fn raw_alpha<F: Real>(s: &Splat2D<F>, px: usize, py: usize) -> Option<(F, F, F)> {
    let half = F::lit(0.5);
    let dx = s.mean[0] - (F::lit(px as f64) + half);
    let dy = s.mean[1] - (F::lit(py as f64) + half);
    let [a, b, c] = s.conic;
    let sigma = half * (a * dx * dx + c * dy * dy) + b * dx * dy;
    // `!(σ ≤ cut)` also rejects NaN.
    if sigma < F::zero() || !(sigma <= s.sigma_cut) {
        return None;
    }
    Some((s.opacity * sigma.exp_neg_sigma(), dx, dy))
}

/// The columns of row `py` (clipped to `[lo, hi]`) where a splat's σ can be ≤ its
/// `sigma_cut`: the roots of `½a·dx² + b·dy·dx + ½c·dy² = cut` in `dx = mean_x − x`, rounded
/// outward (floor/ceil) so rounding cannot drop a pixel. Only a loop bound: every pixel inside still gets the exact
/// per-pixel test, and pixels outside have σ > cut, hence α < 1/255 and would be skipped.
#[inline(always)]
pub(crate) fn row_span<F: Real>(
    s: &Splat2D<F>,
    py: usize,
    lo: usize,
    hi: usize,
) -> Option<(usize, usize)> {
    let half = F::lit(0.5);
    let dy = s.mean[1] - (F::lit(py as f64) + half);
    let [a, b, c] = s.conic;
    let qa = half * a;
    let qb = b * dy;
    let qc = half * c * dy * dy - s.sigma_cut;
    if !(qa > F::zero()) {
        return Some((lo, hi));
    }
    let disc = qb * qb - F::lit(4.0) * qa * qc;
    if disc < F::zero() {
        return None;
    }
    let sq = disc.sqrt();
    let inv = half / qa;
    let r1 = (-qb - sq) * inv;
    let r2 = (-qb + sq) * inv;
    // x + 0.5 = mean − dx, dx ∈ [r1, r2]; floor/ceil by casts (no libm calls).
    let xmin = (s.mean[0] - r2 - half).as_f64();
    let xmax = (s.mean[0] - r1 - half).as_f64();
    if !(xmax >= lo as f64 && xmin <= hi as f64) {
        return None;
    }
    let x0 = if xmin <= lo as f64 { lo } else { xmin as usize };
    let x1 = if xmax >= hi as f64 {
        hi
    } else {
        let t = xmax as usize;
        if (t as f64) < xmax {
            t + 1
        } else {
            t
        }
    };
    Some((x0, x1.min(hi)))
}

impl<F: Real> CpuBackend<F> {
    pub(crate) fn forward_impl(
        &mut self,
        model: &Gaussians<F>,
        camera: &PinholeCamera,
        t: f64,
        opts: &RenderOptions<F>,
    ) -> Result<(), SplatError> {
        camera
            .intrinsics
            .validate()
            .map_err(|e| SplatError::Camera(e.to_string()))?;
        if !t.is_finite() {
            return Err(SplatError::Camera(format!("time {t} is not finite")));
        }
        model.validate()?;
        let fd = model.appearance.feature_dim();
        if !opts.background.is_empty() && opts.background.len() != fd {
            return Err(SplatError::Shape {
                what: "background".into(),
                expected: fd,
                got: opts.background.len(),
            });
        }
        let cam = Cam::<F>::from_pinhole(camera);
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
            .for_each(|(i, (((s, vis), bb), f))| {
                *vis = false;
                if let Some(p) = project_one(model, i, &cam, tf) {
                    if let Some(b) = pixel_box(&p, w, h) {
                        *s = p;
                        *bb = b;
                        *vis = true;
                        features_at(model, i, tf, f);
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
        let mut visible = 0usize;
        for i in 0..n {
            if !st.visible[i] {
                continue;
            }
            visible += 1;
            let [x0, y0, x1, y1] = st.bbox[i];
            for ty in (y0 as usize / TILE_SIZE)..=(y1 as usize / TILE_SIZE) {
                for tx in (x0 as usize / TILE_SIZE)..=(x1 as usize / TILE_SIZE) {
                    st.tile_offsets[ty * tiles_x + tx + 1] += 1;
                }
            }
        }
        for k in 0..n_tiles {
            st.tile_offsets[k + 1] += st.tile_offsets[k];
        }
        let n_isect = st.tile_offsets[n_tiles];
        st.keys.clear();
        st.keys.resize(n_isect, 0);
        {
            let mut cursor: Vec<usize> = st.tile_offsets[..n_tiles].to_vec();
            for i in 0..n {
                if !st.visible[i] {
                    continue;
                }
                // Depth > 0, so its f32 bit pattern sorts like the value; the id breaks ties.
                let key = ((st.splats[i].depth.as_f64() as f32).to_bits() as u64) << 32 | i as u64;
                let [x0, y0, x1, y1] = st.bbox[i];
                for ty in (y0 as usize / TILE_SIZE)..=(y1 as usize / TILE_SIZE) {
                    for tx in (x0 as usize / TILE_SIZE)..=(x1 as usize / TILE_SIZE) {
                        let c = &mut cursor[ty * tiles_x + tx];
                        st.keys[*c] = key;
                        *c += 1;
                    }
                }
            }
        }
        {
            let mut slices: Vec<&mut [u64]> = Vec::with_capacity(n_tiles);
            let mut rest: &mut [u64] = &mut st.keys;
            for k in 0..n_tiles {
                let len = st.tile_offsets[k + 1] - st.tile_offsets[k];
                let (a, b) = rest.split_at_mut(len);
                slices.push(a);
                rest = b;
            }
            slices.into_par_iter().for_each(|s| s.sort_unstable());
        }
        st.isect.clear();
        st.isect
            .extend(st.keys.iter().map(|k| (*k & 0xFFFF_FFFF) as u32));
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
        let splats = &st.splats;
        let bbox = &st.bbox;
        let feats = &st.feats;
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
                    let list = &isect[offs[tile]..offs[tile + 1]];
                    let args = (list, &splats[..], &bbox[..], &feats[..], tx, ty, w, h);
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
        st.valid = true;
        Ok(())
    }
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
/// into tile-local state, then writes it to the tile row's strip buffers `acc`, `tr`,
/// `nc` (full width). Returns the number of (splat, pixel) evaluations.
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
    let mut t_loc = [F::one(); N];
    let mut acc_loc = [[F::zero(); CH]; N];
    let mut last = [0u32; N];
    let mut n_done = 0usize;
    let max_alpha = F::lit(MAX_ALPHA);
    let min_alpha = F::lit(MIN_ALPHA);
    let t_min = F::lit(TRANSMITTANCE_MIN);
    let mut evals = 0u64;
    for (k, &gid) in list.iter().enumerate() {
        let g = gid as usize;
        let s = &splats[g];
        let [bx0, by0, bx1, by1] = bbox[g];
        let x0 = (bx0 as usize).max(px0);
        let x1 = (bx1 as usize).min(px1);
        let y0 = (by0 as usize).max(py0);
        let y1 = (by1 as usize).min(py1);
        let mut f = [F::zero(); CH];
        f[..FD].copy_from_slice(&feats[g * FD..(g + 1) * FD]);
        f[FD] = s.depth;
        for py in y0..=y1 {
            let ly = (py - py0) * TILE_SIZE;
            let Some((sx0, sx1)) = row_span(s, py, x0, x1) else {
                continue;
            };
            evals += (sx1 + 1 - sx0) as u64;
            for px in sx0..=sx1 {
                let li = ly + (px - px0);
                let Some((raw, _, _)) = raw_alpha(s, px, py) else {
                    continue;
                };
                if done[li] {
                    continue;
                }
                let alpha = raw.min(max_alpha);
                if alpha < min_alpha {
                    continue;
                }
                let t = t_loc[li];
                let t_next = t * (F::one() - alpha);
                if t_next <= t_min {
                    done[li] = true;
                    n_done += 1;
                    continue;
                }
                let wgt = alpha * t;
                let a = &mut acc_loc[li];
                for c in 0..CH {
                    a[c] += f[c] * wgt;
                }
                t_loc[li] = t_next;
                last[li] = k as u32 + 1;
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
            acc[p * CH..(p + 1) * CH].copy_from_slice(&acc_loc[li]);
            tr[p] = t_loc[li];
            nc[p] = last[li];
        }
    }
    evals
}
