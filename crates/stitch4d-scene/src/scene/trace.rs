//! Ray casting: analytic primitives (axis-aligned boxes, vertical cylinders, ellipsoids),
//! the uniform 2D grid over the ground plane that accelerates them, and the per-frame
//! `Frame` that holds the static grid plus a grid of the dynamic agents at one time.
//!
//! Grid traversal is the 3D-DDA of Amanatides & Woo (1987, "A Fast Voxel Traversal
//! Algorithm for Ray Tracing") restricted to x/y, with a per-cell height bound so rays
//! that pass above everything in a cell skip its objects.

use super::materials::{self, Material, HAZE};
use super::{Hit, Surface, SKY_DEPTH};
use glam::{DVec2, DVec3};

/// Rays start this far off a surface (shadow rays) to avoid self-intersection.
const EPS: f64 = 1e-6;

/// An analytic shape.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) enum Shape {
    Box {
        min: DVec3,
        max: DVec3,
    },
    /// Vertical cylinder with caps.
    CylZ {
        c: DVec2,
        r: f64,
        z0: f64,
        z1: f64,
    },
    /// Axis-aligned ellipsoid with centre `c` and radii `r`.
    Ellipsoid {
        c: DVec3,
        r: DVec3,
    },
}

/// A shape with its material and bounding box.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Prim {
    pub shape: Shape,
    pub mat: Material,
    pub lo: DVec3,
    pub hi: DVec3,
}

impl Prim {
    pub fn new(shape: Shape, mat: Material) -> Prim {
        let (lo, hi) = match shape {
            Shape::Box { min, max } => (min, max),
            Shape::CylZ { c, r, z0, z1 } => (
                DVec3::new(c.x - r, c.y - r, z0),
                DVec3::new(c.x + r, c.y + r, z1),
            ),
            Shape::Ellipsoid { c, r } => (c - r, c + r),
        };
        Prim { shape, mat, lo, hi }
    }

    pub fn cuboid(min: DVec3, max: DVec3, mat: Material) -> Prim {
        Prim::new(Shape::Box { min, max }, mat)
    }

    /// Nearest intersection with t in (EPS, tmax): distance and outward unit normal.
    #[inline]
    pub fn intersect(&self, o: DVec3, d: DVec3, inv: DVec3, tmax: f64) -> Option<(f64, DVec3)> {
        match self.shape {
            Shape::Box { min, max } => {
                let t1 = (min - o) * inv;
                let t2 = (max - o) * inv;
                let tn = t1.min(t2);
                let tf = t1.max(t2);
                let t_near = tn.x.max(tn.y).max(tn.z);
                let t_far = tf.x.min(tf.y).min(tf.z);
                if t_near > t_far || t_near <= EPS || t_near >= tmax {
                    return None;
                }
                let n = if t_near == tn.x {
                    DVec3::new(-d.x.signum(), 0.0, 0.0)
                } else if t_near == tn.y {
                    DVec3::new(0.0, -d.y.signum(), 0.0)
                } else {
                    DVec3::new(0.0, 0.0, -d.z.signum())
                };
                Some((t_near, n))
            }
            Shape::CylZ { c, r, z0, z1 } => {
                if !slab_hit(self.lo, self.hi, o, inv, tmax) {
                    return None;
                }
                let mut best: Option<(f64, DVec3)> = None;
                let ox = o.x - c.x;
                let oy = o.y - c.y;
                let a = d.x * d.x + d.y * d.y;
                if a > 1e-18 {
                    let b = ox * d.x + oy * d.y;
                    let cc = ox * ox + oy * oy - r * r;
                    let disc = b * b - a * cc;
                    if disc >= 0.0 {
                        let t = (-b - disc.sqrt()) / a;
                        if t > EPS && t < tmax {
                            let z = o.z + d.z * t;
                            if z >= z0 && z <= z1 {
                                let n = DVec3::new(ox + d.x * t, oy + d.y * t, 0.0) / r;
                                best = Some((t, n));
                            }
                        }
                    }
                }
                // caps
                if d.z.abs() > 1e-12 {
                    for (zc, nz) in [(z1, 1.0), (z0, -1.0)] {
                        let t = (zc - o.z) / d.z;
                        if t > EPS && t < best.map_or(tmax, |b| b.0) {
                            let x = ox + d.x * t;
                            let y = oy + d.y * t;
                            if x * x + y * y <= r * r && d.z * nz < 0.0 {
                                best = Some((t, DVec3::new(0.0, 0.0, nz)));
                            }
                        }
                    }
                }
                best
            }
            Shape::Ellipsoid { c, r } => {
                if !slab_hit(self.lo, self.hi, o, inv, tmax) {
                    return None;
                }
                let oc = (o - c) / r;
                let dd = d / r;
                let a = dd.dot(dd);
                let b = oc.dot(dd);
                let cc = oc.dot(oc) - 1.0;
                let disc = b * b - a * cc;
                if disc < 0.0 {
                    return None;
                }
                let t = (-b - disc.sqrt()) / a;
                if t <= EPS || t >= tmax {
                    return None;
                }
                let p = o + d * t - c;
                let n = (p / (r * r)).normalize();
                Some((t, n))
            }
        }
    }
}

/// Does the ray's (0, tmax) interval meet the box?
#[inline]
fn slab_hit(lo: DVec3, hi: DVec3, o: DVec3, inv: DVec3, tmax: f64) -> bool {
    let t1 = (lo - o) * inv;
    let t2 = (hi - o) * inv;
    let tn = t1.min(t2);
    let tf = t1.max(t2);
    let t_near = tn.x.max(tn.y).max(tn.z).max(0.0);
    let t_far = tf.x.min(tf.y).min(tf.z).min(tmax);
    t_near <= t_far
}

/// Reciprocal direction with zero components nudged so slabs stay finite-or-infinite but
/// never NaN.
#[inline]
pub(crate) fn safe_inv(d: DVec3) -> DVec3 {
    let f = |v: f64| {
        if v.abs() < 1e-15 {
            1.0 / 1e-15_f64.copysign(v)
        } else {
            1.0 / v
        }
    };
    DVec3::new(f(d.x), f(d.y), f(d.z))
}

/// Grid placement shared by the static and the dynamic grid of a scene.
#[derive(Clone, Copy, Debug)]
pub(crate) struct GridDims {
    pub origin: DVec2,
    pub cell: f64,
    pub nx: usize,
    pub ny: usize,
}

/// A uniform 2D grid of primitive indices in compressed-row form.
#[derive(Clone, Debug)]
pub(crate) struct Grid {
    offsets: Vec<u32>,
    pub items: Vec<u32>,
    /// Highest top of any primitive in the cell (−∞ for empty cells).
    pub zmax: Vec<f64>,
    pub top: f64,
}

impl Grid {
    pub fn build(prims: &[Prim], g: &GridDims) -> Grid {
        let ncell = g.nx * g.ny;
        let mut counts = vec![0u32; ncell + 1];
        let mut zmax = vec![f64::NEG_INFINITY; ncell];
        let range = |p: &Prim| {
            let cx = |x: f64| (((x - g.origin.x) / g.cell).floor().max(0.0) as usize).min(g.nx - 1);
            let cy = |y: f64| (((y - g.origin.y) / g.cell).floor().max(0.0) as usize).min(g.ny - 1);
            (cx(p.lo.x), cx(p.hi.x), cy(p.lo.y), cy(p.hi.y))
        };
        for p in prims {
            let (x0, x1, y0, y1) = range(p);
            for iy in y0..=y1 {
                for ix in x0..=x1 {
                    counts[iy * g.nx + ix + 1] += 1;
                }
            }
        }
        for i in 0..ncell {
            counts[i + 1] += counts[i];
        }
        let mut fill = counts.clone();
        let mut items = vec![0u32; counts[ncell] as usize];
        let mut top = 0.0f64;
        for (k, p) in prims.iter().enumerate() {
            let (x0, x1, y0, y1) = range(p);
            top = top.max(p.hi.z);
            for iy in y0..=y1 {
                for ix in x0..=x1 {
                    let c = iy * g.nx + ix;
                    items[fill[c] as usize] = k as u32;
                    fill[c] += 1;
                    zmax[c] = zmax[c].max(p.hi.z);
                }
            }
        }
        Grid {
            offsets: counts,
            items,
            zmax,
            top,
        }
    }

    #[inline]
    fn cell_items(&self, c: usize) -> &[u32] {
        &self.items[self.offsets[c] as usize..self.offsets[c + 1] as usize]
    }
}

/// Side of a traversal block, in cells.
pub(crate) const BLOCK: usize = 8;

/// State of a 2D DDA (Amanatides & Woo) over a grid of square cells.
struct Dda {
    ix: i64,
    iy: i64,
    step_x: i64,
    step_y: i64,
    tmx: f64,
    tmy: f64,
    dtx: f64,
    dty: f64,
    xr: (i64, i64),
    yr: (i64, i64),
}

impl Dda {
    /// Starts at the cell containing o + d·t, clamped to the index ranges [lo, hi).
    #[allow(clippy::too_many_arguments)]
    fn new(
        o: DVec3,
        d: DVec3,
        inv: DVec3,
        t: f64,
        origin: DVec2,
        cell: f64,
        xr: (usize, usize),
        yr: (usize, usize),
    ) -> Dda {
        let p = o + d * t;
        let xr = (xr.0 as i64, xr.1 as i64);
        let yr = (yr.0 as i64, yr.1 as i64);
        let inv_cell = 1.0 / cell;
        let ix = materials::ifloor((p.x - origin.x) * inv_cell)
            .0
            .clamp(xr.0, xr.1 - 1);
        let iy = materials::ifloor((p.y - origin.y) * inv_cell)
            .0
            .clamp(yr.0, yr.1 - 1);
        let step_x: i64 = if d.x >= 0.0 { 1 } else { -1 };
        let step_y: i64 = if d.y >= 0.0 { 1 } else { -1 };
        let (tmx, dtx) = if d.x.abs() < 1e-15 {
            (f64::INFINITY, f64::INFINITY)
        } else {
            let bx = origin.x + (ix + i64::from(step_x > 0)) as f64 * cell;
            ((bx - o.x) * inv.x, cell * inv.x.abs())
        };
        let (tmy, dty) = if d.y.abs() < 1e-15 {
            (f64::INFINITY, f64::INFINITY)
        } else {
            let by = origin.y + (iy + i64::from(step_y > 0)) as f64 * cell;
            ((by - o.y) * inv.y, cell * inv.y.abs())
        };
        Dda {
            ix,
            iy,
            step_x,
            step_y,
            tmx,
            tmy,
            dtx,
            dty,
            xr,
            yr,
        }
    }

    #[inline]
    fn t_exit(&self) -> f64 {
        self.tmx.min(self.tmy)
    }

    /// Steps to the next cell; false when leaving the index range.
    #[inline]
    fn advance(&mut self) -> bool {
        if self.tmx < self.tmy {
            self.ix += self.step_x;
            self.tmx += self.dtx;
            self.ix >= self.xr.0 && self.ix < self.xr.1
        } else {
            self.iy += self.step_y;
            self.tmy += self.dty;
            self.iy >= self.yr.0 && self.iy < self.yr.1
        }
    }
}

/// Which primitive list a hit came from.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) enum PrimRef {
    Static(u32),
    Dynamic(u32),
}

/// What the closest-hit query found among the primitives.
pub(crate) struct ObjHit {
    pub t: f64,
    pub n: DVec3,
    pub prim: PrimRef,
}

/// Marks a dynamic primitive's index in the merged per-frame cell lists.
const DYN_BIT: u32 = 1 << 31;

/// One grid cell of a frame: its slice of `Frame::items` and the highest top in it.
#[derive(Clone, Copy, Debug)]
struct Cell {
    start: u32,
    end: u32,
    zmax: f64,
}

/// Everything needed to trace rays at one time: static world plus agents at time t, in
/// one merged cell table (static items, then dynamic items tagged with `DYN_BIT`).
pub(crate) struct Frame<'a> {
    pub scene: &'a super::Scene,
    pub dyn_prims: Vec<Prim>,
    cells: Vec<Cell>,
    items: Vec<u32>,
    top: f64,
    /// Highest primitive top per block of `BLOCK`×`BLOCK` cells (static and dynamic).
    block_zmax: Vec<f64>,
    bnx: usize,
    bny: usize,
}

impl<'a> Frame<'a> {
    pub fn new(scene: &'a super::Scene, t: f64) -> Frame<'a> {
        let mut dyn_prims = Vec::new();
        for a in &scene.layout.agents {
            a.prims_at(t, &mut dyn_prims);
        }
        let dyn_grid = Grid::build(&dyn_prims, &scene.dims);
        let sg = &scene.static_grid;
        let top = sg.top.max(dyn_grid.top);
        let g = &scene.dims;
        let ncell = g.nx * g.ny;
        let mut cells = Vec::with_capacity(ncell);
        let mut items = Vec::with_capacity(sg.items.len() + dyn_grid.items.len());
        for c in 0..ncell {
            let start = items.len() as u32;
            items.extend_from_slice(sg.cell_items(c));
            items.extend(dyn_grid.cell_items(c).iter().map(|k| k | DYN_BIT));
            cells.push(Cell {
                start,
                end: items.len() as u32,
                zmax: sg.zmax[c].max(dyn_grid.zmax[c]),
            });
        }
        let bnx = g.nx.div_ceil(BLOCK);
        let bny = g.ny.div_ceil(BLOCK);
        let mut block_zmax = vec![f64::NEG_INFINITY; bnx * bny];
        for iy in 0..g.ny {
            for ix in 0..g.nx {
                let b = (iy / BLOCK) * bnx + ix / BLOCK;
                block_zmax[b] = block_zmax[b].max(cells[iy * g.nx + ix].zmax);
            }
        }
        Frame {
            scene,
            dyn_prims,
            cells,
            items,
            top,
            block_zmax,
            bnx,
            bny,
        }
    }

    fn prim(&self, r: PrimRef) -> &Prim {
        match r {
            PrimRef::Static(i) => &self.scene.layout.prims[i as usize],
            PrimRef::Dynamic(i) => &self.dyn_prims[i as usize],
        }
    }

    /// Closest primitive hit with t < tmax (or, with `any`, the first one found).
    ///
    /// Two-level traversal: a DDA over blocks of `BLOCK`×`BLOCK` cells skips every block
    /// the ray passes above (sky rays, rays over low areas); a fine DDA visits the cells of
    /// the other blocks, continuing across consecutive visited blocks and restarting only
    /// after a skip. Cells may be visited twice at block seams; that only costs time.
    pub fn intersect(&self, o: DVec3, d: DVec3, tmax: f64, any: bool) -> Option<ObjHit> {
        let g = &self.scene.dims;
        let inv = safe_inv(d);
        // clip to the grid's x/y rectangle and to the height band [0, top]
        let lo = DVec3::new(g.origin.x, g.origin.y, -1.0);
        let hi = DVec3::new(
            g.origin.x + g.nx as f64 * g.cell,
            g.origin.y + g.ny as f64 * g.cell,
            self.top + 1e-6,
        );
        let t1 = (lo - o) * inv;
        let t2 = (hi - o) * inv;
        let tn = t1.min(t2);
        let tf = t1.max(t2);
        let t_start = tn.x.max(tn.y).max(tn.z).max(0.0);
        let t_end = tf.x.min(tf.y).min(tf.z).min(tmax);
        if t_start > t_end {
            return None;
        }
        let bcell = g.cell * BLOCK as f64;
        let (bnx, bny) = (self.bnx, self.bny);
        let mut coarse = Dda::new(o, d, inv, t_start, g.origin, bcell, (0, bnx), (0, bny));
        let mut fine: Option<(Dda, f64)> = None;
        let mut best: Option<ObjHit> = None;
        let mut best_t = tmax;
        let mut tb_enter = t_start;
        loop {
            let tb_exit = coarse.t_exit().min(t_end);
            let b = coarse.iy as usize * bnx + coarse.ix as usize;
            let zlow = (o.z + d.z * tb_enter).min(o.z + d.z * tb_exit);
            if zlow <= self.block_zmax[b] {
                let (mut f, mut t_enter) = match fine.take() {
                    Some(state) => state,
                    None => (
                        Dda::new(o, d, inv, tb_enter, g.origin, g.cell, (0, g.nx), (0, g.ny)),
                        tb_enter,
                    ),
                };
                let mut alive = true;
                while t_enter < tb_exit {
                    let t_exit = f.t_exit().min(t_end);
                    let cell = self.cells[f.iy as usize * g.nx + f.ix as usize];
                    let zl = (o.z + d.z * t_enter).min(o.z + d.z * t_exit);
                    if zl <= cell.zmax {
                        for &k in &self.items[cell.start as usize..cell.end as usize] {
                            let (pr, r) = if k & DYN_BIT == 0 {
                                (&self.scene.layout.prims[k as usize], PrimRef::Static(k))
                            } else {
                                let i = k & !DYN_BIT;
                                (&self.dyn_prims[i as usize], PrimRef::Dynamic(i))
                            };
                            // the ray stays above this primitive inside the cell
                            if zl > pr.hi.z {
                                continue;
                            }
                            if let Some((t, n)) = pr.intersect(o, d, inv, best_t) {
                                best_t = t;
                                best = Some(ObjHit { t, n, prim: r });
                                if any {
                                    return best;
                                }
                            }
                        }
                    }
                    if best_t <= t_exit || t_exit >= t_end {
                        return best;
                    }
                    t_enter = t_exit;
                    if !f.advance() {
                        alive = false;
                        break;
                    }
                }
                if !alive {
                    return best;
                }
                fine = Some((f, t_enter));
            } else {
                fine = None;
            }
            if tb_exit >= t_end || !coarse.advance() {
                return best;
            }
            tb_enter = tb_exit;
        }
    }

    /// Distance to the horizon ring (a cylinder of radius R around the layout centre) from
    /// inside it, along the ray.
    fn ring_t(&self, o: DVec3, d: DVec3) -> f64 {
        let l = &self.scene.layout;
        let ox = o.x - l.centre.x;
        let oy = o.y - l.centre.y;
        let a = d.x * d.x + d.y * d.y;
        if a < 1e-18 {
            return f64::INFINITY;
        }
        let b = ox * d.x + oy * d.y;
        let c = ox * ox + oy * oy - l.horizon_r * l.horizon_r;
        let disc = (b * b - a * c).max(0.0);
        ((-b + disc.sqrt()) / a).max(0.0)
    }

    /// Geometry of the first surface along a ray: distance, normal, what was hit.
    pub fn first_surface(&self, o: DVec3, d: DVec3) -> (f64, DVec3, Surface, Option<PrimRef>) {
        let t_ring = self.ring_t(o, d);
        let t_ground = if d.z < -1e-12 && o.z > 0.0 {
            -o.z / d.z
        } else {
            f64::INFINITY
        };
        let tmax = t_ring.min(t_ground).min(SKY_DEPTH);
        if let Some(h) = self.intersect(o, d, tmax, false) {
            let s = match h.prim {
                PrimRef::Static(_) => Surface::Static,
                PrimRef::Dynamic(_) => Surface::Dynamic,
            };
            return (h.t, h.n, s, Some(h.prim));
        }
        if t_ground <= t_ring && t_ground < SKY_DEPTH {
            return (t_ground, DVec3::Z, Surface::Ground, None);
        }
        if t_ring < SKY_DEPTH {
            let p = o + d * t_ring;
            if d.z < 0.0 || p.z < self.scene.layout.horizon_height(p) {
                let n = DVec3::new(
                    self.scene.layout.centre.x - p.x,
                    self.scene.layout.centre.y - p.y,
                    0.0,
                )
                .normalize_or_zero();
                return (t_ring, n, Surface::Horizon, None);
            }
        }
        (SKY_DEPTH, -d, Surface::Sky, None)
    }

    /// Full trace with shading (albedo × (ambient + sun · shadow)) and distance haze.
    pub fn trace(&self, o: DVec3, d: DVec3) -> Hit {
        let (t, n, surface, prim) = self.first_surface(o, d);
        let sc = self.scene;
        let sun = sc.layout.sun;
        let colour = match surface {
            Surface::Sky => materials::sky(d, sun, sc.layout.seed),
            Surface::Horizon => {
                let p = o + d * t;
                let v = materials::noise2(p.x * 0.05, p.y * 0.05, 77);
                let hill = DVec3::new(0.30, 0.38, 0.30) * (0.8 + 0.4 * v);
                hill + (HAZE - hill) * 0.55
            }
            _ => {
                let p = o + d * t;
                let alb = match prim {
                    Some(r) => materials::albedo(&self.prim(r).mat, p, n, &sc.layout.styles),
                    None => sc.layout.ground_albedo(p.x, p.y),
                };
                // Lambert sun + hemispheric ambient (sky light from above, bounce below)
                let ndl = n.dot(sun);
                let mut direct = 0.0;
                if ndl > 0.0 {
                    let lit = !sc.params.shadows
                        || self.intersect(p + n * 1e-4, sun, SKY_DEPTH, true).is_none();
                    if lit {
                        direct = ndl;
                    }
                }
                let ambient = 0.42 + 0.13 * n.z;
                let light = DVec3::new(1.0, 0.96, 0.88) * (0.78 * direct)
                    + DVec3::new(0.86, 0.92, 1.0) * ambient;
                let c = alb * light;
                // aerial perspective: a rational haze curve f = t/(t + 600 m)
                let f = 0.7 * t / (t + 600.0);
                c + (HAZE - c) * f
            }
        };
        let c = colour.clamp(DVec3::ZERO, DVec3::ONE);
        Hit {
            colour: [c.x as f32, c.y as f32, c.z as f32],
            distance: t,
            dynamic: surface == Surface::Dynamic,
            surface,
            point: o + d * t.min(SKY_DEPTH),
            normal: n,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const M: Material = Material::Kerb;

    fn hit(p: &Prim, o: DVec3, d: DVec3) -> Option<(f64, DVec3)> {
        let d = d.normalize();
        p.intersect(o, d, safe_inv(d), 1e9)
    }

    #[test]
    fn analytic_primitives() {
        let b = Prim::cuboid(DVec3::new(1.0, -1.0, 0.0), DVec3::new(3.0, 1.0, 2.0), M);
        let (t, n) = hit(&b, DVec3::new(0.0, 0.0, 1.0), DVec3::X).unwrap();
        assert!((t - 1.0).abs() < 1e-12 && n == -DVec3::X);
        assert!(hit(&b, DVec3::new(0.0, 0.0, 3.0), DVec3::X).is_none());
        // axis-parallel ray lying exactly in a face plane's extension: no NaN trouble
        assert!(hit(&b, DVec3::new(0.0, 5.0, 1.0), DVec3::X).is_none());
        let c = Prim::new(
            Shape::CylZ {
                c: DVec2::new(5.0, 0.0),
                r: 0.5,
                z0: 0.0,
                z1: 4.0,
            },
            M,
        );
        let (t, n) = hit(&c, DVec3::new(0.0, 0.0, 1.0), DVec3::X).unwrap();
        assert!((t - 4.5).abs() < 1e-12 && (n + DVec3::X).length() < 1e-12);
        let (t, n) = hit(&c, DVec3::new(5.0, 0.2, 10.0), -DVec3::Z).unwrap();
        assert!((t - 6.0).abs() < 1e-12 && n == DVec3::Z);
        let e = Prim::new(
            Shape::Ellipsoid {
                c: DVec3::new(0.0, 10.0, 3.0),
                r: DVec3::new(1.0, 2.0, 1.0),
            },
            M,
        );
        let (t, n) = hit(&e, DVec3::new(0.0, 0.0, 3.0), DVec3::Y).unwrap();
        assert!((t - 8.0).abs() < 1e-9 && (n + DVec3::Y).length() < 1e-9);
        assert!(hit(&e, DVec3::new(0.0, 0.0, 4.5), DVec3::Y).is_none());
    }

    #[test]
    fn grid_lists_every_overlapped_cell() {
        let dims = GridDims {
            origin: DVec2::ZERO,
            cell: 1.0,
            nx: 4,
            ny: 4,
        };
        let prims = [Prim::cuboid(
            DVec3::new(0.5, 0.5, 0.0),
            DVec3::new(2.5, 1.5, 3.0),
            M,
        )];
        let g = Grid::build(&prims, &dims);
        let occupied: Vec<usize> = (0..16).filter(|&c| !g.cell_items(c).is_empty()).collect();
        assert_eq!(occupied, vec![0, 1, 2, 4, 5, 6]);
        assert_eq!(g.zmax[5], 3.0);
        assert_eq!(g.zmax[15], f64::NEG_INFINITY);
    }
}
