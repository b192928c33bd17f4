//! Owns the checks every camera frame passes before use, live (the ingest node), offline
//! (the training reader of scene bags) and in the recording import: one rule set, so a
//! frame refused by one is refused by all.

use crate::geometry::Pose;
use crate::img::ImageF32;

/// Frames of one size in a row that make it a live stream's size: its first size, and a
/// sustained change later ([`FrameCheck::observe_size`]).
pub const CONFIRM_FRAMES: usize = 3;

/// Default of [`FrameCheck::max_stamp_jump_s`].
pub const DEFAULT_MAX_STAMP_JUMP_S: f64 = 30.0;

/// What [`FrameCheck::observe_size`] makes of a frame's size.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum SizeVerdict {
    /// The stream's (input) size.
    Stream,
    /// Not (yet) the stream's size: the `n`-th frame of it in a row, of [`CONFIRM_FRAMES`]
    /// that adopt it. `stream`: the size in force (`None`: the stream has none yet).
    Unconfirmed {
        n: usize,
        stream: Option<(usize, usize)>,
    },
    /// Adopted with this frame, replacing `from` (`None`: the stream's first size). The
    /// stream's output size stays the first one: frames of a later size are resampled to
    /// it by the caller, so nothing downstream sees a camera change size.
    Adopted { from: Option<(usize, usize)> },
}

/// The checks every camera frame passes before use, live and offline (the recording
/// import runs the same ones): stamps strictly increasing per camera and not jumping
/// ahead of the stream (or of the node's clock, live) by more than
/// [`FrameCheck::max_stamp_jump_s`], a 2:1 equirectangular RGB panorama of the stream's
/// size, finite pixels, a finite unit-quaternion pose within the scene radius (or the
/// configured fixed pose). A refused frame never moves the stream's state.
#[derive(Clone, Debug)]
pub struct FrameCheck {
    /// The pose used when a frame brings none.
    pub fixed_pose: Option<Pose>,
    /// Largest step ahead (s) of a stamp over the stream's newest, or over the node's
    /// clock when given ([`FrameCheck::accept_at`]): a frame stamped years ahead is
    /// refused and does not become the stream's newest. A stream that really resumed
    /// later (a paused camera) is followed after [`CONFIRM_FRAMES`] frames in a row that
    /// continue from the new time.
    pub max_stamp_jump_s: f64,
    /// (width, height) of the frames the stream hands on, fixed by its first adopted size.
    size: Option<(usize, usize)>,
    /// (width, height) the camera sends now (differs from `size` after a sustained change).
    input_size: Option<(usize, usize)>,
    /// A size other than `input_size` seen in the last frames, and how many in a row.
    pending_size: Option<((usize, usize), usize)>,
    /// (width, height) and where it was declared (e.g. `/scene/info`), when known up front:
    /// then the first frame's size is checked against it, and no other is adopted.
    declared: Option<(usize, usize, String)>,
    last_stamp: Option<i64>,
    /// Stamps past the jump limit seen in a row: the newest and the count.
    pending_jump: Option<(i64, usize)>,
}

impl FrameCheck {
    pub fn new(fixed_pose: Option<Pose>) -> Self {
        Self {
            fixed_pose,
            max_stamp_jump_s: DEFAULT_MAX_STAMP_JUMP_S,
            size: None,
            input_size: None,
            pending_size: None,
            declared: None,
            last_stamp: None,
            pending_jump: None,
        }
    }

    /// Every frame must be `width` × `height`, as `source` (e.g. `/scene/info`) declares.
    pub fn declared_size(mut self, width: usize, height: usize, source: &str) -> Self {
        self.declared = Some((width, height, source.to_string()));
        self
    }

    /// The size frames are handed on at (the stream's first adopted size).
    pub fn stream_size(&self) -> Option<(usize, usize)> {
        self.size
    }

    /// Checks a frame; an accepted frame becomes the stream's newest (its stamp and size
    /// are what the next frame is held to). Returns the pose to use.
    pub fn accept(
        &mut self,
        stamp_ns: i64,
        rgb: &ImageF32,
        pose: Option<Pose>,
    ) -> Result<Pose, String> {
        self.accept_at(stamp_ns, rgb, pose, None)
    }

    /// [`FrameCheck::accept`] with the node's clock (`now_ns`, ns since the Unix epoch):
    /// a stamp more than `max_stamp_jump_s` ahead of it is refused as well.
    pub fn accept_at(
        &mut self,
        stamp_ns: i64,
        rgb: &ImageF32,
        pose: Option<Pose>,
        now_ns: Option<i64>,
    ) -> Result<Pose, String> {
        self.check_stamp(stamp_ns, now_ns)?;
        let pose = self.validate(rgb, pose)?;
        if self.size.is_none() {
            self.size = Some((rgb.width, rgb.height));
        }
        if self.input_size.is_none() {
            self.input_size = self.size;
        }
        self.last_stamp = Some(stamp_ns);
        self.pending_jump = None;
        Ok(pose)
    }

    /// Follows a live stream's size, frame by frame, before anything is decoded (the size
    /// a message declares): the first size counts once [`CONFIRM_FRAMES`] frames in a row
    /// have it (a stray first frame of 2×1 cannot fix a camera's size), and a later size is
    /// adopted, reported, after as many in a row (a camera that really changed resolution
    /// is not refused forever). With a declared size, only that size is taken. Errors:
    /// what no stream may have (the limits, not 2:1, not the declared size).
    pub fn observe_size(&mut self, w: usize, h: usize) -> Result<SizeVerdict, String> {
        self.size_rules(w, h)?;
        if self.declared.is_some() || self.input_size == Some((w, h)) {
            self.pending_size = None;
            return Ok(SizeVerdict::Stream);
        }
        let n = match self.pending_size {
            Some((p, n)) if p == (w, h) => n + 1,
            _ => 1,
        };
        if n < CONFIRM_FRAMES {
            self.pending_size = Some(((w, h), n));
            return Ok(SizeVerdict::Unconfirmed {
                n,
                stream: self.input_size,
            });
        }
        self.pending_size = None;
        let from = self.input_size.replace((w, h));
        Ok(SizeVerdict::Adopted { from })
    }

    /// The size rules that need no stream: the limits, 2:1, the declared size.
    fn size_rules(&self, w: usize, h: usize) -> Result<(), String> {
        crate::limits::get().check_image(w as u64, h as u64)?;
        if w != 2 * h {
            return Err(format!(
                "panorama {w}x{h} is not equirectangular (width must be twice the height)"
            ));
        }
        if let Some((dw, dh, source)) = &self.declared {
            if (w, h) != (*dw, *dh) {
                return Err(format!("panorama {w}x{h}, {source} declares {dw}x{dh}"));
            }
        }
        Ok(())
    }

    /// Would a frame of `w` × `h` fit the stream (the limits, 2:1, the declared size, the
    /// stream's size)? The check of [`FrameCheck::accept`] that needs no pixels, for a
    /// caller that can read the size before decoding (a compressed image's header).
    pub fn check_size(&self, w: usize, h: usize) -> Result<(), String> {
        self.size_rules(w, h)?;
        if let Some((sw, sh)) = self.size {
            if (w, h) != (sw, sh) {
                return Err(format!(
                    "panorama {w}x{h}, the stream's first was {sw}x{sh} (a camera's size is fixed)"
                ));
            }
        }
        Ok(())
    }

    /// The stamp rules: after the newest, not too far ahead of it or of the clock.
    fn check_stamp(&mut self, stamp_ns: i64, now_ns: Option<i64>) -> Result<(), String> {
        let limit_ns = (self.max_stamp_jump_s.max(0.0) * 1e9) as i64;
        if let Some(now) = now_ns.filter(|n| *n > 0) {
            if stamp_ns.saturating_sub(now) > limit_ns {
                return Err(format!(
                    "stamp {stamp_ns} ns is {:.0} s ahead of this node's clock (more than {} s: a broken clock; the stream is unchanged)",
                    stamp_ns.saturating_sub(now) as f64 * 1e-9,
                    self.max_stamp_jump_s
                ));
            }
        }
        let Some(last) = self.last_stamp else {
            return Ok(());
        };
        if stamp_ns <= last {
            return Err(format!(
                "stamp {stamp_ns} ns is not after the previous frame's {last} ns ({})",
                if stamp_ns == last {
                    "duplicate"
                } else {
                    "out of order"
                }
            ));
        }
        let ahead = stamp_ns.saturating_sub(last);
        if ahead <= limit_ns {
            return Ok(());
        }
        // a jump: followed only when the next frames continue from the new time
        let n = match self.pending_jump {
            Some((p, n)) if stamp_ns > p && stamp_ns - p <= limit_ns => n + 1,
            _ => 1,
        };
        if n >= CONFIRM_FRAMES {
            return Ok(());
        }
        self.pending_jump = Some((stamp_ns, n));
        Err(format!(
            "stamp {stamp_ns} ns is {:.1} s ahead of the stream's newest frame (more than {} s; followed after {CONFIRM_FRAMES} frames in a row from the new time, this is {n})",
            ahead as f64 * 1e-9,
            self.max_stamp_jump_s
        ))
    }

    /// The frame's pose, or why the frame is refused.
    fn validate(&self, rgb: &ImageF32, pose: Option<Pose>) -> Result<Pose, String> {
        let (w, h) = (rgb.width, rgb.height);
        self.check_size(w, h)?;
        if rgb.channels != 3 || rgb.data.len() != w * h * 3 {
            return Err(format!(
                "panorama {w}x{h} has {} channels / {} values (RGB expected)",
                rgb.channels,
                rgb.data.len()
            ));
        }
        if rgb.data.iter().any(|v| !v.is_finite()) {
            return Err("panorama has non-finite pixel values".into());
        }
        let pose = pose.or(self.fixed_pose).ok_or_else(|| {
            "no pose: the frame brings none and the config gives no fixed pose".to_string()
        })?;
        // the one validation of poses from outside (finite, unit quaternion, renormalised)
        let q = pose.rotation;
        let pose = Pose::try_from_parts([q.x, q.y, q.z, q.w], pose.translation.to_array())
            .map_err(|e| format!("pose refused: {e}"))?;
        crate::limits::get()
            .check_position(pose.translation.to_array())
            .map_err(|e| format!("pose refused: {e}"))?;
        Ok(pose)
    }
}

/// What [`SizeGate::step`] tells the caller to do with a frame, from its size alone
/// (before anything is decoded).
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum GateStep {
    /// The stream's size: use it now.
    Pass,
    /// Not confirmed yet (one of a stream's first frames): [`SizeGate::hold`] it.
    /// `dropped`: the stamps of frames held before it, of another size that it did not
    /// confirm — refused, the caller reports them.
    Hold { dropped: Vec<i64> },
    /// Refused: why (the size rules, or another size than the stream's).
    Refuse(String),
    /// This frame confirmed its size: use [`SizeGate::release`]'s held frames, then it, in
    /// that order (a later size is resampled to [`FrameCheck::stream_size`]). `from`: the
    /// size it replaced (`None`: the stream's first).
    Release { from: Option<(usize, usize)> },
}

/// The one rule for a camera stream's image size, shared by the ingest node and the
/// recording import: a stream's size is adopted only once [`CONFIRM_FRAMES`] frames in a
/// row agree (its first frames are held until then, so one odd first frame cannot fix
/// it), and a sustained change is adopted the same way rather than refusing the camera
/// for ever ([`FrameCheck::observe_size`] decides; this holds the frames).
#[derive(Debug)]
pub struct SizeGate<T> {
    held: Vec<(i64, T)>,
}

impl<T> Default for SizeGate<T> {
    fn default() -> Self {
        Self { held: Vec::new() }
    }
}

impl<T> SizeGate<T> {
    /// What to do with a frame of `w` × `h` stamped `stamp_ns` (module docs above).
    pub fn step(&mut self, check: &mut FrameCheck, w: usize, h: usize) -> GateStep {
        match check.observe_size(w, h) {
            Err(e) => GateStep::Refuse(e),
            Ok(SizeVerdict::Stream) => GateStep::Pass,
            Ok(SizeVerdict::Unconfirmed { n, stream: None }) => GateStep::Hold {
                // a first frame of another size than the held ones': theirs was not the
                // stream's
                dropped: if n == 1 {
                    self.held.drain(..).map(|(s, _)| s).collect()
                } else {
                    Vec::new()
                },
            },
            Ok(SizeVerdict::Unconfirmed {
                n,
                stream: Some((sw, sh)),
            }) => GateStep::Refuse(format!(
                "panorama {w}x{h}, the stream's is {sw}x{sh} (this is {n} of the {CONFIRM_FRAMES} frames in a row that adopt a new size)"
            )),
            Ok(SizeVerdict::Adopted { from }) => GateStep::Release { from },
        }
    }

    /// Holds a frame [`GateStep::Hold`] asked for, after the ones held before it.
    pub fn hold(&mut self, stamp_ns: i64, frame: T) {
        self.held.push((stamp_ns, frame));
    }

    /// The held frames, oldest first (on [`GateStep::Release`]; at a stream's end, the
    /// frames whose size was never confirmed).
    pub fn release(&mut self) -> Vec<(i64, T)> {
        std::mem::take(&mut self.held)
    }

    /// How many frames wait for their size to be confirmed.
    pub fn held(&self) -> usize {
        self.held.len()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::{DQuat, DVec3};

    fn frame() -> ImageF32 {
        let mut f = ImageF32::new(16, 8, 3);
        f.data.fill(0.5);
        f
    }

    #[test]
    fn a_camera_beyond_the_scene_radius_is_refused_and_the_stream_goes_on() {
        let mut c = FrameCheck::new(None);
        let far = Pose::new(DQuat::IDENTITY, DVec3::new(1e12, 0.0, 0.0));
        let e = c.accept(10, &frame(), Some(far)).unwrap_err();
        assert!(e.contains("beyond the scene radius of 100000 m"), "{e}");
        // the refused frame did not move the stream: the next good one is taken
        let near = Pose::new(DQuat::IDENTITY, DVec3::new(50.0, 2.0, 2.5));
        assert!(c.accept(10, &frame(), Some(near)).is_ok());
    }

    /// The gate holds a stream's first frames until three in a row agree, drops held
    /// frames that the next frame's size does not confirm, refuses a single frame of another
    /// size once the stream has one, and adopts a sustained change on its third frame.
    #[test]
    fn the_size_gate_confirms_a_size_before_it_fixes_the_stream() {
        let mut c = FrameCheck::new(None);
        let mut g = SizeGate::<u32>::default();
        // an odd first frame (2x1), then the real size: the odd one is dropped
        assert_eq!(g.step(&mut c, 2, 1), GateStep::Hold { dropped: vec![] });
        g.hold(10, 0);
        assert_eq!(g.step(&mut c, 16, 8), GateStep::Hold { dropped: vec![10] });
        g.hold(20, 1);
        assert_eq!(g.step(&mut c, 16, 8), GateStep::Hold { dropped: vec![] });
        g.hold(30, 2);
        assert_eq!(g.held(), 2);
        assert_eq!(g.step(&mut c, 16, 8), GateStep::Release { from: None });
        assert_eq!(g.release(), vec![(20, 1), (30, 2)]);
        assert_eq!(g.held(), 0);
        assert_eq!(g.step(&mut c, 16, 8), GateStep::Pass);
        // one frame of another size is refused, and the stream goes on
        assert!(matches!(g.step(&mut c, 32, 16), GateStep::Refuse(m) if m.contains("1 of the 3")));
        assert_eq!(g.step(&mut c, 16, 8), GateStep::Pass);
        // a sustained change: refused twice, adopted on the third
        assert!(matches!(g.step(&mut c, 32, 16), GateStep::Refuse(_)));
        assert!(matches!(g.step(&mut c, 32, 16), GateStep::Refuse(m) if m.contains("2 of the 3")));
        assert_eq!(
            g.step(&mut c, 32, 16),
            GateStep::Release {
                from: Some((16, 8))
            }
        );
        assert!(g.release().is_empty());
        // a size the rules refuse outright (not 2:1) never enters the gate
        assert!(
            matches!(g.step(&mut c, 30, 16), GateStep::Refuse(m) if m.contains("equirectangular"))
        );
    }

    #[test]
    fn the_size_check_needs_no_pixels() {
        let mut c = FrameCheck::new(Some(Pose::new(DQuat::IDENTITY, DVec3::ZERO)));
        assert!(c.check_size(16, 8).is_ok());
        assert!(c
            .check_size(16, 16)
            .unwrap_err()
            .contains("equirectangular"));
        c.accept(1, &frame(), None).unwrap();
        assert!(c
            .check_size(32, 16)
            .unwrap_err()
            .contains("the stream's first was 16x8"));
    }

    #[test]
    fn a_stamp_far_ahead_is_refused_and_the_stream_goes_on() {
        let s = 1_000_000_000i64;
        let mut c = FrameCheck::new(Some(Pose::new(DQuat::IDENTITY, DVec3::ZERO)));
        let now = 1_766_000_000 * s;
        c.accept_at(now - 10 * s, &frame(), None, Some(now))
            .unwrap();
        // a frame stamped 2038: ahead of the clock, refused, the stream unmoved
        let e = c
            .accept_at(2_147_000_000 * s, &frame(), None, Some(now))
            .unwrap_err();
        assert!(e.contains("ahead of this node's clock"), "{e}");
        c.accept_at(now - 10 * s + s / 10, &frame(), None, Some(now))
            .unwrap();
        // ahead of the stream by more than the limit (no clock: offline)
        let mut c = FrameCheck::new(Some(Pose::new(DQuat::IDENTITY, DVec3::ZERO)));
        c.accept(100 * s, &frame(), None).unwrap();
        let e = c.accept(100 * s + 3600 * s, &frame(), None).unwrap_err();
        assert!(e.contains("3600.0 s ahead of the stream's newest"), "{e}");
        c.accept(100 * s + s / 10, &frame(), None).unwrap();
        // a stream that resumed an hour later is followed after CONFIRM_FRAMES in a row
        let later = 100 * s + 3600 * s;
        for k in 0..CONFIRM_FRAMES as i64 - 1 {
            assert!(c.accept(later + k * s / 10, &frame(), None).is_err());
        }
        c.accept(later + (CONFIRM_FRAMES as i64 - 1) * s / 10, &frame(), None)
            .unwrap();
        c.accept(later + CONFIRM_FRAMES as i64 * s / 10, &frame(), None)
            .unwrap();
    }

    #[test]
    fn a_size_counts_after_frames_in_a_row_and_a_sustained_change_is_adopted() {
        let mut c = FrameCheck::new(None);
        // a stray first frame does not fix the size
        assert_eq!(
            c.observe_size(2, 1).unwrap(),
            SizeVerdict::Unconfirmed { n: 1, stream: None }
        );
        assert_eq!(
            c.observe_size(16, 8).unwrap(),
            SizeVerdict::Unconfirmed { n: 1, stream: None }
        );
        assert_eq!(
            c.observe_size(16, 8).unwrap(),
            SizeVerdict::Unconfirmed { n: 2, stream: None }
        );
        assert_eq!(
            c.observe_size(16, 8).unwrap(),
            SizeVerdict::Adopted { from: None }
        );
        assert_eq!(c.observe_size(16, 8).unwrap(), SizeVerdict::Stream);
        // one odd frame is not a change, and the count starts again after it
        assert_eq!(
            c.observe_size(32, 16).unwrap(),
            SizeVerdict::Unconfirmed {
                n: 1,
                stream: Some((16, 8))
            }
        );
        assert_eq!(c.observe_size(16, 8).unwrap(), SizeVerdict::Stream);
        for n in 1..CONFIRM_FRAMES {
            assert_eq!(
                c.observe_size(32, 16).unwrap(),
                SizeVerdict::Unconfirmed {
                    n,
                    stream: Some((16, 8))
                }
            );
        }
        assert_eq!(
            c.observe_size(32, 16).unwrap(),
            SizeVerdict::Adopted {
                from: Some((16, 8))
            }
        );
        assert!(c
            .observe_size(16, 16)
            .unwrap_err()
            .contains("equirectangular"));
        // declared: only that size
        let mut d = FrameCheck::new(None).declared_size(16, 8, "/scene/info");
        assert_eq!(d.observe_size(16, 8).unwrap(), SizeVerdict::Stream);
        assert!(d
            .observe_size(32, 16)
            .unwrap_err()
            .contains("declares 16x8"));
    }
}
