//! The temporal-mode background of a live camera's sliding window, updated frame by frame.
//!
//! [`super::masks::background`] recomputes, for every pixel, which of the window's k
//! samples lie within τ/2 of each other: k(k−1)/2 distances a pixel (36 for the ingest
//! node's 9 frames), every frame, although only the newest frame is new. Here each pixel
//! keeps one closeness bit mask per window slot; a new frame clears the bit of the slot it
//! takes over (the evicted frame's) and computes its k−1 distances to the others, so a
//! frame costs k−1 distances a pixel (8 instead of 36). The winner and the average are then
//! chosen from the masks exactly as the definition does (largest set, ties to the set
//! nearest the channel medians, then the oldest frame; samples summed oldest first), so the
//! result equals `background(window, Mode)` bit for bit (tested below).

use super::masks::{background, insertion_median, Background};
use crate::img::ImageF32;
use rayon::prelude::*;

/// Longest window of the incremental path (its masks are `u16`s); the caller recomputes
/// longer windows in full.
pub(super) const SLIDING_MAX_FRAMES: usize = 16;

/// Closeness masks of the current window (see the module docs).
#[derive(Clone, Debug)]
pub(super) struct SlidingMode {
    window: usize,
    tau: f32,
    /// Row y, slot s, column x at `(y · window + s) · w + x`: bit t set when the samples
    /// of slots s and t at that pixel are within τ/2 (max-channel distance); bits only
    /// for slots holding a frame.
    near: Vec<u16>,
    /// The bits set in the `near` entry of the same index, kept with them
    /// (the default x86-64 target has no popcount instruction).
    count: Vec<u8>,
    /// Frames pushed so far; frame number i sits in slot i mod window.
    pushed: u64,
}

impl SlidingMode {
    /// `window` ≤ [`SLIDING_MAX_FRAMES`] frames, τ > 0 (both checked by the caller).
    pub(super) fn new(window: usize, tau: f32) -> Self {
        Self {
            window,
            tau,
            near: Vec::new(),
            count: Vec::new(),
            pushed: 0,
        }
    }

    /// Takes in the newest frame: `history` is the window after it was appended (oldest
    /// first, at most `window` frames, all of one size, the newest last) and must be the
    /// previous call's history with its oldest frame dropped when full. Returns the
    /// window's background once it holds ≥ 3 frames.
    pub(super) fn push(&mut self, history: &[ImageF32]) -> Option<ImageF32> {
        let newest = history.last()?;
        let (w, h, c) = (newest.width, newest.height, newest.channels);
        self.pushed += 1;
        let n = history.len();
        let out = match c {
            1 => self.slide::<1>(history),
            2 => self.slide::<2>(history),
            3 => self.slide::<3>(history),
            4 => self.slide::<4>(history),
            _ => {
                self.near.clear();
                return (n >= 3).then(|| background(history, 0, n, Background::Mode, self.tau));
            }
        };
        debug_assert_eq!(out.data.len(), w * h * c);
        (n >= 3).then_some(out)
    }

    /// [`Self::push`] for frames of `C` channels (`pushed` already counts the newest).
    /// Rows run in parallel, each in blocks of [`LANES`] pixels whose per-pixel steps are
    /// written lane by lane (so the compiler can vectorise them); a block's lanes with a
    /// tie to break by the median take the scalar definition.
    fn slide<const C: usize>(&mut self, history: &[ImageF32]) -> ImageF32 {
        let n = history.len();
        let (w, h) = (history[n - 1].width, history[n - 1].height);
        let window = self.window;
        if self.near.len() != w * h * window {
            self.near = vec![0; w * h * window];
            self.count = vec![0; w * h * window];
        }
        let first = self.pushed - n as u64;
        let mut slots = [0usize; SLIDING_MAX_FRAMES];
        for (j, sl) in slots[..n].iter_mut().enumerate() {
            *sl = ((first + j as u64) % window as u64) as usize;
        }
        let k = Kernel::<C> {
            n,
            window,
            slots,
            half_tau: 0.5 * self.tau,
        };
        let mut out = ImageF32::new(w, h, C);
        out.data
            .par_chunks_mut(w * C)
            .zip(self.near.par_chunks_mut(w * window))
            .zip(self.count.par_chunks_mut(w * window))
            .enumerate()
            .for_each(|(y, ((row, near_row), count_row))| {
                let mut frames: [&[f32]; SLIDING_MAX_FRAMES] = [&[]; SLIDING_MAX_FRAMES];
                for (f, img) in frames.iter_mut().zip(history) {
                    *f = &img.data[y * w * C..(y + 1) * w * C];
                }
                for x0 in (0..w).step_by(LANES) {
                    let lanes = LANES.min(w - x0);
                    k.block(&frames[..n], near_row, count_row, row, w, x0, lanes);
                }
            });
        out
    }
}

/// Pixels a block of [`SlidingMode::slide`] works on together.
const LANES: usize = 8;

/// The first `N` elements of `s` as an array (callers pass slices at least that long).
fn as_block<T, const N: usize>(s: &[T]) -> &[T; N] {
    s[..N].try_into().expect("a slice of N elements")
}

/// The first `N` elements of `s` as a mutable array.
fn as_block_mut<T, const N: usize>(s: &mut [T]) -> &mut [T; N] {
    (&mut s[..N]).try_into().expect("a slice of N elements")
}

/// One frame's step over a row: the window's size and slots (oldest first), τ/2.
struct Kernel<const C: usize> {
    n: usize,
    window: usize,
    slots: [usize; SLIDING_MAX_FRAMES],
    half_tau: f32,
}

impl<const C: usize> Kernel<C> {
    /// The pixels `x0 .. x0 + lanes` of one row: `frames` are the window's rows (oldest
    /// first), `near`/`count` the row's masks as `window` planes of `w`, `out` its
    /// background row.
    #[allow(clippy::too_many_arguments)]
    fn block(
        &self,
        frames: &[&[f32]],
        near: &mut [u16],
        count: &mut [u8],
        out: &mut [f32],
        w: usize,
        x0: usize,
        lanes: usize,
    ) {
        let (n, window) = (self.n, self.window);
        let slots = &self.slots[..n];
        let s = slots[n - 1];
        // samples[j][ch][l]; lanes past the row's end stay 0 and are never stored
        let mut smp = [[[0.0f32; LANES]; C]; SLIDING_MAX_FRAMES];
        let full = lanes == LANES;
        for (f, sj) in frames.iter().zip(smp.iter_mut()) {
            if full {
                let src = &f[x0 * C..][..LANES * C];
                for l in 0..LANES {
                    for ch in 0..C {
                        sj[ch][l] = src[l * C + ch];
                    }
                }
            } else {
                for l in 0..lanes {
                    for ch in 0..C {
                        sj[ch][l] = f[(x0 + l) * C + ch];
                    }
                }
            }
        }
        let mut nb = [[0u16; LANES]; SLIDING_MAX_FRAMES];
        let mut cnt = [[0u8; LANES]; SLIDING_MAX_FRAMES];
        for t in 0..window {
            let at = t * w + x0;
            if full {
                nb[t] = *as_block(&near[at..]);
                cnt[t] = *as_block(&count[at..]);
            } else {
                nb[t][..lanes].copy_from_slice(&near[at..at + lanes]);
                cnt[t][..lanes].copy_from_slice(&count[at..at + lanes]);
            }
        }
        // the slot's previous frame (evicted, if any) leaves every set
        let bit = 1u16 << s;
        for (nt, ct) in nb[..window].iter_mut().zip(cnt[..window].iter_mut()) {
            for l in 0..LANES {
                ct[l] -= u8::from(nt[l] & bit != 0);
                nt[l] &= !bit;
            }
        }
        // the newest frame's distances to the others (the only new pairs)
        let a = smp[n - 1];
        let mut mine = [bit; LANES];
        let mut k = [1u8; LANES];
        for (j, &t) in slots[..n - 1].iter().enumerate() {
            let mut d = [0.0f32; LANES];
            for ch in 0..C {
                for l in 0..LANES {
                    // = d.max(x): d is never NaN, and a NaN x leaves d as f32::max does
                    let x = (smp[j][ch][l] - a[ch][l]).abs();
                    d[l] = if x > d[l] { x } else { d[l] };
                }
            }
            for l in 0..LANES {
                let close = u16::from(d[l] <= self.half_tau);
                mine[l] |= close << t;
                k[l] += close as u8;
                nb[t][l] |= close << s;
                cnt[t][l] += close as u8;
            }
        }
        nb[s] = mine;
        cnt[s] = k;
        for t in 0..window {
            let at = t * w + x0;
            if full {
                *as_block_mut(&mut near[at..]) = nb[t];
                *as_block_mut(&mut count[at..]) = cnt[t];
            } else {
                near[at..at + lanes].copy_from_slice(&nb[t][..lanes]);
                count[at..at + lanes].copy_from_slice(&cnt[t][..lanes]);
            }
        }
        if n < 3 {
            return;
        }
        // the winner: the largest set, the oldest frame among equals
        let mut top = [0u8; LANES];
        for &t in slots {
            for l in 0..LANES {
                top[l] = top[l].max(cnt[t][l]);
            }
        }
        let mut winner = [0usize; LANES];
        let mut tied = [0u8; LANES];
        for (j, &t) in slots.iter().enumerate().rev() {
            for l in 0..LANES {
                let eq = cnt[t][l] == top[l];
                tied[l] += u8::from(eq);
                if eq {
                    winner[l] = j;
                }
            }
        }
        // ties between several largest sets go to the one nearest the channel medians
        for l in 0..lanes {
            if top[l] as usize != n && tied[l] > 1 {
                winner[l] = self.median_winner(&smp[..n], l, top[l], |j| cnt[slots[j]][l]);
            }
        }
        let mut set = [0u16; LANES];
        let mut m = [0u8; LANES];
        for (j, &t) in slots.iter().enumerate() {
            for l in 0..LANES {
                if winner[l] == j {
                    set[l] = nb[t][l];
                    m[l] = cnt[t][l];
                }
            }
        }
        // the winner's samples summed oldest first (adding +0.0 for the others changes
        // no bit: the sum starts at +0.0 and can never become −0.0)
        let mut acc = [[0.0f32; LANES]; C];
        for (j, &t) in slots.iter().enumerate() {
            for ch in 0..C {
                for l in 0..LANES {
                    let v = if set[l] & (1 << t) != 0 {
                        smp[j][ch][l]
                    } else {
                        0.0
                    };
                    acc[ch][l] += v;
                }
            }
        }
        for l in 0..lanes {
            let div = f32::from(m[l]).max(1.0);
            for ch in 0..C {
                out[(x0 + l) * C + ch] = acc[ch][l] / div;
            }
        }
    }

    /// The definition's tie-break in lane `l`: among the samples whose count is `top`, the
    /// first nearest the channel medians (insertion sort under the total order).
    fn median_winner(
        &self,
        smp: &[[[f32; LANES]; C]],
        l: usize,
        top: u8,
        count: impl Fn(usize) -> u8,
    ) -> usize {
        let mut sorted = [0.0f32; SLIDING_MAX_FRAMES];
        let mut med = [0.0f32; C];
        for (ch, md) in med.iter_mut().enumerate() {
            *md = insertion_median(smp.iter().map(|sj| sj[ch][l]), &mut sorted);
        }
        let mut best = (f32::INFINITY, 0usize);
        for (j, sj) in smp.iter().enumerate() {
            if count(j) == top {
                let mut d = 0.0f32;
                for ch in 0..C {
                    d = d.max((sj[ch][l] - med[ch]).abs());
                }
                if d < best.0 {
                    best = (d, j);
                }
            }
        }
        best.1
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::VecDeque;

    /// A static background with noise, exact repeats (ties) and a block sliding past.
    fn frames(n: usize, w: usize, h: usize, c: usize, seed: u64) -> Vec<ImageF32> {
        let mut rng = crate::util::Rng::new(seed);
        let bg: Vec<f32> = (0..w * h * c).map(|_| rng.f64() as f32).collect();
        (0..n)
            .map(|t| {
                let mut f = ImageF32::new(w, h, c);
                for (i, v) in f.data.iter_mut().enumerate() {
                    let x = (i / c) % w;
                    let y = i / c / w;
                    let moving = (x + w - (2 * t) % w) % w < 3 && y < h / 2;
                    *v = if moving {
                        rng.f64() as f32
                    } else if x.is_multiple_of(4) {
                        bg[i]
                    } else if x.is_multiple_of(7) {
                        // two alternating values: the even windows' ties
                        bg[i] + if t % 2 == 0 { 0.2 } else { 0.0 }
                    } else {
                        bg[i] + 0.03 * (rng.f64() as f32 - 0.5)
                    };
                }
                f
            })
            .collect()
    }

    /// Frame after frame, through the fill-up and many evictions, the incremental
    /// background is the full recomputation's bit for bit (windows 3 to 16, 1 and 3
    /// channels, two thresholds).
    #[test]
    fn the_sliding_background_equals_the_full_recomputation() {
        for (window, c, tau) in [(9, 3, 0.06), (3, 3, 0.06), (4, 1, 0.3), (16, 3, 0.06)] {
            let all = frames(window + 12, 19, 6, c, window as u64);
            let mut live = SlidingMode::new(window, tau);
            let mut history = VecDeque::new();
            for (i, f) in all.into_iter().enumerate() {
                if history.len() == window {
                    history.pop_front();
                }
                history.push_back(f);
                let h = history.make_contiguous();
                let got = live.push(h);
                if h.len() < 3 {
                    assert!(got.is_none(), "frame {i}");
                    continue;
                }
                let got = got.expect("a background from the third frame on");
                let want = background(h, 0, h.len(), Background::Mode, tau);
                let same = got
                    .data
                    .iter()
                    .zip(&want.data)
                    .all(|(a, b)| a.to_bits() == b.to_bits());
                assert!(same, "window {window}, c {c}, τ {tau}: frame {i} differs");
            }
        }
    }

    /// Frames of more channels than the fast path's arrays are recomputed in full.
    #[test]
    fn many_channels_are_recomputed() {
        let all = frames(5, 7, 3, 5, 1);
        let mut live = SlidingMode::new(4, 0.06);
        let mut history = VecDeque::new();
        for f in all {
            if history.len() == 4 {
                history.pop_front();
            }
            history.push_back(f);
            let h = history.make_contiguous();
            let got = live.push(h);
            assert_eq!(
                got.map(|g| g.data),
                (h.len() >= 3).then(|| background(h, 0, h.len(), Background::Mode, 0.06).data)
            );
        }
    }
}
