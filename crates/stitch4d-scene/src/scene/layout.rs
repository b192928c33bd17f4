//! Scene layout: the road network, ground markings, buildings, vegetation, street
//! furniture and the agents of each area preset, all drawn from one seeded `Rng`.
//!
//! Coordinates: the camera street is the world x axis (road centre y = 0); cameras stand on
//! the +y sidewalk and are centred on x = 0. Every road is axis-aligned and described in its
//! own (s, c) frame: s along the road, c across it, with (s, c) right-handed like (x, y).
//! Traffic drives on the right: travel toward +s uses the lanes with c < 0.

use super::agents::{Agent, AgentKind, Motion, Path};
use super::materials::{
    self, cell_rand, fbm2, fract, ifloor, noise2, BuildingStyle, Material, WallKind,
};
use super::trace::{Prim, Shape};
use super::{Area, SceneParams};
use crate::util::Rng;
use glam::{DVec2, DVec3};

/// An axis-aligned road with lanes, optional median and sidewalks on both sides.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Road {
    /// Runs along world x (else along world y).
    pub axis_x: bool,
    /// Cross coordinate of the centre line (y for an x road, x for a y road).
    pub centre: f64,
    /// Extent along s.
    pub lo: f64,
    pub hi: f64,
    pub lanes: usize,
    pub lane_w: f64,
    /// Half width of the median (0.15 = painted double line).
    pub median: f64,
    /// Median is a raised grassy island (a static box) rather than paint.
    pub raised_median: bool,
    pub sidewalk: f64,
    pub crosswalks: bool,
}

impl Road {
    /// Half width kerb to kerb.
    pub fn hw(&self) -> f64 {
        self.median + self.lanes as f64 * self.lane_w + 0.3
    }

    /// World (x, y) → (s, c).
    pub fn local(&self, x: f64, y: f64) -> (f64, f64) {
        if self.axis_x {
            (x, y - self.centre)
        } else {
            (y, self.centre - x)
        }
    }

    /// (s, c) → world (x, y).
    pub fn world(&self, s: f64, c: f64) -> DVec2 {
        if self.axis_x {
            DVec2::new(s, self.centre + c)
        } else {
            DVec2::new(self.centre - c, s)
        }
    }

    pub fn dir(&self) -> DVec2 {
        if self.axis_x {
            DVec2::X
        } else {
            DVec2::Y
        }
    }

    /// World rectangle covering |c| ≤ half and s in [lo, hi].
    pub fn rect(&self, half: f64) -> (DVec2, DVec2) {
        let a = self.world(self.lo, -half);
        let b = self.world(self.hi, half);
        (a.min(b), a.max(b))
    }

    /// Centre line in this road's s coordinate of every other road crossing it, with that
    /// road's half width.
    fn crossings(&self, roads: &[Road]) -> Vec<(f64, f64)> {
        roads
            .iter()
            .filter(|q| q.axis_x != self.axis_x)
            .filter(|q| q.lo <= self.centre + self.hw() && q.hi >= self.centre - self.hw())
            .map(|q| (q.centre, q.hw()))
            .collect()
    }

    /// Lane centres (c) for travel toward +s (`forward`) or −s.
    pub fn lane_c(&self, lane: usize, forward: bool) -> f64 {
        let c = self.median + (lane as f64 + 0.5) * self.lane_w;
        if forward {
            -c
        } else {
            c
        }
    }
}

/// Surface outside roads and sidewalks.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) enum Base {
    /// Large stone slabs (dense city blocks).
    Plaza,
    /// Smaller concrete pavers (residential courtyards).
    Courtyard,
    /// Grass verges and fields.
    Grass,
}

/// Everything static about a scene plus its agents.
pub(crate) struct Layout {
    pub roads: Vec<Road>,
    /// `Road::crossings` of each road, precomputed for ground shading.
    crossings: Vec<Vec<(f64, f64)>>,
    pub base: Base,
    pub prims: Vec<Prim>,
    pub styles: Vec<BuildingStyle>,
    pub agents: Vec<Agent>,
    /// Camera street polyline (world x/y), cameras along it `spacing` apart.
    pub street: Vec<DVec2>,
    /// Centre and radius of the far horizon ring (distant hills / skyline silhouette).
    pub centre: DVec2,
    pub horizon_r: f64,
    horizon_base: f64,
    horizon_amp: f64,
    /// Unit direction toward the sun.
    pub sun: DVec3,
    pub seed: u64,
    /// Plaza / sidewalk tint of the area.
    pave_tint: DVec3,
}

impl Layout {
    /// Height of the horizon ring's silhouette at a point on it.
    pub fn horizon_height(&self, p: DVec3) -> f64 {
        let k = 5.0 / self.horizon_r;
        self.horizon_base + self.horizon_amp * fbm2(p.x * k, p.y * k, self.seed ^ 0x411, 3)
    }

    /// Albedo of the ground plane z = 0 at (x, y): roads with markings, sidewalks, base.
    pub fn ground_albedo(&self, x: f64, y: f64) -> DVec3 {
        let mut on = [usize::MAX; 2];
        let mut count = 0;
        for (i, r) in self.roads.iter().enumerate() {
            let (s, c) = r.local(x, y);
            if s >= r.lo && s <= r.hi && c.abs() < r.hw() {
                if count < 2 {
                    on[count] = i;
                }
                count += 1;
            }
        }
        if count >= 2 {
            return asphalt(x, y);
        }
        if count == 1 {
            return self.road_albedo(on[0], x, y);
        }
        for r in &self.roads {
            let (s, c) = r.local(x, y);
            if s >= r.lo && s <= r.hi && c.abs() < r.hw() + r.sidewalk {
                return paving(x, y, 0.5, 0.5, self.pave_tint, 61);
            }
        }
        match self.base {
            Base::Plaza => paving(x, y, 1.2, 0.8, self.pave_tint * 0.95, 62),
            Base::Courtyard => paving(x, y, 0.4, 0.4, self.pave_tint * 1.05, 63),
            Base::Grass => materials::grass(x, y),
        }
    }

    fn road_albedo(&self, i: usize, x: f64, y: f64) -> DVec3 {
        let r = &self.roads[i];
        let base = asphalt(x, y);
        let (s, c) = r.local(x, y);
        let wear = 0.8 + 0.2 * noise2(x * 3.0, y * 3.0, 71);
        let paint = DVec3::splat(0.82) * wear;
        let yellow = DVec3::new(0.85, 0.65, 0.12) * wear;
        // near a crossing: crosswalk zebra and stop line, no lane lines
        for &(qc, qhw) in &self.crossings[i] {
            let dist = s - qc;
            let ad = dist.abs();
            if ad < qhw + 5.3 {
                if r.crosswalks && ad > qhw + 0.8 && ad < qhw + 4.3 {
                    if fract((c + 100.0) / 1.0) < 0.5 && c.abs() < r.hw() - 0.4 {
                        return paint;
                    }
                    return base;
                }
                let inbound = if dist > 0.0 {
                    c > r.median
                } else {
                    c < -r.median
                };
                if ad > qhw + 4.8 && inbound && c.abs() < r.hw() - 0.3 {
                    return paint;
                }
                return base;
            }
        }
        let ac = c.abs();
        let edge = r.median + r.lanes as f64 * r.lane_w - 0.1;
        if (ac - edge).abs() < 0.075 {
            return paint;
        }
        if r.median > 0.05 && !r.raised_median {
            if (ac - 0.08).abs() < 0.05 {
                return yellow;
            }
        } else if r.median <= 0.05 && ac < 0.06 && fract(s / 6.0) < 0.5 {
            return paint;
        }
        for k in 1..r.lanes {
            let b = r.median + k as f64 * r.lane_w;
            if (ac - b).abs() < 0.07 && fract(s / 9.0) < 0.33 {
                return paint;
            }
        }
        base
    }
}

/// Asphalt: grey with large patches, fine grain and sparse bright aggregate.
fn asphalt(x: f64, y: f64) -> DVec3 {
    let big = fbm2(x * 0.08, y * 0.08, 81, 2);
    let fine = noise2(x * 9.0, y * 9.0, 82);
    let speck = if cell_rand(ifloor(x * 20.0).0, ifloor(y * 20.0).0, 83) > 0.97 {
        0.05
    } else {
        0.0
    };
    DVec3::new(0.16, 0.16, 0.17) * (0.8 + 0.4 * big + 0.2 * (fine - 0.5)) + DVec3::splat(speck)
}

/// Rectangular pavers `w` × `h` m in a running bond, 1.5 cm grout, per-paver jitter.
fn paving(x: f64, y: f64, w: f64, h: f64, tint: DVec3, seed: u64) -> DVec3 {
    let row = ifloor(y / h).0;
    let shift = if row % 2 == 0 { 0.0 } else { 0.5 * w };
    let col = ifloor((x + shift) / w).0;
    let fx = fract((x + shift) / w) * w;
    let fy = fract(y / h) * h;
    if fx < 0.015 || fy < 0.015 {
        return tint * 0.55;
    }
    let j = cell_rand(col, row, seed);
    let grain = noise2(x * 7.0, y * 7.0, seed ^ 9);
    let stain = fbm2(x * 0.1, y * 0.1, seed ^ 10, 2);
    tint * (0.82 + 0.25 * j + 0.1 * (grain - 0.5)) * (0.85 + 0.3 * stain)
}

/// 2D rectangle overlap (strict).
fn overlaps(a: (DVec2, DVec2), b: (DVec2, DVec2)) -> bool {
    a.0.x < b.1.x && b.0.x < a.1.x && a.0.y < b.1.y && b.0.y < a.1.y
}

fn pad(r: (DVec2, DVec2), m: f64) -> (DVec2, DVec2) {
    (r.0 - DVec2::splat(m), r.1 + DVec2::splat(m))
}

fn jitter(rng: &mut Rng, c: [f32; 3], amt: f64) -> [f32; 3] {
    let k = 1.0 + amt * (rng.f64() - 0.5) * 2.0;
    [
        (c[0] as f64 * k).min(0.95) as f32,
        (c[1] as f64 * k).min(0.95) as f32,
        (c[2] as f64 * k).min(0.95) as f32,
    ]
}

fn pick<T: Copy>(rng: &mut Rng, xs: &[T]) -> T {
    xs[rng.below(xs.len())]
}

const PAINTS: [[f32; 3]; 10] = [
    [0.70, 0.70, 0.72],
    [0.08, 0.08, 0.09],
    [0.55, 0.06, 0.05],
    [0.08, 0.16, 0.42],
    [0.85, 0.85, 0.82],
    [0.35, 0.36, 0.38],
    [0.10, 0.28, 0.15],
    [0.75, 0.55, 0.10],
    [0.40, 0.22, 0.10],
    [0.55, 0.58, 0.62],
];
const CLOTHES: [[f32; 3]; 9] = [
    [0.10, 0.10, 0.12],
    [0.55, 0.10, 0.10],
    [0.12, 0.20, 0.45],
    [0.80, 0.80, 0.78],
    [0.30, 0.45, 0.25],
    [0.60, 0.50, 0.30],
    [0.45, 0.20, 0.40],
    [0.85, 0.60, 0.15],
    [0.25, 0.25, 0.28],
];
const SKINS: [[f32; 3]; 4] = [
    [0.80, 0.60, 0.48],
    [0.60, 0.42, 0.30],
    [0.38, 0.25, 0.17],
    [0.90, 0.72, 0.60],
];

/// Accumulates static primitives and placement obstacles while generating a layout.
struct Builder {
    prims: Vec<Prim>,
    styles: Vec<BuildingStyle>,
    footprints: Vec<(DVec2, DVec2)>,
    /// Keep-out rectangle around the camera street (cameras and eval viewpoints).
    corridor: (DVec2, DVec2),
    roads: Vec<Road>,
}

impl Builder {
    /// Road bands (kerb to kerb plus sidewalk) padded by `m`.
    fn hits_road(&self, r: (DVec2, DVec2), m: f64) -> bool {
        self.roads
            .iter()
            .any(|q| overlaps(r, pad(q.rect(q.hw() + q.sidewalk), m)))
    }

    fn hits_building(&self, r: (DVec2, DVec2)) -> bool {
        self.footprints.iter().any(|f| overlaps(r, *f))
    }

    /// Adds an item (several prims) unless it intrudes on the camera corridor.
    fn item(&mut self, prims: Vec<Prim>) -> bool {
        let hit = prims
            .iter()
            .any(|p| overlaps((p.lo.truncate(), p.hi.truncate()), self.corridor));
        if hit {
            return false;
        }
        self.prims.extend(prims);
        true
    }

    fn building(&mut self, rng: &mut Rng, lo: DVec2, hi: DVec2, height: f64, area: Area) {
        let kind = match area {
            Area::Residential => pick(
                rng,
                &[
                    WallKind::Glass,
                    WallKind::Concrete,
                    WallKind::Plaster,
                    WallKind::Brick,
                    WallKind::Glass,
                ],
            ),
            Area::Intersection => pick(
                rng,
                &[
                    WallKind::Brick,
                    WallKind::Plaster,
                    WallKind::Concrete,
                    WallKind::Glass,
                    WallKind::Plaster,
                ],
            ),
            Area::Arterial => pick(
                rng,
                &[
                    WallKind::Plaster,
                    WallKind::Concrete,
                    WallKind::Brick,
                    WallKind::Concrete,
                ],
            ),
        };
        let base = match kind {
            WallKind::Brick => pick(
                rng,
                &[
                    [0.45, 0.20, 0.13],
                    [0.55, 0.30, 0.20],
                    [0.38, 0.18, 0.14],
                    [0.60, 0.45, 0.30],
                ],
            ),
            WallKind::Plaster => pick(
                rng,
                &[
                    [0.85, 0.78, 0.62],
                    [0.80, 0.65, 0.45],
                    [0.62, 0.72, 0.78],
                    [0.85, 0.70, 0.68],
                    [0.90, 0.88, 0.84],
                    [0.70, 0.80, 0.62],
                ],
            ),
            WallKind::Concrete => pick(
                rng,
                &[[0.55, 0.55, 0.53], [0.65, 0.63, 0.58], [0.45, 0.46, 0.48]],
            ),
            WallKind::Glass => pick(rng, &[[0.30, 0.32, 0.35], [0.60, 0.62, 0.64]]),
        };
        let trim = pick(
            rng,
            &[
                [0.85, 0.85, 0.82],
                [0.25, 0.25, 0.27],
                [0.55, 0.52, 0.48],
                [0.70, 0.68, 0.62],
            ],
        );
        let glass = match kind {
            WallKind::Glass => pick(
                rng,
                &[
                    [0.18, 0.32, 0.38],
                    [0.25, 0.33, 0.45],
                    [0.30, 0.38, 0.34],
                    [0.20, 0.22, 0.28],
                ],
            ),
            _ => pick(
                rng,
                &[[0.20, 0.25, 0.30], [0.26, 0.30, 0.34], [0.16, 0.18, 0.20]],
            ),
        };
        let floor_h = rng.range(3.0, 3.6);
        let ground_h = if area == Area::Residential && rng.chance(0.5) {
            floor_h
        } else {
            rng.range(3.8, 4.8)
        };
        let style = BuildingStyle {
            min: DVec3::new(lo.x, lo.y, 0.0),
            max: DVec3::new(hi.x, hi.y, height),
            kind,
            base: materials::rgb(jitter(rng, base, 0.12)),
            trim: materials::rgb(trim),
            glass: materials::rgb(glass),
            roof: DVec3::splat(rng.range(0.25, 0.42)),
            ground_h: ground_h.min(height - 0.7).max(1.0),
            floor_h,
            bay_w: if kind == WallKind::Glass {
                rng.range(1.5, 2.2)
            } else {
                rng.range(2.2, 3.6)
            },
            win_w: rng.range(0.35, 0.65),
            win_h: rng.range(0.4, 0.58),
            door_every: 2 + rng.below(4) as i64,
            seed: rng.next_u64(),
        };
        let idx = self.styles.len() as u32;
        self.styles.push(style);
        self.prims.push(Prim::cuboid(
            DVec3::new(lo.x, lo.y, 0.0),
            DVec3::new(hi.x, hi.y, height),
            Material::Facade(idx),
        ));
        // rooftop plant room / water tank on some buildings
        if height > 8.0 && rng.chance(0.5) {
            let w = (hi - lo) * DVec2::new(rng.range(0.2, 0.4), rng.range(0.2, 0.4));
            let c = lo + (hi - lo) * DVec2::new(rng.range(0.3, 0.7), rng.range(0.3, 0.7));
            self.prims.push(Prim::cuboid(
                DVec3::new(c.x - 0.5 * w.x, c.y - 0.5 * w.y, height),
                DVec3::new(
                    c.x + 0.5 * w.x,
                    c.y + 0.5 * w.y,
                    height + rng.range(1.5, 3.5),
                ),
                Material::Plain {
                    rgb: [0.5, 0.5, 0.48],
                    grain: 0.3,
                },
            ));
        }
        self.footprints.push((lo, hi));
    }

    /// A row of buildings along one side of a road, `setback` metres behind the sidewalk.
    #[allow(clippy::too_many_arguments)]
    fn frontage(
        &mut self,
        rng: &mut Rng,
        road: Road,
        side: f64,
        setback: (f64, f64),
        width: (f64, f64),
        depth: (f64, f64),
        gap: (f64, f64),
        height: (f64, f64),
        area: Area,
    ) {
        let mut s = road.lo + rng.range(0.0, 5.0);
        while s < road.hi {
            let w = rng.range(width.0, width.1);
            let d = rng.range(depth.0, depth.1);
            let c0 = road.hw() + road.sidewalk + 0.25 + rng.range(setback.0, setback.1);
            let a = road.world(s, side * c0);
            let b = road.world(s + w, side * (c0 + d));
            let r = (a.min(b), a.max(b));
            if !self.hits_road(r, 0.2) && !self.hits_building(pad(r, 0.1)) {
                let h = rng.range(height.0, height.1);
                self.building(rng, r.0, r.1, h, area);
            }
            s += w + rng.range(gap.0, gap.1);
        }
    }

    /// Random background buildings inside `bounds` (skyline depth behind the frontage).
    #[allow(clippy::too_many_arguments)]
    fn filler(
        &mut self,
        rng: &mut Rng,
        bounds: (DVec2, DVec2),
        tries: usize,
        size: (f64, f64),
        height: (f64, f64),
        road_margin: f64,
        area: Area,
    ) {
        for _ in 0..tries {
            let c = DVec2::new(
                rng.range(bounds.0.x, bounds.1.x),
                rng.range(bounds.0.y, bounds.1.y),
            );
            let half = DVec2::new(rng.range(size.0, size.1), rng.range(size.0, size.1)) * 0.5;
            let r = (c - half, c + half);
            if !self.hits_road(r, road_margin) && !self.hits_building(pad(r, 1.0)) {
                let h = rng.range(height.0, height.1);
                self.building(rng, r.0, r.1, h, area);
            }
        }
    }

    /// Kerb stones along both edges of every road, cut where other roads cross.
    fn kerbs(&mut self) {
        let roads = self.roads.clone();
        for r in &roads {
            let cuts = r.crossings(&roads);
            for side in [-1.0, 1.0] {
                let mut segs = vec![(r.lo, r.hi)];
                for &(qc, qhw) in &cuts {
                    let (a, b) = (qc - qhw, qc + qhw);
                    segs = segs
                        .into_iter()
                        .flat_map(|(s0, s1)| {
                            let mut v = Vec::new();
                            if a > s0 {
                                v.push((s0, a.min(s1)));
                            }
                            if b < s1 {
                                v.push((b.max(s0), s1));
                            }
                            v
                        })
                        .filter(|(s0, s1)| s1 - s0 > 0.1)
                        .collect();
                }
                for (s0, s1) in segs {
                    let a = r.world(s0, side * r.hw());
                    let b = r.world(s1, side * (r.hw() + 0.2));
                    let (lo, hi) = (a.min(b), a.max(b));
                    self.prims.push(Prim::cuboid(
                        DVec3::new(lo.x, lo.y, 0.0),
                        DVec3::new(hi.x, hi.y, 0.14),
                        Material::Kerb,
                    ));
                }
            }
            if r.raised_median {
                let mut s0 = r.lo;
                let mut pieces = Vec::new();
                let mut sorted = cuts.clone();
                sorted.sort_by(|x, y| x.0.total_cmp(&y.0));
                for (qc, qhw) in sorted {
                    pieces.push((s0, qc - qhw - 6.0));
                    s0 = qc + qhw + 6.0;
                }
                pieces.push((s0, r.hi));
                for (p0, p1) in pieces {
                    if p1 - p0 < 1.0 {
                        continue;
                    }
                    let a = r.world(p0, -r.median);
                    let b = r.world(p1, r.median);
                    self.prims.push(Prim::cuboid(
                        DVec3::new(a.min(b).x, a.min(b).y, 0.0),
                        DVec3::new(a.max(b).x, a.max(b).y, 0.16),
                        Material::Grass,
                    ));
                }
            }
        }
    }

    fn tree(&mut self, rng: &mut Rng, at: DVec2, scale: f64) -> bool {
        let trunk_h = rng.range(2.4, 3.6) * scale;
        let rx = rng.range(1.5, 2.5) * scale;
        let rz = rng.range(1.4, 2.4) * scale;
        let leaf = pick(
            rng,
            &[
                [0.16, 0.30, 0.08],
                [0.12, 0.26, 0.10],
                [0.22, 0.32, 0.10],
                [0.15, 0.24, 0.12],
            ],
        );
        let trunk = Prim::new(
            Shape::CylZ {
                c: at,
                r: rng.range(0.13, 0.2) * scale,
                z0: 0.0,
                z1: trunk_h + 0.5 * rz,
            },
            Material::Bark,
        );
        let canopy = Prim::new(
            Shape::Ellipsoid {
                c: DVec3::new(at.x, at.y, trunk_h + 0.8 * rz),
                r: DVec3::new(rx, rx * rng.range(0.85, 1.15), rz),
            },
            Material::Foliage { rgb: leaf },
        );
        self.item(vec![trunk, canopy])
    }

    /// Lamp post at `at` with the arm reaching toward `toward` (unit, over the road).
    fn lamp(&mut self, at: DVec2, toward: DVec2, h: f64) -> bool {
        let metal = Material::Plain {
            rgb: [0.22, 0.23, 0.25],
            grain: 0.15,
        };
        let pole = Prim::new(
            Shape::CylZ {
                c: at,
                r: 0.09,
                z0: 0.0,
                z1: h,
            },
            metal,
        );
        let end = at + toward * 1.6;
        let a = at.min(end) - DVec2::splat(0.05);
        let b = at.max(end) + DVec2::splat(0.05);
        let arm = Prim::cuboid(
            DVec3::new(a.x, a.y, h - 0.12),
            DVec3::new(b.x, b.y, h),
            metal,
        );
        let hd = DVec2::new(0.3, 0.3) + toward.abs() * 0.1;
        let head = Prim::cuboid(
            DVec3::new(end.x - hd.x, end.y - hd.y, h - 0.3),
            DVec3::new(end.x + hd.x, end.y + hd.y, h - 0.12),
            Material::LampHead,
        );
        self.item(vec![pole, arm, head])
    }

    fn bench(&mut self, rng: &mut Rng, at: DVec2, along: DVec2) -> bool {
        let across = DVec2::new(along.y.abs(), along.x.abs());
        let along = along.abs();
        let wood = Material::Plain {
            rgb: jitter(rng, [0.38, 0.24, 0.12], 0.2),
            grain: 0.35,
        };
        let iron = Material::Plain {
            rgb: [0.12, 0.12, 0.13],
            grain: 0.1,
        };
        let h = along * 0.9 + across * 0.22;
        let seat = Prim::cuboid(
            DVec3::new(at.x - h.x, at.y - h.y, 0.42),
            DVec3::new(at.x + h.x, at.y + h.y, 0.48),
            wood,
        );
        let bk = at + across * 0.2;
        let hb = along * 0.9 + across * 0.03;
        let back = Prim::cuboid(
            DVec3::new(bk.x - hb.x, bk.y - hb.y, 0.55),
            DVec3::new(bk.x + hb.x, bk.y + hb.y, 0.9),
            wood,
        );
        let mut v = vec![seat, back];
        for f in [-0.75, 0.75] {
            let c = at + along * f;
            let hl = along * 0.04 + across * 0.22;
            v.push(Prim::cuboid(
                DVec3::new(c.x - hl.x, c.y - hl.y, 0.0),
                DVec3::new(c.x + hl.x, c.y + hl.y, 0.42),
                iron,
            ));
        }
        self.item(v)
    }

    fn bin(&mut self, rng: &mut Rng, at: DVec2) -> bool {
        let c = pick(
            rng,
            &[[0.10, 0.25, 0.15], [0.25, 0.25, 0.27], [0.45, 0.30, 0.10]],
        );
        self.item(vec![Prim::new(
            Shape::CylZ {
                c: at,
                r: 0.28,
                z0: 0.0,
                z1: 0.95,
            },
            Material::Plain { rgb: c, grain: 0.2 },
        )])
    }

    fn sign(&mut self, rng: &mut Rng, at: DVec2, face_along_x: bool) -> bool {
        let c = pick(
            rng,
            &[
                [0.10, 0.25, 0.65],
                [0.75, 0.10, 0.08],
                [0.85, 0.85, 0.85],
                [0.85, 0.65, 0.05],
            ],
        );
        let pole = Prim::new(
            Shape::CylZ {
                c: at,
                r: 0.04,
                z0: 0.0,
                z1: 2.9,
            },
            Material::Plain {
                rgb: [0.5, 0.5, 0.52],
                grain: 0.1,
            },
        );
        let h = if face_along_x {
            DVec2::new(0.03, 0.32)
        } else {
            DVec2::new(0.32, 0.03)
        };
        let plate = Prim::cuboid(
            DVec3::new(at.x - h.x, at.y - h.y, 2.2),
            DVec3::new(at.x + h.x, at.y + h.y, 2.85),
            Material::Plain {
                rgb: c,
                grain: 0.05,
            },
        );
        self.item(vec![pole, plate])
    }

    fn hedge(&mut self, lo: DVec2, hi: DVec2, h: f64) -> bool {
        self.item(vec![Prim::cuboid(
            DVec3::new(lo.x, lo.y, 0.0),
            DVec3::new(hi.x, hi.y, h),
            Material::Foliage {
                rgb: [0.12, 0.25, 0.08],
            },
        )])
    }

    /// Planted hedges just outside one sidewalk, between building frontages.
    fn hedges_along(&mut self, rng: &mut Rng, road: Road, side: f64, every: (f64, f64)) {
        let mut s = road.lo + rng.range(0.0, every.1);
        while s < road.hi {
            let len = rng.range(3.0, 8.0);
            let c0 = road.hw() + road.sidewalk + rng.range(0.2, 0.6);
            let a = road.world(s, side * c0);
            let b = road.world(s + len, side * (c0 + rng.range(0.6, 1.0)));
            let r = (a.min(b), a.max(b));
            if !self.hits_road(r, 0.1) && !self.hits_building(pad(r, 0.3)) {
                let h = rng.range(0.7, 1.3);
                self.hedge(r.0, r.1, h);
            }
            s += len + rng.range(every.0, every.1);
        }
    }

    /// Signal pole at a corner; the head shows green for roads along `green_axis_x`.
    fn signal(&mut self, at: DVec2, facing_x: bool, green: bool) -> bool {
        let metal = Material::Plain {
            rgb: [0.20, 0.20, 0.21],
            grain: 0.1,
        };
        let pole = Prim::new(
            Shape::CylZ {
                c: at,
                r: 0.1,
                z0: 0.0,
                z1: 4.2,
            },
            metal,
        );
        let h = if facing_x {
            DVec2::new(0.15, 0.2)
        } else {
            DVec2::new(0.2, 0.15)
        };
        let head = Prim::cuboid(
            DVec3::new(at.x - h.x, at.y - h.y, 3.2),
            DVec3::new(at.x + h.x, at.y + h.y, 4.1),
            Material::Signal { green, z0: 3.2 },
        );
        self.item(vec![pole, head])
    }

    /// Furniture along one sidewalk: trees, lamps, benches, bins and signs, skipping the
    /// mouths of crossing roads.
    #[allow(clippy::too_many_arguments)]
    fn furnish(
        &mut self,
        rng: &mut Rng,
        road: Road,
        side: f64,
        tree_every: Option<f64>,
        lamp_every: f64,
        misc_every: f64,
    ) {
        let roads = self.roads.clone();
        let cuts = road.crossings(&roads);
        let near_cut = |s: f64, m: f64| {
            cuts.iter()
                .any(|&(qc, qhw)| (s - qc).abs() < qhw + road.sidewalk + m)
        };
        let kerb_c = road.hw() + 0.2;
        let toward_road = {
            let a = road.world(0.0, side * 1.0) - road.world(0.0, 0.0);
            -a
        };
        if let Some(step) = tree_every {
            let mut s = road.lo + rng.range(0.0, step);
            while s < road.hi {
                if !near_cut(s, 2.5) {
                    let c = side * (kerb_c + 0.9);
                    self.tree(rng, road.world(s, c), 1.0);
                }
                s += step * rng.range(0.8, 1.2);
            }
        }
        let mut s = road.lo + rng.range(0.0, lamp_every);
        while s < road.hi {
            if !near_cut(s, 1.0) {
                self.lamp(
                    road.world(s, side * (kerb_c + 0.35)),
                    toward_road,
                    rng.range(6.5, 8.0),
                );
            }
            s += lamp_every;
        }
        let mut s = road.lo + rng.range(0.0, misc_every);
        while s < road.hi {
            if !near_cut(s, 1.5) {
                let outer = side * (road.hw() + road.sidewalk - 0.45);
                match rng.below(4) {
                    0 => {
                        self.bench(rng, road.world(s, outer), road.dir());
                    }
                    1 => {
                        self.bin(rng, road.world(s, side * (kerb_c + 0.5)));
                    }
                    2 => {
                        self.sign(rng, road.world(s, side * (kerb_c + 0.3)), !road.axis_x);
                    }
                    _ => {
                        self.bin(rng, road.world(s, outer));
                    }
                }
            }
            s += misc_every * rng.range(0.6, 1.4);
        }
    }
}

/// Traffic in one lane: vehicles spaced along [lo, hi], wrapping, placed so no vehicle
/// wraps during the clip (no pop-in inside the rendered second).
#[allow(clippy::too_many_arguments)]
fn lane_traffic(
    rng: &mut Rng,
    road: &Road,
    lane: usize,
    forward: bool,
    range: (f64, f64),
    speed: f64,
    gap: (f64, f64),
    clip_s: f64,
    truck_p: f64,
    out: &mut Vec<Agent>,
) {
    let c = road.lane_c(lane, forward);
    let len_total = range.1 - range.0;
    let travel = speed * clip_s;
    let mut s = rng.range(0.0, gap.1);
    while s < len_total - travel - 12.0 {
        let truck = rng.chance(truck_p);
        let (length, width, body_h, height, cabin_frac, cabin_shift) = if truck {
            (rng.range(7.5, 10.0), 2.4, 2.8, 3.3, 0.25, -0.36)
        } else if rng.chance(0.2) {
            (rng.range(4.8, 5.4), 2.0, 1.1, 2.1, 0.62, 0.1)
        } else {
            (
                rng.range(4.0, 4.8),
                1.8,
                0.95,
                1.48,
                rng.range(0.42, 0.55),
                rng.range(0.02, 0.1),
            )
        };
        let paint = pick(rng, &PAINTS);
        let paint = jitter(rng, paint, 0.15);
        // arc length measured in the travel direction from the lane's entry end
        let (start, dir) = if forward {
            (road.world(range.0, c), road.dir())
        } else {
            (road.world(range.1, c), -road.dir())
        };
        out.push(Agent {
            kind: AgentKind::Vehicle {
                length,
                width,
                body_h,
                height,
                cabin_frac,
                cabin_shift,
                paint,
            },
            path: Path {
                start,
                dir,
                length: len_total,
                speed,
                s0: s + 0.5 * length,
                motion: Motion::Wrap,
            },
        });
        s += length + rng.range(gap.0, gap.1);
    }
}

/// Vehicles waiting at a red signal: a queue behind the stop line on an inbound lane.
fn queue(
    rng: &mut Rng,
    road: &Road,
    lane: usize,
    toward_plus: bool,
    stop_s: f64,
    n: usize,
    out: &mut Vec<Agent>,
) {
    // inbound toward +s: lane of +s travel, queue extends to lower s
    let c = road.lane_c(lane, toward_plus);
    let mut s = stop_s;
    for _ in 0..n {
        let length = rng.range(4.0, 4.8);
        let centre = if toward_plus {
            s - 0.5 * length
        } else {
            s + 0.5 * length
        };
        let paint = pick(rng, &PAINTS);
        let paint = jitter(rng, paint, 0.15);
        out.push(Agent {
            kind: AgentKind::Vehicle {
                length,
                width: 1.8,
                body_h: 0.95,
                height: 1.48,
                cabin_frac: 0.5,
                cabin_shift: 0.05,
                paint,
            },
            path: Path {
                start: road.world(centre, c),
                dir: if toward_plus { road.dir() } else { -road.dir() },
                length: 1.0,
                speed: 0.0,
                s0: 0.0,
                motion: Motion::Wrap,
            },
        });
        let step = length + rng.range(1.5, 3.0);
        s = if toward_plus { s - step } else { s + step };
    }
}

fn pedestrian(rng: &mut Rng, start: DVec2, dir: DVec2, length: f64) -> Agent {
    let shirt = pick(rng, &CLOTHES);
    let shirt = jitter(rng, shirt, 0.2);
    let trousers = pick(rng, &CLOTHES);
    let trousers = jitter(rng, trousers, 0.2);
    Agent {
        kind: AgentKind::Pedestrian {
            height: rng.range(1.6, 1.86),
            shirt,
            trousers,
            skin: pick(rng, &SKINS),
        },
        path: Path {
            start,
            dir,
            length,
            speed: rng.range(1.15, 1.6),
            s0: rng.range(0.0, 2.0 * length),
            motion: Motion::PingPong,
        },
    }
}

/// Pedestrians pacing along a sidewalk between `c_lo` and `c_hi` (signed c).
fn sidewalk_walkers(
    rng: &mut Rng,
    road: &Road,
    n: usize,
    c_range: (f64, f64),
    s_range: (f64, f64),
    out: &mut Vec<Agent>,
) {
    for _ in 0..n {
        let len = rng.range(8.0, 30.0);
        let s = rng.range(s_range.0, (s_range.1 - len).max(s_range.0 + 0.1));
        let c = rng.range(c_range.0, c_range.1);
        out.push(pedestrian(rng, road.world(s, c), road.dir(), len));
    }
}

/// Builds the layout of an area preset for the given parameters.
pub(crate) fn build(params: &SceneParams) -> Layout {
    let root = Rng::new(params.seed ^ (params.area as u64).wrapping_mul(0x5851_F42D_4C95_7F2D));
    let mut rng = root.fork(1);
    let n = params.locations.max(1);
    let x_first = -0.5 * (n - 1) as f64 * params.spacing_m;
    let x_last = -x_first;
    let clip_s = params.frames as f64 / params.fps.max(1e-9);

    // main road and cross roads per area
    let (roads, cam_c, base, tint, horizon) = match params.area {
        Area::Intersection => {
            let ext = 115.0f64.max(x_last + 80.0);
            let main = Road {
                axis_x: true,
                centre: 0.0,
                lo: -ext,
                hi: ext,
                lanes: 2,
                lane_w: 3.3,
                median: 0.15,
                raised_median: false,
                sidewalk: 5.0,
                crosswalks: true,
            };
            let xc = x_last + rng.range(16.0, 20.0) + 6.75;
            let cross = Road {
                axis_x: false,
                centre: xc,
                lo: -ext,
                hi: ext,
                lanes: 2,
                lane_w: 3.15,
                median: 0.15,
                raised_median: false,
                sidewalk: 4.5,
                crosswalks: true,
            };
            let back = Road {
                axis_x: false,
                centre: x_first - rng.range(55.0, 70.0),
                lo: -ext,
                hi: ext,
                lanes: 1,
                lane_w: 3.2,
                median: 0.0,
                raised_median: false,
                sidewalk: 3.0,
                crosswalks: false,
            };
            (
                vec![main, cross, back],
                main.hw() + 2.0,
                Base::Plaza,
                DVec3::new(0.52, 0.50, 0.47),
                (600.0, 6.0, 35.0),
            )
        }
        Area::Residential => {
            let ext = 170.0f64.max(x_last + 90.0);
            let main = Road {
                axis_x: true,
                centre: 0.0,
                lo: -ext,
                hi: ext,
                lanes: 1,
                lane_w: 3.0,
                median: 0.0,
                raised_median: false,
                sidewalk: 2.6,
                crosswalks: false,
            };
            let mut roads = vec![main];
            let mut x = x_last + rng.range(25.0, 40.0);
            while x < ext {
                roads.push(Road {
                    axis_x: false,
                    centre: x,
                    crosswalks: true,
                    ..main
                });
                x += rng.range(60.0, 90.0);
            }
            let mut x = x_first - rng.range(35.0, 55.0);
            while x > -ext {
                roads.push(Road {
                    axis_x: false,
                    centre: x,
                    crosswalks: true,
                    ..main
                });
                x -= rng.range(60.0, 90.0);
            }
            // parallel street behind the blocks on both sides
            for y in [rng.range(45.0, 60.0), -rng.range(45.0, 60.0)] {
                roads.push(Road { centre: y, ..main });
            }
            (
                roads,
                main.hw() + 1.0,
                Base::Courtyard,
                DVec3::new(0.50, 0.49, 0.48),
                (600.0, 20.0, 60.0),
            )
        }
        Area::Arterial => {
            let ext = 260.0f64.max(x_last + 120.0);
            let main = Road {
                axis_x: true,
                centre: 0.0,
                lo: -ext,
                hi: ext,
                lanes: 2,
                lane_w: 3.6,
                median: 1.6,
                raised_median: true,
                sidewalk: 3.2,
                crosswalks: false,
            };
            let side = Road {
                axis_x: false,
                centre: x_last + rng.range(35.0, 50.0),
                lo: 0.0,
                hi: ext,
                lanes: 1,
                lane_w: 3.5,
                median: 0.0,
                raised_median: false,
                sidewalk: 2.0,
                crosswalks: false,
            };
            (
                vec![main, side],
                main.hw() + 1.5,
                Base::Grass,
                DVec3::new(0.55, 0.54, 0.52),
                (900.0, 4.0, 30.0),
            )
        }
    };
    let main = roads[0];
    let street = vec![DVec2::new(x_first, cam_c), DVec2::new(x_last, cam_c)];
    let corridor = (
        DVec2::new(x_first - 1.5, cam_c - 1.3),
        DVec2::new(x_last + 1.5, cam_c + 1.3),
    );
    let mut b = Builder {
        prims: Vec::new(),
        styles: Vec::new(),
        footprints: Vec::new(),
        corridor,
        roads: roads.clone(),
    };
    let area = params.area;
    let ext = main.hi;
    let mut brng = root.fork(2);
    match area {
        Area::Intersection => {
            for r in roads.iter() {
                for side in [-1.0, 1.0] {
                    b.frontage(
                        &mut brng,
                        *r,
                        side,
                        (0.0, 1.5),
                        (10.0, 24.0),
                        (12.0, 22.0),
                        (0.0, 3.0),
                        (10.0, 34.0),
                        area,
                    );
                    b.frontage(
                        &mut brng,
                        *r,
                        side,
                        (24.0, 30.0),
                        (12.0, 26.0),
                        (12.0, 22.0),
                        (0.0, 5.0),
                        (14.0, 45.0),
                        area,
                    );
                }
            }
            b.filler(
                &mut brng,
                (DVec2::splat(-ext), DVec2::splat(ext)),
                150,
                (12.0, 28.0),
                (12.0, 50.0),
                2.0,
                area,
            );
        }
        Area::Residential => {
            for r in roads.iter() {
                for side in [-1.0, 1.0] {
                    b.frontage(
                        &mut brng,
                        *r,
                        side,
                        (0.0, 0.3),
                        (12.0, 30.0),
                        (14.0, 20.0),
                        (0.0, 1.5),
                        (18.0, 80.0),
                        area,
                    );
                }
            }
            b.filler(
                &mut brng,
                (DVec2::splat(-ext), DVec2::splat(ext)),
                200,
                (14.0, 30.0),
                (20.0, 90.0),
                1.0,
                area,
            );
        }
        Area::Arterial => {
            for r in roads.iter() {
                for side in [-1.0, 1.0] {
                    b.frontage(
                        &mut brng,
                        *r,
                        side,
                        (14.0, 45.0),
                        (14.0, 40.0),
                        (12.0, 30.0),
                        (12.0, 45.0),
                        (4.0, 10.0),
                        area,
                    );
                }
            }
            b.filler(
                &mut brng,
                (DVec2::splat(-ext), DVec2::splat(ext)),
                60,
                (15.0, 40.0),
                (4.0, 12.0),
                20.0,
                area,
            );
        }
    }
    b.kerbs();
    let mut frng = root.fork(3);
    for r in roads.iter() {
        for side in [-1.0, 1.0] {
            match area {
                Area::Intersection => b.furnish(&mut frng, *r, side, Some(10.0), 24.0, 9.0),
                Area::Residential => {
                    let trees = if side < 0.0 { Some(12.0) } else { None };
                    b.furnish(&mut frng, *r, side, trees, 28.0, 14.0)
                }
                Area::Arterial => b.furnish(&mut frng, *r, side, None, 35.0, 30.0),
            }
        }
    }
    if area != Area::Arterial {
        for r in roads.iter() {
            for side in [-1.0, 1.0] {
                b.hedges_along(&mut frng, *r, side, (6.0, 25.0));
            }
        }
    }
    if area == Area::Arterial {
        // verge trees in rows beyond the sidewalks, lamps on the median, hedges at lots
        for side in [-1.0, 1.0] {
            let mut s = main.lo + frng.range(0.0, 14.0);
            while s < main.hi {
                let c = side * (main.hw() + main.sidewalk + frng.range(2.5, 5.0));
                let p = main.world(s, c);
                let fp = (p - DVec2::splat(2.5), p + DVec2::splat(2.5));
                if !b.hits_building(fp)
                    && !roads[1..]
                        .iter()
                        .any(|q| overlaps(fp, pad(q.rect(q.hw() + q.sidewalk), 0.5)))
                {
                    let sc = frng.range(1.0, 1.5);
                    b.tree(&mut frng, p, sc);
                }
                s += frng.range(10.0, 22.0);
            }
        }
        let mut s = main.lo + 10.0;
        while s < main.hi {
            let near = roads[1..]
                .iter()
                .any(|q| (s - q.centre).abs() < q.hw() + 8.0);
            if !near {
                b.lamp(main.world(s, 0.0), DVec2::Y, 9.0);
                b.lamp(main.world(s, 0.0), -DVec2::Y, 9.0);
            }
            s += 40.0;
        }
        let fps: Vec<(DVec2, DVec2)> = b.footprints.clone();
        for (lo, hi) in fps.iter().step_by(2) {
            let y = if lo.y > 0.0 { lo.y - 2.0 } else { hi.y + 1.2 };
            b.hedge(
                DVec2::new(lo.x, y),
                DVec2::new(hi.x, y + 0.8),
                frng.range(0.8, 1.4),
            );
        }
    }
    if area == Area::Intersection {
        // signals at the four corners of the main junction; main road has green
        let cross = roads[1];
        for (sx, sy) in [(-1.0, -1.0), (-1.0, 1.0), (1.0, -1.0), (1.0, 1.0)] {
            let at = DVec2::new(
                cross.centre + sx * (cross.hw() + 0.5),
                sy * (main.hw() + 0.5),
            );
            b.signal(at, true, true);
            let at2 = DVec2::new(
                cross.centre + sx * (cross.hw() + 0.9),
                sy * (main.hw() + 0.9),
            );
            b.signal(at2, false, false);
        }
    }

    // agents
    let mut arng = root.fork(4);
    let mut agents = Vec::new();
    let cam_side_walk = (cam_c + 1.6, main.hw() + main.sidewalk - 0.35);
    match area {
        Area::Intersection => {
            let cross = roads[1];
            for lane in 0..main.lanes {
                for fwd in [true, false] {
                    let v = arng.range(7.0, 12.0);
                    lane_traffic(
                        &mut arng,
                        &main,
                        lane,
                        fwd,
                        (main.lo, main.hi),
                        v,
                        (5.0, 22.0),
                        clip_s,
                        0.08,
                        &mut agents,
                    );
                }
            }
            // cross road: outbound traffic leaves the junction, inbound waits at red
            let mouth = main.hw() + 5.5;
            for lane in 0..cross.lanes {
                let v = arng.range(5.0, 9.0);
                lane_traffic(
                    &mut arng,
                    &cross,
                    lane,
                    true,
                    (mouth, cross.hi),
                    v,
                    (6.0, 25.0),
                    clip_s,
                    0.1,
                    &mut agents,
                );
                let v = arng.range(5.0, 9.0);
                lane_traffic(
                    &mut arng,
                    &cross,
                    lane,
                    false,
                    (cross.lo, -mouth),
                    v,
                    (6.0, 25.0),
                    clip_s,
                    0.1,
                    &mut agents,
                );
                let n = 2 + arng.below(3);
                queue(
                    &mut arng,
                    &cross,
                    lane,
                    true,
                    -(main.hw() + 5.0),
                    n,
                    &mut agents,
                );
                let n = 2 + arng.below(3);
                queue(
                    &mut arng,
                    &cross,
                    lane,
                    false,
                    main.hw() + 5.0,
                    n,
                    &mut agents,
                );
            }
            // sidewalks
            sidewalk_walkers(
                &mut arng,
                &main,
                6,
                cam_side_walk,
                (main.lo * 0.6, main.hi * 0.6),
                &mut agents,
            );
            sidewalk_walkers(
                &mut arng,
                &main,
                10,
                (-(main.hw() + main.sidewalk - 0.4), -(main.hw() + 0.6)),
                (main.lo * 0.6, main.hi * 0.6),
                &mut agents,
            );
            for side in [-1.0, 1.0] {
                let (a, bb) = (cross.hw() + 0.6, cross.hw() + cross.sidewalk - 0.4);
                let cr = if side > 0.0 { (a, bb) } else { (-bb, -a) };
                sidewalk_walkers(
                    &mut arng,
                    &cross,
                    5,
                    cr,
                    (cross.lo * 0.5, cross.hi * 0.5),
                    &mut agents,
                );
            }
            // people on the crosswalks over the cross road (its walk signal is green)
            for side in [-1.0, 1.0] {
                for _ in 0..3 {
                    let s = side * (main.hw() + arng.range(1.2, 3.9));
                    let start = cross.world(s, -(cross.hw() + 0.3));
                    let dir = cross.world(s, 1.0) - cross.world(s, 0.0);
                    agents.push(pedestrian(&mut arng, start, dir, 2.0 * cross.hw() + 0.6));
                }
            }
        }
        Area::Residential => {
            for fwd in [true, false] {
                let v = arng.range(6.0, 9.0);
                lane_traffic(
                    &mut arng,
                    &main,
                    0,
                    fwd,
                    (main.lo, main.hi),
                    v,
                    (15.0, 60.0),
                    clip_s,
                    0.05,
                    &mut agents,
                );
            }
            for r in roads.iter().skip(1).take(2) {
                let v = arng.range(5.0, 8.0);
                let fwd = arng.chance(0.5);
                lane_traffic(
                    &mut arng,
                    r,
                    0,
                    fwd,
                    (main.hw() + 6.0, r.hi),
                    v,
                    (20.0, 60.0),
                    clip_s,
                    0.0,
                    &mut agents,
                );
            }
            sidewalk_walkers(
                &mut arng,
                &main,
                3,
                (cam_c + 1.1, main.hw() + main.sidewalk - 0.3),
                (main.lo * 0.5, main.hi * 0.5),
                &mut agents,
            );
            sidewalk_walkers(
                &mut arng,
                &main,
                7,
                (-(main.hw() + main.sidewalk - 0.4), -(main.hw() + 0.5)),
                (main.lo * 0.5, main.hi * 0.5),
                &mut agents,
            );
        }
        Area::Arterial => {
            for lane in 0..main.lanes {
                for fwd in [true, false] {
                    let v = arng.range(10.5, 12.0);
                    lane_traffic(
                        &mut arng,
                        &main,
                        lane,
                        fwd,
                        (main.lo, main.hi),
                        v,
                        (15.0, 50.0),
                        clip_s,
                        0.2,
                        &mut agents,
                    );
                }
            }
            let side = roads[1];
            let v = arng.range(7.0, 10.0);
            lane_traffic(
                &mut arng,
                &side,
                0,
                true,
                (main.hw() + 6.0, side.hi),
                v,
                (25.0, 60.0),
                clip_s,
                0.1,
                &mut agents,
            );
            sidewalk_walkers(
                &mut arng,
                &main,
                2,
                cam_side_walk,
                (main.lo * 0.3, main.hi * 0.3),
                &mut agents,
            );
            sidewalk_walkers(
                &mut arng,
                &main,
                2,
                (-(main.hw() + main.sidewalk - 0.4), -(main.hw() + 0.6)),
                (main.lo * 0.3, main.hi * 0.3),
                &mut agents,
            );
        }
    }

    // sun: a random horizontal heading (normalised, no trig) and elevation sin in [0.5, 0.8]
    let mut srng = root.fork(5);
    let h = loop {
        let v = DVec2::new(srng.range(-1.0, 1.0), srng.range(-1.0, 1.0));
        let l = v.length();
        if l > 0.2 && l <= 1.0 {
            break v / l;
        }
    };
    let se = srng.range(0.5, 0.8);
    let ce = (1.0 - se * se).sqrt();
    let sun = DVec3::new(h.x * ce, h.y * ce, se);

    Layout {
        crossings: roads.iter().map(|r| r.crossings(&roads)).collect(),
        roads,
        base,
        prims: b.prims,
        styles: b.styles,
        agents,
        street,
        centre: DVec2::ZERO,
        horizon_r: horizon.0,
        horizon_base: horizon.1,
        horizon_amp: horizon.2,
        sun,
        seed: params.seed,
        pave_tint: tint,
    }
}
