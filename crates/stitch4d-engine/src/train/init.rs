//! Owns the initial Gaussian set: points unprojected from per-frame depth maps (estimated
//! depth — ground truth is never an input here), each point's frame time as its temporal
//! centre, colour from its pixel and a kNN-based isotropic scale; plus the scene extent.
//!
//! Following SpacetimeGS (`points3D_total50.ply`, `preprocesspoints = 3`): points of every
//! frame are concatenated, each with μ_t = its frame time; the first time keeps all of its
//! points, later times keep only the `later_frames_keep` fraction that is most isolated
//! (largest distance to the nearest point kept so far), so static structure is not
//! duplicated per frame. Initial values (SpacetimeGS `create_from_pcd`): zero motion and
//! ω, identity rotation, opacity logit(0.1), temporal log-scale `t_scale_init` (0), scale
//! = √(mean squared distance to the 3 nearest neighbours) clamped to [e^−10, e^1]
//! (3DGS `distCUDA2`).
//!
//! Colour: Lite stores the pixel RGB. Full stores albedo = logit(rgb) (clamped to
//! [0.01, 0.99]) with zero spec and time features, so that the decoded colour
//! sigmoid(albedo + MLP) starts at the pixel colour up to the MLP's small initial output.
//! (SpacetimeGS stores [rgb, rgb]; the logit makes the sigmoid decoder start at the data.)

use crate::geometry::PinholeCamera;
use crate::img::ImageF32;
use crate::splat::{Appearance, Gaussian, Gaussians};
use crate::util::Rng;
use glam::DVec3;
use serde::{Deserialize, Serialize};
use std::collections::HashMap;

/// Errors from initialisation input.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum InitError {
    /// Occurs when a frame's image and depth differ in size from its camera.
    #[error("frame {index}: {detail}")]
    Frame { index: usize, detail: String },
    /// Occurs when no valid depth pixel exists in any frame.
    #[error("no valid depth points to initialise from")]
    NoPoints,
}

/// One frame to unproject: an RGB image and its (estimated) optical-z depth map.
#[derive(Clone, Copy, Debug)]
pub struct InitFrame<'a> {
    pub camera: &'a PinholeCamera,
    /// Normalised time of the frame in the model's window.
    pub time: f32,
    pub image: &'a ImageF32,
    /// Optical z in metres; non-finite or ≤ 0 means no depth.
    pub depth: &'a ImageF32,
    /// Optional mask: pixels with value < 0.5 are skipped (e.g. sky).
    pub mask: Option<&'a ImageF32>,
}

/// Initialisation settings.
///
/// YAML example:
/// ```yaml
/// pixel_stride: 4
/// max_points: 100000
/// ```
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct InitConfig {
    /// Unproject every n-th pixel in x and y.
    pub pixel_stride: usize,
    /// Fraction of the most isolated points kept from frames after the first time.
    pub later_frames_keep: f32,
    /// Points beyond this depth (metres) are skipped.
    pub max_depth: f32,
    /// Upper bound on initial Gaussians (uniform random subsample beyond it).
    pub max_points: usize,
    /// Initial opacity (3DGS 0.1).
    pub init_opacity: f32,
    /// Initial temporal log-scale s (SpacetimeGS 0).
    pub t_scale_init: f32,
}

impl Default for InitConfig {
    fn default() -> Self {
        Self {
            pixel_stride: 4,
            later_frames_keep: 0.25,
            max_depth: 1000.0,
            max_points: 200_000,
            init_opacity: 0.1,
            t_scale_init: 0.0,
        }
    }
}

/// A coloured point with its time.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TimedPoint {
    pub pos: DVec3,
    pub rgb: [f32; 3],
    pub time: f32,
}

/// A multiply-rotate hash for the grid's integer cell keys: the default SipHash (built
/// against hostile keys) cost most of a query, and cell keys come from our own points.
/// The constant is the 64-bit golden ratio (Fibonacci hashing, Knuth TAOCP 6.4).
#[derive(Default, Clone, Copy)]
struct CellHasher(u64);

impl std::hash::Hasher for CellHasher {
    fn finish(&self) -> u64 {
        self.0
    }
    fn write(&mut self, bytes: &[u8]) {
        for b in bytes {
            self.write_u64(*b as u64);
        }
    }
    fn write_u64(&mut self, v: u64) {
        self.0 = (self.0.rotate_left(21) ^ v).wrapping_mul(0x9E37_79B9_7F4A_7C15);
    }
    fn write_i64(&mut self, v: i64) {
        self.write_u64(v as u64);
    }
}

type CellMap = HashMap<(i64, i64, i64), Vec<usize>, std::hash::BuildHasherDefault<CellHasher>>;

/// Uniform-grid spatial hash for nearest-neighbour queries.
pub struct PointGrid {
    cell: f64,
    cells: CellMap,
    points: Vec<DVec3>,
}

impl PointGrid {
    /// A grid over `points` with cells of side `cell` (> 0).
    pub fn new(points: Vec<DVec3>, cell: f64) -> Self {
        let mut g = Self {
            cell: cell.max(1e-9),
            cells: CellMap::default(),
            points: Vec::new(),
        };
        for p in points {
            g.insert(p);
        }
        g
    }

    /// A cell size giving about `per_cell` points per occupied cell for a cloud spread
    /// over its bounding box.
    pub fn auto_cell(points: &[DVec3], per_cell: f64) -> f64 {
        if points.is_empty() {
            return 1.0;
        }
        // The extent of the central 90 % per axis: a few far points (sky, distant
        // façades at the range cap) must not make every cell hold half the street, which
        // made each query scan thousands of points (knn results do not depend on the cell
        // size, only their cost does).
        let quantiles = |axis: usize| {
            let mut v: Vec<f64> = points.iter().map(|p| p.to_array()[axis]).collect();
            v.sort_by(f64::total_cmp);
            let at = |q: f64| v[((v.len() - 1) as f64 * q).round() as usize];
            (at(0.05), at(0.95))
        };
        let (x, y, z) = (quantiles(0), quantiles(1), quantiles(2));
        let (lo, hi) = (DVec3::new(x.0, y.0, z.0), DVec3::new(x.1, y.1, z.1));
        let ext = (hi - lo).max(DVec3::splat(1e-6));
        // points lie mostly on surfaces: n ≈ area/cell², area ≈ 2·(xy + yz + zx)
        let area = 2.0 * (ext.x * ext.y + ext.y * ext.z + ext.z * ext.x);
        (area * per_cell / points.len() as f64).sqrt().max(1e-6)
    }

    fn key(&self, p: DVec3) -> (i64, i64, i64) {
        let q = p / self.cell;
        (q.x.floor() as i64, q.y.floor() as i64, q.z.floor() as i64)
    }

    pub fn insert(&mut self, p: DVec3) {
        let k = self.key(p);
        self.cells.entry(k).or_default().push(self.points.len());
        self.points.push(p);
    }

    pub fn len(&self) -> usize {
        self.points.len()
    }

    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    /// Squared distances to the `k` nearest stored points other than index `skip`
    /// (ascending; fewer when the grid holds fewer points). Searches growing shells of
    /// cells until the k-th distance is inside the searched radius.
    pub fn knn_sq(&self, p: DVec3, k: usize, skip: Option<usize>) -> Vec<f64> {
        let (cx, cy, cz) = self.key(p);
        let mut best: Vec<f64> = Vec::with_capacity(k + 1);
        let max_ring = 64i64;
        for r in 0..=max_ring {
            // A point far from every other (the isolated ones `most_isolated` looks for)
            // needs many rings of mostly empty cells; once a shell has more cells than the
            // grid has occupied cells, one pass over every point is cheaper, and exact.
            let shell = (2 * r + 1).pow(3) - (2 * r - 1).max(0).pow(3);
            if r > 1 && shell as usize > self.cells.len() {
                return self.knn_sq_scan(p, k, skip);
            }
            for dx in -r..=r {
                for dy in -r..=r {
                    for dz in -r..=r {
                        if dx.abs().max(dy.abs()).max(dz.abs()) != r {
                            continue; // only the shell
                        }
                        let Some(ids) = self.cells.get(&(cx + dx, cy + dy, cz + dz)) else {
                            continue;
                        };
                        for &i in ids {
                            if Some(i) == skip {
                                continue;
                            }
                            let d = (self.points[i] - p).length_squared();
                            if best.len() < k || d < best[best.len() - 1] {
                                let pos = best.partition_point(|&b| b <= d);
                                best.insert(pos, d);
                                best.truncate(k);
                            }
                        }
                    }
                }
            }
            // every unsearched point is at least r·cell away
            let covered = r as f64 * self.cell;
            if best.len() == k && best[k - 1] <= covered * covered {
                break;
            }
            if best.len() + skip.map_or(0, |_| 1) >= self.points.len() && r > 0 {
                break;
            }
        }
        best
    }

    /// `knn_sq` by one pass over every point (the same distances).
    fn knn_sq_scan(&self, p: DVec3, k: usize, skip: Option<usize>) -> Vec<f64> {
        let mut best: Vec<f64> = Vec::with_capacity(k + 1);
        for (i, q) in self.points.iter().enumerate() {
            if Some(i) == skip {
                continue;
            }
            let d = (*q - p).length_squared();
            if best.len() < k || d < best[best.len() - 1] {
                let pos = best.partition_point(|&b| b <= d);
                best.insert(pos, d);
                best.truncate(k);
            }
        }
        best
    }
}

/// Unprojects the frames into coloured, timed points (stride, mask and depth limits).
pub fn unproject(frames: &[InitFrame], cfg: &InitConfig) -> Result<Vec<TimedPoint>, InitError> {
    let stride = cfg.pixel_stride.max(1);
    let mut out = Vec::new();
    for (index, f) in frames.iter().enumerate() {
        let intr = &f.camera.intrinsics;
        let (w, h) = (intr.width, intr.height);
        let err = |detail: String| InitError::Frame { index, detail };
        if f.image.width != w || f.image.height != h || f.image.channels < 3 {
            return Err(err(format!(
                "image {}x{}x{} does not match camera {w}x{h} RGB",
                f.image.width, f.image.height, f.image.channels
            )));
        }
        if f.depth.width != w || f.depth.height != h || f.depth.channels != 1 {
            return Err(err(format!(
                "depth {}x{}x{} does not match camera {w}x{h}x1",
                f.depth.width, f.depth.height, f.depth.channels
            )));
        }
        if let Some(m) = f.mask {
            if m.width != w || m.height != h {
                return Err(err("mask size does not match camera".into()));
            }
        }
        let rot = f.camera.rot_world_optical();
        let centre = f.camera.centre();
        for y in (0..h).step_by(stride) {
            for x in (0..w).step_by(stride) {
                let z = f.depth.get(x, y, 0);
                if !z.is_finite() || z <= 0.0 || z > cfg.max_depth {
                    continue;
                }
                if let Some(m) = f.mask {
                    if m.get(x, y, 0) < 0.5 {
                        continue;
                    }
                }
                let ray = intr.ray(x as f64 + 0.5, y as f64 + 0.5);
                let pos = rot * (ray * z as f64) + centre;
                let px = f.image.pixel(x, y);
                out.push(TimedPoint {
                    pos,
                    rgb: [px[0], px[1], px[2]],
                    time: f.time,
                });
            }
        }
    }
    Ok(out)
}

/// The `keep` fraction (rounded) of `points` farthest from their nearest point in `grid`,
/// farthest first (ties keep the input order). SpacetimeGS's rule for later frames, also
/// used by the engine for frames that arrive after the start.
pub fn most_isolated<'a>(
    grid: &PointGrid,
    points: impl Iterator<Item = &'a TimedPoint>,
    keep: f32,
) -> Vec<TimedPoint> {
    let mut scored: Vec<(f64, TimedPoint)> = points
        .map(|p| {
            let d = grid
                .knn_sq(p.pos, 1, None)
                .first()
                .copied()
                .unwrap_or(f64::MAX);
            (d, *p)
        })
        .collect();
    scored.sort_by(|a, b| b.0.total_cmp(&a.0));
    let n = ((scored.len() as f32 * keep.clamp(0.0, 1.0)).round() as usize).min(scored.len());
    scored.into_iter().take(n).map(|s| s.1).collect()
}

/// SpacetimeGS point selection: all points of the earliest time, then per later time the
/// `keep` fraction with the largest distance to the points kept so far.
pub fn select_isolated(points: Vec<TimedPoint>, keep: f32) -> Vec<TimedPoint> {
    if points.is_empty() {
        return points;
    }
    let mut times: Vec<f32> = points.iter().map(|p| p.time).collect();
    times.sort_by(|a, b| a.total_cmp(b));
    times.dedup();
    let first = times[0];
    let (mut kept, rest): (Vec<TimedPoint>, Vec<TimedPoint>) =
        points.into_iter().partition(|p| p.time == first);
    let all: Vec<DVec3> = kept.iter().map(|p| p.pos).collect();
    let cell = PointGrid::auto_cell(&all, 4.0);
    let mut grid = PointGrid::new(all, cell);
    for &t in &times[1..] {
        let frame = most_isolated(&grid, rest.iter().filter(|p| p.time == t), keep);
        for p in frame {
            grid.insert(p.pos);
            kept.push(p);
        }
    }
    kept
}

fn logit(p: f32) -> f32 {
    let p = p.clamp(1e-6, 1.0 - 1e-6);
    (p / (1.0 - p)).ln()
}

/// Builds Gaussians from points: kNN scales, colours, temporal centres.
pub fn gaussians_from_points(
    points: &[TimedPoint],
    appearance: Appearance,
    cfg: &InitConfig,
) -> Gaussians {
    gaussians_from_points_among(points, &[], appearance, cfg)
}

/// [`gaussians_from_points`] with the kNN scales measured among `context` (e.g. the means
/// of a set the new Gaussians join) and the points together: a sparse selection of new
/// points next to an existing set then gets the set's local spacing, not the selection's
/// much wider one (which makes large, blurry, slow-to-render splats).
pub fn gaussians_from_points_among(
    points: &[TimedPoint],
    context: &[DVec3],
    appearance: Appearance,
    cfg: &InitConfig,
) -> Gaussians {
    let mut model = Gaussians::new(appearance, false);
    let mut pos: Vec<DVec3> = context.to_vec();
    pos.extend(points.iter().map(|p| p.pos));
    let grid = PointGrid::new(pos.clone(), PointGrid::auto_cell(&pos, 4.0));
    let op = logit(cfg.init_opacity);
    for (i, p) in points.iter().enumerate() {
        let d = grid.knn_sq(p.pos, 3, Some(context.len() + i));
        let mean_sq = if d.is_empty() {
            1.0
        } else {
            (d.iter().sum::<f64>() / d.len() as f64).max(1e-7)
        };
        let scale = mean_sq.sqrt().ln().clamp(-10.0, 1.0).exp() as f32;
        let feats: Vec<f32> = match appearance {
            Appearance::Lite => p.rgb.to_vec(),
            Appearance::Full => {
                let mut f: Vec<f32> = p.rgb.iter().map(|c| logit(c.clamp(0.01, 0.99))).collect();
                f.extend([0.0; 6]);
                f
            }
        };
        let mut g = Gaussian::isotropic(
            [p.pos.x as f32, p.pos.y as f32, p.pos.z as f32],
            scale,
            op,
            &feats,
        );
        g.t_center = p.time;
        g.t_scale = cfg.t_scale_init;
        model.push(&g);
    }
    model
}

/// The whole initialisation: unproject, select, subsample to `max_points`, build.
/// Full models get their MLP initialised from `rng`.
pub fn init_from_depth(
    frames: &[InitFrame],
    appearance: Appearance,
    cfg: &InitConfig,
    rng: &mut Rng,
) -> Result<Gaussians, InitError> {
    let pts = select_isolated(unproject(frames, cfg)?, cfg.later_frames_keep);
    if pts.is_empty() {
        return Err(InitError::NoPoints);
    }
    let pts = if pts.len() > cfg.max_points {
        // partial Fisher–Yates: a uniform subsample without replacement
        let mut p = pts;
        for i in 0..cfg.max_points {
            let j = i + rng.below(p.len() - i);
            p.swap(i, j);
        }
        p.truncate(cfg.max_points);
        p
    } else {
        pts
    };
    let mut model = gaussians_from_points(&pts, appearance, cfg);
    if appearance == Appearance::Full {
        model.init_mlp(rng);
    }
    Ok(model)
}

/// Scene extent as in 3DGS `getNerfppNorm`: 1.1 × the largest distance of a camera centre
/// from their mean. Falls back to `fallback` when all cameras (nearly) coincide, as for
/// the views of one panorama.
pub fn camera_extent<'a>(
    cameras: impl IntoIterator<Item = &'a PinholeCamera>,
    fallback: f64,
) -> f64 {
    let centres: Vec<DVec3> = cameras.into_iter().map(|c| c.centre()).collect();
    if centres.is_empty() {
        return fallback;
    }
    let mean = centres.iter().copied().sum::<DVec3>() / centres.len() as f64;
    let r = centres
        .iter()
        .map(|c| (*c - mean).length())
        .fold(0.0, f64::max);
    if r * 1.1 < 1e-3 {
        fallback
    } else {
        1.1 * r
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::{Pinhole, Pose};

    #[test]
    fn knn_matches_brute_force() {
        let mut rng = Rng::new(4);
        let pts: Vec<DVec3> = (0..500)
            .map(|_| {
                DVec3::new(
                    rng.range(-3.0, 3.0),
                    rng.range(-1.0, 1.0),
                    rng.range(0.0, 0.2),
                )
            })
            .collect();
        let grid = PointGrid::new(pts.clone(), PointGrid::auto_cell(&pts, 4.0));
        for i in (0..500).step_by(37) {
            let got = grid.knn_sq(pts[i], 3, Some(i));
            let mut all: Vec<f64> = (0..500)
                .filter(|&j| j != i)
                .map(|j| (pts[j] - pts[i]).length_squared())
                .collect();
            all.sort_by(|a, b| a.total_cmp(b));
            assert_eq!(got.len(), 3);
            for k in 0..3 {
                assert!((got[k] - all[k]).abs() < 1e-12);
            }
        }
    }

    #[test]
    fn unprojection_lands_on_the_depth_plane_with_pixel_colour_and_time() {
        // camera at (0,0,1) looking along world +x; a wall at x = 4 → optical z = 4
        let cam = PinholeCamera {
            intrinsics: Pinhole::from_fov(8, 6, 90.0),
            pose: Pose::look_along(DVec3::new(0.0, 0.0, 1.0), DVec3::X),
        };
        let mut img = ImageF32::new(8, 6, 3);
        img.set(2, 3, 1, 0.75);
        let depth = ImageF32::from_vec(8, 6, 1, vec![4.0; 48]).unwrap();
        let frames = [InitFrame {
            camera: &cam,
            time: 0.3,
            image: &img,
            depth: &depth,
            mask: None,
        }];
        let cfg = InitConfig {
            pixel_stride: 1,
            ..Default::default()
        };
        let pts = unproject(&frames, &cfg).unwrap();
        assert_eq!(pts.len(), 48);
        assert!(pts
            .iter()
            .all(|p| (p.pos.x - 4.0).abs() < 1e-9 && p.time == 0.3));
        let p = pts[3 * 8 + 2];
        assert_eq!(p.rgb, [0.0, 0.75, 0.0]);
        // pixel (2.5, 3.5) of a centred 90° 8-wide camera: optical x = (2.5−4)/4 · 4 = −1.5
        // → left of the view (world +y), optical y = (3.5−3)/4·4 = 0.5 → below (world −z)
        assert!((p.pos.y - 1.5).abs() < 1e-9 && (p.pos.z - 0.5).abs() < 1e-9);
        let m = init_from_depth(&frames, Appearance::Lite, &cfg, &mut Rng::new(1)).unwrap();
        assert_eq!(m.len(), 48);
        // grid spacing 1 m on the wall → 3-NN mean d² = 1 → scale 1
        let s = m.log_scale[3 * (3 * 8 + 2)].exp();
        assert!((s - 1.0).abs() < 1e-5, "{s}");
        assert!((1.0 / (1.0 + (-m.opacity[0]).exp()) - 0.1).abs() < 1e-6);
        assert_eq!(m.t_center[5], 0.3);
        let bad = ImageF32::new(7, 6, 1);
        let frames = [InitFrame {
            depth: &bad,
            ..frames[0]
        }];
        assert!(matches!(
            unproject(&frames, &cfg),
            Err(InitError::Frame { index: 0, .. })
        ));
    }

    #[test]
    fn later_frames_keep_only_isolated_points() {
        let mk = |x: f64, t: f32| TimedPoint {
            pos: DVec3::new(x, 0.0, 0.0),
            rgb: [0.0; 3],
            time: t,
        };
        let mut pts: Vec<TimedPoint> = (0..10).map(|i| mk(i as f64, 0.0)).collect();
        // later frame: 3 points on top of existing ones, 1 far away
        pts.extend([mk(1.0, 0.5), mk(2.0, 0.5), mk(3.0, 0.5), mk(50.0, 0.5)]);
        let kept = select_isolated(pts, 0.25);
        assert_eq!(kept.len(), 11);
        assert_eq!(kept[10].pos.x, 50.0);
    }

    #[test]
    fn extent_follows_3dgs() {
        let cam = |x: f64| PinholeCamera {
            intrinsics: Pinhole::from_fov(8, 8, 90.0),
            pose: Pose::look_along(DVec3::new(x, 0.0, 0.0), DVec3::X),
        };
        let cams = [cam(-5.0), cam(5.0)];
        assert!((camera_extent(&cams, 1.0) - 5.5).abs() < 1e-12);
        let one = [cam(2.0), cam(2.0)];
        assert_eq!(camera_extent(&one, 7.0), 7.0);
    }
}
