//! Latency as a measured output: for every frame set, from the ingest node's receipt of its
//! newest image (this host's wall clock, so a replayed recording measures like a live
//! camera) to ingest publishing it, the bridge node publishing the set, the end of the
//! first training step that trained it ("model"), and the first render answered from a
//! snapshot that holds it ("render"). p50 / p99 over the last [`WINDOW`] sets of each.
//!
//! Clocks: every time is the wall clock of the host that took it; on one host (or hosts
//! synchronised by NTP/PTP, as camera networks are) they compare directly. A time of 0 is
//! unknown (e.g. a set from an older bridge node) and is left out.

use std::collections::{HashMap, VecDeque};

use super::bridge::SetTiming;

/// Sets each percentile is taken over.
pub const WINDOW: usize = 100;

/// Sets waiting for their first step or render at most (older ones are forgotten: a
/// window that never trains a frame must not grow this).
const MAX_AWAITING: usize = 4096;

/// The newest `WINDOW` samples of one latency (ms).
#[derive(Clone, Debug, Default)]
pub struct LatencyWindow {
    samples: VecDeque<f64>,
}

impl LatencyWindow {
    pub fn push(&mut self, ms: f64) {
        if !ms.is_finite() {
            return;
        }
        self.samples.push_back(ms.max(0.0));
        while self.samples.len() > WINDOW {
            self.samples.pop_front();
        }
    }

    pub fn len(&self) -> usize {
        self.samples.len()
    }

    pub fn is_empty(&self) -> bool {
        self.samples.is_empty()
    }

    /// The `q`-quantile (0–1, nearest rank), 0 without samples.
    pub fn quantile(&self, q: f64) -> f64 {
        if self.samples.is_empty() {
            return 0.0;
        }
        let mut v: Vec<f64> = self.samples.iter().copied().collect();
        v.sort_by(f64::total_cmp);
        let rank = (q.clamp(0.0, 1.0) * v.len() as f64).ceil() as usize;
        v[rank.clamp(1, v.len()) - 1]
    }

    pub fn p50(&self) -> f64 {
        self.quantile(0.5)
    }

    pub fn p99(&self) -> f64 {
        self.quantile(0.99)
    }
}

/// The four latencies of the suite.
#[derive(Clone, Debug, Default)]
pub struct SuiteLatency {
    pub ingest: LatencyWindow,
    pub bridge: LatencyWindow,
    pub model: LatencyWindow,
    pub render: LatencyWindow,
}

/// Follows each set from its arrival to its first step and its first render.
#[derive(Debug, Default)]
pub struct LatencyTracker {
    pub windows: SuiteLatency,
    /// Frame id → receipt time, until a step trains it.
    awaiting_step: HashMap<u64, i64>,
    /// (step after which it was trained, receipt time), until a render shows it.
    awaiting_render: VecDeque<(u64, i64)>,
    /// Newest "model" latency (ms).
    pub newest_model_ms: f64,
    /// Sets trained by at least one step.
    pub trained: u64,
}

fn ms_between(from_ns: i64, to_ns: i64) -> Option<f64> {
    (from_ns > 0 && to_ns > 0).then(|| (to_ns - from_ns) as f64 * 1e-6)
}

impl LatencyTracker {
    /// A set entered the model as frame `id`.
    pub fn added(&mut self, id: u64, t: &SetTiming) {
        if let Some(ms) = ms_between(t.received_ns, t.ingest_published_ns) {
            self.windows.ingest.push(ms);
        }
        if let Some(ms) = ms_between(t.received_ns, t.bridge_published_ns) {
            self.windows.bridge.push(ms);
        }
        if t.received_ns > 0 {
            if self.awaiting_step.len() >= MAX_AWAITING {
                if let Some(oldest) = self.awaiting_step.keys().min().copied() {
                    self.awaiting_step.remove(&oldest);
                }
            }
            self.awaiting_step.insert(id, t.received_ns);
        }
    }

    /// A frame left the pool untrained (window, refusal): it is not waited for.
    pub fn forget(&mut self, id: u64) {
        self.awaiting_step.remove(&id);
    }

    /// Step `step` ended at `now_ns` and trained `frames`.
    pub fn stepped(&mut self, step: u64, frames: &[u64], now_ns: i64) {
        for id in frames {
            if let Some(received) = self.awaiting_step.remove(id) {
                self.trained += 1;
                if let Some(ms) = ms_between(received, now_ns) {
                    self.windows.model.push(ms);
                    self.newest_model_ms = ms;
                }
                self.awaiting_render.push_back((step, received));
                while self.awaiting_render.len() > MAX_AWAITING {
                    self.awaiting_render.pop_front();
                }
            }
        }
    }

    /// A render from the snapshot of step `step` was answered at `now_ns`: every set
    /// trained by then is shown for the first time.
    pub fn rendered(&mut self, step: u64, now_ns: i64) {
        while let Some(&(s, received)) = self.awaiting_render.front() {
            if s > step {
                break;
            }
            self.awaiting_render.pop_front();
            if let Some(ms) = ms_between(received, now_ns) {
                self.windows.render.push(ms);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantiles_are_nearest_rank_over_the_newest_window() {
        let mut w = LatencyWindow::default();
        assert_eq!(w.p50(), 0.0);
        for i in 1..=100 {
            w.push(i as f64);
        }
        assert_eq!(w.p50(), 50.0);
        assert_eq!(w.p99(), 99.0);
        assert_eq!(w.quantile(1.0), 100.0);
        w.push(f64::NAN);
        assert_eq!(w.len(), 100, "non-finite samples are not taken");
        for _ in 0..WINDOW {
            w.push(7.0);
        }
        assert_eq!(w.len(), WINDOW);
        assert_eq!(w.p99(), 7.0, "old samples leave the window");
    }

    #[test]
    fn a_set_is_timed_to_its_first_step_and_its_first_render() {
        let mut t = LatencyTracker::default();
        let ms = 1_000_000i64;
        let timing = SetTiming {
            received_ns: 1000 * ms,
            ingest_published_ns: 1005 * ms,
            bridge_published_ns: 1040 * ms,
            ..SetTiming::default()
        };
        t.added(7, &timing);
        assert_eq!(t.windows.ingest.p50(), 5.0);
        assert_eq!(t.windows.bridge.p50(), 40.0);
        // a step that trained another frame does not count for this one
        t.stepped(1, &[3], 1100 * ms);
        assert!(t.windows.model.is_empty());
        t.stepped(2, &[7], 1200 * ms);
        assert_eq!(t.windows.model.p50(), 200.0);
        assert_eq!(t.newest_model_ms, 200.0);
        // a later step training it again is not its first
        t.stepped(3, &[7], 1300 * ms);
        assert_eq!(t.windows.model.len(), 1);
        // a render of an older snapshot does not show it; the next one does, once
        t.rendered(1, 1250 * ms);
        assert!(t.windows.render.is_empty());
        t.rendered(2, 1400 * ms);
        assert_eq!(t.windows.render.p50(), 400.0);
        t.rendered(5, 1500 * ms);
        assert_eq!(t.windows.render.len(), 1);
        // unknown times are left out
        t.added(8, &SetTiming::default());
        t.stepped(4, &[8], 1600 * ms);
        assert_eq!((t.windows.ingest.len(), t.windows.model.len()), (1, 1));
        assert!(!t.windows.model.is_empty() && !t.windows.render.is_empty());
        assert_eq!(t.trained, 1, "one set trained");
    }

    /// A time of 0 is unknown on either side, alone or with the other known; a set whose
    /// receipt is unknown is not waited for; a forgotten set is not timed; the waits are
    /// bounded at exactly MAX_AWAITING, keeping the newest.
    #[test]
    fn unknown_times_are_left_out_and_the_waits_are_bounded() {
        let ms = 1_000_000i64;
        assert_eq!(ms_between(0, 5 * ms), None);
        assert_eq!(ms_between(5 * ms, 0), None);
        assert_eq!(ms_between(5 * ms, 7 * ms), Some(2.0));
        let mut t = LatencyTracker::default();
        // receipt known, ingest and bridge unknown: nothing for those two
        t.added(
            1,
            &SetTiming {
                received_ns: 1000 * ms,
                ..SetTiming::default()
            },
        );
        assert!(t.windows.ingest.is_empty() && t.windows.bridge.is_empty());
        // receipt unknown: not waited for, so a step does not count it as trained
        t.added(
            2,
            &SetTiming {
                ingest_published_ns: 1005 * ms,
                bridge_published_ns: 1010 * ms,
                ..SetTiming::default()
            },
        );
        assert!(t.windows.ingest.is_empty() && t.windows.bridge.is_empty());
        // a forgotten set is not timed either
        t.added(
            3,
            &SetTiming {
                received_ns: 1001 * ms,
                ..SetTiming::default()
            },
        );
        t.forget(3);
        t.stepped(1, &[1, 2, 3], 1100 * ms);
        assert_eq!(t.trained, 1, "only set 1 was waited for");
        assert_eq!(t.windows.model.len(), 1);
        assert_eq!(t.windows.model.p50(), 100.0);
        // bounds: MAX_AWAITING sets wait at most, the newest kept
        let mut b = LatencyTracker::default();
        let timing = |i: u64| SetTiming {
            received_ns: (1000 + i as i64) * ms,
            ..SetTiming::default()
        };
        for i in 0..(MAX_AWAITING as u64 + 5) {
            b.added(i, &timing(i));
        }
        assert_eq!(b.awaiting_step.len(), MAX_AWAITING);
        assert!(!b.awaiting_step.contains_key(&4) && b.awaiting_step.contains_key(&5));
        let all: Vec<u64> = (0..(MAX_AWAITING as u64 + 5)).collect();
        b.stepped(1, &all, 9_000_000 * ms);
        assert_eq!(b.trained, MAX_AWAITING as u64);
        assert_eq!(b.awaiting_render.len(), MAX_AWAITING);
        // below the bound nothing is pushed out
        let mut c = LatencyTracker::default();
        c.added(1, &timing(1));
        c.added(2, &timing(2));
        c.stepped(1, &[1, 2], 2000 * ms);
        assert_eq!((c.trained, c.awaiting_render.len()), (2, 2));
    }
}
