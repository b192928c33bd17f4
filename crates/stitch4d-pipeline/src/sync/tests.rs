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
