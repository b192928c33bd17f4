//! Owns the node runtime: the one event loop every node process runs — take inputs,
//! work, publish outputs, fire periodic ticks (logs, status, point clouds), and stop on
//! SIGINT/SIGTERM, on a stop set by one of the node's own threads, or after `--duration`.
//! A node's loop body is a closure that polls its subscriptions and says whether it did
//! anything; the runtime sleeps a short idle period only after a turn without work, so a
//! busy node never waits and an idle one does not spin. Transport-free: nothing here knows
//! a topic.
//!
//! The clock is read once per turn ([`Turn::now`], [`Turn::wall_ns`]): every tick and
//! every stamp of one turn agree.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

/// Wall-clock time in ns since the Unix epoch (0 if the clock is before it).
pub fn wall_ns() -> i64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos() as i64)
        .unwrap_or(0)
}

/// SIGINT/SIGTERM set `stop` (a clean shutdown: threads finish, counts are logged).
pub fn install_stop_signals(stop: &Arc<AtomicBool>) {
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        if let Err(e) = signal_hook::flag::register(sig, stop.clone()) {
            tracing::warn!("cannot handle signal {sig}: {e}");
        }
    }
}

/// A periodic tick: due once per `period` (the first time at once).
#[derive(Debug, Clone)]
pub struct Every {
    period: Duration,
    next: Option<Instant>,
}

impl Every {
    pub fn new(period: Duration) -> Self {
        Self { period, next: None }
    }

    /// Like [`Every::new`], but first due one period after `now`.
    pub fn after(period: Duration, now: Instant) -> Self {
        Self {
            period,
            next: Some(now + period),
        }
    }

    /// True when the tick is due at `now`; the next one is then a period later (a late
    /// turn does not make ticks pile up).
    pub fn due(&mut self, now: Instant) -> bool {
        match self.next {
            Some(t) if now < t => false,
            _ => {
                self.next = Some(now + self.period);
                true
            }
        }
    }
}

/// What a turn tells the runtime.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Flow {
    /// The turn did work: the next one starts at once.
    Busy,
    /// Nothing came in: the runtime idles before the next turn.
    Idle,
    /// The node is done (its input ended, or it failed and said so).
    Stop,
}

/// Why the loop ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stopped {
    /// The stop flag (a signal, or one of the node's threads).
    Requested,
    /// `duration` passed.
    Duration,
    /// The loop body returned [`Flow::Stop`].
    ByNode,
}

/// One turn of the loop: the clock, read once.
#[derive(Debug, Clone, Copy)]
pub struct Turn {
    /// Monotonic time of the turn (for ticks and ages).
    pub now: Instant,
    /// Wall-clock time of the turn, ns since the Unix epoch (for stamps).
    pub wall_ns: i64,
}

/// The node runtime (module doc).
#[derive(Debug, Clone)]
pub struct Runtime {
    stop: Arc<AtomicBool>,
    duration: Option<Duration>,
    idle: Duration,
}

impl Runtime {
    /// A runtime whose loop idles `idle` after a turn without work and ends after
    /// `duration_s` seconds (none: until stopped). Stops on SIGINT/SIGTERM once
    /// [`Runtime::with_signals`] is called.
    pub fn new(idle: Duration, duration_s: Option<f64>) -> Self {
        Self {
            stop: Arc::new(AtomicBool::new(false)),
            duration: duration_s
                .filter(|d| d.is_finite() && *d > 0.0)
                .map(Duration::from_secs_f64),
            idle,
        }
    }

    /// A runtime for a loop on a thread of a node, stopped with the node: `stop` is the
    /// node's stop flag (no duration of its own).
    pub fn sharing(stop: Arc<AtomicBool>, idle: Duration) -> Self {
        Self {
            stop,
            duration: None,
            idle,
        }
    }

    /// SIGINT and SIGTERM stop the loop (a clean stop).
    pub fn with_signals(self) -> Self {
        install_stop_signals(&self.stop);
        // a window for the process tests: a signal after the handlers are in and before
        // the node has joined the graph
        crate::util::failpoint("node.before_graph");
        self
    }

    /// The stop flag: the node's threads set it to end the loop, and read it to end
    /// their own work with the node.
    pub fn stop_flag(&self) -> Arc<AtomicBool> {
        self.stop.clone()
    }

    pub fn stopping(&self) -> bool {
        self.stop.load(Ordering::Relaxed)
    }

    /// Runs `turn` until the node is stopped, `duration` passes or `turn` says
    /// [`Flow::Stop`]; an error of `turn` ends the loop and is returned. After the loop
    /// the stop flag is set, so the node's threads end with it.
    pub fn run<E>(&self, mut turn: impl FnMut(Turn) -> Result<Flow, E>) -> Result<Stopped, E> {
        let t0 = Instant::now();
        let why = loop {
            if self.stopping() {
                break Stopped::Requested;
            }
            let now = Instant::now();
            let elapsed = now - t0;
            if self.duration.is_some_and(|d| elapsed >= d) {
                break Stopped::Duration;
            }
            let t = Turn {
                now,
                wall_ns: wall_ns(),
            };
            match turn(t) {
                Ok(Flow::Busy) => {}
                Ok(Flow::Idle) => std::thread::sleep(self.idle),
                Ok(Flow::Stop) => break Stopped::ByNode,
                Err(e) => {
                    self.stop.store(true, Ordering::Relaxed);
                    return Err(e);
                }
            }
        };
        self.stop.store(true, Ordering::Relaxed);
        Ok(why)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The wall clock is the system's, in ns since the Unix epoch (stamps compare with a
    /// camera's and another host's).
    #[test]
    fn wall_ns_is_the_system_clock_in_nanoseconds() {
        let before = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .unwrap()
            .as_nanos() as i64;
        let w = wall_ns();
        assert!(w >= before && w - before < 1_000_000_000, "{w} vs {before}");
    }

    #[test]
    fn a_tick_is_due_once_per_period_and_late_turns_do_not_pile_up() {
        let t0 = Instant::now();
        let s = Duration::from_secs(1);
        let mut e = Every::new(s);
        assert!(e.due(t0), "the first turn");
        assert!(!e.due(t0 + Duration::from_millis(999)));
        assert!(e.due(t0 + s));
        // a turn 5 s late fires once, and the next is a period after it
        assert!(e.due(t0 + 6 * s));
        assert!(!e.due(t0 + 6 * s + Duration::from_millis(500)));
        assert!(e.due(t0 + 7 * s));
        let mut later = Every::after(s, t0);
        assert!(!later.due(t0));
        assert!(later.due(t0 + s));
    }

    #[test]
    fn the_loop_ends_on_the_nodes_word_a_stop_or_its_duration() {
        // by the node, after three turns
        let rt = Runtime::new(Duration::from_millis(1), None);
        let mut n = 0;
        let why = rt
            .run(|_| {
                n += 1;
                Ok::<_, ()>(if n == 3 { Flow::Stop } else { Flow::Busy })
            })
            .unwrap();
        assert_eq!((why, n), (Stopped::ByNode, 3));
        assert!(rt.stopping(), "the node's threads are told");
        // by a thread of the node
        let rt = Runtime::new(Duration::from_millis(1), None);
        let flag = rt.stop_flag();
        let h = std::thread::spawn(move || {
            std::thread::sleep(Duration::from_millis(30));
            flag.store(true, Ordering::Relaxed);
        });
        let why = rt.run(|_| Ok::<_, ()>(Flow::Idle)).unwrap();
        h.join().unwrap();
        assert_eq!(why, Stopped::Requested);
        // by its duration: not before it
        let rt = Runtime::new(Duration::from_millis(1), Some(0.05));
        let t0 = Instant::now();
        let mut last = t0;
        let why = rt
            .run(|t| {
                assert!(t.now >= last && t.wall_ns > 0);
                last = t.now;
                Ok::<_, ()>(Flow::Idle)
            })
            .unwrap();
        assert_eq!(why, Stopped::Duration);
        assert!(t0.elapsed() >= Duration::from_millis(50));
        // an error ends it, and is returned
        let rt = Runtime::new(Duration::from_millis(1), None);
        assert_eq!(rt.run(|_| Err::<Flow, _>("broken")), Err("broken"));
        assert!(rt.stopping());
    }
}
