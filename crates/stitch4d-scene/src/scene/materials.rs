//! Procedural materials: lattice value noise, the material kinds, façade / vehicle / ground
//! albedo functions and the sky. Every texture is a function of the world-space hit point
//! (never of the pixel or the view), so a surface looks the same from every camera.
//!
//! Only exactly-rounded IEEE operations (+ − × ÷, `sqrt`, `floor`) are used here, so
//! albedos are bit-identical on every platform.

use glam::DVec3;

/// The 64-bit finaliser of MurmurHash3 (Appleby): a bijective avalanche mix.
#[inline]
pub(crate) fn fmix64(mut h: u64) -> u64 {
    h ^= h >> 33;
    h = h.wrapping_mul(0xff51_afd7_ed55_8ccd);
    h ^= h >> 33;
    h = h.wrapping_mul(0xc4ce_b9fe_1a85_ec53);
    h ^ (h >> 33)
}

/// Hash of an integer lattice point and a seed.
#[inline]
pub(crate) fn hash3(ix: i64, iy: i64, iz: i64, seed: u64) -> u64 {
    fmix64(
        (ix as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
            ^ (iy as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F)
            ^ (iz as u64).wrapping_mul(0x1656_67B1_9E37_79F9)
            ^ seed.wrapping_mul(0x27D4_EB2F_1656_67C5),
    )
}

/// A hash mapped to [0, 1).
#[inline]
pub(crate) fn unit(h: u64) -> f64 {
    (h >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
}

/// Uniform value in [0, 1) attached to an integer cell (tile, brick, window).
#[inline]
pub(crate) fn cell_rand(ix: i64, iy: i64, seed: u64) -> f64 {
    unit(hash3(ix, iy, 0, seed))
}

/// ⌊x⌋ as an integer and as a float without a libm call (the default x86-64 target has
/// no SSE4.1 `roundsd`, so `f64::floor` is a function call); exact for |x| < 2⁵³.
#[inline]
pub(crate) fn ifloor(x: f64) -> (i64, f64) {
    let i = x as i64;
    let i = if (i as f64) > x { i - 1 } else { i };
    (i, i as f64)
}

#[inline]
fn smooth(t: f64) -> f64 {
    t * t * (3.0 - 2.0 * t)
}

#[inline]
fn lerp(a: f64, b: f64, t: f64) -> f64 {
    a + (b - a) * t
}

/// 2D value noise in [0, 1]: random values on the integer lattice, interpolated with the
/// cubic smoothstep (Perlin 1985 style value noise, not gradient noise).
pub(crate) fn noise2(x: f64, y: f64, seed: u64) -> f64 {
    let (ix, fx) = ifloor(x);
    let (iy, fy) = ifloor(y);
    let sx = smooth(x - fx);
    let sy = smooth(y - fy);
    let v00 = unit(hash3(ix, iy, 0, seed));
    let v10 = unit(hash3(ix + 1, iy, 0, seed));
    let v01 = unit(hash3(ix, iy + 1, 0, seed));
    let v11 = unit(hash3(ix + 1, iy + 1, 0, seed));
    lerp(lerp(v00, v10, sx), lerp(v01, v11, sx), sy)
}

/// 3D value noise in [0, 1] (trilinear-smoothstep blend of 8 lattice values).
pub(crate) fn noise3(p: DVec3, seed: u64) -> f64 {
    let (ix, fx) = ifloor(p.x);
    let (iy, fy) = ifloor(p.y);
    let (iz, fz) = ifloor(p.z);
    let f = DVec3::new(fx, fy, fz);
    let s = DVec3::new(smooth(p.x - f.x), smooth(p.y - f.y), smooth(p.z - f.z));
    let v = |dx: i64, dy: i64, dz: i64| unit(hash3(ix + dx, iy + dy, iz + dz, seed));
    let x00 = lerp(v(0, 0, 0), v(1, 0, 0), s.x);
    let x10 = lerp(v(0, 1, 0), v(1, 1, 0), s.x);
    let x01 = lerp(v(0, 0, 1), v(1, 0, 1), s.x);
    let x11 = lerp(v(0, 1, 1), v(1, 1, 1), s.x);
    lerp(lerp(x00, x10, s.y), lerp(x01, x11, s.y), s.z)
}

/// Fractal sum of `octaves` octaves of 2D value noise (lacunarity 2, gain 0.5), in [0, 1].
pub(crate) fn fbm2(x: f64, y: f64, seed: u64, octaves: u32) -> f64 {
    let (mut sum, mut amp, mut norm, mut f) = (0.0, 1.0, 0.0, 1.0);
    for k in 0..octaves {
        sum += amp * noise2(x * f, y * f, seed.wrapping_add(k as u64 * 7919));
        norm += amp;
        amp *= 0.5;
        f *= 2.0;
    }
    sum / norm
}

/// Fractional part in [0, 1).
#[inline]
pub(crate) fn fract(x: f64) -> f64 {
    x - ifloor(x).1
}

pub(crate) fn rgb(c: [f32; 3]) -> DVec3 {
    DVec3::new(c[0] as f64, c[1] as f64, c[2] as f64)
}

/// How a building's walls are finished.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) enum WallKind {
    Brick,
    Plaster,
    Concrete,
    /// Curtain wall: glass panels between a mullion grid.
    Glass,
}

/// Appearance of one building (one box): colours, floor and window grid, doors.
#[derive(Clone, Debug)]
pub(crate) struct BuildingStyle {
    pub min: DVec3,
    pub max: DVec3,
    pub kind: WallKind,
    pub base: DVec3,
    pub trim: DVec3,
    pub glass: DVec3,
    pub roof: DVec3,
    /// Ground-floor height (shop fronts), then upper floors of `floor_h`.
    pub ground_h: f64,
    pub floor_h: f64,
    /// Horizontal window pitch and window size as fractions of bay / floor.
    pub bay_w: f64,
    pub win_w: f64,
    pub win_h: f64,
    /// Every `door_every`-th ground-floor bay has a door.
    pub door_every: i64,
    pub seed: u64,
}

/// Surface material of a primitive; albedo comes from `albedo`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) enum Material {
    /// Building walls and roof; index into the scene's building styles.
    Facade(u32),
    /// A colour with 3D value-noise grain of relative amplitude `grain`.
    Plain { rgb: [f32; 3], grain: f32 },
    /// Tree canopies and hedges: clumpy green noise.
    Foliage { rgb: [f32; 3] },
    /// Tree bark: vertical streaks.
    Bark,
    /// Kerb stones: light concrete with 1 m joints.
    Kerb,
    /// Grass top of raised medians.
    Grass,
    /// Vehicle lower body: paint with a dark bumper band and lamp strips on the front
    /// (white) and rear (red) faces; `heading` is the unit travel direction (x, y).
    CarBody { rgb: [f32; 3], heading: [f32; 2] },
    /// Vehicle cabin: window band between `z0` and `z1`, painted roof and pillars; the
    /// cabin's centre (x, y), unit heading and half length / width place the pillars.
    CarCabin {
        rgb: [f32; 3],
        z0: f32,
        z1: f32,
        centre: [f32; 2],
        heading: [f32; 2],
        half_len: f32,
        half_wid: f32,
    },
    /// Traffic-light head: dark housing with three lamps; `green` says which is lit.
    Signal { green: bool, z0: f32 },
    /// Lamp head: bright diffuser underneath.
    LampHead,
}

/// Linear RGB albedo of `mat` at world point `p` with outward normal `n`.
pub(crate) fn albedo(mat: &Material, p: DVec3, n: DVec3, styles: &[BuildingStyle]) -> DVec3 {
    match *mat {
        Material::Facade(i) => match styles.get(i as usize) {
            Some(st) => facade(st, p, n),
            None => DVec3::splat(0.5),
        },
        Material::Plain { rgb: c, grain } => {
            let g = noise3(p * 6.0, 11) - 0.5;
            rgb(c) * (1.0 + grain as f64 * g)
        }
        Material::Foliage { rgb: c } => {
            let big = noise3(p * 1.3, 21);
            let small = noise3(p * 7.0, 22);
            let v = 0.75 + 0.7 * big + 0.45 * (small - 0.5);
            rgb(c) * v.clamp(0.3, 1.8)
        }
        Material::Bark => {
            let s = noise2(p.x * 9.0 + p.y * 9.0, p.z * 1.5, 31);
            DVec3::new(0.20, 0.14, 0.09) * (0.7 + 0.6 * s)
        }
        Material::Kerb => {
            let along = if n.x.abs() > n.y.abs() { p.y } else { p.x };
            let joint = fract(along) < 0.02;
            let g = noise3(p * 5.0, 41);
            if joint {
                DVec3::splat(0.32)
            } else {
                DVec3::splat(0.55 + 0.12 * (g - 0.5))
            }
        }
        Material::Grass => grass(p.x, p.y),
        Material::CarBody { rgb: c, heading } => {
            if p.z < 0.48 {
                return DVec3::splat(0.05);
            }
            let h = DVec3::new(heading[0] as f64, heading[1] as f64, 0.0);
            let facing = n.dot(h);
            if facing.abs() > 0.5 && p.z > 0.6 && p.z < 0.78 {
                // lamp strip across the front (white) and rear (red) faces
                let lamp = if facing > 0.0 {
                    DVec3::new(0.95, 0.92, 0.8)
                } else {
                    DVec3::new(0.7, 0.05, 0.04)
                };
                return lamp;
            }
            rgb(c)
        }
        Material::CarCabin {
            rgb: c,
            z0,
            z1,
            centre,
            heading,
            half_len,
            half_wid,
        } => {
            let (z0, z1) = (z0 as f64, z1 as f64);
            let h = DVec3::new(heading[0] as f64, heading[1] as f64, 0.0);
            let side = DVec3::new(-h.y, h.x, 0.0);
            let rel = p - DVec3::new(centre[0] as f64, centre[1] as f64, 0.0);
            let along = rel.dot(h);
            let across = rel.dot(side);
            let frame = if n.dot(h).abs() > 0.5 {
                // windscreen / rear window: frame at the cabin's sides
                across.abs() > half_wid as f64 - 0.1
            } else {
                // side windows: A/C pillars at the ends and a B pillar in the middle
                along.abs() > half_len as f64 - 0.14 || along.abs() < 0.06
            };
            if n.z > 0.5 || p.z < z0 + 0.06 || p.z > z1 - 0.07 || frame {
                rgb(c)
            } else {
                // tinted glass, brighter toward the top (view-independent sky sheen)
                let k = ((p.z - z0) / (z1 - z0)).clamp(0.0, 1.0);
                DVec3::new(0.07, 0.09, 0.11) + DVec3::new(0.08, 0.10, 0.13) * k
            }
        }
        Material::Signal { green, z0 } => {
            let local = p.z - z0 as f64;
            // three lamps 0.3 m apart, bottom green, top red
            let slot = ifloor(local / 0.3).0;
            let in_lamp = (fract(local / 0.3) - 0.5).abs() < 0.3;
            match (slot, in_lamp, green) {
                (0, true, true) => DVec3::new(0.2, 1.0, 0.4),
                (2, true, false) => DVec3::new(1.0, 0.15, 0.1),
                (_, true, _) => DVec3::splat(0.12),
                _ => DVec3::splat(0.06),
            }
        }
        Material::LampHead => {
            if n.z < -0.5 {
                DVec3::new(1.0, 0.95, 0.8)
            } else {
                DVec3::splat(0.25)
            }
        }
    }
}

/// Grass with mown stripes and clumps.
pub(crate) fn grass(x: f64, y: f64) -> DVec3 {
    let clump = fbm2(x * 0.35, y * 0.35, 51, 2);
    let fine = noise2(x * 4.0, y * 4.0, 52);
    DVec3::new(0.16, 0.30, 0.09) * (0.7 + 0.5 * clump + 0.25 * (fine - 0.5))
        + DVec3::new(0.05, 0.03, 0.0) * (fbm2(x * 0.05, y * 0.05, 53, 2) - 0.3).max(0.0)
}

/// Façade albedo: window grid on upper floors, shop fronts and doors on the ground floor,
/// floor bands, parapet, and a gravel roof (the top face).
fn facade(st: &BuildingStyle, p: DVec3, n: DVec3) -> DVec3 {
    if n.z > 0.5 {
        let g = fbm2(p.x * 0.8, p.y * 0.8, st.seed ^ 3, 2);
        let fine = noise2(p.x * 12.0, p.y * 12.0, st.seed ^ 4);
        let edge = (p.x - st.min.x)
            .min(st.max.x - p.x)
            .min(p.y - st.min.y)
            .min(st.max.y - p.y);
        if edge < 0.4 {
            return st.trim;
        }
        return st.roof * (0.8 + 0.35 * g + 0.15 * (fine - 0.5));
    }
    if n.z < -0.5 {
        return st.base * 0.5;
    }
    // u: horizontal coordinate along the face, len: face length
    let (u, len) = if n.x.abs() > n.y.abs() {
        (p.y - st.min.y, st.max.y - st.min.y)
    } else {
        (p.x - st.min.x, st.max.x - st.min.x)
    };
    let z = p.z;
    let top = st.max.z;
    let wall = wall_colour(st, u, z, n);
    if z > top - 0.6 {
        return st.trim; // parapet
    }
    if !(0.6..=len - 0.6).contains(&u) {
        return wall * 0.92; // corner pilaster
    }
    let bay = st.bay_w;
    let nbays = ((len - 1.2) / bay).floor().max(1.0);
    // centre the bay grid on the face
    let margin = 0.5 * (len - nbays * bay);
    let ub = u - margin;
    if ub < 0.0 || ub >= nbays * bay {
        return wall;
    }
    let bi = ifloor(ub / bay).0;
    let fu = ub / bay - bi as f64;
    if z < st.ground_h {
        // ground floor: shop window or door per bay, fascia band on top
        if z > st.ground_h - 0.5 {
            return st.trim * 0.8;
        }
        let door = bi % st.door_every == 0;
        if door {
            if (fu - 0.5).abs() < 0.22 && z < 2.3 {
                let plank = fract(z * 2.0) < 0.05;
                let wood = DVec3::new(0.28, 0.17, 0.09) * (0.85 + 0.3 * cell_rand(bi, 7, st.seed));
                return if plank { wood * 0.6 } else { wood };
            }
            return wall;
        }
        if (fu - 0.5).abs() < 0.42 && z > 0.45 && z < st.ground_h - 0.7 {
            let frame = (fu - 0.5).abs() > 0.39 || z < 0.52 || z > st.ground_h - 0.77;
            if frame {
                return st.trim * 0.6;
            }
            // shop window: glass over a dim interior that varies per bay
            let shade = 0.7 + 0.5 * cell_rand(bi, -1, st.seed);
            let interior = 0.06 + 0.14 * noise2(u * 0.7, z * 0.9, st.seed ^ 8);
            return st.glass * shade + DVec3::new(0.9, 0.75, 0.55) * interior;
        }
        return wall;
    }
    let zf = (z - st.ground_h) / st.floor_h;
    let fi = ifloor(zf).0;
    let fz = zf - fi as f64;
    if fz < 0.07 {
        return st.trim; // floor slab band
    }
    if st.kind == WallKind::Glass {
        let mull = (fu - 0.5).abs() > 0.46 || fz > 0.93;
        if mull {
            return st.trim;
        }
        let r = cell_rand(bi, fi, st.seed);
        return st.glass * (0.75 + 0.5 * r);
    }
    let half_w = 0.5 * st.win_w;
    let (w0, w1) = (0.28, 0.28 + st.win_h);
    let du = (fu - 0.5).abs();
    if du < half_w + 0.03 && fz > w0 - 0.03 && fz < w1 + 0.03 {
        if du > half_w || fz < w0 || fz > w1 {
            return st.trim * 0.9; // window frame
        }
        let r = cell_rand(bi, fi, st.seed);
        let lit = cell_rand(bi, fi, st.seed ^ 99) < 0.12;
        let mut c = st.glass * (0.55 + 0.7 * r);
        if lit {
            c += DVec3::new(0.35, 0.28, 0.15);
        }
        // mullion splitting the window in two panes
        if (fu - 0.5).abs() < 0.012 {
            return st.trim * 0.9;
        }
        return c;
    }
    wall
}

fn wall_colour(st: &BuildingStyle, u: f64, z: f64, _n: DVec3) -> DVec3 {
    let g = fbm2(u * 0.4, z * 0.4, st.seed, 2);
    let base = st.base * (0.88 + 0.24 * g);
    match st.kind {
        WallKind::Brick => {
            let row = ifloor(z / 0.075).0;
            let fz = fract(z / 0.075);
            let shift = if row % 2 == 0 { 0.0 } else { 0.1125 };
            let bu = (u + shift) / 0.225;
            let col = ifloor(bu).0;
            if fz < 0.14 || fract(bu) < 0.05 {
                DVec3::splat(0.55)
            } else {
                base * (0.85 + 0.3 * cell_rand(col, row, st.seed))
            }
        }
        WallKind::Plaster => base * (0.95 + 0.1 * noise2(u * 6.0, z * 6.0, st.seed ^ 5)),
        WallKind::Concrete => {
            // formwork panels 1.2 × 0.6 m with tie holes
            let pu = fract(u / 1.2);
            let pz = fract(z / 0.6);
            if pu < 0.015 || pz < 0.025 {
                base * 0.8
            } else {
                base * (0.93 + 0.12 * noise2(u * 3.0, z * 3.0, st.seed ^ 6))
            }
        }
        WallKind::Glass => st.trim,
    }
}

/// Sky radiance for a world direction `d` (unit): horizon-to-zenith gradient, sun disc with
/// glow, and value-noise clouds on a plane at infinity (a function of direction only, so it
/// is identical from every camera position, as a real sky at infinity is).
pub(crate) fn sky(d: DVec3, sun: DVec3, seed: u64) -> DVec3 {
    let horizon = DVec3::new(0.78, 0.84, 0.90);
    let zenith = DVec3::new(0.28, 0.45, 0.78);
    let up = d.z.max(0.0);
    let t = up.sqrt();
    let mut c = horizon + (zenith - horizon) * t;
    if d.z < 0.0 {
        c = horizon * 0.9;
    }
    let cosang = d.dot(sun);
    // sun disc (~0.6° radius) and a polynomial glow
    if cosang > 0.99995 {
        return DVec3::new(1.0, 0.98, 0.92);
    }
    let g = ((cosang - 0.9) / 0.1).max(0.0);
    c += DVec3::new(0.25, 0.22, 0.15) * (g * g * g * g);
    if d.z > 0.01 {
        let k = 1.0 / (d.z + 0.12);
        let (u, v) = (d.x * k * 1.6, d.y * k * 1.6);
        let n = fbm2(u, v, seed ^ 0xC10D, 3);
        let cover = ((n - 0.52) / 0.2).clamp(0.0, 1.0);
        let dense = if cover > 0.0 {
            noise2(u * 4.0 + 5.0, v * 4.0, seed ^ 0xC10E)
        } else {
            0.0
        };
        let cloud = DVec3::splat(0.92) * (0.8 + 0.2 * dense) + DVec3::new(0.05, 0.04, 0.0) * g;
        // fade clouds out toward the horizon where they would be tiny
        let fade = (d.z / 0.08).min(1.0);
        c += (cloud - c) * (cover * fade * 0.9);
    }
    c
}

/// The horizon band colour the atmosphere fades distant surfaces toward.
pub(crate) const HAZE: DVec3 = DVec3::new(0.74, 0.80, 0.87);
