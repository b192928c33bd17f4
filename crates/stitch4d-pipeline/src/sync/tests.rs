//! The policy's reference behaviour: the upstream test vectors of ROS 2 `message_filters`
//! (test/test_approximate_time_policy.cpp: inputs, queue sizes and expected sets; times
//! in whole seconds there, here in units of `S`), then properties on random streams, then
//! the camera-network cases (jitter, a slow camera, a dropped frame, a silent camera).

use super::*;
use crate::util::Rng;

const S: i64 = 1_000_000_000;

/// Feeds `(time in S, topic)` in order; returns the emitted sets' stamps (in S) and every
/// event.
fn run(
    topics: usize,
    input: &[(i64, usize)],
    cfg: ApproxTimeConfig,
) -> (Vec<Vec<i64>>, Vec<SyncEvent<usize>>) {
    let mut p = ApproximateTime::new(topics, cfg).unwrap();
    let mut sets = Vec::new();
    let mut all = Vec::new();
    for (k, &(t, topic)) in input.iter().enumerate() {
        for e in p.add(topic, t * S, k).unwrap() {
            if let SyncEvent::Set { stamps, .. } = &e {
                sets.push(stamps.iter().map(|s| s / S).collect());
            }
            all.push(e);
        }
    }
    (sets, all)
}

fn q(queue_size: usize) -> ApproxTimeConfig {
    ApproxTimeConfig {
        queue_size,
        ..Default::default()
    }
}

fn pairs(v: &[(i64, i64)]) -> Vec<Vec<i64>> {
    v.iter().map(|&(a, b)| vec![a, b]).collect()
}

#[test]
fn upstream_exact_match() {
    let input = [(0, 0), (0, 1), (3, 0), (3, 1), (6, 0), (6, 1)];
    assert_eq!(run(2, &input, q(10)).0, pairs(&[(0, 0), (3, 3), (6, 6)]));
}

#[test]
fn upstream_perfect_match() {
    let input = [(0, 0), (1, 1), (3, 0), (4, 1), (6, 0), (7, 1)];
    assert_eq!(run(2, &input, q(10)).0, pairs(&[(0, 1), (3, 4)]));
}

#[test]
fn upstream_imperfect_match() {
    let input = [(0, 0), (1, 1), (2, 0), (3, 0), (5, 1), (6, 0), (7, 1)];
    assert_eq!(run(2, &input, q(10)).0, pairs(&[(0, 1), (6, 5)]));
}

#[test]
fn upstream_acceleration() {
    let input = [(0, 0), (7, 1), (12, 0), (15, 1), (17, 0), (18, 1)];
    assert_eq!(run(2, &input, q(10)).0, pairs(&[(12, 7), (17, 18)]));
}

#[test]
fn upstream_dropped_messages() {
    let input = [
        (0, 0),
        (1, 1),
        (3, 1),
        (4, 0),
        (7, 1),
        (8, 0),
        (10, 0),
        (11, 1),
        (13, 0),
        (14, 1),
    ];
    // Queue size 1 (too small) and 2 (just enough).
    assert_eq!(run(2, &input, q(1)).0, pairs(&[(4, 3), (10, 11)]));
    assert_eq!(
        run(2, &input, q(2)).0,
        pairs(&[(0, 1), (4, 3), (8, 7), (10, 11)])
    );
}

#[test]
fn upstream_long_queue() {
    let mut input: Vec<(i64, usize)> = (0..9).map(|t| (t, 0)).collect();
    input.push((3, 1));
    input.extend([(9, 0), (10, 0), (11, 0), (12, 0), (10, 1), (13, 0)]);
    assert_eq!(run(2, &input, q(5)).0, pairs(&[(10, 10)]));
}

#[test]
fn upstream_double_publish() {
    let input = [(0, 0), (1, 1), (3, 1), (3, 0)];
    assert_eq!(run(2, &input, q(10)).0, pairs(&[(0, 1), (3, 3)]));
}

#[test]
fn upstream_four_topics() {
    let input = [
        (0, 0),
        (1, 1),
        (2, 2),
        (3, 3),
        (5, 0),
        (5, 3),
        (6, 1),
        (6, 2),
        (8, 0),
        (9, 1),
        (10, 2),
        (11, 3),
        (10, 0),
        (13, 0),
        (14, 1),
    ];
    assert_eq!(
        run(4, &input, q(10)).0,
        vec![vec![0, 1, 2, 3], vec![5, 6, 6, 5], vec![10, 9, 10, 11]]
    );
}

#[test]
fn upstream_early_publish() {
    let input = [(0, 0), (1, 1), (2, 2), (3, 3), (7, 0)];
    assert_eq!(run(4, &input, q(10)).0, vec![vec![0, 1, 2, 3]]);
}

#[test]
fn upstream_rate_bound() {
    let input = [(0, 0), (1, 1), (3, 0), (4, 1), (6, 0), (7, 1)];
    let bound = |b: i64| ApproxTimeConfig {
        queue_size: 10,
        inter_message_lower_bound_ns: vec![b, 0],
        ..Default::default()
    };
    // Bound 1.5 s on topic 0: not enough to prove (6, 7) optimal.
    assert_eq!(run(2, &input, bound(3 * S / 2)).0, pairs(&[(0, 1), (3, 4)]));
    // Bound 2 s: the next topic-0 message cannot come before 8, so (6, 7) is emitted.
    assert_eq!(
        run(2, &input, bound(2 * S)).0,
        pairs(&[(0, 1), (3, 4), (6, 7)])
    );
}

#[test]
fn age_penalty_prefers_the_earlier_of_two_near_equal_sets() {
    // Topic 0 at 0 and 9.6 s, topic 1 at 5 s. Replacing the candidate (0, 5) by (9.6, 5)
    // gains 5 s at the start for 4.6 s more at the end: better without a penalty, not
    // better with the default 0.1 (4.6 · 1.1 = 5.06 ≥ 5).
    let input = [(0, 0), (50, 1), (96, 0)];
    let with = |age_penalty: f64| ApproxTimeConfig {
        queue_size: 10,
        age_penalty,
        ..Default::default()
    };
    let tenths = |cfg| -> Vec<Vec<i64>> {
        let mut p = ApproximateTime::new(2, cfg).unwrap();
        let mut sets = Vec::new();
        for (k, &(t, topic)) in input.iter().enumerate() {
            for e in p.add(topic, t * S / 10, k).unwrap() {
                if let SyncEvent::Set { stamps, .. } = e {
                    sets.push(stamps.iter().map(|s| s * 10 / S).collect());
                }
            }
        }
        sets
    };
    assert_eq!(tenths(with(0.1)), pairs(&[(0, 50)]));
    assert_eq!(tenths(with(0.0)), pairs(&[(96, 50)]));
}

#[test]
fn max_interval_refuses_wide_sets_and_reports_the_drops() {
    // Topic 1 is 3 s behind topic 0 until it catches up: with max interval 1 s only the
    // last pair qualifies, and every topic-0 message before it is reported as NoMatch.
    let input = [(0, 0), (3, 1), (4, 0), (8, 0), (8, 1)];
    let cfg = ApproxTimeConfig {
        queue_size: 10,
        max_interval_ns: Some(S),
        ..Default::default()
    };
    let (sets, events) = run(2, &input, cfg);
    assert!(sets.iter().all(|s| (s[0] - s[1]).abs() <= 1), "{sets:?}");
    assert!(
        sets.contains(&vec![4, 3]) || sets.contains(&vec![8, 8]),
        "{sets:?}"
    );
    let no_match: Vec<usize> = events
        .iter()
        .filter_map(|e| match e {
            SyncEvent::Dropped {
                item,
                reason: DropReason::NoMatch,
                ..
            } => Some(*item),
            _ => None,
        })
        .collect();
    assert_eq!(
        no_match,
        vec![0],
        "message 0 (t = 0) can match nothing within 1 s"
    );
}

#[test]
fn duplicate_and_out_of_order_stamps_are_refused_by_name() {
    let mut p = ApproximateTime::new(2, q(10)).unwrap();
    assert!(p.add(0, 5 * S, 'a').unwrap().is_empty());
    let dup = p.add(0, 5 * S, 'b').unwrap();
    assert_eq!(
        dup,
        vec![SyncEvent::Dropped {
            topic: 0,
            stamp: 5 * S,
            item: 'b',
            reason: DropReason::Duplicate
        }]
    );
    let old = p.add(0, 4 * S, 'c').unwrap();
    assert!(matches!(
        old[..],
        [SyncEvent::Dropped {
            reason: DropReason::OutOfOrder,
            item: 'c',
            ..
        }]
    ));
    assert!(p.add(2, 0, 'x').is_err(), "topic 2 of 2 must be an error");
    assert_eq!(p.held(), 1);
}

#[test]
fn extreme_stamps_do_not_overflow() {
    // Stamps are untrusted: the far ends of i64 on two topics must neither panic nor
    // pair (with a max interval), and the stream goes on afterwards.
    let cfg = ApproxTimeConfig {
        queue_size: 2,
        max_interval_ns: Some(S),
        ..Default::default()
    };
    let mut p = ApproximateTime::new(2, cfg).unwrap();
    let mut sets = 0;
    for (t, topic) in [
        (i64::MIN, 0),
        (i64::MAX - 1, 1),
        (i64::MAX, 0),
        (0, 1),
        (5, 0),
    ] {
        for e in p.add(topic, t, ()).unwrap() {
            if let SyncEvent::Set { stamps, .. } = e {
                assert!(stamps[0].abs_diff(stamps[1]) <= S as u64, "{stamps:?}");
                sets += 1;
            }
        }
    }
    assert!(sets <= 1);
    let mut c = CameraSync::new(cams(2), SyncConfig::default()).unwrap();
    for (t, cam) in [(i64::MIN, 0), (i64::MAX, 1), (i64::MAX - 5, 0)] {
        c.add(cam, t, ()).unwrap();
    }
}

#[test]
fn bad_settings_are_refused() {
    assert!(ApproximateTime::<u8>::new(0, q(2)).is_err());
    assert!(ApproximateTime::<u8>::new(2, q(0)).is_err());
    let nan = ApproxTimeConfig {
        age_penalty: f64::NAN,
        ..Default::default()
    };
    assert!(ApproximateTime::<u8>::new(2, nan).is_err());
    let neg = ApproxTimeConfig {
        max_interval_ns: Some(-1),
        ..Default::default()
    };
    assert!(ApproximateTime::<u8>::new(2, neg).is_err());
    assert!(CameraSync::<u8>::new(vec![], SyncConfig::default()).is_err());
    let bad = SyncConfig {
        silence_timeout_ms: f64::INFINITY,
        ..Default::default()
    };
    assert!(CameraSync::<u8>::new(vec!["a".into()], bad).is_err());
}

/// Random jittered streams on 3 topics: every message ends exactly once as a set member,
/// a drop, or still held; sets use each topic's messages in order; no set exceeds
/// `max_interval`; the queue bound holds.
#[test]
fn random_streams_conserve_messages_and_keep_the_guarantees() {
    for seed in 0..40u64 {
        let mut rng = Rng::new(seed);
        let topics = 2 + rng.below(3);
        let queue = 1 + rng.below(5);
        let max_interval = if rng.below(2) == 0 {
            None
        } else {
            Some(40_000_000)
        };
        let mut p = ApproximateTime::new(
            topics,
            ApproxTimeConfig {
                queue_size: queue,
                max_interval_ns: max_interval,
                ..Default::default()
            },
        )
        .unwrap();
        let mut next: Vec<i64> = (0..topics)
            .map(|_| rng.below(50) as i64 * 1_000_000)
            .collect();
        let mut seen = vec![false; 400];
        let mut last_used = vec![-1i64; topics];
        for id in 0..400usize {
            // The topic with the earliest pending stamp sends (receive order ≈ stamp order,
            // with rare skips of a frame).
            let topic = (0..topics).min_by_key(|&i| next[i]).unwrap();
            let stamp = next[topic];
            next[topic] += 100_000_000 + rng.below(30) as i64 * 1_000_000;
            if rng.below(20) == 0 {
                next[topic] += 100_000_000;
            }
            for e in p.add(topic, stamp, (id, topic, stamp)).unwrap() {
                match e {
                    SyncEvent::Set { stamps, items } => {
                        assert_eq!(items.len(), topics);
                        let span = stamps.iter().max().unwrap() - stamps.iter().min().unwrap();
                        if let Some(m) = max_interval {
                            assert!(span <= m, "seed {seed}: span {span} > {m}");
                        }
                        for (i, (mid, mt, ms)) in items.into_iter().enumerate() {
                            assert_eq!(mt, i, "member of topic {i} came from topic {mt}");
                            assert_eq!(ms, stamps[i]);
                            assert!(ms > last_used[i], "seed {seed}: topic {i} out of order");
                            last_used[i] = ms;
                            assert!(!seen[mid], "message {mid} used twice");
                            seen[mid] = true;
                        }
                    }
                    SyncEvent::Dropped {
                        item: (mid, _, _), ..
                    } => {
                        assert!(!seen[mid], "message {mid} dropped after use");
                        seen[mid] = true;
                    }
                }
            }
            assert!(p.held() <= topics * queue, "seed {seed}: {} held", p.held());
        }
        let accounted = seen.iter().filter(|&&s| s).count() + p.held();
        assert_eq!(accounted, 400, "seed {seed}: messages lost");
    }
}

// ---- camera networks ----

fn cams(n: usize) -> Vec<String> {
    (0..n).map(|i| format!("cam{i}")).collect()
}

/// Feeds `(stamp ns, camera)` in order into a `CameraSync`; returns sets as stamps per
/// camera (`None` for silent ones) and all events.
/// What [`feed`] returns: sets as per-camera stamps, every event, and the synchroniser.
type Fed = (
    Vec<Vec<Option<i64>>>,
    Vec<CameraEvent<usize>>,
    CameraSync<usize>,
);

fn feed(n: usize, cfg: SyncConfig, input: &[(i64, usize)]) -> Fed {
    let mut s = CameraSync::new(cams(n), cfg).unwrap();
    let mut sets = Vec::new();
    let mut all = Vec::new();
    for (k, &(t, c)) in input.iter().enumerate() {
        for e in s.add(c, t, k).unwrap() {
            if let CameraEvent::Set(fs) = &e {
                sets.push(fs.members.iter().map(|m| m.as_ref().map(|x| x.0)).collect());
            }
            all.push(e);
        }
    }
    (sets, all, s)
}

const MS: i64 = 1_000_000;

#[test]
fn jittered_cameras_pair_frame_by_frame() {
    // Two 10 fps cameras, each stamp off its 100 ms grid by up to ±15 ms, arriving
    // interleaved in any order within a frame: frame k of both cameras pairs with frame k.
    let mut rng = Rng::new(3);
    let mut input = Vec::new();
    for k in 0..50i64 {
        let mut f: Vec<(i64, usize)> = (0..2)
            .map(|c| (k * 100 * MS + (rng.below(31) as i64 - 15) * MS, c))
            .collect();
        if rng.below(2) == 0 {
            f.reverse();
        }
        input.extend(f);
    }
    let (sets, events, s) = feed(2, SyncConfig::default(), &input);
    assert!(sets.len() >= 48, "{} sets of 50 frames", sets.len());
    for set in &sets {
        let a = set[0].unwrap();
        let b = set[1].unwrap();
        assert_eq!(
            (a + 50 * MS) / (100 * MS),
            (b + 50 * MS) / (100 * MS),
            "{a} vs {b}"
        );
    }
    assert!(events
        .iter()
        .all(|e| !matches!(e, CameraEvent::Dropped { .. })));
    assert_eq!(s.counts()[0].dropped(), 0);
}

#[test]
fn a_slower_camera_sets_the_rate_and_the_extra_frames_are_counted() {
    // cam0 at 10 fps, cam1 at 5 fps (stamps on cam0's grid): 1 set per cam1 frame, each
    // with cam0's frame of the same stamp; cam0's other frames are dropped and counted.
    let mut input = Vec::new();
    for k in 0..40i64 {
        input.push((k * 100 * MS, 0));
        if k % 2 == 0 {
            input.push((k * 100 * MS + 2 * MS, 1));
        }
    }
    let (sets, _, s) = feed(2, SyncConfig::default(), &input);
    assert!(sets.len() >= 19, "{} sets", sets.len());
    for set in &sets {
        assert_eq!(set[0].unwrap() + 2 * MS, set[1].unwrap());
    }
    let c0 = &s.counts()[0];
    assert_eq!(c0.received, 40);
    assert!(c0.in_sets + c0.dropped() <= c0.received);
    assert!(
        c0.received - c0.in_sets - c0.dropped() <= 4,
        "unaccounted beyond the queue: {c0:?}"
    );
    assert!(
        c0.dropped() >= 18,
        "cam0's unpaired frames must be counted: {c0:?}"
    );
}

#[test]
fn a_dropped_frame_loses_one_set_only() {
    // cam1 loses its frame 5: frames 4 and 6 still pair with their own frames; cam0's
    // frame 5 is dropped (it would span 100 ms > max interval 50 ms).
    let mut input = Vec::new();
    for k in 0..12i64 {
        input.push((k * 100 * MS, 0));
        if k != 5 {
            input.push((k * 100 * MS + MS, 1));
        }
    }
    let (sets, events, _) = feed(2, SyncConfig::default(), &input);
    let firsts: Vec<i64> = sets.iter().map(|s| s[0].unwrap() / (100 * MS)).collect();
    assert!(!firsts.contains(&5), "{firsts:?}");
    for k in [4, 6] {
        assert!(firsts.contains(&k), "frame {k} missing: {firsts:?}");
    }
    for set in &sets {
        assert_eq!(set[0].unwrap() + MS, set[1].unwrap());
    }
    assert!(events.iter().any(|e| matches!(
        e,
        CameraEvent::Dropped { camera: 0, stamp, .. } if *stamp == 500 * MS
    )));
}

#[test]
fn a_silent_camera_is_named_the_others_keep_flowing_and_it_comes_back() {
    // 3 cameras at 10 fps; cam2 is silent from 1 s to 4 s. Within the 2 s timeout the sets
    // stall; after it, sets of cam0 + cam1 flow; when cam2 sends again, full sets resume.
    let mut input = Vec::new();
    for k in 0..80i64 {
        for c in 0..3usize {
            let t = k * 100 * MS + c as i64 * MS;
            if c == 2 && (10..40).contains(&k) {
                continue;
            }
            input.push((t, c));
        }
    }
    let cfg = SyncConfig {
        queue_size: 4,
        ..Default::default()
    };
    let (sets, events, s) = feed(3, cfg, &input);
    let silent_at = events
        .iter()
        .position(|e| matches!(e, CameraEvent::Silent { camera: 2, .. }))
        .expect("cam2 must be reported silent");
    let resumed_at = events
        .iter()
        .position(|e| matches!(e, CameraEvent::Resumed { camera: 2 }))
        .expect("cam2 must be reported back");
    assert!(silent_at < resumed_at);
    let partial: Vec<_> = sets.iter().filter(|s| s[2].is_none()).collect();
    assert!(
        partial.len() >= 8,
        "sets without cam2 during its silence: {}",
        partial.len()
    );
    for p in &partial {
        assert_eq!(p[0].unwrap() + MS, p[1].unwrap());
    }
    let full_after: Vec<_> = sets
        .iter()
        .filter(|s| s[2].is_some_and(|t| t >= 4000 * MS))
        .collect();
    assert!(
        full_after.len() >= 35,
        "full sets after cam2 returns: {}",
        full_after.len()
    );
    for f in &full_after {
        assert_eq!(f[0].unwrap() + 2 * MS, f[2].unwrap());
    }
    assert_eq!(s.counts()[2].silent_periods, 1);
    assert!(s.silent_cameras().is_empty());
    // No cam0/cam1 message is lost without a count.
    for c in 0..2 {
        let k = &s.counts()[c];
        assert!(k.in_sets + k.dropped() <= k.received);
        assert!(k.received - k.in_sets - k.dropped() <= 4, "{k:?}");
    }
}

#[test]
fn a_camera_that_never_sends_is_reported_silent() {
    let input: Vec<(i64, usize)> = (0..40i64).map(|k| (k * 100 * MS, 0)).collect();
    let (sets, events, _) = feed(2, SyncConfig::default(), &input);
    assert!(events.iter().any(|e| matches!(
        e,
        CameraEvent::Silent {
            camera: 1,
            last_stamp: None
        }
    )));
    assert!(
        sets.len() >= 15,
        "cam0 alone must keep flowing: {}",
        sets.len()
    );
}

/// The sets a two-topic policy with `max_interval_ns = max` makes of topic 0 at 0 and
/// topic 1 at `spread`, then both topics at 10 s (which settles the first candidate).
fn sets_at_spread(max: i64, spread: i64) -> (Vec<Vec<i64>>, usize) {
    let cfg = ApproxTimeConfig {
        queue_size: 10,
        max_interval_ns: Some(max),
        ..Default::default()
    };
    let mut p = ApproximateTime::new(2, cfg).unwrap();
    let (mut sets, mut no_match) = (Vec::new(), 0);
    for (k, (t, topic)) in [(0, 0), (spread, 1), (10 * S, 0), (10 * S, 1)]
        .into_iter()
        .enumerate()
    {
        for e in p.add(topic, t, k).unwrap() {
            match e {
                SyncEvent::Set { stamps, .. } => sets.push(stamps),
                SyncEvent::Dropped {
                    reason: DropReason::NoMatch,
                    ..
                } => no_match += 1,
                _ => {}
            }
        }
    }
    (sets, no_match)
}

#[test]
fn max_interval_is_inclusive_at_its_limit() {
    // a spread of exactly the limit is a set; one nanosecond more is not
    let m = 50 * MS;
    let (at, dropped_at) = sets_at_spread(m, m);
    assert_eq!(at.first(), Some(&vec![0, m]), "{at:?}");
    assert_eq!(dropped_at, 0);
    let (over, dropped_over) = sets_at_spread(m, m + 1);
    assert!(
        over.iter().all(|s| s[1] - s[0] <= m),
        "a set wider than the limit: {over:?}"
    );
    assert!(!over.contains(&vec![0, m + 1]), "{over:?}");
    // neither first message has a partner within the limit (the next ones are at 10 s)
    assert_eq!(
        dropped_over, 2,
        "both first messages are dropped as NoMatch"
    );
    assert_eq!(over, vec![vec![10 * S, 10 * S]]);
}

#[test]
fn a_camera_is_silent_only_past_the_timeout() {
    // camera 1 sends once at 0, camera 0 goes on: silent when camera 0's newest stamp is
    // more than the timeout ahead of camera 1's, not at exactly the timeout
    let cfg = SyncConfig {
        silence_timeout_ms: 500.0,
        max_interval_ms: None,
        ..Default::default()
    };
    let silent = |last: i64| {
        let (_, events, s) = feed(2, cfg.clone(), &[(0, 1), (0, 0), (last, 0)]);
        let evented = events
            .iter()
            .any(|e| matches!(e, CameraEvent::Silent { camera: 1, .. }));
        assert_eq!(evented, s.silent_cameras() == vec![1], "{events:?}");
        evented
    };
    assert!(
        !silent(500 * MS),
        "exactly the timeout behind is not silent"
    );
    assert!(silent(500 * MS + 1), "one nanosecond past it is");
}

// ---- settings, names and reasons ----

/// Each drop reason has its own name for logs and reports.
#[test]
fn drop_reasons_are_named() {
    assert_eq!(DropReason::QueueFull.as_str(), "queue full");
    assert_eq!(DropReason::NoMatch.as_str(), "no match within max interval");
    assert_eq!(
        DropReason::Superseded.as_str(),
        "superseded by a better set"
    );
    assert_eq!(DropReason::Duplicate.as_str(), "duplicate stamp");
    assert_eq!(
        DropReason::OutOfOrder.as_str(),
        "stamp older than the previous one"
    );
}

/// The policy keeps the settings it was built with, also across `finish` (which swaps the
/// rate bounds for its own search and must put them back).
#[test]
fn the_policy_reports_its_settings() {
    let cfg = ApproxTimeConfig {
        queue_size: 3,
        max_interval_ns: Some(7 * MS),
        age_penalty: 0.5,
        inter_message_lower_bound_ns: vec![2 * MS, 0],
    };
    let mut p = ApproximateTime::<u8>::new(2, cfg.clone()).unwrap();
    assert_eq!(p.config(), &cfg);
    p.add(0, 0, 1).unwrap();
    assert_eq!(p.finish().len(), 1);
    assert_eq!(p.config(), &cfg);
}

/// Milliseconds become nanoseconds; NaN, infinite, negative and absurd (≥ 1e12 ms)
/// values are refused with the field's name and the value.
#[test]
fn millisecond_settings_are_converted_and_bounded() {
    assert_eq!(ms_to_ns("f", 0.0), Ok(0));
    assert_eq!(ms_to_ns("f", 2.5), Ok(2_500_000));
    assert_eq!(ms_to_ns("f", 40.0), Ok(40 * MS));
    assert!(ms_to_ns("f", 999_999_999_999.0).is_ok());
    let refused = |v: f64, shown: &str| {
        assert_eq!(
            ms_to_ns("some_ms", v),
            Err(SyncError::BadConfig(format!(
                "some_ms must be a finite number of ms ≥ 0, got {shown}"
            )))
        );
    };
    refused(f64::NAN, "NaN");
    refused(f64::INFINITY, "inf");
    refused(-1.0, "-1");
    refused(-0.5, "-0.5");
    refused(1e12, "1000000000000");
}

/// A camera network's settings become the policy's: the same queue size and age
/// penalty, the max interval and the rate bound in ns, the bound repeated per camera.
#[test]
fn sync_settings_become_policy_settings() {
    let cfg = SyncConfig {
        queue_size: 3,
        max_interval_ms: Some(12.5),
        age_penalty: 0.25,
        inter_message_lower_bound_ms: 40.0,
        silence_timeout_ms: 900.0,
    };
    assert_eq!(
        cfg.policy(3),
        Ok(ApproxTimeConfig {
            queue_size: 3,
            max_interval_ns: Some(12_500_000),
            age_penalty: 0.25,
            inter_message_lower_bound_ns: vec![40 * MS; 3],
        })
    );
    let unbounded = SyncConfig {
        max_interval_ms: None,
        ..cfg.clone()
    };
    assert_eq!(
        unbounded.policy(2),
        Ok(ApproxTimeConfig {
            queue_size: 3,
            max_interval_ns: None,
            age_penalty: 0.25,
            inter_message_lower_bound_ns: vec![40 * MS; 2],
        })
    );
    // The synchroniser's policy is built from them.
    let s = CameraSync::<u8>::new(cams(3), cfg.clone()).unwrap();
    assert_eq!(s.policy.config(), &cfg.policy(3).unwrap());
}

/// A camera network with a bad millisecond setting is refused, naming the setting.
#[test]
fn bad_camera_settings_are_refused_by_name() {
    let refused = |cfg: SyncConfig| CameraSync::<u8>::new(cams(2), cfg).err();
    let msg = |what: &str, shown: &str| {
        Some(SyncError::BadConfig(format!(
            "{what} must be a finite number of ms ≥ 0, got {shown}"
        )))
    };
    assert_eq!(
        refused(SyncConfig {
            max_interval_ms: Some(-1.0),
            ..Default::default()
        }),
        msg("max_interval_ms", "-1")
    );
    assert_eq!(
        refused(SyncConfig {
            max_interval_ms: Some(1e12),
            ..Default::default()
        }),
        msg("max_interval_ms", "1000000000000")
    );
    assert_eq!(
        refused(SyncConfig {
            inter_message_lower_bound_ms: -2.0,
            ..Default::default()
        }),
        msg("inter_message_lower_bound_ms", "-2")
    );
    assert_eq!(
        refused(SyncConfig {
            inter_message_lower_bound_ms: f64::NAN,
            ..Default::default()
        }),
        msg("inter_message_lower_bound_ms", "NaN")
    );
    assert_eq!(
        refused(SyncConfig {
            silence_timeout_ms: -3.0,
            ..Default::default()
        }),
        msg("silence_timeout_ms", "-3")
    );
    assert_eq!(
        refused(SyncConfig {
            silence_timeout_ms: 0.0,
            ..Default::default()
        }),
        Some(SyncError::BadConfig(
            "silence_timeout_ms must be > 0".into()
        ))
    );
    assert!(CameraSync::<u8>::new(cams(2), SyncConfig::default()).is_ok());
}

/// The synchroniser keeps its cameras' names in config order.
#[test]
fn the_synchroniser_knows_its_cameras_by_name() {
    let names = vec!["left".to_string(), "right".into(), "rear".into()];
    let s = CameraSync::<u8>::new(names.clone(), SyncConfig::default()).unwrap();
    assert_eq!(s.names(), &names[..]);
    assert_eq!(s.counts().len(), 3);
}

/// A set's spread is its latest minus its earliest member stamp; silent cameras do not
/// count; one member or none spread 0.
#[test]
fn a_sets_spread_is_latest_minus_earliest_member() {
    let set = SyncedSet {
        stamp: 0,
        members: vec![
            Some((10 * MS, 'a')),
            None,
            Some((35 * MS, 'b')),
            Some((20 * MS, 'c')),
        ],
    };
    assert_eq!(set.spread_ns(), 25 * MS);
    let negative = SyncedSet {
        stamp: 0,
        members: vec![Some((-7, 'a')), Some((5, 'b'))],
    };
    assert_eq!(negative.spread_ns(), 12);
    let one = SyncedSet {
        stamp: 0,
        members: vec![None, Some((3 * S, 'a'))],
    };
    assert_eq!(one.spread_ns(), 0);
    let none: SyncedSet<char> = SyncedSet {
        stamp: 0,
        members: vec![None, None],
    };
    assert_eq!(none.spread_ns(), 0);
}

/// `dropped()` is the sum of the five drop counts.
#[test]
fn dropped_is_the_sum_of_the_drop_counts() {
    let c = CameraCounts {
        received: 100,
        in_sets: 50,
        dropped_queue_full: 1,
        dropped_no_match: 2,
        dropped_superseded: 4,
        dropped_duplicate: 8,
        dropped_out_of_order: 16,
        silent_periods: 32,
    };
    assert_eq!(c.dropped(), 31);
    assert_eq!(CameraCounts::default().dropped(), 0);
}

// ---- counts, held messages, set stamps ----

/// A stream that drops messages for every reason, each a different number of times: the
/// synchroniser counts each camera's messages by fate exactly, reports each drop with
/// its reason, and `held()` follows what the policy waits on.
#[test]
fn every_drop_is_counted_by_camera_and_reason() {
    let cfg = SyncConfig {
        queue_size: 4,
        max_interval_ms: Some(50.0),
        silence_timeout_ms: 10_000.0,
        ..Default::default()
    };
    let mut s = CameraSync::new(cams(2), cfg).unwrap();
    let mut events = Vec::new();
    let mut add = |s: &mut CameraSync<usize>, cam: usize, ms: i64| {
        let k = events.len();
        let ev = s.add(cam, ms * MS, k).unwrap();
        events.push(ev);
    };
    // cam0 sends 4 frames before cam1's first: the latest pairs, the 3 before it are
    // superseded one by one (the set waits: cam0's next frame could be closer).
    for ms in [0, 10, 20, 30] {
        add(&mut s, 0, ms);
    }
    assert_eq!(s.held(), 4);
    add(&mut s, 1, 35);
    assert_eq!(s.held(), 2);
    add(&mut s, 1, 34); // older than cam1's 35
    add(&mut s, 0, 45); // completes (30, 35)
    assert_eq!(s.held(), 1);
    add(&mut s, 0, 45); // duplicates
    add(&mut s, 0, 45);
    for ms in [40, 30, 10, 44] {
        add(&mut s, 0, ms); // older than cam0's 45
    }
    assert_eq!(s.held(), 1);
    // cam1 jumps to 200 ms: cam0's 45 can match nothing within 50 ms.
    add(&mut s, 1, 200);
    assert_eq!(s.held(), 1);
    for ms in [300, 400, 500] {
        add(&mut s, 1, ms);
    }
    assert_eq!(s.held(), 4);
    add(&mut s, 1, 600); // a 5th held: 200 is evicted
    assert_eq!(s.held(), 4);
    // cam0 at 600: cam1's 300..500 match nothing, 600 pairs.
    add(&mut s, 0, 600);
    assert_eq!(s.held(), 0);

    let mut sets = Vec::new();
    let mut drops = Vec::new();
    for e in events.into_iter().flatten() {
        match e {
            CameraEvent::Set(fs) => sets.push(fs),
            CameraEvent::Dropped {
                camera,
                stamp,
                reason,
                ..
            } => drops.push((camera, stamp / MS, reason)),
            other => panic!("unexpected {other:?}"),
        }
    }
    use DropReason::*;
    assert_eq!(
        drops,
        vec![
            (0, 0, Superseded),
            (0, 10, Superseded),
            (0, 20, Superseded),
            (1, 34, OutOfOrder),
            (0, 45, Duplicate),
            (0, 45, Duplicate),
            (0, 40, OutOfOrder),
            (0, 30, OutOfOrder),
            (0, 10, OutOfOrder),
            (0, 44, OutOfOrder),
            (0, 45, NoMatch),
            (1, 200, QueueFull),
            (1, 300, NoMatch),
            (1, 400, NoMatch),
            (1, 500, NoMatch),
        ]
    );
    assert_eq!(
        sets,
        vec![
            SyncedSet {
                stamp: 32_500_000,
                members: vec![Some((30 * MS, 3)), Some((35 * MS, 4))],
            },
            SyncedSet {
                stamp: 600 * MS,
                members: vec![Some((600 * MS, 18)), Some((600 * MS, 17))],
            },
        ]
    );
    assert_eq!(sets[0].spread_ns(), 5 * MS);
    assert_eq!(sets[1].spread_ns(), 0);
    assert_eq!(
        s.counts(),
        &[
            CameraCounts {
                received: 12,
                in_sets: 2,
                dropped_queue_full: 0,
                dropped_no_match: 1,
                dropped_superseded: 3,
                dropped_duplicate: 2,
                dropped_out_of_order: 4,
                silent_periods: 0,
            },
            CameraCounts {
                received: 7,
                in_sets: 2,
                dropped_queue_full: 1,
                dropped_no_match: 3,
                dropped_superseded: 0,
                dropped_duplicate: 0,
                dropped_out_of_order: 1,
                silent_periods: 0,
            },
        ]
    );
    assert_eq!(s.counts()[0].dropped(), 1 + 3 + 2 + 4);
    assert_eq!(s.counts()[1].dropped(), 1 + 3 + 1);
    // Every message is in a set or dropped.
    for c in s.counts() {
        assert_eq!(c.in_sets + c.dropped(), c.received);
    }
}

/// A camera's repeated stamp is a duplicate, an older one is out of order; both are
/// handed back with the message and leave the camera's last stamp as it was.
#[test]
fn a_cameras_repeated_and_older_stamps_are_told_apart() {
    let mut s = CameraSync::new(cams(2), SyncConfig::default()).unwrap();
    assert!(s.add(0, 100 * MS, 'a').unwrap().is_empty());
    assert_eq!(
        s.add(0, 100 * MS, 'b').unwrap(),
        vec![CameraEvent::Dropped {
            camera: 0,
            stamp: 100 * MS,
            item: 'b',
            reason: DropReason::Duplicate
        }]
    );
    assert_eq!(
        s.add(0, 100 * MS - 1, 'c').unwrap(),
        vec![CameraEvent::Dropped {
            camera: 0,
            stamp: 100 * MS - 1,
            item: 'c',
            reason: DropReason::OutOfOrder
        }]
    );
    // Still a duplicate of 100 ms (the refused 100 ms − 1 ns did not become the last).
    assert_eq!(
        s.add(0, 100 * MS, 'd').unwrap(),
        vec![CameraEvent::Dropped {
            camera: 0,
            stamp: 100 * MS,
            item: 'd',
            reason: DropReason::Duplicate
        }]
    );
    assert_eq!(s.held(), 1);
    let c = &s.counts()[0];
    assert_eq!(
        (c.received, c.dropped_duplicate, c.dropped_out_of_order),
        (4, 2, 1)
    );
}

/// A set's stamp is the mean of its members' stamps, rounded toward zero.
#[test]
fn a_sets_stamp_is_the_mean_of_its_members() {
    let cfg = SyncConfig {
        max_interval_ms: None,
        ..Default::default()
    };
    // (1000 + 1003 + 1005) / 3 = 1002.67 ns
    let (_, events, _) = feed(
        3,
        cfg.clone(),
        &[(1000, 0), (1003, 1), (1005, 2), (2000, 0)],
    );
    let stamps: Vec<i64> = events
        .iter()
        .filter_map(|e| match e {
            CameraEvent::Set(fs) => Some(fs.stamp),
            _ => None,
        })
        .collect();
    assert_eq!(stamps, vec![1002]);
    let (_, events, _) = feed(2, cfg, &[(10 * MS, 0), (13 * MS, 1), (40 * MS, 0)]);
    assert!(
        matches!(&events[..], [CameraEvent::Set(fs)] if fs.stamp == 11_500_000),
        "{events:?}"
    );
}

// ---- the end of a stream ----

/// At the end of a stream the synchroniser publishes the set still waiting for proof and
/// drops (and counts) the rest as NoMatch.
#[test]
fn finishing_a_camera_stream_publishes_the_waiting_set() {
    let input = [
        (0, 0),
        (10 * MS, 1),
        (30 * MS, 0),
        (40 * MS, 1),
        (60 * MS, 0),
        (70 * MS, 1),
        (80 * MS, 1),
    ];
    let (sets, _, mut s) = feed(2, SyncConfig::default(), &input);
    assert_eq!(
        sets,
        vec![
            vec![Some(0), Some(10 * MS)],
            vec![Some(30 * MS), Some(40 * MS)]
        ]
    );
    assert_eq!(s.held(), 3);
    assert_eq!(
        s.finish(),
        vec![
            CameraEvent::Set(SyncedSet {
                stamp: 65 * MS,
                members: vec![Some((60 * MS, 4)), Some((70 * MS, 5))],
            }),
            CameraEvent::Dropped {
                camera: 1,
                stamp: 80 * MS,
                item: 6,
                reason: DropReason::NoMatch
            },
        ]
    );
    assert_eq!(s.held(), 0);
    assert_eq!(
        (s.counts()[1].in_sets, s.counts()[1].dropped_no_match),
        (3, 1)
    );
    assert!(s.finish().is_empty());
}

/// Adds `(time in S, topic)` in order to a fresh policy with `cfg`, then finishes it;
/// returns the events of the adds and those of `finish`.
fn run_and_finish(
    topics: usize,
    input: &[(i64, usize)],
    cfg: ApproxTimeConfig,
) -> (Vec<SyncEvent<usize>>, Vec<SyncEvent<usize>>) {
    let mut p = ApproximateTime::new(topics, cfg).unwrap();
    let mut added = Vec::new();
    for (k, &(t, topic)) in input.iter().enumerate() {
        added.extend(p.add(topic, t * S, k).unwrap());
    }
    let finished = p.finish();
    assert_eq!(p.held(), 0);
    (added, finished)
}

fn set(stamps: &[i64], items: &[usize]) -> SyncEvent<usize> {
    SyncEvent::Set {
        stamps: stamps.to_vec(),
        items: items.to_vec(),
    }
}

/// `finish` publishes the waiting candidate and then goes on forming sets from what is
/// still held on every topic, instead of dropping it.
#[test]
fn finish_forms_every_set_it_still_can() {
    // Topic 2's frame at 10 completes (0, 1, 10), which waits: topic 1 could still send
    // a frame closer to 10. Each topic holds one more frame after it.
    let input = [(0, 0), (12, 0), (1, 1), (2, 1), (10, 2), (11, 2)];
    let (added, finished) = run_and_finish(3, &input, q(10));
    assert!(added.is_empty(), "{added:?}");
    assert_eq!(
        finished,
        vec![
            set(&[0, S, 10 * S], &[0, 2, 4]),
            set(&[12 * S, 2 * S, 11 * S], &[1, 3, 5]),
        ]
    );
    // With nothing left on one topic the rest is dropped.
    let (added, finished) = run_and_finish(2, &[(0, 0), (1, 1), (3, 1)], q(10));
    assert!(added.is_empty(), "{added:?}");
    assert_eq!(
        finished,
        vec![
            set(&[0, S], &[0, 1]),
            SyncEvent::Dropped {
                topic: 1,
                stamp: 3 * S,
                item: 2,
                reason: DropReason::NoMatch
            }
        ]
    );
}

/// `finish` stands in a far-future stamp for every topic's next message; where the held
/// stamps span even more than that, a set the search leaves waiting is still published.
#[test]
fn finish_publishes_a_set_left_waiting_by_its_own_search() {
    const U: i64 = 100_000_000_000_000_000; // 1e17 ns
    let input = [
        (-60 * U, 0),
        (70 * U, 0),
        (-10 * U, 1),
        (0, 1),
        (10 * U, 2),
        (20 * U, 2),
    ];
    let mut p = ApproximateTime::new(3, q(10)).unwrap();
    for (k, &(t, topic)) in input.iter().enumerate() {
        assert!(p.add(topic, t, k).unwrap().is_empty());
    }
    assert_eq!(p.held(), 6);
    assert_eq!(
        p.finish(),
        vec![
            set(&[-60 * U, -10 * U, 10 * U], &[0, 2, 4]),
            set(&[70 * U, 0, 20 * U], &[1, 3, 5]),
        ]
    );
    assert_eq!(p.held(), 0);
}

// ---- decisions at their boundaries ----

/// Equal head stamps: the earliest is the lowest topic (so with a max interval it is
/// the one dropped), the latest the highest (so it is the pivot, and a topic that just
/// evicted a message can still be part of a set through a lower topic's tie).
#[test]
fn ties_between_heads_follow_the_topic_order() {
    let cfg = ApproxTimeConfig {
        queue_size: 10,
        max_interval_ns: Some(5 * S),
        ..Default::default()
    };
    let (sets, events) = run(3, &[(0, 0), (0, 1), (10, 2)], cfg);
    assert!(sets.is_empty());
    assert_eq!(
        events,
        vec![SyncEvent::Dropped {
            topic: 0,
            stamp: 0,
            item: 0,
            reason: DropReason::NoMatch
        }]
    );
    // Topic 0 evicts 3 (queue size 1), then both topics are at 5.
    let (sets, events) = run(2, &[(3, 0), (5, 0), (5, 1)], q(1));
    assert_eq!(sets, pairs(&[(5, 5)]));
    assert_eq!(
        events,
        vec![
            SyncEvent::Dropped {
                topic: 0,
                stamp: 3 * S,
                item: 0,
                reason: DropReason::QueueFull
            },
            set(&[5 * S, 5 * S], &[1, 2]),
        ]
    );
}

/// A later set exactly as good as the candidate (no age penalty) does not replace it.
#[test]
fn an_equally_good_later_set_keeps_the_candidate() {
    let cfg = ApproxTimeConfig {
        queue_size: 10,
        age_penalty: 0.0,
        ..Default::default()
    };
    // (0, 5) spans 5; (10, 5) also spans 5.
    let (sets, events) = run(2, &[(0, 0), (5, 1), (10, 0)], cfg);
    assert_eq!(sets, pairs(&[(0, 5)]));
    assert_eq!(events, vec![set(&[0, 5 * S], &[0, 1])]);
}

/// With rate bounds the policy waits while a future message on any topic could still
/// form a better set: topic 0's next (≥ 1.5) could pair closer with topic 1's 1 than 0
/// does, even though topic 1's own next is far off; topic 0's 3 settles it.
#[test]
fn rate_bounds_wait_while_another_topic_could_still_do_better() {
    let cfg = ApproxTimeConfig {
        queue_size: 10,
        inter_message_lower_bound_ns: vec![3 * S / 2, 5 * S],
        ..Default::default()
    };
    let (sets, events) = run(2, &[(0, 0), (1, 1)], cfg.clone());
    assert!(sets.is_empty());
    assert!(events.is_empty(), "{events:?}");
    let (sets, events) = run(2, &[(0, 0), (1, 1), (3, 0)], cfg);
    assert_eq!(sets, pairs(&[(0, 1)]));
    assert_eq!(events, vec![set(&[0, S], &[0, 1])]);
}

/// The rate-bound search looks past a held message whose gain exactly equals the
/// penalised extension (it cannot do strictly better), and publishes once the bounds
/// show nothing can.
#[test]
fn rate_bounds_publish_when_a_held_message_only_ties() {
    // Candidate (2, 1, 10) for pivot topic 2. Topic 1's next is ≥ 11 (1 s later end),
    // a set starting at topic 0's 2 gains exactly 1 s: no better. Topic 0's next is ≥ 22:
    // too late to help. So the set is published on topic 2's arrival.
    let cfg = ApproxTimeConfig {
        queue_size: 10,
        age_penalty: 0.0,
        inter_message_lower_bound_ns: vec![20 * S, 10 * S, 0],
        ..Default::default()
    };
    let (sets, events) = run(3, &[(2, 0), (1, 1), (10, 2)], cfg);
    assert_eq!(sets, vec![vec![2, 1, 10]]);
    assert_eq!(events, vec![set(&[2 * S, S, 10 * S], &[0, 1, 2])]);
}

/// A search with the rate bounds that looked past a held message and then had to wait
/// puts that message back: it is a head again, so the next message of the empty topic
/// resumes the search and, being too late to help, settles the set.
#[test]
fn a_rate_bound_search_that_waits_restores_what_it_looked_past() {
    // Candidate (2, 1, 10) for pivot topic 2; topic 1's next is ≥ 14. The search looks
    // past topic 0's 2, then finds that topic 0's next could come at 10: wait.
    let cfg = ApproxTimeConfig {
        queue_size: 10,
        inter_message_lower_bound_ns: vec![0, 13 * S, 0],
        ..Default::default()
    };
    let (sets, events) = run(3, &[(2, 0), (1, 1), (10, 2)], cfg.clone());
    assert!(sets.is_empty());
    assert!(events.is_empty(), "{events:?}");
    // Topic 1 at 19: any later set would span ≥ 9.9 > 9.
    let mut p = ApproximateTime::new(3, cfg).unwrap();
    for (k, (t, topic)) in [(2, 0), (1, 1), (10, 2)].into_iter().enumerate() {
        assert!(p.add(topic, t * S, k).unwrap().is_empty());
    }
    assert_eq!(p.held(), 3);
    assert_eq!(
        p.add(1, 19 * S, 3).unwrap(),
        vec![set(&[2 * S, S, 10 * S], &[0, 1, 2])]
    );
    assert_eq!(p.held(), 1);
}
