//! The hand-over between a stage that produces and a stage that may be busy: a bounded
//! queue where the newest input wins. A busy consumer takes the newest complete input
//! next instead of working through a backlog that grows with the stream's length; every
//! input pushed out is counted (and returned to the producer, which logs it).
//!
//! With capacity 1 this is "latest wins"; a larger capacity lets short bursts through
//! (e.g. the reconstruction node's frame sets while a step runs) and still bounds memory
//! and age.

use std::collections::VecDeque;
use std::sync::{Condvar, Mutex};
use std::time::Duration;

/// A bounded newest-wins queue shared by one producer and one consumer.
#[derive(Debug)]
pub struct LatestQueue<T> {
    inner: Mutex<Inner<T>>,
    ready: Condvar,
    capacity: usize,
}

#[derive(Debug)]
struct Inner<T> {
    items: VecDeque<T>,
    replaced: u64,
    closed: bool,
}

impl<T> LatestQueue<T> {
    /// A queue holding at most `capacity` (≥ 1) inputs.
    pub fn new(capacity: usize) -> Self {
        Self {
            inner: Mutex::new(Inner {
                items: VecDeque::new(),
                replaced: 0,
                closed: false,
            }),
            ready: Condvar::new(),
            capacity: capacity.max(1),
        }
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, Inner<T>> {
        // a panicking holder cannot leave the queue inconsistent (every change is one
        // VecDeque operation), so a poisoned lock is taken over
        self.inner.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Adds `item`; returns the oldest input it pushed out (counted), if the queue was full.
    pub fn push(&self, item: T) -> Option<T> {
        let mut g = self.lock();
        g.items.push_back(item);
        let out = if g.items.len() > self.capacity {
            g.replaced += 1;
            g.items.pop_front()
        } else {
            None
        };
        drop(g);
        self.ready.notify_one();
        out
    }

    /// Pushes out, oldest first, the waiting inputs that `keep` refuses (counted as
    /// replaced), stopping at the first it keeps; returns them. A queue bounded by age:
    /// `keep` = "no more than N seconds older than the newest".
    pub fn drop_older(&self, keep: impl Fn(&T) -> bool) -> Vec<T> {
        let mut g = self.lock();
        let mut out = Vec::new();
        while g.items.front().is_some_and(|x| !keep(x)) {
            if let Some(x) = g.items.pop_front() {
                out.push(x);
                g.replaced += 1;
            }
        }
        out
    }

    /// Adds `item` stamped `stamp_of(item)` after pushing out every waiting input more than
    /// `max_lag_ns` older (and, at capacity, the oldest); returns what it pushed out, all
    /// counted. The hand-over of the bridge and reconstruction nodes.
    pub fn push_within(&self, item: T, max_lag_ns: i64, stamp_of: impl Fn(&T) -> i64) -> Vec<T> {
        let newest = stamp_of(&item);
        let mut out = self.drop_older(|x| newest.saturating_sub(stamp_of(x)) <= max_lag_ns);
        out.extend(self.push(item));
        out
    }

    /// The oldest input waiting, waiting at most `timeout` for one; `None` on timeout or
    /// when closed and empty.
    pub fn pop_timeout(&self, timeout: Duration) -> Option<T> {
        let mut g = self.lock();
        if g.items.is_empty() && !g.closed {
            g = self
                .ready
                .wait_timeout_while(g, timeout, |i| i.items.is_empty() && !i.closed)
                .map(|(g, _)| g)
                .unwrap_or_else(|e| e.into_inner().0);
        }
        g.items.pop_front()
    }

    /// Everything waiting, oldest first, without blocking.
    pub fn drain(&self) -> Vec<T> {
        self.lock().items.drain(..).collect()
    }

    /// Inputs pushed out by newer ones so far.
    pub fn replaced(&self) -> u64 {
        self.lock().replaced
    }

    /// Inputs waiting now.
    pub fn len(&self) -> usize {
        self.lock().items.len()
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// No more inputs will come: a waiting consumer wakes up.
    pub fn close(&self) {
        self.lock().closed = true;
        self.ready.notify_all();
    }

    pub fn is_closed(&self) -> bool {
        self.lock().closed
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::Arc;
    use std::time::Instant;

    #[test]
    fn the_newest_inputs_win_and_every_replaced_one_is_counted() {
        let q = LatestQueue::new(2);
        assert_eq!(q.push(1), None);
        assert_eq!(q.push(2), None);
        // at capacity N the (N+1)-th input pushes the oldest out
        assert_eq!(q.push(3), Some(1));
        assert_eq!(q.push(4), Some(2));
        assert_eq!(q.replaced(), 2);
        assert_eq!(q.len(), 2);
        assert!(!q.is_empty() && !q.is_closed());
        assert_eq!(q.drain(), vec![3, 4]);
        assert!(q.is_empty());
        let one = LatestQueue::new(0); // capacity is at least 1: latest wins
        one.push('a');
        assert_eq!(one.push('b'), Some('a'));
        assert_eq!(one.pop_timeout(Duration::ZERO), Some('b'));
        assert_eq!(one.replaced(), 1);
        // bounded by age: what is more than 2 older than the newest goes, oldest first
        let aged = LatestQueue::new(10);
        for t in [1, 2, 3, 5, 6] {
            aged.push(t);
        }
        assert_eq!(aged.drop_older(|t| *t >= 6 - 2), vec![1, 2, 3]);
        assert_eq!(aged.replaced(), 3);
        assert_eq!(aged.drain(), vec![5, 6]);
    }

    /// `push_within` pushes out what is more than `max_lag_ns` older than the new input
    /// (a lag of exactly `max_lag_ns` stays), then the oldest at capacity; all counted.
    #[test]
    fn push_within_bounds_the_queue_by_age_and_by_capacity() {
        let q = LatestQueue::new(3);
        let id = |t: &i64| *t;
        assert!(q.push_within(10, 5, id).is_empty());
        assert!(q.push_within(12, 5, id).is_empty());
        // 16 − 10 = 6 > 5: out; 16 − 12 = 4: stays
        assert_eq!(q.push_within(16, 5, id), vec![10]);
        // 17 − 12 = 5: exactly the lag, stays
        assert!(q.push_within(17, 5, id).is_empty());
        assert_eq!(q.replaced(), 1);
        // at capacity (12, 16, 17 waiting) a fourth within the lag pushes the oldest out
        assert_eq!(q.push_within(17, 5, id), vec![12]);
        assert_eq!(q.replaced(), 2);
        assert_eq!(q.drain(), vec![16, 17, 17]);
        // a far newer input pushes out everything older than the lag, oldest first
        let far = LatestQueue::new(8);
        for t in [1, 2, 3] {
            far.push(t);
        }
        assert_eq!(far.push_within(100, 10, id), vec![1, 2, 3]);
        assert_eq!((far.replaced(), far.drain()), (3, vec![100]));
    }

    #[test]
    fn a_waiting_consumer_wakes_for_an_input_and_for_close() {
        let q = Arc::new(LatestQueue::new(1));
        let t = Instant::now();
        assert_eq!(q.pop_timeout(Duration::from_millis(30)), None::<u32>);
        assert!(t.elapsed() >= Duration::from_millis(30), "it waited");
        let q2 = q.clone();
        let h = std::thread::spawn(move || q2.pop_timeout(Duration::from_secs(20)));
        std::thread::sleep(Duration::from_millis(20));
        q.push(7);
        assert_eq!(h.join().unwrap(), Some(7));
        let q2 = q.clone();
        let t = Instant::now();
        let h = std::thread::spawn(move || q2.pop_timeout(Duration::from_secs(20)));
        std::thread::sleep(Duration::from_millis(20));
        q.close();
        assert_eq!(h.join().unwrap(), None);
        assert!(t.elapsed() < Duration::from_secs(10), "close woke it");
        assert!(q.is_closed());
    }
}
