//! Owns line plots rendered to an `ImageF32` (PNG via `ImageF32::save_png`), with a built-in
//! bitmap font, so reports need no plotting dependency.
//!
//! Used for "anytime" curves (PSNR in dB versus wall-clock seconds, one line per method) that
//! people read from a PNG. Everything is drawn with plain pixel writes: no anti-aliasing, so a
//! series' pixels carry exactly its colour (which the tests rely on).
//!
//! Example:
//!
//! ```text
//! use stitch4d::plot::{palette, LinePlot, Series};
//!
//! let pal = palette();
//! let plot = LinePlot {
//!     title: "Anytime PSNR".into(),
//!     x_label: "wall-clock (s)".into(),
//!     y_label: "PSNR (dB)".into(),
//!     series: vec![
//!         Series { name: "ours".into(), color: pal[0], points: vec![(0.0, 18.0), (5.0, 24.5), (10.0, 27.1)] },
//!         Series { name: "baseline".into(), color: pal[1], points: vec![(0.0, 17.0), (10.0, 22.0)] },
//!     ],
//!     width: 800,
//!     height: 500,
//! };
//! plot.render().save_png(std::path::Path::new("anytime.png"))?;
//! ```

use crate::img::ImageF32;

/// One line of a plot.
#[derive(Clone, Debug)]
pub struct Series {
    pub name: String,
    /// RGB in [0, 1].
    pub color: [f32; 3],
    /// (x, y) points, drawn in the given order; non-finite points are skipped (they break the line).
    pub points: Vec<(f64, f64)>,
}

/// A line plot.
#[derive(Clone, Debug)]
pub struct LinePlot {
    pub title: String,
    pub x_label: String,
    pub y_label: String,
    pub series: Vec<Series>,
    /// Image size in pixels.
    pub width: usize,
    pub height: usize,
}

/// A fixed palette of 8 distinguishable colours (series i uses palette()[i % 8]).
///
/// Saturated hues only, none grey, so series never blend into the axes, grid or text.
pub fn palette() -> [[f32; 3]; 8] {
    [
        [0.12, 0.47, 0.71], // blue
        [1.00, 0.50, 0.05], // orange
        [0.17, 0.63, 0.17], // green
        [0.84, 0.15, 0.16], // red
        [0.58, 0.40, 0.74], // purple
        [0.55, 0.34, 0.29], // brown
        [0.89, 0.47, 0.76], // pink
        [0.09, 0.75, 0.81], // cyan
    ]
}

const WHITE: [f32; 3] = [1.0, 1.0, 1.0];
const BLACK: [f32; 3] = [0.0, 0.0, 0.0];
const TEXT: [f32; 3] = [0.1, 0.1, 0.1];
const GRID: [f32; 3] = [0.9, 0.9, 0.9];
const LEGEND_BORDER: [f32; 3] = [0.6, 0.6, 0.6];

/// Inclusive pixel rectangle; empty when `x1 < x0` or `y1 < y0` (tiny images).
#[derive(Clone, Copy, Debug, PartialEq)]
struct Rect {
    x0: i64,
    y0: i64,
    x1: i64,
    y1: i64,
}

impl Rect {
    fn contains(&self, x: i64, y: i64) -> bool {
        x >= self.x0 && x <= self.x1 && y >= self.y0 && y <= self.y1
    }

    /// Shrinks by `d` on every side (may become empty).
    fn inset(&self, d: i64) -> Rect {
        Rect {
            x0: self.x0 + d,
            y0: self.y0 + d,
            x1: self.x1 - d,
            y1: self.y1 - d,
        }
    }

    fn width(&self) -> i64 {
        self.x1 - self.x0 + 1
    }

    fn height(&self) -> i64 {
        self.y1 - self.y0 + 1
    }
}

/// A data range on one axis. Maps via halves so that spans near `f64::MAX` do not overflow.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Axis {
    lo: f64,
    hi: f64,
}

impl Axis {
    /// Range of the finite values with 5 % padding; degenerate ranges widen to ±1, no data to 0..1.
    fn from_values(values: impl Iterator<Item = f64>) -> Axis {
        let mut min = f64::INFINITY;
        let mut max = f64::NEG_INFINITY;
        for v in values.filter(|v| v.is_finite()) {
            min = min.min(v);
            max = max.max(v);
        }
        if !(min.is_finite() && max.is_finite()) {
            return Axis { lo: 0.0, hi: 1.0 };
        }
        if max > min {
            let pad = 0.1 * (max * 0.5 - min * 0.5); // 5 % of the full span
            let lo = (min - pad).max(f64::MIN);
            let hi = (max + pad).min(f64::MAX);
            return Axis { lo, hi };
        }
        // All values equal: ±1, or relative widening where ±1 is lost to precision (|v| > 2^53).
        let v = min;
        let (lo, hi) = (v - 1.0, v + 1.0);
        if hi > lo {
            return Axis { lo, hi };
        }
        let d = v.abs() * 1e-3;
        Axis {
            lo: (v - d).max(f64::MIN),
            hi: (v + d).min(f64::MAX),
        }
    }

    /// Position of `v` in the range, 0 at `lo` and 1 at `hi`.
    fn frac(&self, v: f64) -> f64 {
        (v * 0.5 - self.lo * 0.5) / (self.hi * 0.5 - self.lo * 0.5)
    }
}

/// Tick positions at multiples of `step = mantissa × 10^exp` (mantissa 1, 2 or 5).
#[derive(Clone, Debug, PartialEq)]
struct Ticks {
    step: f64,
    exp: i32,
    values: Vec<f64>,
}

/// About `target` "nice" ticks inside [lo, hi]; empty when the range is unusable.
///
/// Steps of 1/2/5 × 10^k keep labels short and easy to interpolate between.
fn nice_ticks(lo: f64, hi: f64, target: usize) -> Ticks {
    let none = Ticks {
        step: 0.0,
        exp: 0,
        values: Vec::new(),
    };
    if !(lo.is_finite() && hi.is_finite() && hi > lo) || target == 0 {
        return none;
    }
    // raw = (hi - lo) / target, computed on halves so it cannot overflow.
    let raw = (hi * 0.5 - lo * 0.5) / (target as f64 * 0.5);
    if !(raw.is_finite() && raw > 0.0) {
        return none;
    }
    let mut exp = raw.log10().floor() as i32;
    let mag = 10f64.powi(exp);
    if !(mag.is_finite() && mag > 0.0) {
        return none;
    }
    let norm = raw / mag;
    let mantissa = if norm < 1.5 {
        1.0
    } else if norm < 3.5 {
        2.0
    } else if norm < 7.5 {
        5.0
    } else {
        exp += 1;
        1.0
    };
    let step = mantissa * 10f64.powi(exp);
    if !(step.is_finite() && step > 0.0) {
        return none;
    }
    // A little slack so that e.g. 0.3 / 0.05 = 5.999… still yields the tick at 0.3.
    let k_lo = (lo / step - 1e-9).ceil();
    let k_hi = (hi / step + 1e-9).floor();
    let slack = step * 1e-6;
    if !(k_lo.is_finite() && k_hi.is_finite()) || k_hi < k_lo || k_hi - k_lo > 1000.0 {
        return none;
    }
    let n = (k_hi - k_lo) as i64;
    let values = (0..=n)
        .map(|i| (k_lo + i as f64) * step)
        .filter(|v| v.is_finite() && *v >= lo - slack && *v <= hi + slack)
        .collect();
    Ticks { step, exp, values }
}

/// Compact label for a tick: as many decimals as the step needs, no float tails; scientific
/// notation for very large or very fine values so labels stay a few characters wide.
fn format_tick(v: f64, ticks: &Ticks) -> String {
    let max_abs = ticks.values.iter().fold(0.0f64, |m, t| m.max(t.abs()));
    let v = if v.abs() < ticks.step * 1e-6 { 0.0 } else { v };
    if v == 0.0 {
        return "0".to_string();
    }
    if ticks.exp < -4 || max_abs >= 1e6 {
        let digits = (v.abs().log10().floor() as i64 - ticks.exp as i64).clamp(0, 15) as usize;
        let s = format!("{:.*e}", digits, v);
        return match s.split_once('e') {
            Some((mant, e)) => {
                let mant = if mant.contains('.') {
                    mant.trim_end_matches('0').trim_end_matches('.')
                } else {
                    mant
                };
                format!("{mant}e{e}")
            }
            None => s,
        };
    }
    let decimals = (-ticks.exp).max(0) as usize;
    let s = format!("{:.*}", decimals, v);
    let s = if s.contains('.') {
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        s
    };
    if s == "-0" {
        "0".to_string()
    } else {
        s
    }
}

// ---------------------------------------------------------------------------------------------
// Font
// ---------------------------------------------------------------------------------------------

/// Glyph rows, top to bottom; bit 4 is the leftmost of the 5 columns.
type Glyph = [u8; 7];

/// Drawn for characters the font lacks, so missing glyphs are visible rather than silent.
const UNKNOWN_GLYPH: Glyph = [
    0b00000, 0b11111, 0b10001, 0b10001, 0b10001, 0b11111, 0b00000,
];

/// The built-in font: an original 5×7 design made for this module (not taken from any other
/// font), covering digits, ASCII letters and the punctuation that plot labels use.
fn glyph(c: char) -> Glyph {
    match c {
        ' ' => [0, 0, 0, 0, 0, 0, 0],
        '0' => [
            0b01110, 0b10001, 0b10011, 0b10101, 0b11001, 0b10001, 0b01110,
        ],
        '1' => [
            0b00100, 0b01100, 0b00100, 0b00100, 0b00100, 0b00100, 0b01110,
        ],
        '2' => [
            0b01110, 0b10001, 0b00001, 0b00010, 0b00100, 0b01000, 0b11111,
        ],
        '3' => [
            0b11110, 0b00001, 0b00001, 0b01110, 0b00001, 0b00001, 0b11110,
        ],
        '4' => [
            0b00010, 0b00110, 0b01010, 0b10010, 0b11111, 0b00010, 0b00010,
        ],
        '5' => [
            0b11111, 0b10000, 0b11110, 0b00001, 0b00001, 0b10001, 0b01110,
        ],
        '6' => [
            0b00110, 0b01000, 0b10000, 0b11110, 0b10001, 0b10001, 0b01110,
        ],
        '7' => [
            0b11111, 0b00001, 0b00010, 0b00100, 0b01000, 0b01000, 0b01000,
        ],
        '8' => [
            0b01110, 0b10001, 0b10001, 0b01110, 0b10001, 0b10001, 0b01110,
        ],
        '9' => [
            0b01110, 0b10001, 0b10001, 0b01111, 0b00001, 0b00010, 0b01100,
        ],
        '.' => [0, 0, 0, 0, 0, 0b01100, 0b01100],
        ',' => [0, 0, 0, 0, 0b01100, 0b00100, 0b01000],
        '-' => [0, 0, 0, 0b11111, 0, 0, 0],
        '+' => [0, 0b00100, 0b00100, 0b11111, 0b00100, 0b00100, 0],
        ':' => [0, 0b01100, 0b01100, 0, 0b01100, 0b01100, 0],
        '(' => [
            0b00010, 0b00100, 0b01000, 0b01000, 0b01000, 0b00100, 0b00010,
        ],
        ')' => [
            0b01000, 0b00100, 0b00010, 0b00010, 0b00010, 0b00100, 0b01000,
        ],
        '[' => [
            0b01110, 0b01000, 0b01000, 0b01000, 0b01000, 0b01000, 0b01110,
        ],
        ']' => [
            0b01110, 0b00010, 0b00010, 0b00010, 0b00010, 0b00010, 0b01110,
        ],
        '/' => [
            0b00001, 0b00010, 0b00010, 0b00100, 0b01000, 0b01000, 0b10000,
        ],
        '%' => [
            0b11001, 0b11010, 0b00010, 0b00100, 0b01000, 0b01011, 0b10011,
        ],
        '_' => [0, 0, 0, 0, 0, 0, 0b11111],
        '=' => [0, 0, 0b11111, 0, 0b11111, 0, 0],
        '<' => [
            0b00010, 0b00100, 0b01000, 0b10000, 0b01000, 0b00100, 0b00010,
        ],
        '>' => [
            0b01000, 0b00100, 0b00010, 0b00001, 0b00010, 0b00100, 0b01000,
        ],
        '!' => [
            0b00100, 0b00100, 0b00100, 0b00100, 0b00100, 0b00000, 0b00100,
        ],
        '?' => [
            0b01110, 0b10001, 0b00001, 0b00010, 0b00100, 0b00000, 0b00100,
        ],
        '*' => [
            0b00000, 0b10101, 0b01110, 0b11111, 0b01110, 0b10101, 0b00000,
        ],
        '#' => [
            0b01010, 0b01010, 0b11111, 0b01010, 0b11111, 0b01010, 0b01010,
        ],
        '|' => [
            0b00100, 0b00100, 0b00100, 0b00100, 0b00100, 0b00100, 0b00100,
        ],
        '\'' => [0b00100, 0b00100, 0b01000, 0, 0, 0, 0],
        '"' => [0b01010, 0b01010, 0, 0, 0, 0, 0],
        'A' => [
            0b01110, 0b10001, 0b10001, 0b11111, 0b10001, 0b10001, 0b10001,
        ],
        'B' => [
            0b11110, 0b10001, 0b10001, 0b11110, 0b10001, 0b10001, 0b11110,
        ],
        'C' => [
            0b01110, 0b10001, 0b10000, 0b10000, 0b10000, 0b10001, 0b01110,
        ],
        'D' => [
            0b11100, 0b10010, 0b10001, 0b10001, 0b10001, 0b10010, 0b11100,
        ],
        'E' => [
            0b11111, 0b10000, 0b10000, 0b11110, 0b10000, 0b10000, 0b11111,
        ],
        'F' => [
            0b11111, 0b10000, 0b10000, 0b11110, 0b10000, 0b10000, 0b10000,
        ],
        'G' => [
            0b01110, 0b10001, 0b10000, 0b10111, 0b10001, 0b10001, 0b01111,
        ],
        'H' => [
            0b10001, 0b10001, 0b10001, 0b11111, 0b10001, 0b10001, 0b10001,
        ],
        'I' => [
            0b01110, 0b00100, 0b00100, 0b00100, 0b00100, 0b00100, 0b01110,
        ],
        'J' => [
            0b00111, 0b00010, 0b00010, 0b00010, 0b00010, 0b10010, 0b01100,
        ],
        'K' => [
            0b10001, 0b10010, 0b10100, 0b11000, 0b10100, 0b10010, 0b10001,
        ],
        'L' => [
            0b10000, 0b10000, 0b10000, 0b10000, 0b10000, 0b10000, 0b11111,
        ],
        'M' => [
            0b10001, 0b11011, 0b10101, 0b10101, 0b10001, 0b10001, 0b10001,
        ],
        'N' => [
            0b10001, 0b10001, 0b11001, 0b10101, 0b10011, 0b10001, 0b10001,
        ],
        'O' => [
            0b01110, 0b10001, 0b10001, 0b10001, 0b10001, 0b10001, 0b01110,
        ],
        'P' => [
            0b11110, 0b10001, 0b10001, 0b11110, 0b10000, 0b10000, 0b10000,
        ],
        'Q' => [
            0b01110, 0b10001, 0b10001, 0b10001, 0b10101, 0b10010, 0b01101,
        ],
        'R' => [
            0b11110, 0b10001, 0b10001, 0b11110, 0b10100, 0b10010, 0b10001,
        ],
        'S' => [
            0b01111, 0b10000, 0b10000, 0b01110, 0b00001, 0b00001, 0b11110,
        ],
        'T' => [
            0b11111, 0b00100, 0b00100, 0b00100, 0b00100, 0b00100, 0b00100,
        ],
        'U' => [
            0b10001, 0b10001, 0b10001, 0b10001, 0b10001, 0b10001, 0b01110,
        ],
        'V' => [
            0b10001, 0b10001, 0b10001, 0b10001, 0b10001, 0b01010, 0b00100,
        ],
        'W' => [
            0b10001, 0b10001, 0b10001, 0b10101, 0b10101, 0b10101, 0b01010,
        ],
        'X' => [
            0b10001, 0b10001, 0b01010, 0b00100, 0b01010, 0b10001, 0b10001,
        ],
        'Y' => [
            0b10001, 0b10001, 0b01010, 0b00100, 0b00100, 0b00100, 0b00100,
        ],
        'Z' => [
            0b11111, 0b00001, 0b00010, 0b00100, 0b01000, 0b10000, 0b11111,
        ],
        // Lower case: x-height of 5 rows; descenders are squeezed into the 7-row cell.
        'a' => [
            0b00000, 0b00000, 0b01110, 0b00001, 0b01111, 0b10001, 0b01111,
        ],
        'b' => [
            0b10000, 0b10000, 0b10110, 0b11001, 0b10001, 0b10001, 0b11110,
        ],
        'c' => [
            0b00000, 0b00000, 0b01110, 0b10000, 0b10000, 0b10001, 0b01110,
        ],
        'd' => [
            0b00001, 0b00001, 0b01101, 0b10011, 0b10001, 0b10001, 0b01111,
        ],
        'e' => [
            0b00000, 0b00000, 0b01110, 0b10001, 0b11111, 0b10000, 0b01110,
        ],
        'f' => [
            0b00110, 0b01001, 0b01000, 0b11100, 0b01000, 0b01000, 0b01000,
        ],
        'g' => [
            0b00000, 0b01111, 0b10001, 0b10011, 0b01101, 0b00001, 0b01110,
        ],
        'h' => [
            0b10000, 0b10000, 0b10110, 0b11001, 0b10001, 0b10001, 0b10001,
        ],
        'i' => [
            0b00100, 0b00000, 0b01100, 0b00100, 0b00100, 0b00100, 0b01110,
        ],
        'j' => [
            0b00010, 0b00000, 0b00110, 0b00010, 0b00010, 0b10010, 0b01100,
        ],
        'k' => [
            0b10000, 0b10000, 0b10010, 0b10100, 0b11000, 0b10100, 0b10010,
        ],
        'l' => [
            0b01100, 0b00100, 0b00100, 0b00100, 0b00100, 0b00100, 0b01110,
        ],
        'm' => [
            0b00000, 0b00000, 0b11010, 0b10101, 0b10101, 0b10101, 0b10101,
        ],
        'n' => [
            0b00000, 0b00000, 0b10110, 0b11001, 0b10001, 0b10001, 0b10001,
        ],
        'o' => [
            0b00000, 0b00000, 0b01110, 0b10001, 0b10001, 0b10001, 0b01110,
        ],
        'p' => [
            0b00000, 0b11110, 0b10001, 0b10001, 0b11110, 0b10000, 0b10000,
        ],
        'q' => [
            0b00000, 0b01111, 0b10001, 0b10001, 0b01111, 0b00001, 0b00001,
        ],
        'r' => [
            0b00000, 0b00000, 0b10110, 0b11001, 0b10000, 0b10000, 0b10000,
        ],
        's' => [
            0b00000, 0b00000, 0b01111, 0b10000, 0b01110, 0b00001, 0b11110,
        ],
        't' => [
            0b01000, 0b01000, 0b11100, 0b01000, 0b01000, 0b01001, 0b00110,
        ],
        'u' => [
            0b00000, 0b00000, 0b10001, 0b10001, 0b10001, 0b10011, 0b01101,
        ],
        'v' => [
            0b00000, 0b00000, 0b10001, 0b10001, 0b10001, 0b01010, 0b00100,
        ],
        'w' => [
            0b00000, 0b00000, 0b10001, 0b10001, 0b10101, 0b10101, 0b01010,
        ],
        'x' => [
            0b00000, 0b00000, 0b10001, 0b01010, 0b00100, 0b01010, 0b10001,
        ],
        'y' => [
            0b00000, 0b10001, 0b10001, 0b10001, 0b01111, 0b00001, 0b01110,
        ],
        'z' => [
            0b00000, 0b00000, 0b11111, 0b00010, 0b00100, 0b01000, 0b11111,
        ],
        _ => UNKNOWN_GLYPH,
    }
}

/// Glyph cell width and height in font pixels, and the horizontal advance per character.
const GLYPH_W: i64 = 5;
const GLYPH_H: i64 = 7;
const ADVANCE: i64 = 6;

/// Width in pixels of `text` at font scale `s`.
fn text_width(text: &str, s: i64) -> i64 {
    let n = text.chars().count() as i64;
    if n == 0 {
        0
    } else {
        (n * ADVANCE - (ADVANCE - GLYPH_W)) * s
    }
}

// ---------------------------------------------------------------------------------------------
// Raster primitives (all bounds-checked, so any layout is safe to draw)
// ---------------------------------------------------------------------------------------------

/// An RGB image being drawn on; writes outside the image are dropped.
struct Canvas {
    img: ImageF32,
}

impl Canvas {
    fn new(width: usize, height: usize) -> Canvas {
        let mut img = ImageF32::new(width, height, 3);
        img.data.fill(1.0);
        Canvas { img }
    }

    fn w(&self) -> i64 {
        self.img.width as i64
    }

    fn h(&self) -> i64 {
        self.img.height as i64
    }

    fn put(&mut self, x: i64, y: i64, color: [f32; 3]) {
        if !self.full().contains(x, y) {
            return;
        }
        let i = (y as usize * self.img.width + x as usize) * 3;
        if let Some(px) = self.img.data.get_mut(i..i + 3) {
            px.copy_from_slice(&color);
        }
    }

    fn get(&self, x: i64, y: i64) -> Option<[f32; 3]> {
        if x < 0 || y < 0 || x >= self.w() || y >= self.h() {
            return None;
        }
        let i = (y as usize * self.img.width + x as usize) * 3;
        let px = self.img.data.get(i..i + 3)?;
        Some([px[0], px[1], px[2]])
    }

    /// Fills `r` intersected with `clip` and the image.
    fn fill(&mut self, r: Rect, clip: Rect, color: [f32; 3]) {
        let x0 = r.x0.max(clip.x0).max(0);
        let y0 = r.y0.max(clip.y0).max(0);
        let x1 = r.x1.min(clip.x1).min(self.w() - 1);
        let y1 = r.y1.min(clip.y1).min(self.h() - 1);
        for y in y0..=y1 {
            for x in x0..=x1 {
                self.put(x, y, color);
            }
        }
    }

    fn full(&self) -> Rect {
        Rect {
            x0: 0,
            y0: 0,
            x1: self.w() - 1,
            y1: self.h() - 1,
        }
    }

    /// One-pixel outline of `r`.
    fn frame(&mut self, r: Rect, color: [f32; 3]) {
        let all = self.full();
        self.fill(Rect { y1: r.y0, ..r }, all, color);
        self.fill(Rect { y0: r.y1, ..r }, all, color);
        self.fill(Rect { x1: r.x0, ..r }, all, color);
        self.fill(Rect { x0: r.x1, ..r }, all, color);
    }

    /// Draws `text` with its top-left corner at (x, y), font scale `s`.
    fn text(&mut self, x: i64, y: i64, s: i64, text: &str, color: [f32; 3]) {
        let all = self.full();
        for (i, c) in text.chars().enumerate() {
            let gx = x + i as i64 * ADVANCE * s;
            if gx >= self.w() {
                break;
            }
            if gx + GLYPH_W * s < 0 {
                continue;
            }
            let g = glyph(c);
            for (row, bits) in g.iter().enumerate() {
                for col in 0..GLYPH_W {
                    if bits & (1 << (GLYPH_W - 1 - col)) != 0 {
                        let px = gx + col * s;
                        let py = y + row as i64 * s;
                        let cell = Rect {
                            x0: px,
                            y0: py,
                            x1: px + s - 1,
                            y1: py + s - 1,
                        };
                        self.fill(cell, all, color);
                    }
                }
            }
        }
    }

    /// A 2-px wide line from `a` to `b` (pixel coordinates), clipped to `clip`.
    ///
    /// The segment is clipped first (Liang–Barsky), so far-off endpoints cost nothing; then
    /// Bresenham steps over integer pixels and paints a 2×2 block per step.
    fn line(&mut self, a: (f64, f64), b: (f64, f64), clip: Rect, color: [f32; 3]) {
        let Some((a, b)) = clip_segment(a, b, clip) else {
            return;
        };
        let (mut x, mut y) = (a.0.round() as i64, a.1.round() as i64);
        let (xe, ye) = (b.0.round() as i64, b.1.round() as i64);
        let dx = (xe - x).abs();
        let dy = -(ye - y).abs();
        let sx = if x < xe { 1 } else { -1 };
        let sy = if y < ye { 1 } else { -1 };
        let mut err = dx + dy;
        loop {
            self.fill(
                Rect {
                    x0: x,
                    y0: y,
                    x1: x + 1,
                    y1: y + 1,
                },
                clip,
                color,
            );
            if x == xe && y == ye {
                break;
            }
            let e2 = 2 * err;
            if e2 >= dy {
                err += dy;
                x += sx;
            }
            if e2 <= dx {
                err += dx;
                y += sy;
            }
        }
    }
}

/// Liang–Barsky clipping of segment a→b to the pixel rectangle `r`; `None` when outside.
fn clip_segment(a: (f64, f64), b: (f64, f64), r: Rect) -> Option<((f64, f64), (f64, f64))> {
    if r.x1 < r.x0 || r.y1 < r.y0 {
        return None;
    }
    let (dx, dy) = (b.0 - a.0, b.1 - a.1);
    let mut t0 = 0.0f64;
    let mut t1 = 1.0f64;
    let checks = [
        (-dx, a.0 - r.x0 as f64),
        (dx, r.x1 as f64 - a.0),
        (-dy, a.1 - r.y0 as f64),
        (dy, r.y1 as f64 - a.1),
    ];
    for (p, q) in checks {
        if !(p.is_finite() && q.is_finite()) {
            return None;
        }
        if p == 0.0 {
            if q < 0.0 {
                return None;
            }
        } else {
            let t = q / p;
            if p < 0.0 {
                t0 = t0.max(t);
            } else {
                t1 = t1.min(t);
            }
            if t0 > t1 {
                return None;
            }
        }
    }
    Some((
        (a.0 + t0 * dx, a.1 + t0 * dy),
        (a.0 + t1 * dx, a.1 + t1 * dy),
    ))
}

/// Keeps colours inside [0, 1] so odd inputs cannot produce odd pixels.
fn sanitize(c: [f32; 3]) -> [f32; 3] {
    c.map(|v| {
        if v.is_finite() {
            v.clamp(0.0, 1.0)
        } else {
            0.0
        }
    })
}

// ---------------------------------------------------------------------------------------------
// Layout and rendering
// ---------------------------------------------------------------------------------------------

/// Where things went; returned next to the image so tests can check positions.
#[derive(Clone, Debug)]
struct Layout {
    /// The plot area (its outline is the axes frame).
    plot: Rect,
    /// The legend box, when one was drawn.
    legend: Option<Rect>,
    x_axis: Axis,
    y_axis: Axis,
}

impl Layout {
    /// Pixel position of data point (x, y); `None` when it is not finite.
    fn map(&self, x: f64, y: f64) -> Option<(f64, f64)> {
        if !(x.is_finite() && y.is_finite()) {
            return None;
        }
        let fx = self.x_axis.frac(x);
        let fy = self.y_axis.frac(y);
        if !(fx.is_finite() && fy.is_finite()) {
            return None;
        }
        let p = self.plot;
        let px = p.x0 as f64 + fx * (p.x1 - p.x0) as f64;
        let py = p.y1 as f64 - fy * (p.y1 - p.y0) as f64;
        Some((px, py))
    }
}

impl LinePlot {
    /// Renders the plot: white background, axes with ~5 "nice" ticks (1/2/5 × 10^k steps) and tick labels on both axes, the axis labels, the title at the top, each series as a 2-px polyline with a small square marker at each point, and a legend (colour swatch + name) in the top-left or top-right corner of the plot area. Axis ranges come from the finite data with 5 % padding; a degenerate range (all x or all y equal, or one point) is widened to ±1 around the value (or 0..1 when there is no finite data at all). Never panics, for any input (empty series, NaN, huge values, width/height as small as 1).
    pub fn render(&self) -> ImageF32 {
        self.render_with_layout().0
    }

    fn finite_points(&self) -> impl Iterator<Item = (f64, f64)> + '_ {
        self.series
            .iter()
            .flat_map(|s| s.points.iter().copied())
            .filter(|(x, y)| x.is_finite() && y.is_finite())
    }

    fn render_with_layout(&self) -> (ImageF32, Layout) {
        let mut cv = Canvas::new(self.width, self.height);
        let (w, h) = (cv.w(), cv.h());
        // Font scale 2 on report-sized images, 1 on small ones.
        let s: i64 = if w >= 640 && h >= 400 { 2 } else { 1 };
        let ch = GLYPH_H * s;
        let line_h = ch + 3 * s;
        let pad = 4 * s;
        let tick_len = 4 * s;

        // Axis ranges use points that are finite in both coordinates (the ones that get drawn).
        let x_axis = Axis::from_values(self.finite_points().map(|p| p.0));
        let y_axis = Axis::from_values(self.finite_points().map(|p| p.1));

        let top =
            pad + if self.title.is_empty() {
                0
            } else {
                line_h + pad
            } + if self.y_label.is_empty() {
                0
            } else {
                line_h + ch / 2
            } + pad;
        let bottom =
            tick_len + pad + ch + pad + if self.x_label.is_empty() { 0 } else { line_h } + pad;
        let plot_h = h - top - bottom;

        // Fewer y ticks on short plots so labels keep apart.
        let y_target = (plot_h / (3 * line_h)).clamp(2, 5) as usize;
        let y_ticks = nice_ticks(y_axis.lo, y_axis.hi, y_target);
        let y_labels: Vec<String> = y_ticks
            .values
            .iter()
            .map(|&v| format_tick(v, &y_ticks))
            .collect();
        let y_label_w = y_labels.iter().map(|l| text_width(l, s)).max().unwrap_or(0);
        let left = pad + y_label_w + pad + tick_len;

        // The right margin leaves room for half of the last x label.
        let x_probe = nice_ticks(x_axis.lo, x_axis.hi, 5);
        let x_probe_w = x_probe
            .values
            .iter()
            .map(|&v| text_width(&format_tick(v, &x_probe), s))
            .max()
            .unwrap_or(0);
        let right = (x_probe_w / 2 + pad).max(3 * ADVANCE * s);
        let plot_w = w - left - right;

        let compact = plot_w < 16 || plot_h < 16;
        let plot = if compact {
            // Too small for text: the whole image is the plot area.
            cv.full()
        } else {
            Rect {
                x0: left,
                y0: top,
                x1: w - 1 - right,
                y1: h - 1 - bottom,
            }
        };
        let mut layout = Layout {
            plot,
            legend: None,
            x_axis,
            y_axis,
        };

        // x ticks: as many as fit without labels touching, at most ~5.
        let mut x_ticks = nice_ticks(x_axis.lo, x_axis.hi, 5);
        let mut x_labels: Vec<String> = Vec::new();
        for target in (2..=5).rev() {
            x_ticks = nice_ticks(x_axis.lo, x_axis.hi, target);
            x_labels = x_ticks
                .values
                .iter()
                .map(|&v| format_tick(v, &x_ticks))
                .collect();
            let widest = x_labels.iter().map(|l| text_width(l, s)).max().unwrap_or(0);
            let needed = (widest + 2 * ADVANCE * s) * x_labels.len() as i64;
            if needed <= plot.width() {
                break;
            }
        }

        if !compact {
            // Grid first so everything else draws over it.
            for &v in &x_ticks.values {
                if let Some((px, _)) = layout.map(v, y_axis.lo) {
                    let x = px.round() as i64;
                    cv.fill(
                        Rect {
                            x0: x,
                            x1: x,
                            ..plot
                        },
                        plot,
                        GRID,
                    );
                }
            }
            for &v in &y_ticks.values {
                if let Some((_, py)) = layout.map(x_axis.lo, v) {
                    let y = py.round() as i64;
                    cv.fill(
                        Rect {
                            y0: y,
                            y1: y,
                            ..plot
                        },
                        plot,
                        GRID,
                    );
                }
            }
        }
        cv.frame(plot, BLACK);

        // Series inside the frame, so the axes stay visible.
        let inner = plot.inset(1);
        let mark = s + 1;
        for series in &self.series {
            let color = sanitize(series.color);
            let mut prev: Option<(f64, f64)> = None;
            for &(x, y) in &series.points {
                let Some(p) = layout.map(x, y) else {
                    prev = None;
                    continue;
                };
                if let Some(q) = prev {
                    cv.line(q, p, inner, color);
                }
                prev = Some(p);
            }
            for &(x, y) in &series.points {
                if let Some((px, py)) = layout.map(x, y) {
                    let (cx, cy) = (px.round() as i64, py.round() as i64);
                    let r = Rect {
                        x0: cx - mark,
                        y0: cy - mark,
                        x1: cx + mark,
                        y1: cy + mark,
                    };
                    cv.fill(r, inner, color);
                }
            }
        }

        if !compact {
            let all = cv.full();
            for (&v, label) in x_ticks.values.iter().zip(&x_labels) {
                if let Some((px, _)) = layout.map(v, y_axis.lo) {
                    let x = px.round() as i64;
                    let tick = Rect {
                        x0: x,
                        y0: plot.y1,
                        x1: x,
                        y1: plot.y1 + tick_len,
                    };
                    cv.fill(tick, all, BLACK);
                    let lx = x - text_width(label, s) / 2;
                    cv.text(lx, plot.y1 + tick_len + pad, s, label, TEXT);
                }
            }
            for (&v, label) in y_ticks.values.iter().zip(&y_labels) {
                if let Some((_, py)) = layout.map(x_axis.lo, v) {
                    let y = py.round() as i64;
                    let tick = Rect {
                        x0: plot.x0 - tick_len,
                        y0: y,
                        x1: plot.x0,
                        y1: y,
                    };
                    cv.fill(tick, all, BLACK);
                    let lx = plot.x0 - tick_len - pad - text_width(label, s);
                    cv.text(lx, y - ch / 2, s, label, TEXT);
                }
            }
            if !self.x_label.is_empty() {
                let lx = (plot.x0 + plot.x1) / 2 - text_width(&self.x_label, s) / 2;
                let ly = plot.y1 + tick_len + pad + ch + pad + 2 * s;
                cv.text(lx.max(pad), ly, s, &self.x_label, TEXT);
            }
            if !self.y_label.is_empty() {
                // Horizontal, above the y axis: no rotated text needed.
                let lx = (plot.x0 - text_width(&self.y_label, s) / 2).max(pad);
                // Half a glyph higher than needed, so the top y tick label never touches it.
                cv.text(lx, plot.y0 - line_h - ch / 2, s, &self.y_label, TEXT);
            }
            if !self.title.is_empty() {
                let tw = text_width(&self.title, s);
                let tx = ((w - tw) / 2).max(pad);
                cv.text(tx, pad, s, &self.title, BLACK);
            }
            layout.legend = self.draw_legend(&mut cv, inner, s);
        }

        (cv.img, layout)
    }

    /// Draws the legend in whichever top corner of `area` covers fewer drawn data pixels, so
    /// it hides as little of the curves as possible. Returns its box.
    fn draw_legend(&self, cv: &mut Canvas, area: Rect, s: i64) -> Option<Rect> {
        if self.series.is_empty() || area.width() <= 0 || area.height() <= 0 {
            return None;
        }
        let pad = 4 * s;
        let line_h = GLYPH_H * s + 3 * s;
        let swatch_w = 16 * s;
        let name_w = self
            .series
            .iter()
            .map(|se| text_width(&se.name, s))
            .max()
            .unwrap_or(0);
        let box_w = pad + swatch_w + pad + name_w + pad;
        let n = self.series.len().min(10_000) as i64;
        let box_h = pad + n * line_h - 3 * s + pad;
        let inset = 2 * s;
        let y0 = area.y0 + inset;
        let candidates = [
            Rect {
                x0: area.x1 - inset - box_w + 1,
                y0,
                x1: area.x1 - inset,
                y1: y0 + box_h - 1,
            },
            Rect {
                x0: area.x0 + inset,
                y0,
                x1: area.x0 + inset + box_w - 1,
                y1: y0 + box_h - 1,
            },
        ];
        let covered = |r: &Rect| -> usize {
            let mut count = 0;
            for y in r.y0.max(area.y0)..=r.y1.min(area.y1) {
                for x in r.x0.max(area.x0)..=r.x1.min(area.x1) {
                    match cv.get(x, y) {
                        Some(c) if c != WHITE && c != GRID => count += 1,
                        _ => {}
                    }
                }
            }
            count
        };
        let (right_box, left_box) = (candidates[0], candidates[1]);
        let b = if covered(&left_box) < covered(&right_box) {
            left_box
        } else {
            right_box
        };
        cv.fill(b, area, WHITE);
        // Border, clipped to the plot area like the rest of the legend.
        for edge in [
            Rect { y1: b.y0, ..b },
            Rect { y0: b.y1, ..b },
            Rect { x1: b.x0, ..b },
            Rect { x0: b.x1, ..b },
        ] {
            cv.fill(edge, area, LEGEND_BORDER);
        }
        let mark = s + 1;
        for (i, se) in self.series.iter().take(n as usize).enumerate() {
            let ty = b.y0 + pad + i as i64 * line_h;
            if ty > area.y1 {
                break;
            }
            let color = sanitize(se.color);
            let cy = ty + GLYPH_H * s / 2;
            let sx0 = b.x0 + pad;
            let bar = Rect {
                x0: sx0,
                y0: cy - s / 2,
                x1: sx0 + swatch_w - 1,
                y1: cy - s / 2 + s,
            };
            cv.fill(bar, area, color);
            let cx = sx0 + swatch_w / 2;
            let marker = Rect {
                x0: cx - mark,
                y0: cy - mark,
                x1: cx + mark,
                y1: cy + mark,
            };
            cv.fill(marker, area, color);
            if !se.name.is_empty() {
                cv.text(sx0 + swatch_w + pad, ty, s, &se.name, TEXT);
            }
        }
        Some(b)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn plot(series: Vec<Series>, width: usize, height: usize) -> LinePlot {
        LinePlot {
            title: "Anytime PSNR".into(),
            x_label: "wall-clock (s)".into(),
            y_label: "PSNR (dB)".into(),
            series,
            width,
            height,
        }
    }

    fn series(name: &str, color: [f32; 3], points: Vec<(f64, f64)>) -> Series {
        Series {
            name: name.into(),
            color,
            points,
        }
    }

    fn px(img: &ImageF32, x: usize, y: usize) -> [f32; 3] {
        let p = img.pixel(x, y);
        [p[0], p[1], p[2]]
    }

    /// All pixels of exactly `color`, optionally restricted to `r`.
    fn pixels_of(img: &ImageF32, color: [f32; 3], r: Option<Rect>) -> Vec<(i64, i64)> {
        let mut out = Vec::new();
        for y in 0..img.height {
            for x in 0..img.width {
                let (xi, yi) = (x as i64, y as i64);
                if r.is_some_and(|r| !r.contains(xi, yi)) {
                    continue;
                }
                if px(img, x, y) == color {
                    out.push((xi, yi));
                }
            }
        }
        out
    }

    #[test]
    fn size_channels_and_white_corner() {
        let p = plot(
            vec![series("a", palette()[0], vec![(0.0, 10.0), (5.0, 20.0)])],
            320,
            200,
        );
        let img = p.render();
        assert_eq!((img.width, img.height, img.channels), (320, 200, 3));
        assert_eq!(img.data.len(), 320 * 200 * 3);
        // Bottom-right corner is margin: nothing is drawn there.
        for y in 195..200 {
            for x in 315..320 {
                assert_eq!(px(&img, x, y), WHITE, "pixel ({x}, {y})");
            }
        }
        // Something other than white exists (the axes, text, the line).
        assert!(img.data.iter().any(|&v| v < 0.5));
    }

    #[test]
    fn horizontal_line_lies_on_one_row_band_and_spans_x() {
        let color = [0.2, 0.4, 0.9];
        let pts: Vec<(f64, f64)> = (0..=10).map(|i| (i as f64, 3.0)).collect();
        let p = LinePlot {
            title: String::new(),
            x_label: String::new(),
            y_label: String::new(),
            series: vec![series("", color, pts)],
            width: 400,
            height: 300,
        };
        let (img, layout) = p.render_with_layout();
        // Exclude the legend so only the curve itself is measured.
        let legend = layout.legend.expect("legend drawn");
        let hits: Vec<_> = pixels_of(&img, color, Some(layout.plot))
            .into_iter()
            .filter(|&(x, y)| !legend.contains(x, y))
            .collect();
        assert!(!hits.is_empty());
        let ymin = hits.iter().map(|h| h.1).min().unwrap();
        let ymax = hits.iter().map(|h| h.1).max().unwrap();
        // Marker squares are 5 px tall at scale 1; the band must be no taller.
        assert!(ymax - ymin <= 5, "band {ymin}..{ymax}");
        // y = 3 is the middle of the widened range 2..4.
        let mid = (layout.plot.y0 + layout.plot.y1) / 2;
        assert!(
            (ymin..=ymax).contains(&mid),
            "mid {mid}, band {ymin}..{ymax}"
        );
        // x spans 0..10 with 5 % padding: the ends are ~4.5 % in from each side.
        let pw = (layout.plot.x1 - layout.plot.x0) as f64;
        let xmin = hits.iter().map(|h| h.0).min().unwrap() as f64;
        let xmax = hits.iter().map(|h| h.0).max().unwrap() as f64;
        let fx_min = (xmin - layout.plot.x0 as f64) / pw;
        let fx_max = (xmax - layout.plot.x0 as f64) / pw;
        assert!((0.02..0.07).contains(&fx_min), "left end at {fx_min}");
        assert!((0.93..0.98).contains(&fx_max), "right end at {fx_max}");
        // Legend contains the colour too.
        assert!(!pixels_of(&img, color, Some(legend)).is_empty());
    }

    #[test]
    fn point_at_max_x_maps_near_right_end() {
        let color = [0.9, 0.1, 0.3];
        let p = plot(
            vec![series(
                "m",
                color,
                vec![(0.0, 0.0), (100.0, 0.0), (200.0, 50.0)],
            )],
            640,
            480,
        );
        let (img, layout) = p.render_with_layout();
        let hits: Vec<_> = pixels_of(&img, color, Some(layout.plot));
        let legend = layout.legend.expect("legend drawn");
        // The highest point (200, 50) sits in the top-right, so the legend goes top-left.
        assert!(legend.x0 < (layout.plot.x0 + layout.plot.x1) / 2);
        let rightmost = hits
            .iter()
            .filter(|h| !legend.contains(h.0, h.1))
            .max_by_key(|h| h.0)
            .copied()
            .unwrap();
        let (ex, ey) = layout.map(200.0, 50.0).unwrap();
        assert!(
            (rightmost.0 as f64 - ex).abs() <= 4.0,
            "{rightmost:?} vs {ex}"
        );
        assert!(
            (rightmost.1 as f64 - ey).abs() <= 4.0,
            "{rightmost:?} vs {ey}"
        );
        let pw = (layout.plot.x1 - layout.plot.x0) as f64;
        let ph = (layout.plot.y1 - layout.plot.y0) as f64;
        assert!((ex - layout.plot.x0 as f64) / pw > 0.93);
        // Larger y is higher up: the maximum sits ~4.5 % below the top edge.
        assert!((ey - layout.plot.y0 as f64) / ph < 0.07, "y at {ey}");
        assert!((layout.plot.y0..layout.plot.y0 + 40).contains(&rightmost.1));
    }

    #[test]
    fn two_series_and_legend_colours() {
        let a = palette()[0];
        let b = palette()[3];
        // Curves stay clear of the top-left corner, where the legend then goes.
        let p = plot(
            vec![
                series("ours", a, vec![(0.0, 0.0), (1.0, 1.0), (2.0, 1.5)]),
                series("baseline", b, vec![(0.0, 0.5), (1.0, 0.2), (2.0, 10.0)]),
            ],
            500,
            350,
        );
        let (img, layout) = p.render_with_layout();
        let legend = layout.legend.expect("legend drawn");
        for c in [a, b] {
            let all = pixels_of(&img, c, Some(layout.plot));
            let outside_legend = all.iter().filter(|h| !legend.contains(h.0, h.1)).count();
            let inside_legend = all.len() - outside_legend;
            assert!(outside_legend > 20, "curve {c:?}: {outside_legend}");
            assert!(inside_legend > 5, "legend {c:?}: {inside_legend}");
        }
        // The legend lies inside the plot area, at the top.
        assert!(layout.plot.contains(legend.x0, legend.y0));
        assert!(legend.y0 - layout.plot.y0 < 10);
    }

    #[test]
    fn robust_inputs_do_not_panic() {
        let c = palette()[2];
        let cases: Vec<Vec<Series>> = vec![
            vec![],
            vec![series("empty", c, vec![])],
            vec![series(
                "nan",
                c,
                vec![
                    (f64::NAN, 1.0),
                    (0.0, f64::INFINITY),
                    (1.0, 2.0),
                    (f64::NEG_INFINITY, 3.0),
                    (2.0, 5.0),
                    (3.0, 4.0),
                ],
            )],
            vec![series("single", c, vec![(7.0, 30.0)])],
            vec![series("equal", c, vec![(1.0, 1.0), (1.0, 1.0), (1.0, 1.0)])],
            vec![series(
                "huge",
                c,
                vec![(-f64::MAX, f64::MAX), (f64::MAX, -f64::MAX)],
            )],
            vec![series("big", c, vec![(1e300, 1e-300), (1e300, 2e-300)])],
            vec![series(
                "tiny",
                c,
                vec![(1.0, 1.0), (1.0 + 1e-15, 1.0 + 1e-15)],
            )],
            vec![series(
                "odd \u{1F600} name",
                [f32::NAN, 2.0, -1.0],
                vec![(0.0, 0.0), (1.0, 1.0)],
            )],
        ];
        for series in cases {
            for (w, h) in [
                (1, 1),
                (1, 300),
                (300, 1),
                (2, 2),
                (40, 30),
                (0, 0),
                (800, 500),
            ] {
                let img = plot(series.clone(), w, h).render();
                assert_eq!((img.width, img.height, img.channels), (w, h, 3));
                assert!(img.data.iter().all(|v| (0.0..=1.0).contains(v)));
            }
        }
    }

    #[test]
    fn nan_breaks_the_line() {
        let color = [0.3, 0.8, 0.1];
        let p = LinePlot {
            title: String::new(),
            x_label: String::new(),
            y_label: String::new(),
            series: vec![series(
                "",
                color,
                vec![
                    (0.0, 0.0),
                    (1.0, 0.0),
                    (f64::NAN, 0.0),
                    (9.0, 0.0),
                    (10.0, 0.0),
                ],
            )],
            width: 400,
            height: 300,
        };
        let (img, layout) = p.render_with_layout();
        // Halfway between x = 1 and x = 9 nothing is drawn on the line's row.
        let (mx, my) = layout.map(5.0, 0.0).unwrap();
        let (mx, my) = (mx.round() as usize, my.round() as usize);
        for y in my - 3..=my + 3 {
            assert_ne!(px(&img, mx, y), color);
        }
        // But near x = 0.5 it is.
        let (ax, ay) = layout.map(0.5, 0.0).unwrap();
        let (ax, ay) = (ax.round() as usize, ay.round() as usize);
        assert!((ay - 1..=ay + 1).any(|y| px(&img, ax, y) == color));
    }

    #[test]
    fn axis_ranges() {
        let a = Axis::from_values([0.0, 10.0].into_iter());
        assert!((a.lo + 0.5).abs() < 1e-12 && (a.hi - 10.5).abs() < 1e-12);
        let a = Axis::from_values([4.0, 4.0, f64::NAN].into_iter());
        assert_eq!((a.lo, a.hi), (3.0, 5.0));
        let a = Axis::from_values([f64::NAN, f64::INFINITY].into_iter());
        assert_eq!((a.lo, a.hi), (0.0, 1.0));
        let a = Axis::from_values([-f64::MAX, f64::MAX].into_iter());
        assert!(a.lo.is_finite() && a.hi.is_finite() && a.hi > a.lo);
        assert!((a.frac(0.0) - 0.5).abs() < 1e-12);
    }

    fn assert_nice(lo: f64, hi: f64) {
        let t = nice_ticks(lo, hi, 5);
        let mag = 10f64.powi(t.exp);
        let m = t.step / mag;
        assert!(
            [1.0, 2.0, 5.0].iter().any(|n| (m - n).abs() < 1e-9),
            "{lo}..{hi}: step {} is not 1/2/5 x 10^k",
            t.step
        );
        let n = t.values.len();
        assert!(
            (3..=11).contains(&n),
            "{lo}..{hi}: {n} ticks {:?}",
            t.values
        );
        let slack = t.step * 1e-6;
        for v in &t.values {
            assert!(
                *v >= lo - slack && *v <= hi + slack,
                "{lo}..{hi}: tick {v} outside"
            );
            // Each tick is an integer multiple of the step.
            let k = v / t.step;
            assert!(
                (k - k.round()).abs() < 1e-6,
                "{lo}..{hi}: tick {v} off-grid"
            );
        }
        for pair in t.values.windows(2) {
            let d = pair[1] - pair[0];
            assert!((d - t.step).abs() <= t.step * 1e-9, "{lo}..{hi}: gap {d}");
        }
        // Covering: no gap of a whole step at either end.
        assert!(
            t.values[0] - lo < t.step,
            "{lo}..{hi}: first {}",
            t.values[0]
        );
        assert!(
            hi - t.values[n - 1] < t.step,
            "{lo}..{hi}: last {}",
            t.values[n - 1]
        );
    }

    #[test]
    fn nice_ticks_are_1_2_5_and_cover_the_range() {
        let ranges = [
            (0.0, 1.0),
            (0.0, 37.0),
            (-3.2, 118.0),
            (1e-3, 5e-3),
            (12345.0, 67890.0),
            (0.5, 0.51),
            (-0.5, 10.5),
            (15.3, 31.7),
            (-1e9, -2e8),
            (1e-9, 7e-9),
            (-f64::MAX, f64::MAX),
        ];
        for (lo, hi) in ranges {
            assert_nice(lo, hi);
        }
        assert_eq!(nice_ticks(0.0, 10.0, 5).step, 2.0);
        assert_eq!(nice_ticks(0.0, 1.0, 5).step, 0.2);
        assert_eq!(nice_ticks(0.0, 100.0, 2).step, 50.0);
        assert!(nice_ticks(1.0, 1.0, 5).values.is_empty());
        assert!(nice_ticks(f64::NAN, 1.0, 5).values.is_empty());
        assert!(nice_ticks(0.0, 1.0, 0).values.is_empty());
    }

    #[test]
    fn tick_labels_are_compact() {
        let labels = |lo: f64, hi: f64| -> Vec<String> {
            let t = nice_ticks(lo, hi, 5);
            t.values.iter().map(|&v| format_tick(v, &t)).collect()
        };
        assert_eq!(labels(0.0, 10.0), ["0", "2", "4", "6", "8", "10"]);
        assert_eq!(labels(0.0, 1.0), ["0", "0.2", "0.4", "0.6", "0.8", "1"]);
        assert_eq!(
            labels(0.0, 0.3),
            ["0", "0.05", "0.1", "0.15", "0.2", "0.25", "0.3"]
        );
        assert_eq!(labels(-2.0, 2.0), ["-2", "-1", "0", "1", "2"]);
        assert_eq!(
            labels(0.0, 3e6),
            ["0", "5e5", "1e6", "1.5e6", "2e6", "2.5e6", "3e6"]
        );
        assert_eq!(labels(0.0, 3e-5)[1], "5e-6");
        for l in labels(0.1, 0.7) {
            assert!(l.len() <= 4, "{l}");
        }
    }

    #[test]
    fn glyphs_cover_required_characters() {
        let required = "0123456789.-+ :()/%_=,ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz";
        for c in required.chars() {
            assert_ne!(glyph(c), UNKNOWN_GLYPH, "missing glyph {c:?}");
            assert!(
                glyph(c).iter().all(|row| *row < 32),
                "glyph {c:?} wider than 5"
            );
        }
        assert_eq!(glyph('~'), UNKNOWN_GLYPH);
        // Distinct glyphs for characters that are easy to confuse.
        assert_ne!(glyph('0'), glyph('O'));
        assert_ne!(glyph('-'), glyph('_'));
        assert_eq!(text_width("ab", 1), 11);
        assert_eq!(text_width("", 2), 0);
    }

    #[test]
    fn clipping_keeps_lines_inside() {
        let r = Rect {
            x0: 10,
            y0: 10,
            x1: 20,
            y1: 20,
        };
        assert!(clip_segment((0.0, 0.0), (5.0, 5.0), r).is_none());
        let (a, b) = clip_segment((0.0, 15.0), (30.0, 15.0), r).unwrap();
        assert_eq!((a, b), ((10.0, 15.0), (20.0, 15.0)));
        let mut cv = Canvas::new(30, 30);
        cv.line((-1e9, -1e9), (1e9, 1e9), r, BLACK);
        for y in 0..30 {
            for x in 0..30 {
                if cv.get(x, y) == Some(BLACK) {
                    assert!(r.contains(x, y), "({x}, {y}) outside clip");
                }
            }
        }
        assert_eq!(cv.get(15, 15), Some(BLACK));
    }
}
