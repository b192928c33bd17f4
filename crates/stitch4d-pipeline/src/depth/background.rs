//! Static-scene depth for fixed cameras: the background a camera sees (a per-pixel
//! temporal median over a few frames, dynamic pixels left out), and the per-frame depth
//! made from a background depth map by giving only the frame's dynamic pixels a range of
//! their own.
//!
//! Why: the cameras are fixed, so the depth of what does not move is the same in every
//! frame. Stereo of the background is computed once per rig (and refreshed when the
//! background changes, `nodes::static_scene`); each frame then pays only for its moving
//! things. The per-frame rule for a dynamic pixel is the stereo's own fill rule
//! (`stereo` module docs, step 7): objects stand upright on the ground just below their
//! blob, i.e. a vertical surface at the horizontal distance of the first static pixel
//! under the blob in that column, never behind the background there.

use super::DepthMap;
use crate::geometry::{Erp, Pose};
use crate::img::ImageF32;

/// Mask values above this are dynamic.
const DYNAMIC: f32 = 0.5;

/// The per-pixel median of `frames` (RGB in [0, 1], one size), taken over the frames in
/// which the pixel is static (`masks`, 1 = dynamic; `None`: all static); a pixel dynamic
/// in every frame takes the median over all. `None` when `frames` is empty or sizes differ.
///
/// A median rather than a mean: an agent that passes a pixel in fewer than half of the
/// frames (and that the mask missed) does not leave a ghost in the background.
pub fn median_background(frames: &[&ImageF32], masks: &[Option<&ImageF32>]) -> Option<ImageF32> {
    let first = frames.first()?;
    let (w, h) = (first.width, first.height);
    if frames
        .iter()
        .any(|f| f.width != w || f.height != h || f.channels != 3 || f.data.len() != w * h * 3)
        || masks.len() != frames.len()
        || masks
            .iter()
            .flatten()
            .any(|m| m.width != w || m.height != h || m.data.len() != w * h)
    {
        return None;
    }
    let mut out = ImageF32::new(w, h, 3);
    let mut vals: Vec<f32> = Vec::with_capacity(frames.len());
    let mut idx: Vec<usize> = Vec::with_capacity(frames.len());
    for p in 0..w * h {
        idx.clear();
        idx.extend((0..frames.len()).filter(|&f| masks[f].is_none_or(|m| m.data[p] <= DYNAMIC)));
        if idx.is_empty() {
            idx.extend(0..frames.len());
        }
        for c in 0..3 {
            vals.clear();
            vals.extend(idx.iter().map(|&f| frames[f].data[3 * p + c]));
            vals.sort_by(f32::total_cmp);
            let n = vals.len();
            out.data[3 * p + c] = if n % 2 == 1 {
                vals[n / 2]
            } else {
                0.5 * (vals[n / 2 - 1] + vals[n / 2])
            };
        }
    }
    Some(out)
}

/// Mean absolute difference (over channels) between `frame` and `background` on the
/// pixels static in `mask`, every `stride`-th pixel; `None` when no pixel is static or
/// sizes differ. The background-change detector of `nodes::static_scene`: a bumped
/// camera or a lighting change raises it for every frame, a passing agent only where the
/// mask missed it.
pub fn background_difference(
    frame: &ImageF32,
    mask: Option<&ImageF32>,
    background: &ImageF32,
    stride: usize,
) -> Option<f32> {
    let (w, h) = (frame.width, frame.height);
    if background.width != w
        || background.height != h
        || frame.channels != 3
        || background.channels != 3
        || mask.is_some_and(|m| m.width != w || m.height != h)
    {
        return None;
    }
    let (mut sum, mut n) = (0.0f64, 0usize);
    for p in (0..w * h).step_by(stride.max(1)) {
        if mask.is_some_and(|m| m.data[p] > DYNAMIC) {
            continue;
        }
        let d: f32 = (0..3)
            .map(|c| (frame.data[3 * p + c] - background.data[3 * p + c]).abs())
            .sum();
        sum += d as f64 / 3.0;
        n += 1;
    }
    (n > 0).then(|| (sum / n as f64) as f32)
}

/// One frame's depth from the camera's background depth: static pixels keep the
/// background's range and confidence; each vertical run of dynamic pixels (`mask`) gets
/// the range of a vertical surface at the horizontal distance of the first static pixel
/// below the run (where the object meets the ground), capped by the background's range
/// (a moving thing is in front of what it hides), with confidence 0 (it was not matched).
/// A run that reaches the bottom row keeps the background range.
pub fn with_dynamic_ranges(background: &DepthMap, mask: &ImageF32, pose: &Pose) -> DepthMap {
    let (w, h) = (background.range.width, background.range.height);
    let mut out = background.clone();
    if mask.width != w || mask.height != h {
        return out;
    }
    let erp = Erp::new(w, h);
    let horizontal = |u: usize, v: usize| {
        let d = pose.transform_vector(erp.pixel_dir(u, v));
        (d.x * d.x + d.y * d.y).sqrt()
    };
    for u in 0..w {
        let mut v = 0;
        while v < h {
            if mask.data[v * w + u] <= DYNAMIC {
                v += 1;
                continue;
            }
            let start = v;
            while v < h && mask.data[v * w + u] > DYNAMIC {
                v += 1;
            }
            // rows start..v are dynamic; v is the first static row below (if any)
            let foot = (v < h)
                .then(|| background.range.data[v * w + u])
                .filter(|r| r.is_finite() && *r > 0.0)
                .map(|r| r as f64 * horizontal(u, v));
            for row in start..v {
                let i = row * w + u;
                out.confidence.data[i] = 0.0;
                let Some(rho) = foot else { continue };
                let r = rho / horizontal(u, row).max(1e-3);
                let bg = background.range.data[i];
                out.range.data[i] = if bg.is_finite() && bg > 0.0 {
                    (r as f32).min(bg)
                } else {
                    r as f32
                };
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grey(w: usize, h: usize, v: f32) -> ImageF32 {
        let mut i = ImageF32::new(w, h, 3);
        i.data.iter_mut().for_each(|x| *x = v);
        i
    }

    #[test]
    fn the_median_leaves_out_dynamic_pixels_and_a_minority_intruder() {
        let (a, b, mut c) = (grey(4, 2, 0.2), grey(4, 2, 0.2), grey(4, 2, 0.2));
        // an agent the mask missed at pixel 0 in one frame of three: the median ignores it
        c.data[0..3].copy_from_slice(&[0.9, 0.9, 0.9]);
        // pixel 1 is dynamic (masked) in frames a and b, where it shows the agent
        let mut a2 = a.clone();
        let mut b2 = b.clone();
        a2.data[3..6].copy_from_slice(&[1.0, 0.0, 0.0]);
        b2.data[3..6].copy_from_slice(&[1.0, 0.0, 0.0]);
        let mut m = ImageF32::new(4, 2, 1);
        m.data[1] = 1.0;
        let bg = median_background(&[&a2, &b2, &c], &[Some(&m), Some(&m), None]).unwrap();
        assert_eq!(&bg.data[0..3], &[0.2, 0.2, 0.2]);
        assert_eq!(
            &bg.data[3..6],
            &[0.2, 0.2, 0.2],
            "only frame c sees pixel 1 static"
        );
        // a pixel dynamic everywhere takes the median over all frames
        let bg = median_background(&[&a2, &b2], &[Some(&m), Some(&m)]).unwrap();
        assert_eq!(&bg.data[3..6], &[1.0, 0.0, 0.0]);
        assert!(median_background(&[], &[]).is_none());
        assert!(median_background(&[&a, &grey(2, 1, 0.0)], &[None, None]).is_none());
    }

    #[test]
    fn the_difference_counts_static_pixels_only() {
        let bg = grey(4, 2, 0.5);
        let mut f = grey(4, 2, 0.5);
        f.data[0..3].copy_from_slice(&[1.0, 1.0, 1.0]);
        let mut m = ImageF32::new(4, 2, 1);
        assert!((background_difference(&f, Some(&m), &bg, 1).unwrap() - 0.5 / 8.0).abs() < 1e-6);
        m.data[0] = 1.0;
        assert_eq!(background_difference(&f, Some(&m), &bg, 1), Some(0.0));
        m.data.iter_mut().for_each(|x| *x = 1.0);
        assert_eq!(background_difference(&f, Some(&m), &bg, 1), None);
    }

    #[test]
    fn a_dynamic_run_stands_on_the_ground_below_it() {
        // level camera 2.5 m above a flat ground, background = ground below the horizon
        // and a far wall (30 m) above; an agent covers rows 8..12 of column 3
        let (w, h) = (32, 16);
        let pose = Pose::IDENTITY;
        let erp = Erp::new(w, h);
        let mut bg = DepthMap {
            range: ImageF32::new(w, h, 1),
            confidence: ImageF32::new(w, h, 1),
        };
        for v in 0..h {
            for u in 0..w {
                let d = erp.pixel_dir(u, v);
                let r = if d.z < -1e-6 {
                    (2.5 / -d.z).min(30.0)
                } else {
                    30.0
                };
                bg.range.data[v * w + u] = r as f32;
                bg.confidence.data[v * w + u] = 1.0;
            }
        }
        let mut mask = ImageF32::new(w, h, 1);
        for v in 8..12 {
            mask.data[v * w + 3] = 1.0;
        }
        let d = with_dynamic_ranges(&bg, &mask, &pose);
        let foot = erp.pixel_dir(3, 12);
        let rho = bg.range.data[12 * w + 3] as f64 * (foot.x.hypot(foot.y));
        for v in 8..12 {
            let dir = erp.pixel_dir(3, v);
            let want = (rho / dir.x.hypot(dir.y)).min(bg.range.data[v * w + 3] as f64);
            assert!(
                (d.range.data[v * w + 3] as f64 - want).abs() < 1e-4,
                "row {v}"
            );
            assert_eq!(d.confidence.data[v * w + 3], 0.0);
            // the agent is in front of the ground it hides, by its vertical surface
            assert!(d.range.data[v * w + 3] <= bg.range.data[v * w + 3]);
        }
        // everything else unchanged
        for i in (0..w * h).filter(|&i| mask.data[i] < 0.5) {
            assert_eq!(d.range.data[i], bg.range.data[i]);
            assert_eq!(d.confidence.data[i], 1.0);
        }
        // a run reaching the bottom keeps the background's range, confidence 0
        let mut mask = ImageF32::new(w, h, 1);
        mask.data[(h - 1) * w + 5] = 1.0;
        let d = with_dynamic_ranges(&bg, &mask, &pose);
        let i = (h - 1) * w + 5;
        assert_eq!(d.range.data[i], bg.range.data[i]);
        assert_eq!(d.confidence.data[i], 0.0);
    }
}
