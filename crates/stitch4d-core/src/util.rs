//! Owns small shared helpers: a deterministic seeded RNG (so generated scenes, benches
//! and tests are reproducible bit for bit across machines), the progress-bar style and
//! lowering a thread's scheduling priority.

/// SplitMix64 (Steele, Lea & Flood 2014, "Fast splittable pseudorandom number
/// generators"): tiny, fast, and good enough for procedural content and initialisation.
#[derive(Clone, Debug)]
pub struct Rng {
    state: u64,
}

impl Rng {
    pub fn new(seed: u64) -> Self {
        Self {
            state: seed ^ 0x9E37_79B9_7F4A_7C15,
        }
    }

    /// The generator's state (for checkpoints; [`Rng::from_state`] continues the stream).
    pub fn state(&self) -> u64 {
        self.state
    }

    /// Continues a stream from [`Rng::state`].
    pub fn from_state(state: u64) -> Self {
        Self { state }
    }

    /// An independent stream derived from this seed and a label (e.g. an object index).
    pub fn fork(&self, label: u64) -> Self {
        let mut r = Self::new(self.state ^ label.wrapping_mul(0xD6E8_FEB8_6659_FD93));
        r.next_u64();
        r
    }

    pub fn next_u64(&mut self) -> u64 {
        self.state = self.state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in [0, 1).
    pub fn f64(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// Uniform in [lo, hi).
    pub fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.f64()
    }

    /// Uniform integer in [0, n) (n > 0).
    pub fn below(&mut self, n: usize) -> usize {
        (((self.next_u64() >> 32) * n as u64) >> 32) as usize
    }

    /// Standard normal (Box–Muller).
    pub fn normal(&mut self) -> f64 {
        let u1 = self.f64().max(1e-300);
        let u2 = self.f64();
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }

    /// True with probability p.
    pub fn chance(&mut self, p: f64) -> bool {
        self.f64() < p
    }
}

/// The progress-bar style shared by long-running commands.
pub fn progress_bar(len: u64, what: &str) -> indicatif::ProgressBar {
    let pb = indicatif::ProgressBar::new(len);
    let style = indicatif::ProgressStyle::with_template(
        "{prefix:>12} [{bar:30}] {pos}/{len} {msg} ({elapsed}, eta {eta})",
    )
    .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar())
    .progress_chars("=> ");
    pb.set_style(style);
    pb.set_prefix(what.to_string());
    pb
}

/// Lowers the calling thread's scheduling priority by `nice` (Linux: per thread), so
/// background work (training, static-scene refreshes) yields the cores to the work a
/// client waits for. A refusal is logged, never fatal.
pub fn lower_thread_priority(nice: u8) {
    if nice == 0 {
        return;
    }
    let tid = rustix::thread::gettid();
    if let Err(e) = rustix::process::setpriority_process(Some(tid), i32::from(nice)) {
        tracing::warn!("thread priority not lowered (nice {nice}): {e}");
    }
}

/// Environment variable naming a fault point, for tests of what a crash or a signal at
/// that point leaves behind: `NAME` aborts at its first hit, `NAME:K` at its K-th,
/// `NAME:K:sleep=MS` sleeps MS milliseconds there instead (a window to signal the process
/// in).
pub const FAILPOINT_ENV: &str = "STITCH4D_FAILPOINT";

/// A deterministic fault point (a "failpoint", after the FreeBSD/TiKV idiom): when
/// [`FAILPOINT_ENV`] names `name`, at the hit it counts to the process aborts — no
/// unwinding, no destructors, no buffered output flushed, as a power cut or `SIGKILL`
/// would leave it — or sleeps, when the spec says so. Unset (the normal case) it costs
/// one environment lookup; it sits only where that is noise (a checkpoint's write and
/// rename, a set entering the model, a render).
pub fn failpoint(name: &str) {
    use std::sync::atomic::{AtomicU64, Ordering};
    static HITS: AtomicU64 = AtomicU64::new(0);
    let Some(spec) = std::env::var_os(FAILPOINT_ENV) else {
        return;
    };
    let spec = spec.to_string_lossy();
    let mut parts = spec.split(':');
    if parts.next() != Some(name) {
        return;
    }
    let at = parts
        .next()
        .and_then(|k| k.parse::<u64>().ok())
        .unwrap_or(1);
    let sleep_ms = parts
        .next()
        .and_then(|a| a.strip_prefix("sleep="))
        .and_then(|ms| ms.parse::<u64>().ok());
    let hit = HITS.fetch_add(1, Ordering::SeqCst) + 1;
    if hit != at {
        return;
    }
    match sleep_ms {
        Some(ms) => {
            eprintln!("failpoint {name} (hit {hit}): sleeping {ms} ms ({FAILPOINT_ENV})");
            std::thread::sleep(std::time::Duration::from_millis(ms));
        }
        None => {
            eprintln!("failpoint {name} (hit {hit}): aborting ({FAILPOINT_ENV})");
            std::process::abort();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rng_is_deterministic_and_uniform_enough() {
        let mut a = Rng::new(7);
        let mut b = Rng::new(7);
        let xs: Vec<f64> = (0..1000).map(|_| a.f64()).collect();
        let ys: Vec<f64> = (0..1000).map(|_| b.f64()).collect();
        assert_eq!(xs, ys);
        let mean = xs.iter().sum::<f64>() / 1000.0;
        assert!((mean - 0.5).abs() < 0.05, "mean {mean}");
        assert!(xs.iter().all(|&x| (0.0..1.0).contains(&x)));
        let mut c = Rng::new(8);
        assert_ne!(c.f64(), xs[0]);
        let n: Vec<usize> = (0..100).map(|_| a.below(3)).collect();
        assert!(n.iter().all(|&k| k < 3) && n.contains(&0) && n.contains(&2));
    }
}
