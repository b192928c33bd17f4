//! A tiny analytic street scene for unit tests of `ingest`, `depth` and `bridge` (test-only;
//! the real generator lives in `scene`): a textured ground plane z = 0, textured box
//! buildings on both sides of a street along +x, a kiosk, and one box "car" driving along x.
//! Rendered by exact ray casting (slab test for boxes), so range and dynamic mask are exact.

use crate::geometry::{Erp, Pose};
use crate::img::ImageF32;
use glam::DVec3;

/// Axis-aligned box with a texture seed.
#[derive(Clone, Copy, Debug)]
pub struct Aabb {
    pub min: DVec3,
    pub max: DVec3,
    pub seed: u32,
}

/// Rendered ERP: RGB, range (∞ for sky) and dynamic mask.
pub struct TestRender {
    pub rgb: ImageF32,
    pub range: ImageF32,
    pub mask: ImageF32,
}

pub struct TestScene {
    pub statics: Vec<Aabb>,
    /// The car at t = 0; it moves by `car_velocity · t`.
    pub car: Option<Aabb>,
    pub car_velocity: DVec3,
}

fn hash(ix: i64, iy: i64, iz: i64, seed: u32) -> f32 {
    let mut h = (ix as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
        ^ (iy as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F)
        ^ (iz as u64).wrapping_mul(0x1656_67B1_9E37_79F9)
        ^ (seed as u64).wrapping_mul(0xD6E8_FEB8_6659_FD93);
    h ^= h >> 31;
    h = h.wrapping_mul(0xBF58_476D_1CE4_E5B9);
    h ^= h >> 29;
    (h >> 40) as f32 / (1u64 << 24) as f32
}

/// Trilinear value noise at cell size 1/`freq`.
fn value_noise(p: DVec3, freq: f64, seed: u32) -> f32 {
    let q = p * freq;
    let f = q.floor();
    let t = q - f;
    let (x0, y0, z0) = (f.x as i64, f.y as i64, f.z as i64);
    let mut acc = 0.0;
    for dz in 0..2 {
        for dy in 0..2 {
            for dx in 0..2 {
                let w = (if dx == 1 { t.x } else { 1.0 - t.x })
                    * (if dy == 1 { t.y } else { 1.0 - t.y })
                    * (if dz == 1 { t.z } else { 1.0 - t.z });
                acc += w as f32 * hash(x0 + dx, y0 + dy, z0 + dz, seed);
            }
        }
    }
    acc
}

/// Colour of a surface point: two octaves of value noise tinted per seed.
pub fn texture(p: DVec3, seed: u32) -> [f32; 3] {
    let n = 0.55 * value_noise(p, 1.3, seed) + 0.45 * value_noise(p, 3.1, seed ^ 77);
    let tint = [
        0.5 + 0.5 * hash(1, 0, 0, seed),
        0.5 + 0.5 * hash(0, 1, 0, seed),
        0.5 + 0.5 * hash(0, 0, 1, seed),
    ];
    [
        (0.1 + 0.85 * n * tint[0]).min(1.0),
        (0.1 + 0.85 * n * tint[1]).min(1.0),
        (0.1 + 0.85 * n * tint[2]).min(1.0),
    ]
}

fn ray_box(o: DVec3, d: DVec3, b: &Aabb) -> Option<f64> {
    let inv = d.recip();
    let t0 = (b.min - o) * inv;
    let t1 = (b.max - o) * inv;
    let tmin = t0.min(t1).max_element();
    let tmax = t0.max(t1).min_element();
    if tmax >= tmin.max(1e-6) {
        Some(if tmin > 1e-6 { tmin } else { tmax })
    } else {
        None
    }
}

impl TestScene {
    /// A street along x with buildings at |y| in [7, 14], a kiosk, and a car at y = −2.
    pub fn street(with_car: bool) -> Self {
        let mut statics = Vec::new();
        let mut seed = 1;
        for side in [-1.0, 1.0] {
            let mut x = -30.0;
            while x < 40.0 {
                let len = 6.0 + 4.0 * hash(x as i64, side as i64, 3, 9) as f64;
                let h = 6.0 + 10.0 * hash(x as i64, side as i64, 4, 9) as f64;
                let y_near = 7.0 + 2.0 * hash(x as i64, side as i64, 5, 9) as f64;
                let (ymin, ymax) = if side > 0.0 {
                    (y_near, 14.0)
                } else {
                    (-14.0, -y_near)
                };
                statics.push(Aabb {
                    min: DVec3::new(x, ymin, 0.0),
                    max: DVec3::new(x + len, ymax, h),
                    seed,
                });
                seed += 1;
                x += len + 1.0;
            }
        }
        statics.push(Aabb {
            min: DVec3::new(4.0, 3.0, 0.0),
            max: DVec3::new(5.5, 4.2, 1.6),
            seed: 99,
        });
        let car = with_car.then_some(Aabb {
            min: DVec3::new(-10.0, -4.0, 0.0),
            max: DVec3::new(-6.0, -2.2, 1.5),
            seed: 200,
        });
        Self {
            statics,
            car,
            car_velocity: DVec3::new(12.0, 0.0, 0.0),
        }
    }

    /// First hit: (distance, colour, dynamic); `None` is sky.
    pub fn trace(&self, o: DVec3, d: DVec3, t: f64) -> Option<(f64, [f32; 3], bool)> {
        let mut best: Option<(f64, u32, bool, DVec3)> = None;
        if d.z < -1e-9 {
            let s = -o.z / d.z;
            best = Some((s, 0, false, DVec3::ZERO));
        }
        for b in &self.statics {
            if let Some(s) = ray_box(o, d, b) {
                if best.is_none_or(|bb| s < bb.0) {
                    best = Some((s, b.seed, false, DVec3::ZERO));
                }
            }
        }
        if let Some(c) = self.car {
            let off = self.car_velocity * t;
            let moved = Aabb {
                min: c.min + off,
                max: c.max + off,
                seed: c.seed,
            };
            if let Some(s) = ray_box(o, d, &moved) {
                if best.is_none_or(|bb| s < bb.0) {
                    best = Some((s, c.seed, true, off));
                }
            }
        }
        best.map(|(s, seed, dynamic, off)| {
            let p = o + d * s - off;
            let mut c = texture(p, seed);
            if dynamic {
                // red paint with the texture as shading
                c = [0.35 + 0.6 * c[0], 0.1 * c[1], 0.1 * c[2]];
            }
            (s, c, dynamic)
        })
    }

    /// Renders an ERP at `pose` and time `t` with `ss`×`ss` supersampling of the colour
    /// (range and mask from the pixel centre).
    pub fn render_erp(&self, pose: &Pose, t: f64, erp: Erp, ss: usize) -> TestRender {
        let mut rgb = ImageF32::new(erp.width, erp.height, 3);
        let mut range = ImageF32::new(erp.width, erp.height, 1);
        let mut mask = ImageF32::new(erp.width, erp.height, 1);
        let o = pose.translation;
        for v in 0..erp.height {
            for u in 0..erp.width {
                let mut acc = [0.0f32; 3];
                for sy in 0..ss {
                    for sx in 0..ss {
                        let x = u as f64 + (sx as f64 + 0.5) / ss as f64;
                        let y = v as f64 + (sy as f64 + 0.5) / ss as f64;
                        let d = pose.transform_vector(erp.dir_at(x, y));
                        let c = self.trace(o, d, t).map_or(sky(d), |h| h.1);
                        for k in 0..3 {
                            acc[k] += c[k] / (ss * ss) as f32;
                        }
                    }
                }
                for (k, a) in acc.iter().enumerate() {
                    rgb.set(u, v, k, *a);
                }
                let d = pose.transform_vector(erp.pixel_dir(u, v));
                match self.trace(o, d, t) {
                    Some((s, _, dy)) => {
                        range.set(u, v, 0, s as f32);
                        mask.set(u, v, 0, if dy { 1.0 } else { 0.0 });
                    }
                    None => range.set(u, v, 0, f32::INFINITY),
                }
            }
        }
        TestRender { rgb, range, mask }
    }
}

/// Sky colour: a smooth vertical gradient (textureless, as real skies mostly are).
pub fn sky(d: DVec3) -> [f32; 3] {
    let z = d.z.clamp(0.0, 1.0) as f32;
    [0.55 + 0.2 * z, 0.7 + 0.15 * z, 0.95]
}
