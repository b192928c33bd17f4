//! Owns the procedural urban scene generator that stands in for the CARLA benchmark
//! U-S4D: scene layout, dynamic agents, and analytic ray casting into ERP panoramas and
//! pinhole views with ground-truth depth and dynamic masks, plus the evaluation
//! viewpoints (trajectory interpolation and seen views). Ground truth produced here is for
//! evaluation only. Does not own camera models (`geometry`) or images (`img`).
//!
//! # Layout (`layout.rs`)
//! The camera street is the world x axis (road centre y = 0, z up, metres). `locations`
//! cameras stand on the +y sidewalk (or verge), `spacing_m` apart, centred on x = 0, at
//! `camera_height_m`, body x looking along +x. Roads are axis-aligned with lanes, painted
//! centre/lane/edge lines, crosswalk zebras and stop lines near junctions, kerb stones and
//! paved sidewalks. Street furniture, trees and agents keep out of a 1.3 m corridor around
//! the camera street, so cameras and evaluation viewpoints never start inside an object.
//! Three presets mirror U-S4D's areas:
//! - `Intersection`: a four-lane street meeting a four-lane cross street just ahead of the
//!   cameras, 10–35 m mid-rise blocks in two rows plus background blocks, street trees,
//!   hedges, lamps, benches, bins, signs and signals; dense traffic (7–12 m/s through traffic,
//!   outbound cross traffic, queues at the red signal) and ~35 pedestrians on sidewalks and
//!   crosswalks.
//! - `Residential`: a narrow two-lane street (12 m façade to façade) between contiguous
//!   18–90 m towers, side streets every 60–90 m, parallel streets behind the blocks; some
//!   cars (5–9 m/s) and ~10 pedestrians.
//! - `Arterial`: a divided four-lane road with a raised grass median, wide grass verges,
//!   sparse low (4–12 m) buildings set far back, tree rows, hedges, a T junction, and a far
//!   horizon of low hills 900 m away; fast traffic (10.5–12 m/s) with trucks, few walkers.
//!
//! # Materials (`materials.rs`)
//! Lambertian albedos from procedural functions of the world hit point (value noise,
//! stripes, grids): façades with per-building wall finish (brick bond, plaster, formwork
//! concrete, glass curtain wall), window grids with frames, mullions and occasional lit
//! windows, floor bands, parapets, shop fronts and doors, gravel roofs; asphalt, pavers,
//! grass; foliage, bark, painted metal, vehicle paint with window bands. Sky: horizon-zenith
//! gradient, sun disc and glow, fBm clouds as a function of direction only. Shading:
//! albedo × (hemispheric ambient + Lambert sun × hard shadow ray), then a rational haze
//! curve toward the horizon colour; all values in linear [0, 1] RGB, no tone mapping.
//!
//! # Agents (`agents.rs`)
//! Vehicles (body, cabin with window band, four wheel blocks; cars, vans and trucks) and
//! pedestrians (leg and torso cylinders, ellipsoid head, 1.6–1.86 m) move along straight
//! lane or sidewalk paths, with position a closed-form function of t: traffic wraps over
//! its lane, placed so that no vehicle re-enters during the clip `frames / fps`; walkers
//! pace back and forth at 1.15–1.6 m/s. Vehicles queued at a red signal stand still but are
//! agents (they are marked in the dynamic mask).
//!
//! # Rendering (`trace.rs`)
//! One primitive query, `trace`, casts a ray against axis-aligned boxes, vertical cylinders
//! and ellipsoids (static ones in a uniform 4 m grid over the ground plane, agents in a grid
//! rebuilt per time), the ground plane z = 0 and a horizon ring. Colour is averaged over a
//! rotated-grid supersampling pattern; depth and mask come from the pixel-centre ray so
//! depth is always a real surface distance. Sky depth is `SKY_DEPTH`. Rows render in
//! parallel with rayon; each pixel is computed independently, so results do not depend on
//! the thread count. Textures use only exactly rounded IEEE arithmetic; ray directions
//! come from `geometry` (libm `sin`/`cos`), so images are bit-identical for one build on
//! one platform and agree to rounding across platforms.
//!
//! # What approximates CARLA / U-S4D and what does not
//! Approximated: three urban area types with their character (junction density, tall
//! narrow streets, long sight lines), synchronized cameras ~10 m apart along a street at
//! 2.5 m, 1 s clips at 10 fps, moving vehicles and pedestrians, 360° ERP output with
//! metric depth, trajectory-interpolation and seen viewpoints. Not modelled: CARLA's
//! assets, physically based materials, specular reflections, global illumination, motion
//! blur, lens effects, weather, night, turning vehicles, articulated walkers, terrain
//! relief, and the real scene areas (ours cover 0.05–0.3 km² plus a horizon ring).

mod agents;
pub mod bench;
mod eval_views;
mod layout;
mod materials;
mod trace;

#[cfg(test)]
mod tests;

pub use eval_views::{EvalCondition, EvalParams, EvalViewpoint};

use crate::geometry::{Erp, PinholeCamera, Pose};
use crate::img::ImageF32;
use glam::{DVec2, DVec3};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use trace::{Frame, Grid, GridDims};

/// Depth reported for rays that hit nothing (sky), in metres: finite so downstream code
/// never sees NaN or ∞, and beyond every surface in the scene (the horizon ring lies at
/// most 900 m away).
pub const SKY_DEPTH: f64 = 1000.0;

/// Errors from validating scene parameters.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum SceneError {
    /// Occurs when a parameter is out of its valid range; names it and the range.
    #[error("invalid scene parameter `{name}` = {value}: {expected}")]
    InvalidParam {
        name: &'static str,
        value: String,
        expected: &'static str,
    },
    /// Occurs when an area name does not match a preset.
    #[error("unknown area `{0}` (expected intersection, residential or arterial)")]
    UnknownArea(String),
}

/// The three U-S4D area presets.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Area {
    /// Dense urban intersection with frequent vehicles and pedestrians.
    #[default]
    Intersection,
    /// High-rise buildings along narrow streets.
    Residential,
    /// Peri-urban arterial road: long-range visibility, low buildings, far horizon.
    Arterial,
}

impl Area {
    pub const ALL: [Area; 3] = [Area::Intersection, Area::Residential, Area::Arterial];

    pub fn name(self) -> &'static str {
        match self {
            Area::Intersection => "intersection",
            Area::Residential => "residential",
            Area::Arterial => "arterial",
        }
    }
}

impl std::str::FromStr for Area {
    type Err = SceneError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Area::ALL
            .into_iter()
            .find(|a| a.name().eq_ignore_ascii_case(s.trim()))
            .ok_or_else(|| SceneError::UnknownArea(s.to_string()))
    }
}

/// Everything that defines a generated scene and its capture. Same parameters → the same
/// scene and bit-identical renders.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct SceneParams {
    /// Area preset (default `intersection`).
    pub area: Area,
    /// Scene seed (default 0); U-S4D's two scenes per area are two seeds.
    pub seed: u64,
    /// Number of camera locations along the street (default 2; any ≥ 1 works).
    pub locations: usize,
    /// Distance between neighbouring cameras in metres (default 10, as in U-S4D).
    pub spacing_m: f64,
    /// Camera height above the ground in metres (default 2.5).
    pub camera_height_m: f64,
    /// Frames per camera (default 10: 1 s at 10 fps).
    pub frames: usize,
    /// Frame rate in Hz (default 10).
    pub fps: f64,
    /// Panorama width in pixels (default 1024).
    pub erp_width: usize,
    /// Panorama height in pixels (default 512).
    pub erp_height: usize,
    /// Colour samples per pixel (default 4 = 2×2 rotated grid; 1 = pixel centre only;
    /// other values are rounded down to a square k×k).
    pub supersample: usize,
    /// Cast shadow rays toward the sun (default true).
    pub shadows: bool,
}

impl Default for SceneParams {
    fn default() -> Self {
        Self {
            area: Area::Intersection,
            seed: 0,
            locations: 2,
            spacing_m: 10.0,
            camera_height_m: 2.5,
            frames: 10,
            fps: 10.0,
            erp_width: 1024,
            erp_height: 512,
            supersample: 4,
            shadows: true,
        }
    }
}

impl SceneParams {
    /// Checks every range; `Scene::try_new` calls this.
    pub fn validate(&self) -> Result<(), SceneError> {
        let bad = |name, value: String, expected| {
            Err(SceneError::InvalidParam {
                name,
                value,
                expected,
            })
        };
        if self.locations == 0 || self.locations > 64 {
            return bad("locations", self.locations.to_string(), "1..=64");
        }
        if !(self.spacing_m.is_finite() && (1.0..=60.0).contains(&self.spacing_m)) {
            return bad("spacing_m", self.spacing_m.to_string(), "1..=60 metres");
        }
        if !(self.camera_height_m.is_finite() && (0.3..=20.0).contains(&self.camera_height_m)) {
            return bad(
                "camera_height_m",
                self.camera_height_m.to_string(),
                "0.3..=20 metres",
            );
        }
        if self.frames == 0 || self.frames > 100_000 {
            return bad("frames", self.frames.to_string(), "1..=100000");
        }
        if !(self.fps.is_finite() && self.fps > 0.0 && self.fps <= 1000.0) {
            return bad("fps", self.fps.to_string(), "0 < fps <= 1000");
        }
        if self.erp_width == 0
            || self.erp_height == 0
            || self.erp_width > 16384
            || self.erp_height > 8192
        {
            return bad(
                "erp_width/erp_height",
                format!("{}x{}", self.erp_width, self.erp_height),
                "1..=16384 x 1..=8192",
            );
        }
        if self.supersample == 0 || self.supersample > 64 {
            return bad("supersample", self.supersample.to_string(), "1..=64");
        }
        Ok(())
    }

    pub fn erp(&self) -> Erp {
        Erp::new(self.erp_width, self.erp_height)
    }
}

/// What a ray found.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Surface {
    Sky,
    /// The far horizon ring (distant hills / skyline silhouette).
    Horizon,
    /// The ground plane z = 0 (roads, sidewalks, grass).
    Ground,
    /// A static object (building, tree, furniture, kerb).
    Static,
    /// A dynamic agent (vehicle or pedestrian).
    Dynamic,
}

/// The result of one ray: shaded colour and the hit geometry.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Hit {
    /// Linear RGB in [0, 1].
    pub colour: [f32; 3],
    /// Distance along the (unit) ray in metres; `SKY_DEPTH` for sky.
    pub distance: f64,
    /// True when a dynamic agent was hit.
    pub dynamic: bool,
    pub surface: Surface,
    /// World hit point (for sky: the point `SKY_DEPTH` along the ray).
    pub point: DVec3,
    /// Outward unit surface normal (for sky: −ray).
    pub normal: DVec3,
}

/// A rendered view: colour, depth and dynamic mask (ground truth, for evaluation only).
#[derive(Clone, Debug, PartialEq)]
pub struct Render {
    /// 3-channel linear RGB, averaged over the supersamples.
    pub rgb: ImageF32,
    /// 1-channel metres from the pixel-centre ray: range along the ray for ERP, optical z
    /// for pinhole; `SKY_DEPTH` for sky.
    pub depth: ImageF32,
    /// 1-channel, 1.0 where the pixel-centre ray hits a dynamic agent, else 0.0.
    pub dynamic_mask: ImageF32,
}

/// A generated scene: static layout, acceleration grid and agents.
pub struct Scene {
    params: SceneParams,
    pub(crate) layout: layout::Layout,
    pub(crate) dims: GridDims,
    pub(crate) static_grid: Grid,
}

/// The scene frozen at one time: trace many rays without rebuilding the agent grid.
pub struct Snapshot<'a> {
    frame: Frame<'a>,
}

impl Snapshot<'_> {
    /// Same as `Scene::trace` at this snapshot's time. `dir` need not be unit length.
    pub fn trace(&self, origin: DVec3, dir: DVec3) -> Hit {
        self.frame.trace(origin, dir.normalize())
    }
}

/// Grid cell size in metres: a few objects per cell in the densest areas.
const CELL_M: f64 = 4.0;

impl Scene {
    /// Builds the scene. Out-of-range parameters are clamped into range (see
    /// `SceneParams::validate`; use `try_new` to reject them instead).
    pub fn new(params: &SceneParams) -> Scene {
        let mut p = params.clone();
        p.locations = p.locations.clamp(1, 64);
        p.spacing_m = if p.spacing_m.is_finite() {
            p.spacing_m.clamp(1.0, 60.0)
        } else {
            10.0
        };
        p.camera_height_m = if p.camera_height_m.is_finite() {
            p.camera_height_m.clamp(0.3, 20.0)
        } else {
            2.5
        };
        p.frames = p.frames.clamp(1, 100_000);
        p.fps = if p.fps.is_finite() && p.fps > 0.0 {
            p.fps.min(1000.0)
        } else {
            10.0
        };
        p.erp_width = p.erp_width.clamp(1, 16384);
        p.erp_height = p.erp_height.clamp(1, 8192);
        p.supersample = p.supersample.clamp(1, 64);
        Self::build(p)
    }

    /// Builds the scene after validating the parameters.
    pub fn try_new(params: &SceneParams) -> Result<Scene, SceneError> {
        params.validate()?;
        Ok(Self::build(params.clone()))
    }

    fn build(params: SceneParams) -> Scene {
        let layout = layout::build(&params);
        // grid bounds: every static primitive and every agent path
        let mut lo = DVec2::splat(f64::INFINITY);
        let mut hi = DVec2::splat(f64::NEG_INFINITY);
        for p in &layout.prims {
            lo = lo.min(p.lo.truncate());
            hi = hi.max(p.hi.truncate());
        }
        for a in &layout.agents {
            let e = a.path.start + a.path.dir * a.path.length;
            let r = DVec2::splat(a.radius() + 2.0);
            lo = lo.min(a.path.start.min(e) - r);
            hi = hi.max(a.path.start.max(e) + r);
        }
        for s in &layout.street {
            lo = lo.min(*s - DVec2::splat(5.0));
            hi = hi.max(*s + DVec2::splat(5.0));
        }
        let origin = lo - DVec2::splat(1.0);
        let size = hi - lo + DVec2::splat(2.0);
        let cell = CELL_M;
        let dims = GridDims {
            origin,
            cell,
            nx: ((size.x / cell).ceil() as usize).max(1),
            ny: ((size.y / cell).ceil() as usize).max(1),
        };
        let static_grid = Grid::build(&layout.prims, &dims);
        Scene {
            params,
            layout,
            dims,
            static_grid,
        }
    }

    pub fn params(&self) -> &SceneParams {
        &self.params
    }

    /// Time of frame `f` in seconds (f / fps).
    pub fn frame_time(&self, f: usize) -> f64 {
        f as f64 / self.params.fps
    }

    /// Unit direction toward the sun (for documentation and tests of shading).
    pub fn sun_direction(&self) -> DVec3 {
        self.layout.sun
    }

    /// Point and unit tangent at arc length `s` along the camera street polyline.
    pub fn street_point(&self, s: f64) -> (DVec2, DVec2) {
        let pts = &self.layout.street;
        let mut rem = s.max(0.0);
        for w in pts.windows(2) {
            let seg = w[1] - w[0];
            let len = seg.length();
            if len <= 0.0 {
                continue;
            }
            if rem <= len {
                return (w[0] + seg * (rem / len), seg / len);
            }
            rem -= len;
        }
        match pts.as_slice() {
            [.., a, b] => {
                let t = (*b - *a).normalize_or(DVec2::X);
                (*b + t * rem, t)
            }
            [a] => (*a + DVec2::X * rem, DVec2::X),
            [] => (DVec2::X * rem, DVec2::X),
        }
    }

    /// Camera poses (`T_world_cam`, body x along the street, z up), `spacing_m` apart.
    pub fn camera_poses(&self) -> Vec<Pose> {
        (0..self.params.locations)
            .map(|i| {
                let (p, t) = self.street_point(i as f64 * self.params.spacing_m);
                Pose::look_along(
                    DVec3::new(p.x, p.y, self.params.camera_height_m),
                    DVec3::new(t.x, t.y, 0.0),
                )
            })
            .collect()
    }

    /// The scene frozen at time t (agents placed), for tracing many rays.
    pub fn snapshot(&self, t: f64) -> Snapshot<'_> {
        Snapshot {
            frame: Frame::new(self, t),
        }
    }

    /// The single ray primitive: colour, distance and dynamic flag of the first surface
    /// along `dir` (need not be unit) from `origin` at time t.
    pub fn trace(&self, origin: DVec3, dir: DVec3, t: f64) -> Hit {
        self.snapshot(t).trace(origin, dir)
    }

    /// Renders an ERP panorama from `pose` at time t. Depth is the range along each ray.
    pub fn render_erp(&self, pose: &Pose, t: f64, erp: Erp, supersample: usize) -> Render {
        let rot = pose.rotation;
        let o = pose.translation;
        let offsets = sample_offsets(supersample);
        // sin/cos of longitude per column and latitude per row, per sample offset: the
        // same formulas as `Erp::dir_at`, evaluated once instead of per pixel.
        let mut all = vec![(0.0, 0.0)];
        all.extend(offsets.iter().copied());
        let (w, h) = (erp.width as f64, erp.height as f64);
        let cols: Vec<Vec<(f64, f64)>> = all
            .iter()
            .map(|&(ox, _)| {
                (0..erp.width)
                    .map(|u| {
                        let phi = std::f64::consts::TAU * ((u as f64 + 0.5 + ox) / w - 0.5);
                        phi.sin_cos()
                    })
                    .collect()
            })
            .collect();
        let rows: Vec<Vec<(f64, f64)>> = all
            .iter()
            .map(|&(_, oy)| {
                (0..erp.height)
                    .map(|v| {
                        let theta = std::f64::consts::PI * (0.5 - (v as f64 + 0.5 + oy) / h);
                        theta.sin_cos()
                    })
                    .collect()
            })
            .collect();
        self.render_with(erp.width, erp.height, t, &offsets, |u, v, k| {
            let (sp, cp) = cols[k][u];
            let (st, ct) = rows[k][v];
            (o, rot * DVec3::new(ct * cp, -ct * sp, st), 1.0)
        })
    }

    /// Renders a pinhole view at time t. Depth is optical z (range × cos of the off-axis
    /// angle); sky pixels get `SKY_DEPTH`.
    pub fn render_pinhole(&self, cam: &PinholeCamera, t: f64, supersample: usize) -> Render {
        let o = cam.centre();
        let axis = cam.rot_world_optical() * DVec3::Z;
        let offsets = sample_offsets(supersample);
        let (w, h) = (cam.intrinsics.width, cam.intrinsics.height);
        self.render_with(w, h, t, &offsets, |u, v, k| {
            let (ox, oy) = if k == 0 { (0.0, 0.0) } else { offsets[k - 1] };
            let d = cam.world_ray(u as f64 + 0.5 + ox, v as f64 + 0.5 + oy);
            (o, d, d.dot(axis))
        })
    }

    /// Shared renderer: `ray(u, v, k)` gives origin, unit direction and the factor turning
    /// range into the stored depth for pixel (u, v): k = 0 is the pixel centre, k ≥ 1 the
    /// supersample `offsets[k − 1]`.
    fn render_with<F>(&self, w: usize, h: usize, t: f64, offsets: &[(f64, f64)], ray: F) -> Render
    where
        F: Fn(usize, usize, usize) -> (DVec3, DVec3, f64) + Sync,
    {
        let frame = Frame::new(self, t);
        let mut rgb = ImageF32::new(w, h, 3);
        let mut depth = ImageF32::new(w, h, 1);
        let mut mask = ImageF32::new(w, h, 1);
        if w == 0 || h == 0 {
            return Render {
                rgb,
                depth,
                dynamic_mask: mask,
            };
        }
        let single = offsets.len() <= 1;
        let inv_n = 1.0 / offsets.len().max(1) as f64;
        rgb.data
            .par_chunks_mut(w * 3)
            .zip(depth.data.par_chunks_mut(w))
            .zip(mask.data.par_chunks_mut(w))
            .enumerate()
            .for_each(|(v, ((crow, drow), mrow))| {
                for u in 0..w {
                    let (o, d, k) = ray(u, v, 0);
                    let (dist, dynamic, colour) = if single {
                        let hit = frame.trace(o, d);
                        let c = hit.colour;
                        (
                            hit.distance,
                            hit.dynamic,
                            [c[0] as f64, c[1] as f64, c[2] as f64],
                        )
                    } else {
                        let (dist, _, surf, _) = frame.first_surface(o, d);
                        let mut acc = [0.0f64; 3];
                        for j in 1..=offsets.len() {
                            let (o2, d2, _) = ray(u, v, j);
                            let c = frame.trace(o2, d2).colour;
                            for i in 0..3 {
                                acc[i] += c[i] as f64;
                            }
                        }
                        (dist, surf == Surface::Dynamic, acc.map(|a| a * inv_n))
                    };
                    for i in 0..3 {
                        crow[u * 3 + i] = colour[i] as f32;
                    }
                    drow[u] = if dist >= SKY_DEPTH {
                        SKY_DEPTH as f32
                    } else {
                        (dist * k) as f32
                    };
                    mrow[u] = if dynamic { 1.0 } else { 0.0 };
                }
            });
        Render {
            rgb,
            depth,
            dynamic_mask: mask,
        }
    }

    /// Evaluation viewpoints: trajectory-interpolation views every metre strictly between
    /// neighbouring cameras, and seen views at each camera, `p.headings` headings each.
    /// Order: all trajectory views (by segment, offset, heading), then all seen views (by
    /// camera, heading). Render them for every frame with `render_pinhole`.
    pub fn eval_viewpoints(&self, p: &EvalParams) -> Vec<EvalViewpoint> {
        eval_views::viewpoints(self, p)
    }
}

/// Sub-pixel sample offsets: a k×k grid (k = ⌊√n⌋) rotated by atan(1/2) ≈ 26.6°, the
/// rotated-grid supersampling pattern (RGSS); for k = 2 no two samples share a row or a
/// column. Offsets are wrapped into the pixel, [−0.5, 0.5).
pub fn sample_offsets(n: usize) -> Vec<(f64, f64)> {
    let mut k = 1usize;
    while (k + 1) * (k + 1) <= n.max(1) {
        k += 1;
    }
    if k == 1 {
        return vec![(0.0, 0.0)];
    }
    let s5 = 5f64.sqrt();
    let (c, s) = (2.0 / s5, 1.0 / s5);
    let mut v = Vec::with_capacity(k * k);
    for j in 0..k {
        for i in 0..k {
            let x = (i as f64 + 0.5) / k as f64 - 0.5;
            let y = (j as f64 + 0.5) / k as f64 - 0.5;
            let rx = c * x - s * y;
            let ry = s * x + c * y;
            v.push((
                (rx + 0.5).rem_euclid(1.0) - 0.5,
                (ry + 0.5).rem_euclid(1.0) - 0.5,
            ));
        }
    }
    v
}
