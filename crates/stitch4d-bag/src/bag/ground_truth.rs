//! Owns the evaluation-only readers of scene bags: [`GroundTruthReader`] (`/gt/cam{i}/depth`
//! and `/gt/cam{i}/dynamic_mask`), [`EvalViewReader`] (`/eval/views`) and
//! [`EvalMaskReader`] (`/gt/eval/dynamic_mask`). They are separate
//! types from the training reader so ground truth never reaches training by accident; each
//! opens the bag with a topic filter admitting only its own topics.

use super::scene_bag::{img_err, EVAL_MASK_FRAME_PREFIX, EVAL_MASK_TOPIC, EVAL_VIEWS_TOPIC};
use super::{BagError, BagReader, RawMessage};
use crate::img::ImageF32;
use crate::msgs::convert::image_to_f32;
use crate::msgs::sensor_msgs::Image;
use crate::msgs::stitch4d::EvalView;
use std::collections::BTreeMap;
use std::path::Path;

/// `img` (message `m`) as a 1-channel image; another channel count is an error naming
/// the message.
fn one_channel(m: &RawMessage, img: &Image) -> Result<ImageF32, BagError> {
    let f = image_to_f32(img).map_err(img_err(m))?;
    if f.channels != 1 {
        return Err(BagError::Image {
            topic: m.topic.to_string(),
            index: m.index,
            source: crate::msgs::ImageDecodeError::Channels {
                expected: 1,
                got: f.channels,
            },
        });
    }
    Ok(f)
}

/// Ground truth of one camera at one stamp. A field is `None` when the bag has no message
/// of that kind for the camera at this stamp.
#[derive(Clone, Debug)]
pub struct GroundTruthFrame {
    pub stamp_ns: u64,
    /// 0-based index of the stamp among the bag's ground-truth stamps.
    pub frame_index: usize,
    pub camera: usize,
    /// ERP range along the ray (m), 1 channel.
    pub depth: Option<ImageF32>,
    /// Dynamic-object mask, 1 channel in {0, 1}.
    pub dynamic_mask: Option<ImageF32>,
}

#[derive(Clone, Copy, PartialEq)]
enum GtKind {
    Depth,
    Mask,
}

fn parse_gt_topic(topic: &str) -> Option<(usize, GtKind)> {
    let rest = topic.strip_prefix("/gt/")?;
    let (cam, tail) = rest.split_once('/')?;
    let c = super::scene_bag::parse_cam(cam)?;
    match tail {
        "depth" => Some((c, GtKind::Depth)),
        "dynamic_mask" => Some((c, GtKind::Mask)),
        _ => None,
    }
}

/// Streams ground-truth depth and masks, one [`GroundTruthFrame`] per camera and stamp, in
/// stamp order then camera order.
pub struct GroundTruthReader {
    reader: BagReader,
    /// Frames of the current stamp, by camera.
    current: BTreeMap<usize, GroundTruthFrame>,
    current_stamp: Option<u64>,
    frame_index: usize,
    ready: std::collections::VecDeque<GroundTruthFrame>,
    done: bool,
}

impl GroundTruthReader {
    pub fn open(path: impl AsRef<Path>) -> Result<Self, BagError> {
        Ok(Self {
            reader: BagReader::open_filtered(path, |t| parse_gt_topic(t).is_some())?,
            current: BTreeMap::new(),
            current_stamp: None,
            frame_index: 0,
            ready: Default::default(),
            done: false,
        })
    }

    pub fn warnings(&self) -> &[String] {
        self.reader.warnings()
    }

    fn flush(&mut self) {
        if self.current_stamp.take().is_some() {
            self.ready
                .extend(std::mem::take(&mut self.current).into_values());
            self.frame_index += 1;
        }
    }

    fn accept(&mut self, m: &RawMessage) -> Result<(), BagError> {
        let Some((cam, kind)) = parse_gt_topic(&m.topic) else {
            return Ok(());
        };
        let img: Image = m.decode()?;
        let stamp = img.header.stamp.to_nanos();
        let mut f = one_channel(m, &img)?;
        if self.current_stamp != Some(stamp) {
            self.flush();
            self.current_stamp = Some(stamp);
        }
        let frame_index = self.frame_index;
        let e = self.current.entry(cam).or_insert_with(|| GroundTruthFrame {
            stamp_ns: stamp,
            frame_index,
            camera: cam,
            depth: None,
            dynamic_mask: None,
        });
        match kind {
            GtKind::Depth => e.depth = Some(f),
            GtKind::Mask => {
                for v in f.data.iter_mut() {
                    *v = if *v >= 0.5 { 1.0 } else { 0.0 };
                }
                e.dynamic_mask = Some(f);
            }
        }
        Ok(())
    }
}

impl Iterator for GroundTruthReader {
    type Item = Result<GroundTruthFrame, BagError>;

    fn next(&mut self) -> Option<Self::Item> {
        while self.ready.is_empty() && !self.done {
            match self.reader.next() {
                Some(Ok(m)) => {
                    if let Err(e) = self.accept(&m) {
                        self.done = true;
                        return Some(Err(e));
                    }
                }
                Some(Err(e)) => {
                    self.done = true;
                    return Some(Err(e));
                }
                None => {
                    self.flush();
                    self.done = true;
                }
            }
        }
        self.ready.pop_front().map(Ok)
    }
}

/// Streams the bag's evaluation views.
pub struct EvalViewReader {
    reader: BagReader,
}

impl EvalViewReader {
    pub fn open(path: impl AsRef<Path>) -> Result<Self, BagError> {
        Ok(Self {
            reader: BagReader::open_filtered(path, |t| t == EVAL_VIEWS_TOPIC)?,
        })
    }

    pub fn warnings(&self) -> &[String] {
        self.reader.warnings()
    }
}

impl Iterator for EvalViewReader {
    type Item = Result<EvalView, BagError>;

    fn next(&mut self) -> Option<Self::Item> {
        let m = self.reader.next()?;
        Some(m.and_then(|m| m.decode::<EvalView>()))
    }
}

/// One evaluation view's ground-truth dynamic mask.
#[derive(Clone, Debug)]
pub struct EvalMask {
    /// Index of the view among the bag's `/eval/views` messages (from `frame_id`).
    pub view: usize,
    /// 1 channel in {0, 1} (mono8 ≥ 128 → 1).
    pub mask: ImageF32,
}

/// Streams the dynamic masks of the evaluation views.
pub struct EvalMaskReader {
    reader: BagReader,
}

impl EvalMaskReader {
    pub fn open(path: impl AsRef<Path>) -> Result<Self, BagError> {
        Ok(Self {
            reader: BagReader::open_filtered(path, |t| t == EVAL_MASK_TOPIC)?,
        })
    }

    fn accept(m: &RawMessage) -> Result<EvalMask, BagError> {
        let img: Image = m.decode()?;
        let view = img
            .header
            .frame_id
            .strip_prefix(EVAL_MASK_FRAME_PREFIX)
            .and_then(|d| d.parse::<usize>().ok())
            .ok_or_else(|| {
                BagError::Layout(format!(
                    "{} message {}: frame_id {:?} is not {EVAL_MASK_FRAME_PREFIX}<view index>",
                    m.topic, m.index, img.header.frame_id
                ))
            })?;
        let mut f = one_channel(m, &img)?;
        for v in f.data.iter_mut() {
            *v = if *v >= 0.5 { 1.0 } else { 0.0 };
        }
        Ok(EvalMask { view, mask: f })
    }
}

impl Iterator for EvalMaskReader {
    type Item = Result<EvalMask, BagError>;

    fn next(&mut self) -> Option<Self::Item> {
        let m = self.reader.next()?;
        Some(m.and_then(|m| Self::accept(&m)))
    }
}
