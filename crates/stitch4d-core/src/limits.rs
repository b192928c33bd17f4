//! Owns the stated bounds on untrusted input: the largest image, record, chunk, camera
//! count, frame count and evaluation-view count stitch4d accepts from a bag or a topic.
//! Every bound is checked *before* the allocation it protects (a declared size is compared
//! with its limit, never the data inflated first), so a crafted file cannot make a reader
//! allocate more than these figures.
//!
//! Peak memory of reading, beyond what a command keeps (the model, the frames it trains
//! on): one top-level record (≤ `max_record_bytes`), its decompressed chunk
//! (≤ `max_chunk_bytes`), and one image being decoded (≤ `max_image_pixels` × 4 bytes of
//! raw or decoded 8-bit samples plus × 12 bytes as `f32` RGB). With the defaults that is
//! 256 + 256 + 128 + 384 MiB ≈ 1 GiB.
//!
//! The defaults fit 8K × 4K 360° cameras and every bag this project writes. They are one
//! process-wide setting: `stitch4d --limits FILE.json …` replaces them (a JSON object with
//! any of the fields below; missing fields keep their defaults, unknown fields are an error).

use serde::{Deserialize, Serialize};
use std::sync::OnceLock;

/// The bounds on input (see the module doc for the memory they imply).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct InputLimits {
    /// Widest image, raw or compressed (px). Default 16384.
    pub max_image_width: u32,
    /// Tallest image (px). Default 8192.
    pub max_image_height: u32,
    /// Most pixels of one image. Default 8192 × 4096 (an 8K equirectangular panorama).
    pub max_image_pixels: u64,
    /// Largest top-level MCAP record (a chunk, an attachment, …) in bytes. Default 256 MiB.
    pub max_record_bytes: u64,
    /// Largest decompressed chunk in bytes. Default 256 MiB.
    pub max_chunk_bytes: u64,
    /// Largest ratio of a chunk's decompressed size to the whole file's size: a 96 KiB file
    /// cannot hold a chunk that inflates to 3 GiB. Default 1024.
    pub max_chunk_expansion: u64,
    /// Most cameras a `/scene/info` may declare. Default 64.
    pub max_cameras: u32,
    /// Most frames per camera a `/scene/info` may declare. Default 1,000,000.
    pub max_frames: u32,
    /// Most evaluation views read from one bag. Default 100,000.
    pub max_eval_views: u64,
    /// Farthest a camera may be from the world origin (m): a city-scale rig fits, a
    /// position of 1e12 m (a broken pose source) is refused. Default 100,000 (100 km).
    pub max_scene_radius_m: u64,
}

impl Default for InputLimits {
    fn default() -> Self {
        Self {
            max_image_width: 16384,
            max_image_height: 8192,
            max_image_pixels: 8192 * 4096,
            max_record_bytes: 256 << 20,
            max_chunk_bytes: 256 << 20,
            max_chunk_expansion: 1024,
            max_cameras: 64,
            max_frames: 1_000_000,
            max_eval_views: 100_000,
            max_scene_radius_m: 100_000,
        }
    }
}

/// The hint every limit error ends with.
pub const RAISE_HINT: &str =
    "raise it with `stitch4d --limits FILE.json` if the input is legitimate";

impl InputLimits {
    /// Parses a limits file (JSON; missing fields take the defaults).
    pub fn from_json(text: &str) -> Result<Self, String> {
        let l: Self = serde_json::from_str(text).map_err(|e| format!("limits file: {e}"))?;
        l.validate()?;
        Ok(l)
    }

    /// Every bound must be at least 1 (a zero would refuse all input).
    pub fn validate(&self) -> Result<(), String> {
        let fields = [
            ("max_image_width", u64::from(self.max_image_width)),
            ("max_image_height", u64::from(self.max_image_height)),
            ("max_image_pixels", self.max_image_pixels),
            ("max_record_bytes", self.max_record_bytes),
            ("max_chunk_bytes", self.max_chunk_bytes),
            ("max_chunk_expansion", self.max_chunk_expansion),
            ("max_cameras", u64::from(self.max_cameras)),
            ("max_frames", u64::from(self.max_frames)),
            ("max_eval_views", self.max_eval_views),
            ("max_scene_radius_m", self.max_scene_radius_m),
        ];
        match fields.iter().find(|(_, v)| *v == 0) {
            Some((name, _)) => Err(format!("limits file: {name} must be at least 1")),
            None => Ok(()),
        }
    }

    /// Checks an image's declared size before any pixel buffer is allocated.
    pub fn check_image(&self, width: u64, height: u64) -> Result<(), String> {
        if width == 0 || height == 0 {
            return Err(format!("image is {width}x{height}: it has no pixels"));
        }
        if width > u64::from(self.max_image_width) || height > u64::from(self.max_image_height) {
            return Err(format!(
                "image is {width}x{height}, over the limit of {}x{} ({RAISE_HINT})",
                self.max_image_width, self.max_image_height
            ));
        }
        let px = width * height;
        if px > self.max_image_pixels {
            return Err(format!(
                "image is {width}x{height} = {px} pixels, over the limit of {} ({RAISE_HINT})",
                self.max_image_pixels
            ));
        }
        Ok(())
    }

    /// Checks a camera position (m, world frame) against the scene radius.
    pub fn check_position(&self, p: [f64; 3]) -> Result<(), String> {
        let d = (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt();
        if d.is_finite() && d <= self.max_scene_radius_m as f64 {
            return Ok(());
        }
        Err(format!(
            "camera position ({:.1}, {:.1}, {:.1}) is {d:.0} m from the world origin, beyond \
             the scene radius of {} m ({RAISE_HINT})",
            p[0], p[1], p[2], self.max_scene_radius_m
        ))
    }

    /// Checks a chunk's declared decompressed size against the absolute cap and the file.
    pub fn check_chunk(&self, uncompressed: u64, file_len: u64) -> Result<(), String> {
        if uncompressed > self.max_chunk_bytes {
            return Err(format!(
                "chunk declares {uncompressed} decompressed bytes, over the limit of {} ({RAISE_HINT})",
                self.max_chunk_bytes
            ));
        }
        let relative = file_len.saturating_mul(self.max_chunk_expansion);
        if uncompressed > relative {
            return Err(format!(
                "chunk declares {uncompressed} decompressed bytes in a file of {file_len} bytes \
                 (more than {}x the file: a decompression bomb or a corrupt size; {RAISE_HINT})",
                self.max_chunk_expansion
            ));
        }
        Ok(())
    }
}

static LIMITS: OnceLock<InputLimits> = OnceLock::new();

/// The process's limits: those installed by [`install`], else the defaults.
pub fn get() -> &'static InputLimits {
    LIMITS.get_or_init(InputLimits::default)
}

/// Installs the process's limits (once, before any input is read: the CLI does it while
/// parsing `--limits`). Fails if limits were already read or installed.
pub fn install(limits: InputLimits) -> Result<(), String> {
    LIMITS
        .set(limits)
        .map_err(|_| "input limits were already in use; install them before reading input".into())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_state_the_documented_figures() {
        let l = InputLimits::default();
        assert_eq!(l.max_image_pixels, 33_554_432);
        assert_eq!(l.max_chunk_bytes, 268_435_456);
        assert_eq!(l.max_record_bytes, 268_435_456);
        // the memory bound of the module doc: record + chunk + image (4 B raw + 12 B f32)
        let bound = l.max_record_bytes + l.max_chunk_bytes + l.max_image_pixels * 16;
        assert_eq!(bound, 1 << 30);
        l.validate().unwrap();
    }

    #[test]
    fn files_override_fields_and_refuse_unknown_or_zero() {
        let l = InputLimits::from_json(r#"{"max_cameras": 8}"#).unwrap();
        assert_eq!(l.max_cameras, 8);
        assert_eq!(l.max_frames, InputLimits::default().max_frames);
        let e = InputLimits::from_json(r#"{"max_camera": 8}"#).unwrap_err();
        assert!(e.contains("unknown field"), "{e}");
        let e = InputLimits::from_json(r#"{"max_chunk_bytes": 0}"#).unwrap_err();
        assert!(e.contains("max_chunk_bytes must be at least 1"), "{e}");
    }

    #[test]
    fn image_and_chunk_checks() {
        let l = InputLimits::default();
        assert!(l.check_image(8192, 4096).is_ok());
        assert!(l.check_image(1, 1).is_ok());
        assert!(l.check_image(0, 0).unwrap_err().contains("0x0"));
        assert!(l.check_image(16384, 8192).unwrap_err().contains("pixels"));
        assert!(l.check_image(16385, 1).unwrap_err().contains("16384x8192"));
        assert!(l.check_image(1, 8193).is_err());
        assert!(l.check_chunk(1 << 20, 1 << 20).is_ok());
        assert!(l.check_chunk(256 << 20, 1 << 20).is_ok());
        assert!(l.check_chunk((256 << 20) + 1, 1 << 30).is_err());
        let e = l.check_chunk(3 << 30, 96 << 10).unwrap_err();
        assert!(e.contains("over the limit"), "{e}");
        let e = l.check_chunk(200 << 20, 96 << 10).unwrap_err();
        assert!(e.contains("1024x the file"), "{e}");
    }
}
