//! Owns the metrics of an evaluation view restricted to its ground-truth dynamic region
//! (moving vehicles and pedestrians, from `/gt/eval/dynamic_mask`; evaluation only).
//!
//! Whole-view PSNR is dominated by the static street, so a method that drops the moving
//! agents loses little there; these numbers show whether they are rendered at all.
//! Definitions (per view, then averaged over the views of a cell like the whole-view
//! metrics; a view with fewer than [`MIN_DYNAMIC_PIXELS`] dynamic pixels is not scored):
//! - PSNR: the MSE over the dynamic pixels (all channels), 3DGS PSNR of that MSE;
//! - SSIM: the 3DGS SSIM map of the whole view (its 11×11 windows see the surroundings),
//!   averaged over the dynamic pixels;
//! - LPIPS: on the square crop around the region's bounding box, at least
//!   [`LPIPS_MIN_CROP`] pixels a side (clamped inside the view; none for smaller views),
//!   so it also sees the region's immediate surroundings.

use super::lpips::Lpips;
use super::protocol::{ProtocolError, ViewMetrics};
use crate::img::ImageF32;
use crate::metrics;

/// Fewest dynamic pixels a view needs to be scored on its dynamic region.
pub const MIN_DYNAMIC_PIXELS: usize = 16;
/// Smallest side of the LPIPS crop around the dynamic region (AlexNet's five layers
/// still have one cell at 32 px).
pub const LPIPS_MIN_CROP: usize = 32;

/// Pixels where `mask` (1 channel) is set (≥ 0.5).
pub fn dynamic_pixels(mask: &ImageF32) -> usize {
    mask.data.iter().filter(|&&m| m >= 0.5).count()
}

/// The square crop `(x0, y0, side)` for LPIPS around the set pixels of `mask`, or `None`
/// when the mask is empty or the view is smaller than [`LPIPS_MIN_CROP`].
pub fn lpips_crop(mask: &ImageF32) -> Option<(usize, usize, usize)> {
    let (w, h) = (mask.width, mask.height);
    if w.min(h) < LPIPS_MIN_CROP {
        return None;
    }
    let (mut x0, mut y0, mut x1, mut y1) = (usize::MAX, usize::MAX, 0, 0);
    for y in 0..h {
        for x in 0..w {
            if mask.data[y * w + x] >= 0.5 {
                x0 = x0.min(x);
                y0 = y0.min(y);
                x1 = x1.max(x);
                y1 = y1.max(y);
            }
        }
    }
    if x0 == usize::MAX {
        return None;
    }
    let side = (x1 - x0 + 1)
        .max(y1 - y0 + 1)
        .max(LPIPS_MIN_CROP)
        .min(w.min(h));
    // centred on the box, then moved inside the view
    let start = |lo: usize, hi: usize, n: usize| {
        let centre2 = lo + hi + 1; // twice the box centre
        (centre2.saturating_sub(side) / 2).min(n - side)
    };
    Some((start(x0, x1, w), start(y0, y1, h), side))
}

fn crop(img: &ImageF32, x0: usize, y0: usize, side: usize) -> ImageF32 {
    let c = img.channels;
    let mut out = ImageF32::new(side, side, c);
    for y in 0..side {
        let src = &img.data[((y0 + y) * img.width + x0) * c..][..side * c];
        out.data[y * side * c..][..side * c].copy_from_slice(src);
    }
    out
}

/// The metrics of `render` against `gt` on the dynamic region `mask` (1 channel, same
/// size), or `None` when the region has fewer than [`MIN_DYNAMIC_PIXELS`] pixels. LPIPS
/// only with a model and a crop ([`lpips_crop`]).
pub fn dynamic_region_metrics(
    render: &ImageF32,
    gt: &ImageF32,
    mask: &ImageF32,
    lpips: Option<&Lpips>,
) -> Result<Option<ViewMetrics>, ProtocolError> {
    let (_, map) = metrics::ssim_map(render, gt)?;
    dynamic_region_metrics_with_map(render, gt, mask, &map, lpips)
}

/// [`dynamic_region_metrics`] given the view's SSIM map (`metrics::ssim_map`), which
/// the whole-view SSIM of the same render already computed.
pub fn dynamic_region_metrics_with_map(
    render: &ImageF32,
    gt: &ImageF32,
    mask: &ImageF32,
    map: &ImageF32,
    lpips: Option<&Lpips>,
) -> Result<Option<ViewMetrics>, ProtocolError> {
    if (mask.width, mask.height, mask.channels) != (gt.width, gt.height, 1) {
        return Err(ProtocolError::Metric(Box::new(
            metrics::MetricError::ShapeMismatch {
                a: (mask.width, mask.height, mask.channels),
                b: (gt.width, gt.height, 1),
            },
        )));
    }
    let n = dynamic_pixels(mask);
    if n < MIN_DYNAMIC_PIXELS {
        return Ok(None);
    }
    let c = gt.channels;
    let (mut se, mut ss) = (0.0f64, 0.0f64);
    for (p, &m) in mask.data.iter().enumerate() {
        if m < 0.5 {
            continue;
        }
        for ch in 0..c {
            let i = p * c + ch;
            let d = render.data[i] as f64 - gt.data[i] as f64;
            se += d * d;
            ss += map.data[i] as f64;
        }
    }
    let k = (n * c) as f64;
    let lp = match (lpips, lpips_crop(mask)) {
        (Some(l), Some((x0, y0, side))) => {
            Some(l.distance(&crop(render, x0, y0, side), &crop(gt, x0, y0, side))?)
        }
        _ => None,
    };
    Ok(Some(ViewMetrics {
        psnr: metrics::psnr_from_mse(se / k),
        ssim: ss / k,
        lpips: lp,
    }))
}

/// Which of `masks.len()` evaluation views (each with its ground-truth dynamic mask, if
/// any) go on a contact sheet of `k` rows: the ⌈k/2⌉ with the most dynamic pixels (at
/// least [`MIN_DYNAMIC_PIXELS`]; ties to the earlier view), then the earliest others,
/// in view order. The first views alone were mostly empty street: the moving agents,
/// what a viewer looks for, showed on almost none.
pub fn sheet_picks(masks: &[Option<&ImageF32>], k: usize) -> Vec<usize> {
    let mut by_dynamic: Vec<(usize, usize)> = masks
        .iter()
        .enumerate()
        .filter_map(|(i, m)| m.map(|m| (dynamic_pixels(m), i)))
        .filter(|&(n, _)| n >= MIN_DYNAMIC_PIXELS)
        .collect();
    by_dynamic.sort_by(|a, b| b.0.cmp(&a.0).then(a.1.cmp(&b.1)));
    let mut picks: Vec<usize> = by_dynamic.iter().take(k.div_ceil(2)).map(|p| p.1).collect();
    for i in 0..masks.len() {
        if picks.len() >= k.min(masks.len()) {
            break;
        }
        if !picks.contains(&i) {
            picks.push(i);
        }
    }
    picks.sort_unstable();
    picks
}

#[cfg(test)]
mod tests {
    use super::*;

    fn mask_with(w: usize, h: usize, on: &[(usize, usize)]) -> ImageF32 {
        let mut m = ImageF32::new(w, h, 1);
        for &(x, y) in on {
            m.data[y * w + x] = 1.0;
        }
        m
    }

    /// Errors only inside the region: the region's PSNR is that of the error there,
    /// whatever the rest of the view; outside-only errors leave it at the cap.
    #[test]
    fn the_region_psnr_sees_only_the_region() {
        let (w, h) = (40, 36);
        let on: Vec<_> = (10..15)
            .flat_map(|x| (20..24).map(move |y| (x, y)))
            .collect();
        let mask = mask_with(w, h, &on);
        let gt = ImageF32::from_vec(w, h, 3, vec![0.5; w * h * 3]).expect("shape");
        let mut r = gt.clone();
        for &(x, y) in &on {
            for ch in 0..3 {
                r.set(x, y, ch, 0.6);
            }
        }
        let m = dynamic_region_metrics(&r, &gt, &mask, None)
            .expect("metrics")
            .expect("20 pixels ≥ 16");
        // MSE 0.01 → 20 dB
        assert!((m.psnr - 20.0).abs() < 1e-4, "{}", m.psnr);
        assert!(m.ssim < 1.0 && m.ssim > 0.0);
        assert!(m.lpips.is_none());
        let whole = metrics::psnr(&r, &gt).expect("psnr");
        assert!(whole > 35.0, "the whole view hides it: {whole}");
        // the same error outside the region
        let mut r2 = gt.clone();
        for x in 30..35 {
            for y in 0..4 {
                for ch in 0..3 {
                    r2.set(x, y, ch, 0.6);
                }
            }
        }
        let m2 = dynamic_region_metrics(&r2, &gt, &mask, None)
            .expect("metrics")
            .expect("scored");
        assert_eq!(m2.psnr, metrics::psnr_from_mse(0.0));
        assert!((m2.ssim - 1.0).abs() < 1e-9);
    }

    #[test]
    fn small_regions_are_not_scored_and_shapes_are_checked() {
        let gt = ImageF32::new(20, 20, 3);
        let on: Vec<_> = (0..15).map(|x| (x, 3)).collect();
        assert!(
            dynamic_region_metrics(&gt, &gt, &mask_with(20, 20, &on), None)
                .expect("metrics")
                .is_none(),
            "15 pixels < 16"
        );
        let on16: Vec<_> = (0..16).map(|x| (x, 3)).collect();
        assert!(
            dynamic_region_metrics(&gt, &gt, &mask_with(20, 20, &on16), None)
                .expect("metrics")
                .is_some()
        );
        assert!(dynamic_region_metrics(&gt, &gt, &mask_with(20, 19, &on16), None).is_err());
    }

    /// The crop is square, at least 32 px, covers the region and stays inside the view.
    #[test]
    fn the_lpips_crop_covers_the_region_inside_the_view() {
        // small region near a corner: 32 px, pushed inside
        assert_eq!(
            lpips_crop(&mask_with(96, 96, &[(1, 1), (3, 2)])),
            Some((0, 0, 32))
        );
        assert_eq!(
            lpips_crop(&mask_with(96, 96, &[(95, 95)])),
            Some((64, 64, 32))
        );
        // centred on the box
        assert_eq!(
            lpips_crop(&mask_with(96, 96, &[(40, 50), (41, 50)])),
            Some((25, 34, 32))
        );
        // a wide region: its width, centred vertically
        let c = lpips_crop(&mask_with(96, 96, &[(10, 40), (70, 44)])).expect("crop");
        assert_eq!(c, (10, 12, 61));
        // wider than the view's height: the view's smaller side
        let c = lpips_crop(&mask_with(120, 64, &[(0, 10), (119, 12)])).expect("crop");
        assert_eq!(c.2, 64);
        assert!(c.0 + c.2 <= 120 && c.1 == 0);
        assert_eq!(lpips_crop(&ImageF32::new(96, 96, 1)), None);
        assert_eq!(lpips_crop(&mask_with(31, 40, &[(3, 3)])), None);
    }

    /// A sheet takes the views with the most dynamic pixels for half its rows and the
    /// earliest others for the rest, in view order; without masks, the first k.
    #[test]
    fn a_sheet_shows_the_most_dynamic_views() {
        let mask = |n: usize| {
            let mut m = ImageF32::new(16, 16, 1);
            for v in m.data.iter_mut().take(n) {
                *v = 1.0;
            }
            m
        };
        let ms = [
            mask(0),
            mask(40),
            mask(5),
            mask(200),
            mask(90),
            mask(90),
            mask(20),
        ];
        let masks: Vec<Option<&ImageF32>> = ms.iter().map(Some).collect();
        // 3 most dynamic: 3 (200), 4 and 5 (90, ties to the earlier: both fit); then 0, 1, 2
        assert_eq!(sheet_picks(&masks, 6), vec![0, 1, 2, 3, 4, 5]);
        assert_eq!(sheet_picks(&masks, 4), vec![0, 1, 3, 4]);
        assert_eq!(sheet_picks(&masks, 2), vec![0, 3]);
        // below MIN_DYNAMIC_PIXELS (5) is not dynamic; more rows than views: all of them
        assert_eq!(sheet_picks(&masks, 20), (0..7).collect::<Vec<_>>());
        let none: Vec<Option<&ImageF32>> = vec![None; 5];
        assert_eq!(sheet_picks(&none, 3), vec![0, 1, 2]);
        assert!(sheet_picks(&none, 0).is_empty());
    }
}
