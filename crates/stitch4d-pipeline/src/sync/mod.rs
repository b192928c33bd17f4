//! Owns time synchronisation across cameras: which images of different cameras form one
//! frame set. [`approximate_time`] is the `message_filters` ApproximateTime policy;
//! [`CameraSync`] runs it over named cameras and adds what real camera networks need: a
//! camera that goes silent is taken out of the sets (with a warning naming it) so the
//! others keep flowing, and is taken back when it returns; every message that is not
//! used is counted by camera and reason.
//!
//! Transport-free: the ingest node, the offline bag readers and the tests feed it the same
//! way (camera index, header stamp, payload).

pub mod approximate_time;
#[cfg(test)]
mod tests;

pub use approximate_time::{ApproxTimeConfig, ApproximateTime, DropReason, SyncError, SyncEvent};

use serde::{Deserialize, Serialize};

/// Synchronisation settings of a camera network (config section `sync`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SyncConfig {
    /// Messages held per camera before the oldest is dropped (`message_filters`
    /// `queue_size`). Default 4: at 10 fps a camera may lag the others by 0.3 s.
    pub queue_size: usize,
    /// Largest spread of stamps within one frame set, ms (`max_interval_duration`).
    /// Default 50 ms: half a frame period at 10 fps; `null` = unbounded.
    pub max_interval_ms: Option<f64>,
    /// `age_penalty` of the policy. Default 0.1 (the C++ default).
    pub age_penalty: f64,
    /// Smallest gap between two frames of one camera, ms (`inter_message_lower_bound`,
    /// the same for every camera). Lets a set be emitted without waiting for the next
    /// frame. Default 0 (no bound known).
    pub inter_message_lower_bound_ms: f64,
    /// A camera whose newest stamp trails the newest of any camera by more than this (ms)
    /// is taken out of the sets until it sends again. Default 2000 ms.
    pub silence_timeout_ms: f64,
}

impl Default for SyncConfig {
    fn default() -> Self {
        Self {
            queue_size: 4,
            max_interval_ms: Some(50.0),
            age_penalty: 0.1,
            inter_message_lower_bound_ms: 0.0,
            silence_timeout_ms: 2000.0,
        }
    }
}

fn ms_to_ns(what: &str, ms: f64) -> Result<i64, SyncError> {
    if !(ms.is_finite() && (0.0..1e12).contains(&ms)) {
        return Err(SyncError::BadConfig(format!(
            "{what} must be a finite number of ms ≥ 0, got {ms}"
        )));
    }
    Ok((ms * 1e6).round() as i64)
}

impl SyncConfig {
    fn policy(&self, topics: usize) -> Result<ApproxTimeConfig, SyncError> {
        let bound = ms_to_ns(
            "inter_message_lower_bound_ms",
            self.inter_message_lower_bound_ms,
        )?;
        Ok(ApproxTimeConfig {
            queue_size: self.queue_size,
            max_interval_ns: self
                .max_interval_ms
                .map(|m| ms_to_ns("max_interval_ms", m))
                .transpose()?,
            age_penalty: self.age_penalty,
            inter_message_lower_bound_ns: vec![bound; topics],
        })
    }
}

/// One synchronised frame set: every camera's message, or `None` for a camera that is
/// silent.
#[derive(Debug, Clone, PartialEq)]
pub struct SyncedSet<T> {
    /// Mean of the members' stamps (ns), the set's time.
    pub stamp: i64,
    /// Per camera (config order): stamp and payload.
    pub members: Vec<Option<(i64, T)>>,
}

impl<T> SyncedSet<T> {
    /// Largest minus smallest member stamp (ns).
    pub fn spread_ns(&self) -> i64 {
        let s = self.members.iter().flatten().map(|m| m.0);
        s.clone()
            .max()
            .unwrap_or(0)
            .saturating_sub(s.min().unwrap_or(0))
    }
}

/// What [`CameraSync::add`] produced, in order.
#[derive(Debug, Clone, PartialEq)]
pub enum CameraEvent<T> {
    Set(SyncedSet<T>),
    /// A message that will not be part of any set.
    Dropped {
        camera: usize,
        stamp: i64,
        item: T,
        reason: DropReason,
    },
    /// Camera `camera` sent nothing for longer than the silence timeout; sets go on
    /// without it. `last_stamp` is its newest stamp, if it ever sent one.
    Silent {
        camera: usize,
        last_stamp: Option<i64>,
    },
    /// A silent camera sent again and is back in the sets.
    Resumed {
        camera: usize,
    },
}

/// Per-camera counts (for status messages and reports: nothing is dropped silently).
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize)]
pub struct CameraCounts {
    pub received: u64,
    pub in_sets: u64,
    pub dropped_queue_full: u64,
    pub dropped_no_match: u64,
    pub dropped_superseded: u64,
    pub dropped_duplicate: u64,
    pub dropped_out_of_order: u64,
    pub silent_periods: u64,
}

impl CameraCounts {
    pub fn dropped(&self) -> u64 {
        self.dropped_queue_full
            + self.dropped_no_match
            + self.dropped_superseded
            + self.dropped_duplicate
            + self.dropped_out_of_order
    }

    fn count_drop(&mut self, reason: DropReason) {
        match reason {
            DropReason::QueueFull => self.dropped_queue_full += 1,
            DropReason::NoMatch => self.dropped_no_match += 1,
            DropReason::Superseded => self.dropped_superseded += 1,
            DropReason::Duplicate => self.dropped_duplicate += 1,
            DropReason::OutOfOrder => self.dropped_out_of_order += 1,
        }
    }
}

/// Approximate-time synchronisation over named cameras with silence handling.
pub struct CameraSync<T> {
    cfg: SyncConfig,
    names: Vec<String>,
    silence_ns: i64,
    /// Global indices of the cameras in the policy, ascending.
    active: Vec<usize>,
    policy: ApproximateTime<T>,
    last_stamp: Vec<Option<i64>>,
    silent: Vec<bool>,
    first_stamp: Option<i64>,
    newest: Option<i64>,
    counts: Vec<CameraCounts>,
}

impl<T> CameraSync<T> {
    pub fn new(names: Vec<String>, cfg: SyncConfig) -> Result<Self, SyncError> {
        if names.is_empty() {
            return Err(SyncError::BadConfig("no cameras".into()));
        }
        let silence_ns = ms_to_ns("silence_timeout_ms", cfg.silence_timeout_ms)?;
        if silence_ns == 0 {
            return Err(SyncError::BadConfig(
                "silence_timeout_ms must be > 0".into(),
            ));
        }
        let n = names.len();
        let policy = ApproximateTime::new(n, cfg.policy(n)?)?;
        Ok(Self {
            cfg,
            silence_ns,
            active: (0..n).collect(),
            policy,
            last_stamp: vec![None; n],
            silent: vec![false; n],
            first_stamp: None,
            newest: None,
            counts: vec![CameraCounts::default(); n],
            names,
        })
    }

    pub fn names(&self) -> &[String] {
        &self.names
    }

    pub fn counts(&self) -> &[CameraCounts] {
        &self.counts
    }

    /// Cameras currently taken out of the sets.
    pub fn silent_cameras(&self) -> Vec<usize> {
        (0..self.names.len()).filter(|&c| self.silent[c]).collect()
    }

    /// Messages waiting in the policy.
    pub fn held(&self) -> usize {
        self.policy.held()
    }

    /// Adds camera `camera`'s message stamped `stamp` (ns).
    pub fn add(
        &mut self,
        camera: usize,
        stamp: i64,
        item: T,
    ) -> Result<Vec<CameraEvent<T>>, SyncError> {
        let n = self.names.len();
        if camera >= n {
            return Err(SyncError::NoSuchTopic {
                topic: camera,
                topics: n,
            });
        }
        self.counts[camera].received += 1;
        let mut out = Vec::new();
        if let Some(last) = self.last_stamp[camera] {
            if stamp <= last {
                let reason = if stamp == last {
                    DropReason::Duplicate
                } else {
                    DropReason::OutOfOrder
                };
                self.counts[camera].count_drop(reason);
                out.push(CameraEvent::Dropped {
                    camera,
                    stamp,
                    item,
                    reason,
                });
                return Ok(out);
            }
        }
        self.last_stamp[camera] = Some(stamp);
        self.first_stamp.get_or_insert(stamp);
        self.newest = Some(self.newest.map_or(stamp, |m| m.max(stamp)));
        if self.silent[camera] {
            self.silent[camera] = false;
            out.push(CameraEvent::Resumed { camera });
            self.rebuild(&mut out)?;
        }
        let slot = self.active.iter().position(|&c| c == camera);
        if let Some(slot) = slot {
            let ev = self.policy.add(slot, stamp, item)?;
            self.map_events(ev, &mut out);
        }
        self.check_silence(&mut out)?;
        Ok(out)
    }

    /// Ends the stream: the policy publishes what it still can
    /// ([`ApproximateTime::finish`]); every other held message is dropped as `NoMatch`.
    pub fn finish(&mut self) -> Vec<CameraEvent<T>> {
        let mut out = Vec::new();
        let ev = self.policy.finish();
        self.map_events(ev, &mut out);
        out
    }

    fn check_silence(&mut self, out: &mut Vec<CameraEvent<T>>) -> Result<(), SyncError> {
        let (Some(newest), Some(first)) = (self.newest, self.first_stamp) else {
            return Ok(());
        };
        let mut changed = false;
        for c in 0..self.names.len() {
            if self.silent[c] {
                continue;
            }
            let reference = self.last_stamp[c].unwrap_or(first);
            if newest.saturating_sub(reference) > self.silence_ns {
                self.silent[c] = true;
                self.counts[c].silent_periods += 1;
                tracing::warn!(
                    "camera {} is silent: newest stamp {} ns, {:.1} s behind the newest frame; frame sets go on without it",
                    self.names[c],
                    self.last_stamp[c].map_or("none".to_string(), |s| s.to_string()),
                    newest.saturating_sub(reference) as f64 * 1e-9
                );
                out.push(CameraEvent::Silent {
                    camera: c,
                    last_stamp: self.last_stamp[c],
                });
                changed = true;
            }
        }
        if changed {
            self.rebuild(out)?;
        }
        Ok(())
    }

    /// Rebuilds the policy over the cameras that are not silent, feeding it back what it
    /// held (in stamp order); a silent camera's held messages are dropped as `NoMatch`.
    fn rebuild(&mut self, out: &mut Vec<CameraEvent<T>>) -> Result<(), SyncError> {
        let held = self.policy.drain();
        let old_active = std::mem::take(&mut self.active);
        self.active = (0..self.names.len()).filter(|&c| !self.silent[c]).collect();
        if self.active.is_empty() {
            // Every camera silent cannot happen (the newest one is never silent), but keep
            // the policy valid regardless.
            self.active.push(0);
        }
        let topics = self.active.len();
        self.policy = ApproximateTime::new(topics, self.cfg.policy(topics)?)?;
        let mut refeed: Vec<(i64, usize, T)> = Vec::new();
        for (slot, msgs) in held.into_iter().enumerate() {
            let cam = old_active[slot];
            for (stamp, item) in msgs {
                if self.active.contains(&cam) {
                    refeed.push((stamp, cam, item));
                } else {
                    self.counts[cam].count_drop(DropReason::NoMatch);
                    out.push(CameraEvent::Dropped {
                        camera: cam,
                        stamp,
                        item,
                        reason: DropReason::NoMatch,
                    });
                }
            }
        }
        refeed.sort_by_key(|r| (r.0, r.1));
        for (stamp, cam, item) in refeed {
            if let Some(slot) = self.active.iter().position(|&c| c == cam) {
                let ev = self.policy.add(slot, stamp, item)?;
                self.map_events(ev, out);
            }
        }
        Ok(())
    }

    fn map_events(&mut self, events: Vec<SyncEvent<T>>, out: &mut Vec<CameraEvent<T>>) {
        let n = self.names.len();
        for e in events {
            match e {
                SyncEvent::Set { stamps, items } => {
                    let mut members: Vec<Option<(i64, T)>> = (0..n).map(|_| None).collect();
                    let mean = stamps.iter().map(|&s| s as i128).sum::<i128>()
                        / stamps.len().max(1) as i128;
                    for (slot, (s, item)) in stamps.into_iter().zip(items).enumerate() {
                        let cam = self.active[slot];
                        self.counts[cam].in_sets += 1;
                        members[cam] = Some((s, item));
                    }
                    out.push(CameraEvent::Set(SyncedSet {
                        stamp: mean as i64,
                        members,
                    }));
                }
                SyncEvent::Dropped {
                    topic,
                    stamp,
                    item,
                    reason,
                } => {
                    let cam = self.active[topic];
                    self.counts[cam].count_drop(reason);
                    out.push(CameraEvent::Dropped {
                        camera: cam,
                        stamp,
                        item,
                        reason,
                    });
                }
            }
        }
    }
}
