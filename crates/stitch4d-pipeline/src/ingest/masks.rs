//! Dynamic-object masks for a static 360° camera by temporal background subtraction (the
//! classic approach, e.g. Cucchiara et al. 2003, "Detecting moving objects, ghosts and
//! shadows in video streams"): a per-pixel background B(p) over the frames (temporal
//! median, or by default the temporal mode, see `Background`), a pixel is dynamic in frame
//! t when maxₖ |I_t,k(p) − B_k(p)| > τ (`DynamicMaskParams::tau`, default 0.06), then a
//! morphological opening removes speckle, a dilation makes the mask conservative, and
//! connected blobs smaller than `min_blob_px` are dropped. All neighbourhood operations
//! treat the ERP as horizontally periodic (column W−1 neighbours column 0); rows clamp at
//! the poles. Known limit: objects that never move during the window (vehicles queued at a
//! signal) are background to any such method.

use super::sliding_mode::{SlidingMode, SLIDING_MAX_FRAMES};
use super::{check_size, IngestError};
use crate::img::ImageF32;
use rayon::prelude::*;

/// Parameters of `dynamic_masks`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DynamicMaskParams {
    /// τ: threshold on the max-channel absolute difference to the background, in [0, 1]
    /// units. Default 0.06 ≈ 15/255: below the usual 20–30/255 for gamma-encoded video
    /// because the generator's images are linear RGB, where street scenes are dark
    /// (asphalt ≈ 0.13, dark cars ≈ 0.03); measured on the intersection scene, IoU peaks
    /// around 0.05–0.07. Lower catches more low-contrast objects but also noise/shadows.
    pub tau: f32,
    /// Radius (pixels, square element) of the opening that removes isolated detections.
    pub open_radius: usize,
    /// Radius (pixels) of the final dilation, which makes masks conservative: a missed
    /// dynamic pixel corrupts the static reconstruction more than an extra masked one.
    pub dilate_radius: usize,
    /// Connected components (8-connectivity, wrap-around) smaller than this are dropped.
    pub min_blob_px: usize,
    /// How the per-pixel background is estimated from the window's samples.
    pub background: Background,
    /// Temporal window (frames) of the median; `None` uses all frames (best for short
    /// clips such as U-S4D's 10 frames), `Some(k)` a centred sliding window of k frames.
    pub window: Option<usize>,
}

impl Default for DynamicMaskParams {
    /// The settings for a 1024-pixel-wide panorama (`for_width(1024)`).
    fn default() -> Self {
        Self::for_width(1024)
    }
}

impl DynamicMaskParams {
    /// Settings scaled to a panorama `width` pixels wide from the 1024-px reference
    /// (opening radius 2, dilation 4, blobs under 32 px dropped): at 256 px a pedestrian
    /// is 2–3 px wide and any opening would erase it.
    pub fn for_width(width: usize) -> Self {
        let s = width as f64 / 1024.0;
        Self {
            tau: 0.06,
            open_radius: (2.0 * s).floor() as usize,
            dilate_radius: ((4.0 * s).floor() as usize).max(1),
            min_blob_px: ((32.0 * s * s).round() as usize).max(1),
            background: Background::Mode,
            window: None,
        }
    }
}

/// Per-pixel background estimator.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Background {
    /// Channel-wise temporal median: fails where an object covers a pixel in half or more
    /// of the frames (slow vehicles near the camera in a 10-frame clip).
    Median,
    /// Temporal mode (the "most frequent value" background of the surveys, e.g. Piccardi
    /// 2004, "Background subtraction techniques: a review"): the largest set of samples
    /// within τ/2 of one sample (max-channel distance), averaged; ties go to the set
    /// nearest the median. A static background repeats exactly up to noise, while a moving
    /// object's texture slides past, so the background usually wins even when it is
    /// visible in fewer than half the frames.
    Mode,
}

/// Largest window the allocation-free per-pixel path of [`background`] handles (its
/// pairwise-closeness masks are `u32`s); longer windows take the reference path.
const FAST_MAX_FRAMES: usize = 32;
/// Largest channel count of that path.
pub(super) const FAST_MAX_CHANNELS: usize = 4;

/// Per-pixel background of `frames[lo..hi]` (see `Background`). Rows run in parallel;
/// each pixel works on fixed-size arrays: the channel medians by insertion sort, and for
/// the mode one bit mask per sample of the samples within τ/2 of it (each pair's distance
/// computed once). The result is bit for bit that of the plain per-pixel definition
/// ([`background_plain`], which the tests compare it with): the same medians, the same
/// winner and tie-break, the same summation order. τ > 0 (checked by the callers), so
/// every sample is near itself.
pub(super) fn background(
    frames: &[ImageF32],
    lo: usize,
    hi: usize,
    how: Background,
    tau: f32,
) -> ImageF32 {
    let f0 = &frames[lo];
    let (w, c, k) = (f0.width, f0.channels, hi - lo);
    if k > FAST_MAX_FRAMES || c > FAST_MAX_CHANNELS {
        return background_plain(frames, lo, hi, how, tau);
    }
    let window = &frames[lo..hi];
    let half_tau = 0.5 * tau;
    let mut out = ImageF32::new(w, f0.height, c);
    out.data
        .par_chunks_mut(w * c)
        .enumerate()
        .for_each(|(y, row)| {
            let mut samples = [[0.0f32; FAST_MAX_CHANNELS]; FAST_MAX_FRAMES];
            let mut sorted = [0.0f32; FAST_MAX_FRAMES];
            let mut med = [0.0f32; FAST_MAX_CHANNELS];
            let mut near = [0u32; FAST_MAX_FRAMES];
            for x in 0..w {
                let base = (y * w + x) * c;
                for (j, f) in window.iter().enumerate() {
                    samples[j][..c].copy_from_slice(&f.data[base..base + c]);
                }
                // channel medians (insertion sort under the total order: the order
                // `sort_by(total_cmp)` gives, so the same middle elements)
                let medians = |med: &mut [f32; FAST_MAX_CHANNELS],
                               sorted: &mut [f32; FAST_MAX_FRAMES]| {
                    for ch in 0..c {
                        med[ch] = insertion_median(samples[..k].iter().map(|s| s[ch]), sorted);
                    }
                };
                let px = &mut row[x * c..(x + 1) * c];
                match how {
                    Background::Median => {
                        medians(&mut med, &mut sorted);
                        px.copy_from_slice(&med[..c]);
                    }
                    Background::Mode => {
                        let dist = |a: &[f32; FAST_MAX_CHANNELS], b: &[f32]| {
                            (0..c)
                                .map(|ch| (a[ch] - b[ch]).abs())
                                .fold(0.0f32, f32::max)
                        };
                        // |a − b| = |b − a| exactly, so one distance per pair
                        for (i, n) in near[..k].iter_mut().enumerate() {
                            *n = 1 << i;
                        }
                        for i in 0..k {
                            for j in i + 1..k {
                                if dist(&samples[i], &samples[j][..c]) <= half_tau {
                                    near[i] |= 1 << j;
                                    near[j] |= 1 << i;
                                }
                            }
                        }
                        // the definition's winner: the largest count, then the smallest
                        // distance to the median, then the first index. The median is
                        // needed only to break a tie; and when the winner is near every
                        // sample, the average is over all samples whoever wins.
                        let top = near[..k].iter().map(|n| n.count_ones()).max().unwrap_or(0);
                        let tied = near[..k].iter().filter(|n| n.count_ones() == top).count();
                        let winner = if top as usize == k || tied == 1 {
                            near[..k]
                                .iter()
                                .position(|n| n.count_ones() == top)
                                .unwrap_or(0)
                        } else {
                            medians(&mut med, &mut sorted);
                            let mut best = (f32::INFINITY, 0usize);
                            for i in 0..k {
                                if near[i].count_ones() == top {
                                    let dm = dist(&samples[i], &med[..c]);
                                    if dm < best.0 {
                                        best = (dm, i);
                                    }
                                }
                            }
                            best.1
                        };
                        px.fill(0.0);
                        let mut m = 0.0f32;
                        for (j, sample) in samples[..k].iter().enumerate() {
                            if near[winner] & (1 << j) != 0 {
                                for (p, v) in px.iter_mut().zip(sample) {
                                    *p += v;
                                }
                                m += 1.0;
                            }
                        }
                        for v in px.iter_mut() {
                            *v /= m.max(1.0);
                        }
                    }
                }
            }
        });
    out
}

/// The median of `values` (at most `sorted.len()` of them) by insertion sort into
/// `sorted` under the total order: the order `sort_by(total_cmp)` gives, so the same middle
/// elements as [`median_in_place`], without allocating (the per-pixel fast paths).
pub(super) fn insertion_median(values: impl Iterator<Item = f32>, sorted: &mut [f32]) -> f32 {
    let mut n = 0;
    for v in values {
        let mut i = n;
        while i > 0 && sorted[i - 1].total_cmp(&v).is_gt() {
            sorted[i] = sorted[i - 1];
            i -= 1;
        }
        sorted[i] = v;
        n += 1;
    }
    if n % 2 == 1 {
        sorted[n / 2]
    } else {
        0.5 * (sorted[n / 2 - 1] + sorted[n / 2])
    }
}

fn median_in_place(v: &mut [f32]) -> f32 {
    v.sort_by(f32::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

/// The per-pixel definition of [`background`], for windows longer than its fast path
/// (and the reference its tests compare with).
fn background_plain(
    frames: &[ImageF32],
    lo: usize,
    hi: usize,
    how: Background,
    tau: f32,
) -> ImageF32 {
    let f0 = &frames[lo];
    let c = f0.channels;
    let mut out = ImageF32::new(f0.width, f0.height, c);
    out.data
        .par_chunks_mut(f0.width * c)
        .enumerate()
        .for_each(|(y, row)| {
            let k = hi - lo;
            let mut buf = Vec::with_capacity(k);
            let mut samples = vec![0.0f32; k * c];
            let mut med = vec![0.0f32; c];
            for x in 0..f0.width {
                let base = (y * f0.width + x) * c;
                for (j, f) in frames[lo..hi].iter().enumerate() {
                    samples[j * c..(j + 1) * c].copy_from_slice(&f.data[base..base + c]);
                }
                for ch in 0..c {
                    buf.clear();
                    buf.extend((0..k).map(|j| samples[j * c + ch]));
                    med[ch] = median_in_place(&mut buf);
                }
                let px = &mut row[x * c..(x + 1) * c];
                match how {
                    Background::Median => px.copy_from_slice(&med),
                    Background::Mode => {
                        let dist = |a: usize, b: &[f32]| {
                            (0..c)
                                .map(|ch| (samples[a * c + ch] - b[ch]).abs())
                                .fold(0.0f32, f32::max)
                        };
                        let mut best = (0usize, f32::INFINITY, 0usize);
                        for i in 0..k {
                            let si = &samples[i * c..(i + 1) * c];
                            let count = (0..k).filter(|&j| dist(j, si) <= 0.5 * tau).count();
                            let dm = dist(i, &med);
                            if count > best.0 || (count == best.0 && dm < best.1) {
                                best = (count, dm, i);
                            }
                        }
                        let centre: Vec<f32> = samples[best.2 * c..(best.2 + 1) * c].to_vec();
                        px.fill(0.0);
                        let mut m = 0.0f32;
                        for j in 0..k {
                            if dist(j, &centre) <= 0.5 * tau {
                                for ch in 0..c {
                                    px[ch] += samples[j * c + ch];
                                }
                                m += 1.0;
                            }
                        }
                        for v in px.iter_mut() {
                            *v /= m.max(1.0);
                        }
                    }
                }
            }
        });
    out
}

/// Binary mask (as bools) of a W×H grid.
#[derive(Clone, Debug, PartialEq)]
struct Bits {
    w: usize,
    h: usize,
    b: Vec<bool>,
}

/// Dilation (`grow`) or erosion with a (2r+1)² square, separable; x wraps, y clamps.
/// Each pass counts the set pixels of a sliding window (prefix sums over the wrapped row
/// or the clamped column), so its cost does not grow with r; rows in parallel. Equal to
/// the tap-by-tap definition (`tests::morph_reference`).
fn morph(m: &Bits, r: usize, grow: bool) -> Bits {
    if r == 0 {
        return m.clone();
    }
    let (w, h) = (m.w, m.h);
    // a window holds its pixel set if any (dilation) / all (erosion) of its distinct
    // pixels are set; `need` of `len` distinct pixels
    let decide = |set: usize, len: usize| if grow { set > 0 } else { set == len };
    let mut tmp = vec![false; w * h];
    tmp.par_chunks_mut(w).enumerate().for_each(|(y, out)| {
        let row = &m.b[y * w..(y + 1) * w];
        if 2 * r + 1 >= w {
            // the window covers the whole row
            let set = row.iter().filter(|&&b| b).count();
            out.fill(decide(set, w));
            return;
        }
        // prefix[i] = set pixels among row[(i − r − 1) mod w] … wrapped, over 0..w + 2r
        let mut prefix = vec![0usize; w + 2 * r + 1];
        for i in 0..w + 2 * r {
            let xx = (i + w - r) % w;
            prefix[i + 1] = prefix[i] + usize::from(row[xx]);
        }
        let len = 2 * r + 1;
        for (x, o) in out.iter_mut().enumerate() {
            *o = decide(prefix[x + len] - prefix[x], len);
        }
    });
    let mut out = vec![false; w * h];
    // columns: prefix counts per column, built row by row
    let mut prefix = vec![0u32; (h + 1) * w];
    for y in 0..h {
        for x in 0..w {
            prefix[(y + 1) * w + x] = prefix[y * w + x] + u32::from(tmp[y * w + x]);
        }
    }
    out.par_chunks_mut(w).enumerate().for_each(|(y, o)| {
        let (y0, y1) = (y.saturating_sub(r), (y + r).min(h - 1));
        let len = y1 - y0 + 1;
        for (x, v) in o.iter_mut().enumerate() {
            let set = (prefix[(y1 + 1) * w + x] - prefix[y0 * w + x]) as usize;
            *v = decide(set, len);
        }
    });
    Bits { w, h, b: out }
}

/// Drops 8-connected components (x wraps) with fewer than `min_px` pixels.
fn remove_small_blobs(m: &mut Bits, min_px: usize) {
    if min_px <= 1 {
        return;
    }
    let (w, h) = (m.w, m.h);
    let mut seen = vec![false; w * h];
    let mut stack = Vec::new();
    let mut comp = Vec::new();
    for start in 0..w * h {
        if !m.b[start] || seen[start] {
            continue;
        }
        comp.clear();
        stack.push(start);
        seen[start] = true;
        while let Some(p) = stack.pop() {
            comp.push(p);
            let (x, y) = ((p % w) as i64, (p / w) as i64);
            for dy in -1..=1i64 {
                let yy = y + dy;
                if yy < 0 || yy >= h as i64 {
                    continue;
                }
                for dx in -1..=1i64 {
                    let xx = (x + dx).rem_euclid(w as i64);
                    let q = yy as usize * w + xx as usize;
                    if m.b[q] && !seen[q] {
                        seen[q] = true;
                        stack.push(q);
                    }
                }
            }
        }
        if comp.len() < min_px {
            for &p in &comp {
                m.b[p] = false;
            }
        }
    }
}

/// Estimates one dynamic mask (1 = dynamic) per frame of a static camera's ERP video.
/// Needs ≥ 3 frames (a median of fewer cannot reject a moving object); objects that stay
/// on a pixel for more than half the window become background (a known limit of medians).
pub fn dynamic_masks(
    frames: &[ImageF32],
    params: &DynamicMaskParams,
) -> Result<Vec<ImageF32>, IngestError> {
    if frames.len() < 3 {
        return Err(IngestError::BadMaskInput(format!(
            "need at least 3 frames for a temporal median, got {}",
            frames.len()
        )));
    }
    if !(params.tau.is_finite() && params.tau > 0.0) {
        return Err(IngestError::BadMaskInput(format!(
            "tau must be > 0, got {}",
            params.tau
        )));
    }
    let f0 = &frames[0];
    if f0.width == 0 || f0.height == 0 || f0.channels == 0 {
        return Err(IngestError::BadMaskInput("empty frame".into()));
    }
    for (i, f) in frames.iter().enumerate() {
        check_size(&format!("frame {i}"), f, f0.width, f0.height, f0.channels)?;
    }
    let n = frames.len();
    let global = match params.window {
        None => Some(background(frames, 0, n, params.background, params.tau)),
        Some(k) if k >= n => Some(background(frames, 0, n, params.background, params.tau)),
        Some(k) if k < 3 => {
            return Err(IngestError::BadMaskInput(format!("window {k} < 3 frames")));
        }
        Some(_) => None,
    };
    let mut out = Vec::with_capacity(n);
    for (t, f) in frames.iter().enumerate() {
        let local;
        let bg = if let Some(g) = &global {
            g
        } else {
            let k = params.window.unwrap_or(n).min(n);
            let lo = t.saturating_sub(k / 2).min(n - k);
            local = background(frames, lo, lo + k, params.background, params.tau);
            &local
        };
        out.push(mask_against(f, bg, params));
    }
    Ok(out)
}

/// The mask of frame `f` against background `bg`: threshold, opening, dilation, small
/// blobs dropped (the one thresholding rule of [`dynamic_masks`] and [`CausalMasks`]).
fn mask_against(f: &ImageF32, bg: &ImageF32, params: &DynamicMaskParams) -> ImageF32 {
    let (w, h, c) = (f.width, f.height, f.channels);
    let mut b = vec![false; w * h];
    b.par_chunks_mut(w)
        .zip(f.data.par_chunks(w * c).zip(bg.data.par_chunks(w * c)))
        .for_each(|(out, (fr, br))| {
            for ((o, fp), bp) in out.iter_mut().zip(fr.chunks(c)).zip(br.chunks(c)) {
                *o = fp
                    .iter()
                    .zip(bp)
                    .map(|(a, b)| (a - b).abs())
                    .fold(0.0f32, f32::max)
                    > params.tau;
            }
        });
    let mut bits = Bits { w, h, b };
    bits = morph(
        &morph(&bits, params.open_radius, false),
        params.open_radius,
        true,
    );
    bits = morph(&bits, params.dilate_radius, true);
    remove_small_blobs(&mut bits, params.min_blob_px);
    let data = bits
        .b
        .par_iter()
        .map(|&b| if b { 1.0 } else { 0.0 })
        .collect();
    ImageF32 {
        width: w,
        height: h,
        channels: 1,
        data,
    }
}

/// Dynamic masks of a live stream, causally: frame t's background is taken over the
/// newest `window` frames up to and including t (a live camera has no future frames).
/// The first two frames wait until a third arrives (a background of fewer cannot reject
/// a moving object) and are then masked against those three; from then on every frame is
/// masked as it arrives. The same background estimator and thresholding as
/// [`dynamic_masks`], which sees the whole clip at once.
#[derive(Clone, Debug)]
pub struct CausalMasks {
    params: DynamicMaskParams,
    window: usize,
    history: std::collections::VecDeque<ImageF32>,
    /// The mode background kept up to date frame by frame (`None`: the median, or a
    /// window longer than its masks, recomputed in full each frame).
    sliding: Option<SlidingMode>,
    /// Frames received but not yet masked (only at the start).
    waiting: usize,
}

impl CausalMasks {
    /// `params.window` is the history length (`None`: 9 frames, ~1 s at 10 fps; ≥ 3).
    pub fn new(params: DynamicMaskParams) -> Result<Self, IngestError> {
        let window = params.window.unwrap_or(9);
        if window < 3 {
            return Err(IngestError::BadMaskInput(format!(
                "window {window} < 3 frames"
            )));
        }
        if !(params.tau.is_finite() && params.tau > 0.0) {
            return Err(IngestError::BadMaskInput(format!(
                "tau must be > 0, got {}",
                params.tau
            )));
        }
        Ok(Self {
            params,
            window,
            history: std::collections::VecDeque::with_capacity(window),
            sliding: (params.background == Background::Mode && window <= SLIDING_MAX_FRAMES)
                .then(|| SlidingMode::new(window, params.tau)),
            waiting: 0,
        })
    }

    /// Adds the next frame; returns the masks now ready, oldest first (two or three at the
    /// start, then one per frame). A frame of another size than the stream's is refused
    /// and changes nothing.
    pub fn push(&mut self, frame: ImageF32) -> Result<Vec<ImageF32>, IngestError> {
        if frame.width == 0 || frame.height == 0 || frame.channels == 0 {
            return Err(IngestError::BadMaskInput("empty frame".into()));
        }
        if let Some(f0) = self.history.front() {
            check_size("frame", &frame, f0.width, f0.height, f0.channels)?;
        }
        if self.history.len() == self.window {
            self.history.pop_front();
        }
        self.history.push_back(frame);
        self.waiting += 1;
        let frames = self.history.make_contiguous();
        let n = frames.len();
        let bg = match &mut self.sliding {
            Some(s) => s.push(frames),
            None => {
                (n >= 3).then(|| background(frames, 0, n, self.params.background, self.params.tau))
            }
        };
        let Some(bg) = bg else {
            return Ok(Vec::new());
        };
        let out = frames[n - self.waiting..]
            .iter()
            .map(|f| mask_against(f, &bg, &self.params))
            .collect();
        self.waiting = 0;
        Ok(out)
    }

    /// Frames waiting for their mask (before the third frame).
    pub fn waiting(&self) -> usize {
        self.waiting
    }
}

/// Intersection over union of two binary masks (values > 0.5 are "on"); 1 when both are
/// empty. For reports and tests only.
pub fn mask_iou(pred: &ImageF32, reference: &ImageF32) -> Result<f64, IngestError> {
    check_size("mask", pred, reference.width, reference.height, 1)?;
    check_size("reference mask", reference, pred.width, pred.height, 1)?;
    let (mut inter, mut uni) = (0usize, 0usize);
    for (a, b) in pred.data.iter().zip(&reference.data) {
        let (a, b) = (*a > 0.5, *b > 0.5);
        inter += usize::from(a && b);
        uni += usize::from(a || b);
    }
    Ok(if uni == 0 {
        1.0
    } else {
        inter as f64 / uni as f64
    })
}

#[cfg(test)]
mod tests {
    use super::super::test_scene::TestScene;
    use super::*;
    use crate::geometry::{Erp, Pose};
    use glam::DVec3;

    /// The tap-by-tap definition of `morph`.
    fn morph_reference(m: &Bits, r: usize, grow: bool) -> Bits {
        if r == 0 {
            return m.clone();
        }
        let (w, h) = (m.w, m.h);
        let ri = r as i64;
        let mut tmp = vec![false; w * h];
        for y in 0..h {
            for x in 0..w {
                let mut acc = !grow;
                for dx in -ri..=ri {
                    let xx = (x as i64 + dx).rem_euclid(w as i64) as usize;
                    let v = m.b[y * w + xx];
                    if grow {
                        acc |= v
                    } else {
                        acc &= v
                    }
                }
                tmp[y * w + x] = acc;
            }
        }
        let mut out = vec![false; w * h];
        for y in 0..h {
            for x in 0..w {
                let mut acc = !grow;
                for dy in -ri..=ri {
                    let yy = (y as i64 + dy).clamp(0, h as i64 - 1) as usize;
                    let v = tmp[yy * w + x];
                    if grow {
                        acc |= v
                    } else {
                        acc &= v
                    }
                }
                out[y * w + x] = acc;
            }
        }
        Bits { w, h, b: out }
    }

    /// Frames of a static background with noise, a moving block and exact repeats (ties).
    fn random_frames(
        rng: &mut crate::util::Rng,
        n: usize,
        w: usize,
        h: usize,
        c: usize,
    ) -> Vec<ImageF32> {
        let bg: Vec<f32> = (0..w * h * c).map(|_| rng.f64() as f32).collect();
        (0..n)
            .map(|t| {
                let mut f = ImageF32::new(w, h, c);
                for y in 0..h {
                    for x in 0..w {
                        for ch in 0..c {
                            let i = (y * w + x) * c + ch;
                            let moving = (x + w - (3 * t) % w) % w < 4 && y < h / 2;
                            f.data[i] = if moving {
                                rng.f64() as f32
                            } else if x % 5 == 0 {
                                bg[i] // exactly repeated: ties between samples
                            } else {
                                bg[i] + 0.02 * (rng.f64() as f32 - 0.5)
                            };
                        }
                    }
                }
                f
            })
            .collect()
    }

    /// The fast background equals the per-pixel definition bit for bit (both estimators,
    /// 1 and 3 channels, odd and even windows, sub-windows).
    #[test]
    fn the_fast_background_equals_the_definition() {
        let mut rng = crate::util::Rng::new(11);
        for c in [1, 3] {
            let frames = random_frames(&mut rng, 10, 23, 7, c);
            for how in [Background::Mode, Background::Median] {
                for (lo, hi) in [(0, 10), (0, 3), (2, 9), (1, 5), (3, 7)] {
                    for tau in [0.06, 0.3] {
                        let fast = background(&frames, lo, hi, how, tau);
                        let plain = background_plain(&frames, lo, hi, how, tau);
                        let same = fast
                            .data
                            .iter()
                            .zip(&plain.data)
                            .all(|(a, b)| a.to_bits() == b.to_bits());
                        assert!(same, "{how:?} c={c} [{lo}, {hi}) τ={tau}");
                    }
                }
            }
        }
        // windows beyond the fast path's arrays take the definition itself
        let long = random_frames(&mut rng, FAST_MAX_FRAMES + 2, 5, 3, 3);
        let a = background(&long, 0, long.len(), Background::Mode, 0.06);
        let b = background_plain(&long, 0, long.len(), Background::Mode, 0.06);
        assert_eq!(a.data, b.data);
    }

    /// The sliding-count morphology equals the tap-by-tap one, narrow windows and windows
    /// wider than the row or taller than the image included.
    #[test]
    fn the_fast_morphology_equals_the_definition() {
        let mut rng = crate::util::Rng::new(5);
        for (w, h) in [(17, 9), (6, 4), (1, 3), (40, 1)] {
            for density in [0.1, 0.5, 0.9] {
                let m = Bits {
                    w,
                    h,
                    b: (0..w * h).map(|_| rng.f64() < density).collect(),
                };
                for r in 0..=7 {
                    for grow in [false, true] {
                        assert_eq!(
                            morph(&m, r, grow),
                            morph_reference(&m, r, grow),
                            "{w}×{h}, density {density}, r {r}, grow {grow}"
                        );
                    }
                }
            }
        }
    }

    /// Side by side in one run (`cargo test --lib ingest::masks::tests::bench_mask_stages
    /// -- --ignored --nocapture`): the fast background and morphology against their
    /// definitions at 1024×512, 9 frames (the ingest node's window). Prints median ms.
    #[test]
    #[ignore]
    fn bench_mask_stages() {
        let mut rng = crate::util::Rng::new(3);
        let frames = random_frames(&mut rng, 9, 1024, 512, 3);
        let time = |f: &mut dyn FnMut()| {
            let mut v: Vec<f64> = (0..5)
                .map(|_| {
                    let t = std::time::Instant::now();
                    f();
                    t.elapsed().as_secs_f64() * 1e3
                })
                .collect();
            v.sort_by(f64::total_cmp);
            v[2]
        };
        let bits = Bits {
            w: 1024,
            h: 512,
            b: (0..1024 * 512).map(|_| rng.f64() < 0.2).collect(),
        };
        // the ingest node's steady state: a full window, one new frame a call
        let mut sliding = SlidingMode::new(9, 0.06);
        let mut history: std::collections::VecDeque<ImageF32> = frames.iter().cloned().collect();
        for n in 1..=9 {
            sliding.push(&frames[..n]);
        }
        let mut next = 0;
        let mut slide = || {
            history.pop_front();
            history.push_back(frames[next % 9].clone());
            next += 1;
            drop(sliding.push(history.make_contiguous()));
        };
        let bg = background(&frames, 0, 9, Background::Mode, 0.06);
        let params = DynamicMaskParams::for_width(1024);
        let rows: [(&str, f64, f64); 5] = [
            (
                "mode background, 9 frames",
                time(&mut || drop(background_plain(&frames, 0, 9, Background::Mode, 0.06))),
                time(&mut || drop(background(&frames, 0, 9, Background::Mode, 0.06))),
            ),
            (
                "its next frame: full / sliding",
                time(&mut || drop(background(&frames, 0, 9, Background::Mode, 0.06))),
                time(&mut slide),
            ),
            (
                "threshold+open+dilate+blobs",
                f64::NAN,
                time(&mut || drop(mask_against(&frames[0], &bg, &params))),
            ),
            (
                "opening r=2 (erode + dilate)",
                time(&mut || drop(morph_reference(&morph_reference(&bits, 2, false), 2, true))),
                time(&mut || drop(morph(&morph(&bits, 2, false), 2, true))),
            ),
            (
                "dilation r=4",
                time(&mut || drop(morph_reference(&bits, 4, true))),
                time(&mut || drop(morph(&bits, 4, true))),
            ),
        ];
        println!(
            "{:<30} {:>12} {:>9} {:>7}",
            "stage (1024×512)", "definition", "fast", "ratio"
        );
        for (name, a, b) in rows {
            println!("{name:<30} {a:>9.1} ms {b:>6.1} ms {:>6.1}×", a / b);
        }
    }

    #[test]
    fn morphology_wraps_horizontally() {
        let mut m = Bits {
            w: 8,
            h: 5,
            b: vec![false; 40],
        };
        m.b[16] = true; // (0, 2)
        let d = morph(&m, 1, true);
        assert!(
            d.b[16 + 7],
            "dilation reaches the last column across the seam"
        );
        assert!(d.b[8 + 7] && d.b[24 + 7]);
        assert!(!d.b[16 + 3] && !d.b[7]);
        let e = morph(&d, 1, false);
        assert_eq!(e.b.iter().filter(|b| **b).count(), 1, "erosion undoes it");
        // A blob that crosses the seam is one component of 4 pixels.
        let mut s = Bits {
            w: 8,
            h: 3,
            b: vec![false; 24],
        };
        for p in [8, 9, 15, 14] {
            s.b[p] = true;
        }
        remove_small_blobs(&mut s, 4);
        assert_eq!(s.b.iter().filter(|b| **b).count(), 4);
        remove_small_blobs(&mut s, 5);
        assert_eq!(s.b.iter().filter(|b| **b).count(), 0);
    }

    #[test]
    fn masks_find_the_car() {
        let scene = TestScene::street(true);
        let pose = Pose::look_along(DVec3::new(0.0, 0.0, 2.0), DVec3::X);
        let erp = Erp::new(128, 64);
        let renders: Vec<_> = (0..10)
            .map(|f| scene.render_erp(&pose, f as f64 * 0.1, erp, 2))
            .collect();
        let frames: Vec<_> = renders.iter().map(|r| r.rgb.clone()).collect();
        let masks = dynamic_masks(&frames, &DynamicMaskParams::for_width(128)).unwrap();
        let mut ious = Vec::new();
        for (m, r) in masks.iter().zip(&renders) {
            ious.push(mask_iou(m, &r.mask).unwrap());
        }
        let mean = ious.iter().sum::<f64>() / ious.len() as f64;
        if std::env::var_os("STITCH4D_DUMP").is_some() {
            for t in [0, 4, 8] {
                let sheet = crate::img::contact_sheet(
                    &[vec![&renders[t].rgb], vec![&masks[t], &renders[t].mask]],
                    2,
                );
                sheet
                    .save_png(std::path::Path::new(&format!("/tmp/mask_{t}.png")))
                    .unwrap();
            }
        }
        eprintln!("analytic street mask IoU per frame {ious:.3?}, mean {mean:.3}");
        // Measured 0.638 (for_width(128)).
        assert!(mean > 0.55, "mean IoU {mean}");
        assert!(dynamic_masks(&frames[..2], &DynamicMaskParams::default()).is_err());
        // A 5-frame sliding window and the plain median work too, if less well.
        for (window, background) in [(Some(5), Background::Mode), (None, Background::Median)] {
            let p = DynamicMaskParams {
                window,
                background,
                ..DynamicMaskParams::for_width(128)
            };
            let m = dynamic_masks(&frames, &p).unwrap();
            let iou: f64 = m
                .iter()
                .zip(&renders)
                .map(|(m, r)| mask_iou(m, &r.mask).unwrap())
                .sum::<f64>()
                / 10.0;
            eprintln!("window {window:?} {background:?}: mean IoU {iou:.3}");
            assert!(iou > 0.35, "{window:?} {background:?}: {iou}");
        }
        let bad = DynamicMaskParams {
            window: Some(2),
            ..Default::default()
        };
        assert!(dynamic_masks(&frames, &bad).is_err());
        let mut odd = frames.clone();
        odd[4] = ImageF32::new(64, 64, 3);
        assert!(matches!(
            dynamic_masks(&odd, &DynamicMaskParams::default()),
            Err(IngestError::SizeMismatch { .. })
        ));
    }

    /// The live estimator: the first two frames wait for the third and then equal the
    /// clip estimator's masks over those three frames; every later frame comes out as it
    /// arrives and finds the car about as well as the whole-clip masks; a frame of another
    /// size is refused without disturbing the stream.
    #[test]
    fn causal_masks_stream_and_agree_at_the_start() {
        let scene = TestScene::street(true);
        let pose = Pose::look_along(DVec3::new(0.0, 0.0, 2.0), DVec3::X);
        let erp = Erp::new(128, 64);
        let renders: Vec<_> = (0..10)
            .map(|f| scene.render_erp(&pose, f as f64 * 0.1, erp, 2))
            .collect();
        let params = DynamicMaskParams {
            window: Some(5),
            ..DynamicMaskParams::for_width(128)
        };
        let mut live = CausalMasks::new(params).unwrap();
        let mut got = Vec::new();
        for (t, r) in renders.iter().enumerate() {
            let ready = live.push(r.rgb.clone()).unwrap();
            match t {
                0 | 1 => assert!(ready.is_empty() && live.waiting() == t + 1),
                2 => assert_eq!(ready.len(), 3),
                _ => assert_eq!(ready.len(), 1),
            }
            if t == 4 {
                assert!(live.push(ImageF32::new(64, 32, 3)).is_err());
            }
            got.extend(ready);
        }
        assert_eq!(got.len(), 10);
        let first3: Vec<_> = renders[..3].iter().map(|r| r.rgb.clone()).collect();
        let clip = dynamic_masks(&first3, &DynamicMaskParams::for_width(128)).unwrap();
        for t in 0..3 {
            assert_eq!(got[t].data, clip[t].data, "frame {t}");
        }
        let mean = got
            .iter()
            .zip(&renders)
            .map(|(m, r)| mask_iou(m, &r.mask).unwrap())
            .sum::<f64>()
            / 10.0;
        eprintln!("causal window 5: mean IoU {mean:.3}");
        assert!(mean > 0.35, "causal mean IoU {mean}");
        let short = DynamicMaskParams {
            window: Some(2),
            ..params
        };
        assert!(CausalMasks::new(short).is_err());
    }

    #[test]
    fn iou_counts() {
        let a = ImageF32::from_vec(4, 1, 1, vec![1.0, 1.0, 0.0, 0.0]).unwrap();
        let b = ImageF32::from_vec(4, 1, 1, vec![0.0, 1.0, 1.0, 0.0]).unwrap();
        assert!((mask_iou(&a, &b).unwrap() - 1.0 / 3.0).abs() < 1e-12);
        assert_eq!(
            mask_iou(&ImageF32::new(4, 1, 1), &ImageF32::new(4, 1, 1)).unwrap(),
            1.0
        );
        assert!(mask_iou(&a, &ImageF32::new(3, 1, 1)).is_err());
    }
}
