//! Owns the in-memory image type every module shares: interleaved `f32` samples
//! (RGB in [0, 1], depth in metres, masks in {0, 1}), plus PNG/RGB8 conversion and
//! bilinear sampling. Does not own camera models (see `geometry`).

use std::path::Path;

/// A row-major, interleaved float image (`data[(y * width + x) * channels + c]`).
#[derive(Clone, Debug, PartialEq)]
pub struct ImageF32 {
    pub width: usize,
    pub height: usize,
    pub channels: usize,
    pub data: Vec<f32>,
}

/// Errors from image conversion and file output.
#[derive(Debug, thiserror::Error)]
pub enum ImageError {
    /// Occurs when a buffer length does not equal width × height × channels.
    #[error("image buffer has {got} samples, expected {width}x{height}x{channels} = {expected}")]
    SizeMismatch {
        width: usize,
        height: usize,
        channels: usize,
        expected: usize,
        got: usize,
    },
    /// Occurs when writing or encoding an image file fails.
    #[error("cannot write image {path}: {source}")]
    Write {
        path: String,
        source: image::ImageError,
    },
    /// Occurs when decoding compressed image bytes fails.
    #[error("cannot decode {format} image: {source}")]
    Decode {
        format: String,
        source: image::ImageError,
    },
}

impl ImageF32 {
    /// A zero-filled image.
    pub fn new(width: usize, height: usize, channels: usize) -> Self {
        Self {
            width,
            height,
            channels,
            data: vec![0.0; width * height * channels],
        }
    }

    /// Wraps a buffer, checking its length.
    pub fn from_vec(
        width: usize,
        height: usize,
        channels: usize,
        data: Vec<f32>,
    ) -> Result<Self, ImageError> {
        let expected = width * height * channels;
        if data.len() != expected {
            return Err(ImageError::SizeMismatch {
                width,
                height,
                channels,
                expected,
                got: data.len(),
            });
        }
        Ok(Self {
            width,
            height,
            channels,
            data,
        })
    }

    /// Index of sample (x, y, c).
    #[inline]
    pub fn idx(&self, x: usize, y: usize, c: usize) -> usize {
        (y * self.width + x) * self.channels + c
    }

    #[inline]
    pub fn get(&self, x: usize, y: usize, c: usize) -> f32 {
        self.data[self.idx(x, y, c)]
    }

    #[inline]
    pub fn set(&mut self, x: usize, y: usize, c: usize, v: f32) {
        let i = self.idx(x, y, c);
        self.data[i] = v;
    }

    /// The samples of pixel (x, y).
    #[inline]
    pub fn pixel(&self, x: usize, y: usize) -> &[f32] {
        let i = self.idx(x, y, 0);
        &self.data[i..i + self.channels]
    }

    /// Bilinear sample at continuous coordinates where the centre of pixel i is i + 0.5.
    /// Columns wrap around when `wrap_x` (ERP longitude), otherwise clamp; rows clamp.
    pub fn sample_bilinear(&self, x: f64, y: f64, wrap_x: bool, out: &mut [f32]) {
        let (w, h) = (self.width as i64, self.height as i64);
        let fx = x - 0.5;
        let fy = y - 0.5;
        let x0 = fx.floor();
        let y0 = fy.floor();
        let tx = (fx - x0) as f32;
        let ty = (fy - y0) as f32;
        let (x0, y0) = (x0 as i64, y0 as i64);
        let col = |xi: i64| -> usize {
            if wrap_x {
                xi.rem_euclid(w) as usize
            } else {
                xi.clamp(0, w - 1) as usize
            }
        };
        let row = |yi: i64| -> usize { yi.clamp(0, h - 1) as usize };
        let (xa, xb, ya, yb) = (col(x0), col(x0 + 1), row(y0), row(y0 + 1));
        for (c, o) in out.iter_mut().enumerate().take(self.channels) {
            let a = self.get(xa, ya, c) * (1.0 - tx) + self.get(xb, ya, c) * tx;
            let b = self.get(xa, yb, c) * (1.0 - tx) + self.get(xb, yb, c) * tx;
            *o = a * (1.0 - ty) + b * ty;
        }
    }

    /// Nearest-neighbour sample (same coordinate convention as `sample_bilinear`).
    pub fn sample_nearest(&self, x: f64, y: f64, wrap_x: bool, out: &mut [f32]) {
        let (w, h) = (self.width as i64, self.height as i64);
        let xi = x.floor() as i64;
        let xi = if wrap_x {
            xi.rem_euclid(w)
        } else {
            xi.clamp(0, w - 1)
        } as usize;
        let yi = (y.floor() as i64).clamp(0, h - 1) as usize;
        out[..self.channels].copy_from_slice(self.pixel(xi, yi));
    }

    /// RGB image from 8-bit interleaved samples.
    pub fn from_rgb8(width: usize, height: usize, bytes: &[u8]) -> Result<Self, ImageError> {
        let data = bytes.iter().map(|&b| b as f32 / 255.0).collect();
        Self::from_vec(width, height, 3, data)
    }

    /// 8-bit interleaved samples, rounded and clamped to [0, 255].
    pub fn to_u8(&self) -> Vec<u8> {
        self.data
            .iter()
            .map(|&v| (v.clamp(0.0, 1.0) * 255.0 + 0.5) as u8)
            .collect()
    }

    /// Writes a PNG (1 channel → grey, 3 → RGB; values clamped to [0, 1]).
    pub fn save_png(&self, path: &Path) -> Result<(), ImageError> {
        let bytes = self.to_u8();
        let color = match self.channels {
            1 => image::ExtendedColorType::L8,
            4 => image::ExtendedColorType::Rgba8,
            _ => image::ExtendedColorType::Rgb8,
        };
        image::save_buffer(path, &bytes, self.width as u32, self.height as u32, color).map_err(
            |source| ImageError::Write {
                path: path.display().to_string(),
                source,
            },
        )
    }

    /// Depth or any scalar image mapped to grey by `v / max` for viewing.
    pub fn normalized_for_view(&self, max: f32) -> ImageF32 {
        let data = self
            .data
            .iter()
            .map(|&v| if v.is_finite() { v / max } else { 0.0 })
            .collect();
        ImageF32 {
            width: self.width,
            height: self.height,
            channels: self.channels,
            data,
        }
    }
}

impl ImageF32 {
    /// The mean of every `f`×`f` block (width and height must be multiples of `f`; `None`
    /// otherwise or for `f` = 0).
    pub fn box_downsample(&self, f: usize) -> Option<ImageF32> {
        if f == 0 || !self.width.is_multiple_of(f) || !self.height.is_multiple_of(f) {
            return None;
        }
        let (w, h, c) = (self.width / f, self.height / f, self.channels);
        let inv = 1.0 / (f * f) as f32;
        let mut out = ImageF32::new(w, h, c);
        use rayon::prelude::*;
        out.data
            .par_chunks_mut(w * c)
            .enumerate()
            .for_each(|(y, row)| {
                for dy in 0..f {
                    let src = &self.data[(y * f + dy) * self.width * c..][..self.width * c];
                    for (x, px) in row.chunks_mut(c).enumerate() {
                        for dx in 0..f {
                            let s = &src[(x * f + dx) * c..][..c];
                            for (o, v) in px.iter_mut().zip(s) {
                                *o += v;
                            }
                        }
                    }
                }
                for v in row.iter_mut() {
                    *v *= inv;
                }
            });
        Some(out)
    }

    /// Box-filter resample to `w`×`h`: each output pixel averages the input area it
    /// covers, with fractional edge weights (any ratio, up or down; the same image when
    /// the size is already `w`×`h`). For evaluation targets and for a camera that changed
    /// resolution (its frames are brought back to the stream's size).
    pub fn resample_box(&self, w: usize, h: usize) -> ImageF32 {
        if self.width == w && self.height == h {
            return self.clone();
        }
        let (sx, sy) = (self.width as f64 / w as f64, self.height as f64 / h as f64);
        let c = self.channels;
        let mut out = ImageF32::new(w, h, c);
        let span = |i: usize, s: f64, n: usize| {
            let (a, b) = (i as f64 * s, (i + 1) as f64 * s);
            let lo = a.floor() as usize;
            let hi = (b.ceil() as usize).min(n);
            (a, b, lo, hi)
        };
        for oy in 0..h {
            let (ya, yb, y0, y1) = span(oy, sy, self.height);
            for ox in 0..w {
                let (xa, xb, x0, x1) = span(ox, sx, self.width);
                let mut acc = vec![0.0f64; c];
                let mut wsum = 0.0;
                for y in y0..y1 {
                    let wy = (yb.min(y as f64 + 1.0) - ya.max(y as f64)).max(0.0);
                    for x in x0..x1 {
                        let wx = (xb.min(x as f64 + 1.0) - xa.max(x as f64)).max(0.0);
                        let wgt = wx * wy;
                        for (k, a) in acc.iter_mut().enumerate() {
                            *a += wgt * self.get(x, y, k) as f64;
                        }
                        wsum += wgt;
                    }
                }
                for (k, a) in acc.iter().enumerate() {
                    out.set(ox, oy, k, (a / wsum.max(1e-12)) as f32);
                }
            }
        }
        out
    }

    /// Every pixel repeated as an `f`×`f` block (the inverse of a box downsample's
    /// grid, for masks: values stay what they were).
    pub fn block_upsample(&self, f: usize) -> ImageF32 {
        let f = f.max(1);
        let (w, c) = (self.width * f, self.channels);
        let mut out = ImageF32::new(w, self.height * f, c);
        use rayon::prelude::*;
        out.data
            .par_chunks_mut(w * c)
            .enumerate()
            .for_each(|(y, row)| {
                let src = &self.data[(y / f) * self.width * c..][..self.width * c];
                for (x, px) in row.chunks_mut(c).enumerate() {
                    px.copy_from_slice(&src[(x / f) * c..][..c]);
                }
            });
        out
    }
}

/// Places images side by side in rows (all must share channel count); gaps are black.
/// Used for the PNG contact sheets that people look at.
pub fn contact_sheet(rows: &[Vec<&ImageF32>], gap: usize) -> ImageF32 {
    let channels = rows
        .iter()
        .flatten()
        .map(|i| i.channels)
        .next()
        .unwrap_or(3);
    let row_h: Vec<usize> = rows
        .iter()
        .map(|r| r.iter().map(|i| i.height).max().unwrap_or(0))
        .collect();
    let width = rows
        .iter()
        .map(|r| r.iter().map(|i| i.width + gap).sum::<usize>())
        .max()
        .unwrap_or(0);
    let height: usize = row_h.iter().map(|h| h + gap).sum();
    let mut out = ImageF32::new(width.max(1), height.max(1), channels);
    let mut y0 = 0;
    for (r, row) in rows.iter().enumerate() {
        let mut x0 = 0;
        for img in row {
            for y in 0..img.height {
                for x in 0..img.width {
                    for c in 0..channels {
                        let v = img.get(x, y, c.min(img.channels - 1));
                        out.set(x0 + x, y0 + y, c, v);
                    }
                }
            }
            x0 += img.width + gap;
        }
        y0 += row_h[r] + gap;
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Box means by hand on a 4×2 two-channel image; sizes that do not divide are
    /// refused; the block upsample repeats pixels and undoes the grid of the downsample.
    #[test]
    fn box_downsample_and_block_upsample() {
        let data: Vec<f32> = (0..16).map(|v| v as f32).collect();
        let img = ImageF32::from_vec(4, 2, 2, data).unwrap();
        let d = img.box_downsample(2).unwrap();
        assert_eq!((d.width, d.height, d.channels), (2, 1, 2));
        // block (0,0): pixels 0, 1, 4, 5 → channel 0 values 0, 2, 8, 10
        assert_eq!(d.data, vec![5.0, 6.0, 9.0, 10.0]);
        assert!(img.box_downsample(3).is_none() && img.box_downsample(0).is_none());
        assert_eq!(img.box_downsample(1).unwrap().data, img.data);
        let u = d.block_upsample(2);
        assert_eq!((u.width, u.height), (4, 2));
        assert_eq!(u.pixel(1, 1), &[5.0, 6.0]);
        assert_eq!(u.pixel(2, 0), &[9.0, 10.0]);
        assert_eq!(u.box_downsample(2).unwrap().data, d.data);
    }

    #[test]
    fn bilinear_hits_pixel_centres_and_wraps() {
        let mut img = ImageF32::new(4, 2, 1);
        for x in 0..4 {
            img.set(x, 0, 0, x as f32);
            img.set(x, 1, 0, x as f32 + 10.0);
        }
        let mut o = [0.0f32];
        img.sample_bilinear(2.5, 0.5, true, &mut o);
        assert_eq!(o[0], 2.0);
        img.sample_bilinear(2.5, 1.0, true, &mut o);
        assert!((o[0] - 7.0).abs() < 1e-6);
        // halfway between the last column (3) and the first (0) across the seam
        img.sample_bilinear(4.0, 0.5, true, &mut o);
        assert!((o[0] - 1.5).abs() < 1e-6);
        img.sample_bilinear(4.0, 0.5, false, &mut o);
        assert!((o[0] - 3.0).abs() < 1e-6);
    }

    #[test]
    fn size_mismatch_is_an_error() {
        assert!(ImageF32::from_vec(2, 2, 3, vec![0.0; 11]).is_err());
    }
}
