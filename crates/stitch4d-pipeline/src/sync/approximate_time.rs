//! The ApproximateTime synchronisation policy of ROS `message_filters`, ported to Rust.
//!
//! Algorithm: Vincent Rabaud's adaptive algorithm in `message_filters/sync_policies/
//! approximate_time.h` (Willow Garage, BSD), as documented on
//! wiki.ros.org/message_filters/ApproximateTime and in notes/ros2.md §4; written here from
//! that description, keeping its decisions exactly (tie rules, the age penalty, the
//! inter-message lower bound's virtual search), so that it emits the same sets as the C++
//! policy. Its upstream test vectors are this module's tests.
//!
//! Guarantees (the C++ policy's): each set has exactly one message per topic; every message
//! is used at most once; sets are emitted in order and never overlap; for its pivot (the
//! topic whose arrival completes a set) each emitted set has the smallest span
//! (`latest − earliest` stamp) among the sets that could be formed, where a later end is
//! penalised by `1 + age_penalty`.
//!
//! Two departures, both so that nothing is lost silently:
//! - every message that can no longer be part of a set is handed back as a
//!   [`SyncEvent::Dropped`] with its reason (the C++ policy frees it without a word);
//! - a message whose stamp is not later than its topic's previous one is refused
//!   (`Duplicate`/`OutOfOrder`) instead of being queued: the policy's invariants assume
//!   per-topic stamps increase, and the C++ version only logs a warning and then
//!   produces undefined pairings.

use std::collections::VecDeque;

/// Settings of the policy (`message_filters` names; times in nanoseconds).
#[derive(Debug, Clone, PartialEq)]
pub struct ApproxTimeConfig {
    /// Messages held per topic, queued plus provisionally used (`queue_size`, ≥ 1; the C++
    /// documentation advises ≥ 2). Bounds memory: at most `queue_size` messages per topic.
    pub queue_size: usize,
    /// Largest span of an emitted set (`max_interval_duration`; `None` = unbounded).
    pub max_interval_ns: Option<i64>,
    /// Penalty on later sets (`age_penalty`, ≥ 0; 0.1 in the C++ policy): a set ending
    /// later must be this much better to replace an earlier candidate.
    pub age_penalty: f64,
    /// Per topic: the smallest gap between consecutive stamps the topic is known to keep
    /// (`inter_message_lower_bound`); lets the policy prove a set optimal without waiting
    /// for the next message. Missing entries count as 0.
    pub inter_message_lower_bound_ns: Vec<i64>,
}

impl Default for ApproxTimeConfig {
    fn default() -> Self {
        Self {
            queue_size: 10,
            max_interval_ns: None,
            age_penalty: 0.1,
            inter_message_lower_bound_ns: Vec::new(),
        }
    }
}

/// Errors from configuring or feeding the policy.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SyncError {
    #[error("invalid approximate-time setting: {0}")]
    BadConfig(String),
    #[error("topic index {topic} out of range (the synchroniser has {topics} topics)")]
    NoSuchTopic { topic: usize, topics: usize },
}

/// Why a message left the policy without being part of a set.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DropReason {
    /// The topic held `queue_size` messages; its oldest was evicted.
    QueueFull,
    /// No set within `max_interval` can contain it, or its topic could not be a pivot
    /// after earlier drops (the C++ policy's `dequeDeleteFront`).
    NoMatch,
    /// A better set was found that starts after it (the C++ policy clears `past`).
    Superseded,
    /// Its stamp equals its topic's previous one.
    Duplicate,
    /// Its stamp is older than its topic's previous one.
    OutOfOrder,
}

impl DropReason {
    pub fn as_str(self) -> &'static str {
        match self {
            DropReason::QueueFull => "queue full",
            DropReason::NoMatch => "no match within max interval",
            DropReason::Superseded => "superseded by a better set",
            DropReason::Duplicate => "duplicate stamp",
            DropReason::OutOfOrder => "stamp older than the previous one",
        }
    }
}

/// What one [`ApproximateTime::add`] produced, in order.
#[derive(Debug, Clone, PartialEq)]
pub enum SyncEvent<T> {
    /// A synchronised set: `stamps[i]` and `items[i]` are topic `i`'s message.
    Set { stamps: Vec<i64>, items: Vec<T> },
    /// A message that will never be part of a set.
    Dropped {
        topic: usize,
        stamp: i64,
        item: T,
        reason: DropReason,
    },
}

struct Entry<T> {
    stamp: i64,
    item: T,
}

/// The best set found so far for the current pivot (only its stamps: its messages stay
/// in the queues, at the front once `past` is restored).
#[derive(Debug, Clone, Copy)]
struct Candidate {
    start: i64,
    end: i64,
    pivot: usize,
    pivot_time: i64,
}

/// The ApproximateTime policy over `topics` topics carrying items `T`.
pub struct ApproximateTime<T> {
    cfg: ApproxTimeConfig,
    /// Per topic: messages not yet used, oldest first.
    deques: Vec<VecDeque<Entry<T>>>,
    /// Per topic: messages provisionally moved out while searching for a better set.
    past: Vec<Vec<Entry<T>>>,
    has_dropped: Vec<bool>,
    candidate: Option<Candidate>,
    last_stamp: Vec<Option<i64>>,
    events: Vec<SyncEvent<T>>,
}

impl<T> ApproximateTime<T> {
    pub fn new(topics: usize, cfg: ApproxTimeConfig) -> Result<Self, SyncError> {
        if topics == 0 {
            return Err(SyncError::BadConfig("needs at least one topic".into()));
        }
        if cfg.queue_size == 0 {
            return Err(SyncError::BadConfig("queue_size must be ≥ 1".into()));
        }
        if !(cfg.age_penalty.is_finite() && cfg.age_penalty >= 0.0) {
            return Err(SyncError::BadConfig(format!(
                "age_penalty must be finite and ≥ 0, got {}",
                cfg.age_penalty
            )));
        }
        if cfg.max_interval_ns.is_some_and(|m| m < 0) {
            return Err(SyncError::BadConfig("max_interval must be ≥ 0".into()));
        }
        if cfg.inter_message_lower_bound_ns.iter().any(|&b| b < 0) {
            return Err(SyncError::BadConfig(
                "inter_message_lower_bound must be ≥ 0".into(),
            ));
        }
        if cfg.inter_message_lower_bound_ns.len() > topics {
            return Err(SyncError::BadConfig(format!(
                "{} inter-message lower bounds for {topics} topics",
                cfg.inter_message_lower_bound_ns.len()
            )));
        }
        Ok(Self {
            cfg,
            deques: (0..topics).map(|_| VecDeque::new()).collect(),
            past: (0..topics).map(|_| Vec::new()).collect(),
            has_dropped: vec![false; topics],
            candidate: None,
            last_stamp: vec![None; topics],
            events: Vec::new(),
        })
    }

    pub fn topics(&self) -> usize {
        self.deques.len()
    }

    pub fn config(&self) -> &ApproxTimeConfig {
        &self.cfg
    }

    /// Messages currently held (queued or provisionally used), all topics.
    pub fn held(&self) -> usize {
        self.deques.iter().map(VecDeque::len).sum::<usize>()
            + self.past.iter().map(Vec::len).sum::<usize>()
    }

    /// Adds topic `topic`'s message stamped `stamp` (ns) and returns the sets completed and
    /// the messages dropped by it.
    pub fn add(
        &mut self,
        topic: usize,
        stamp: i64,
        item: T,
    ) -> Result<Vec<SyncEvent<T>>, SyncError> {
        let topics = self.topics();
        if topic >= topics {
            return Err(SyncError::NoSuchTopic { topic, topics });
        }
        if let Some(last) = self.last_stamp[topic] {
            if stamp <= last {
                let reason = if stamp == last {
                    DropReason::Duplicate
                } else {
                    DropReason::OutOfOrder
                };
                return Ok(vec![SyncEvent::Dropped {
                    topic,
                    stamp,
                    item,
                    reason,
                }]);
            }
        }
        self.last_stamp[topic] = Some(stamp);
        self.deques[topic].push_back(Entry { stamp, item });
        if self.deques[topic].len() == 1 && self.all_non_empty() {
            self.process();
        }
        // During process() a queue may briefly hold queue_size + 1 messages.
        if self.deques[topic].len() + self.past[topic].len() > self.cfg.queue_size {
            // Cancel the candidate search, evict the topic's oldest message.
            for i in 0..topics {
                self.restore_past(i);
            }
            if let Some(e) = self.deques[topic].pop_front() {
                self.drop_entry(topic, e, DropReason::QueueFull);
            }
            self.has_dropped[topic] = true;
            if self.candidate.take().is_some() {
                // There may still be enough messages for a new candidate.
                self.process();
            }
        }
        Ok(std::mem::take(&mut self.events))
    }

    /// Ends the stream (not in `message_filters`, which has no end): no message can follow,
    /// so a candidate waiting for proof of optimality is optimal and is published, the
    /// search runs on over what is held as if every topic's next message were infinitely
    /// late, and what can then join no set is dropped as `NoMatch`. Without it the last
    /// set of a recording whose cameras are not stamped identically would be lost.
    pub fn finish(&mut self) -> Vec<SyncEvent<T>> {
        let n = self.topics();
        let bounds = std::mem::replace(
            &mut self.cfg.inter_message_lower_bound_ns,
            vec![i64::MAX / 4; n],
        );
        loop {
            if self.candidate.is_some() {
                self.publish();
            }
            if !self.all_non_empty() {
                break;
            }
            self.process();
            if self.candidate.is_none() && !self.all_non_empty() {
                break;
            }
        }
        self.cfg.inter_message_lower_bound_ns = bounds;
        for (i, msgs) in self.drain().into_iter().enumerate() {
            for (stamp, item) in msgs {
                self.events.push(SyncEvent::Dropped {
                    topic: i,
                    stamp,
                    item,
                    reason: DropReason::NoMatch,
                });
            }
        }
        std::mem::take(&mut self.events)
    }

    /// Hands back every held message, by topic, oldest first, and resets the search (used
    /// to rebuild the policy over a different set of topics).
    pub fn drain(&mut self) -> Vec<Vec<(i64, T)>> {
        for i in 0..self.topics() {
            self.restore_past(i);
        }
        self.candidate = None;
        self.deques
            .iter_mut()
            .map(|d| d.drain(..).map(|e| (e.stamp, e.item)).collect())
            .collect()
    }

    fn all_non_empty(&self) -> bool {
        self.deques.iter().all(|d| !d.is_empty())
    }

    fn drop_entry(&mut self, topic: usize, e: Entry<T>, reason: DropReason) {
        self.events.push(SyncEvent::Dropped {
            topic,
            stamp: e.stamp,
            item: e.item,
            reason,
        });
    }

    /// Moves every `past` message of topic `i` back to the front of its queue.
    fn restore_past(&mut self, i: usize) {
        while let Some(e) = self.past[i].pop() {
            self.deques[i].push_front(e);
        }
    }

    /// Moves the last `n` `past` messages of topic `i` back (undoes a virtual search).
    fn restore_last(&mut self, i: usize, n: usize) {
        for _ in 0..n {
            match self.past[i].pop() {
                Some(e) => self.deques[i].push_front(e),
                None => break,
            }
        }
    }

    fn move_front_to_past(&mut self, i: usize) {
        if let Some(e) = self.deques[i].pop_front() {
            self.past[i].push(e);
        }
    }

    /// The heads' earliest (`end = false`) or latest (`end = true`) stamp and its topic.
    /// Ties: the earliest goes to the lowest topic index, the latest to the highest (the
    /// C++ `(t < time) ^ end` test).
    fn boundary(times: impl Iterator<Item = i64>, end: bool) -> (usize, i64) {
        let mut best = (0usize, i64::MIN);
        for (i, t) in times.enumerate() {
            if i == 0 || ((t < best.1) ^ end) {
                best = (i, t);
            }
        }
        best
    }

    fn head_times(&self) -> impl Iterator<Item = i64> + '_ {
        self.deques
            .iter()
            .map(|d| d.front().map_or(i64::MAX, |e| e.stamp))
    }

    /// A topic's head stamp, or for an empty queue the earliest its next message can
    /// carry: `max(pivot time, last used stamp + lower bound)`.
    fn virtual_time(&self, i: usize, cand: &Candidate) -> i64 {
        match self.deques[i].front() {
            Some(e) => e.stamp,
            None => {
                let bound = self
                    .cfg
                    .inter_message_lower_bound_ns
                    .get(i)
                    .copied()
                    .unwrap_or(0);
                match self.past[i].last() {
                    Some(e) => e.stamp.saturating_add(bound).max(cand.pivot_time),
                    None => cand.pivot_time,
                }
            }
        }
    }

    /// `(a − b)·(1 + age_penalty)`, the penalised extension of a set's end (differences
    /// saturate: stamps are untrusted input and must not overflow).
    fn penalised(&self, a: i64, b: i64) -> f64 {
        a.saturating_sub(b) as f64 * (1.0 + self.cfg.age_penalty)
    }

    /// Makes the current heads the candidate; what was provisionally used is dropped.
    fn make_candidate(&mut self) {
        for i in 0..self.topics() {
            let old: Vec<Entry<T>> = std::mem::take(&mut self.past[i]);
            for e in old {
                self.drop_entry(i, e, DropReason::Superseded);
            }
        }
    }

    /// Emits the candidate: restores `past`, pops every topic's front (the candidate's
    /// members).
    fn publish(&mut self) {
        self.candidate = None;
        let n = self.topics();
        let mut stamps = Vec::with_capacity(n);
        let mut items = Vec::with_capacity(n);
        for i in 0..n {
            self.restore_past(i);
            if let Some(e) = self.deques[i].pop_front() {
                stamps.push(e.stamp);
                items.push(e.item);
            }
        }
        if items.len() == n {
            self.events.push(SyncEvent::Set { stamps, items });
        }
    }

    fn process(&mut self) {
        let n = self.topics();
        while self.all_non_empty() {
            let (end_index, end_time) = Self::boundary(self.head_times(), true);
            let (start_index, start_time) = Self::boundary(self.head_times(), false);
            for (i, d) in self.has_dropped.iter_mut().enumerate() {
                if i != end_index {
                    // No dropped message could have been better than the ones held, so
                    // this topic may be a pivot again.
                    *d = false;
                }
            }
            let cand = match self.candidate {
                None => {
                    let too_wide = self
                        .cfg
                        .max_interval_ns
                        .is_some_and(|m| end_time.saturating_sub(start_time) > m);
                    if too_wide || self.has_dropped[end_index] {
                        if let Some(e) = self.deques[start_index].pop_front() {
                            self.drop_entry(start_index, e, DropReason::NoMatch);
                        }
                        continue;
                    }
                    self.make_candidate();
                    let c = Candidate {
                        start: start_time,
                        end: end_time,
                        pivot: end_index,
                        pivot_time: end_time,
                    };
                    self.candidate = Some(c);
                    self.move_front_to_past(start_index);
                    c
                }
                Some(mut c) => {
                    if self.penalised(end_time, c.end) < start_time.saturating_sub(c.start) as f64 {
                        // A better candidate; the pivot stays.
                        self.make_candidate();
                        c.start = start_time;
                        c.end = end_time;
                        self.candidate = Some(c);
                    }
                    self.move_front_to_past(start_index);
                    c
                }
            };
            if start_index == cand.pivot {
                // Every candidate for this pivot has been seen.
                self.publish();
            } else if self.penalised(end_time, cand.end)
                >= cand.pivot_time.saturating_sub(cand.start) as f64
            {
                // Any later candidate contains [pivot_time, end_time]: already too wide.
                self.publish();
            } else if !self.all_non_empty() {
                // Try to prove optimality with the topics' rate bounds.
                let mut moves = vec![0usize; n];
                loop {
                    let times: Vec<i64> = (0..n).map(|i| self.virtual_time(i, &cand)).collect();
                    let (_, v_end) = Self::boundary(times.iter().copied(), true);
                    let (v_start_index, v_start) = Self::boundary(times.iter().copied(), false);
                    if self.penalised(v_end, cand.end)
                        >= cand.pivot_time.saturating_sub(cand.start) as f64
                    {
                        self.publish();
                        break;
                    }
                    if self.penalised(v_end, cand.end) < v_start.saturating_sub(cand.start) as f64
                        || self.deques[v_start_index].is_empty()
                    {
                        // An optimistic future set could beat the candidate: undo, wait.
                        for (i, &m) in moves.iter().enumerate() {
                            self.restore_last(i, m);
                        }
                        break;
                    }
                    self.move_front_to_past(v_start_index);
                    moves[v_start_index] += 1;
                }
            }
        }
    }
}
