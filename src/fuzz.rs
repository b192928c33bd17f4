//! Owns the fuzz targets: functions from arbitrary bytes into the paths that take
//! untrusted input (the MCAP reader and everything above it, the CDR decoder of every
//! known type, image conversion). Each must return, whatever the bytes: no panic, no abort,
//! no allocation beyond `crate::limits`. The coverage-guided targets in `fuzz/` (cargo-fuzz,
//! run by hand) and the bounded byte-mutation pass in CI (`tests/fuzz_bounded.rs`) call these
//! same functions, so a crash found by either is reproduced by both.

use crate::bag::BagReader;
use crate::msgs::convert::{compressed_to_rgb, image_to_rgb};
use crate::msgs::sensor_msgs::{CompressedImage, Image};
use crate::msgs::std_msgs::Header;
use crate::msgs::{decode_known, KNOWN_TYPES};
use crate::training_reader::TrainingReader;
use std::path::Path;

/// `data` as a bag file at `scratch`: every reader of bags over it (raw messages, `bag
/// info`, `bag check`, the training reader of scene bags).
pub fn mcap(data: &[u8], scratch: &Path) {
    if std::fs::write(scratch, data).is_err() {
        return;
    }
    if let Ok(r) = BagReader::open(scratch) {
        for m in r {
            if m.is_err() {
                break;
            }
        }
    }
    let _ = crate::bag::info(scratch);
    let _ = crate::bag::check(scratch);
    if let Ok(tr) = TrainingReader::open(scratch) {
        for s in tr {
            if s.is_err() {
                break;
            }
        }
    }
}

/// `data` as the CDR payload of every known message type.
pub fn cdr(data: &[u8]) {
    for ty in KNOWN_TYPES {
        let _ = decode_known(ty, data);
    }
}

/// Raw encodings the image target picks from (the supported ones and two that are not).
const ENCODINGS: [&str; 8] = [
    "rgb8", "bgr8", "rgba8", "bgra8", "mono8", "32FC1", "yuv422", "",
];

/// `data` as an image message: the first 9 bytes choose encoding, width, height, step and
/// endianness of a `sensor_msgs/Image` whose pixels are the rest; the same rest is also a
/// png and a jpeg `CompressedImage`.
pub fn image(data: &[u8]) {
    if data.len() < 9 {
        return;
    }
    let (head, pixels) = data.split_at(9);
    let u16_at = |i: usize| u32::from(u16::from_le_bytes([head[i], head[i + 1]]));
    let msg = Image {
        header: Header::new(1, "cam0"),
        encoding: ENCODINGS[usize::from(head[0]) % ENCODINGS.len()].into(),
        width: u16_at(1),
        height: u16_at(3),
        step: u16_at(5),
        is_bigendian: head[7] & 1,
        data: pixels.to_vec(),
    };
    let _ = image_to_rgb(&msg);
    let _ = crate::msgs::convert::image_to_f32(&msg);
    for format in ["png", "jpeg", "rgb8; jpeg compressed bgr8"] {
        let _ = compressed_to_rgb(&CompressedImage {
            header: Header::new(1, "cam0"),
            format: format.into(),
            data: pixels.to_vec(),
        });
    }
}
