//! Owns poses and camera models: equirectangular (ERP) panoramas, pinhole views, cubemap
//! faces, the 120-view set, and resampling between them. Does not own images themselves
//! (`img`) or anything that renders a scene (`scene`, `splat`).
//!
//! Conventions (pinned in DESIGN.md, tested below):
//! - World: right-handed, z up, metres. Camera *body* frame: x forward, y left, z up.
//! - Pinhole *optical* frame: x right, y down, z forward (OpenCV). Pixel centres sit at
//!   (i + 0.5, j + 0.5) in continuous pixel coordinates; this holds for every image here.
//! - Poses are camera-to-world (`T_world_cam`, body frame).
//! - ERP W×H: column u → longitude φ = 2π((u+0.5)/W − 0.5), row v → latitude
//!   θ = π(0.5 − (v+0.5)/H), body direction d = (cosθ cosφ, −cosθ sinφ, sinθ).
//! - ERP depth is the range along the ray (metres); pinhole depth is optical z.

use crate::img::ImageF32;
use glam::{DMat3, DQuat, DVec2, DVec3};
use serde::{Deserialize, Serialize};
use std::f64::consts::{PI, TAU};

/// Errors from validating geometric input (poses from bags, camera parameters).
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum GeometryError {
    /// Occurs when a pose has a NaN or infinite component.
    #[error("pose has a non-finite component: {0}")]
    NonFinite(String),
    /// Occurs when a quaternion's norm is further than the tolerance from 1.
    #[error("quaternion is not unit length (norm {norm:.6})")]
    NonUnitQuaternion { norm: f64 },
    /// Occurs when camera intrinsics are impossible (non-positive size or focal length).
    #[error("invalid camera intrinsics: {0}")]
    BadIntrinsics(String),
}

/// Tolerance on |‖q‖ − 1| for poses read from input (ROS tools write ~1e-9 accuracy,
/// hand-written YAML often four decimals).
pub const QUAT_NORM_TOL: f64 = 1e-3;

/// A rigid transform, camera body frame to world (`T_world_cam`).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Pose {
    pub rotation: DQuat,
    pub translation: DVec3,
}

impl Default for Pose {
    fn default() -> Self {
        Self::IDENTITY
    }
}

impl Pose {
    pub const IDENTITY: Pose = Pose {
        rotation: DQuat::IDENTITY,
        translation: DVec3::ZERO,
    };

    pub fn new(rotation: DQuat, translation: DVec3) -> Self {
        Self {
            rotation,
            translation,
        }
    }

    /// Validates a pose from outside (bags, messages): finite, and a unit quaternion
    /// within `QUAT_NORM_TOL`; the quaternion is then renormalised.
    pub fn try_from_parts(q: [f64; 4], t: [f64; 3]) -> Result<Self, GeometryError> {
        if q.iter().chain(t.iter()).any(|v| !v.is_finite()) {
            return Err(GeometryError::NonFinite(format!("q = {q:?}, t = {t:?}")));
        }
        let quat = DQuat::from_xyzw(q[0], q[1], q[2], q[3]);
        let norm = quat.length();
        if (norm - 1.0).abs() > QUAT_NORM_TOL {
            return Err(GeometryError::NonUnitQuaternion { norm });
        }
        Ok(Self::new(quat / norm, DVec3::from_array(t)))
    }

    /// A camera at `position` whose body x axis looks along `forward` with z as close to
    /// world up as possible.
    pub fn look_along(position: DVec3, forward: DVec3) -> Self {
        Self::new(look_rotation(forward, DVec3::Z), position)
    }

    pub fn transform_point(&self, p: DVec3) -> DVec3 {
        self.rotation * p + self.translation
    }

    pub fn transform_vector(&self, v: DVec3) -> DVec3 {
        self.rotation * v
    }

    pub fn inverse(&self) -> Pose {
        let r = self.rotation.conjugate();
        Pose::new(r, -(r * self.translation))
    }

    /// `self ∘ other` (apply `other` first).
    pub fn compose(&self, other: &Pose) -> Pose {
        Pose::new(
            self.rotation * other.rotation,
            self.rotation * other.translation + self.translation,
        )
    }
}

/// Rotation whose columns are (forward, left, up) for a body frame looking along `forward`
/// with `up_hint` as up; falls back to world x when forward is parallel to the hint.
pub fn look_rotation(forward: DVec3, up_hint: DVec3) -> DQuat {
    let x = forward.normalize();
    let mut z = up_hint - x * x.dot(up_hint);
    if z.length_squared() < 1e-12 {
        let alt = if x.x.abs() < 0.9 { DVec3::X } else { DVec3::Y };
        z = alt - x * x.dot(alt);
    }
    let z = z.normalize();
    let y = z.cross(x);
    DQuat::from_mat3(&DMat3::from_cols(x, y, z)).normalize()
}

/// Optical (x right, y down, z forward) → body (x forward, y left, z up).
pub fn optical_to_body(v: DVec3) -> DVec3 {
    DVec3::new(v.z, -v.x, -v.y)
}

/// Body → optical; inverse of `optical_to_body`.
pub fn body_to_optical(v: DVec3) -> DVec3 {
    DVec3::new(-v.y, -v.z, v.x)
}

/// The rotation taking optical-frame vectors to body-frame vectors.
pub fn optical_to_body_rotation() -> DQuat {
    DQuat::from_mat3(&DMat3::from_cols(
        optical_to_body(DVec3::X),
        optical_to_body(DVec3::Y),
        optical_to_body(DVec3::Z),
    ))
}

/// An equirectangular panorama's size (W = 2H by convention, not enforced).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Erp {
    pub width: usize,
    pub height: usize,
}

impl Erp {
    pub fn new(width: usize, height: usize) -> Self {
        Self { width, height }
    }

    /// Body-frame unit direction through continuous pixel coordinates (centres at i+0.5).
    pub fn dir_at(&self, x: f64, y: f64) -> DVec3 {
        let phi = TAU * (x / self.width as f64 - 0.5);
        let theta = PI * (0.5 - y / self.height as f64);
        lonlat_to_dir(phi, theta)
    }

    /// Direction through the centre of pixel (u, v).
    pub fn pixel_dir(&self, u: usize, v: usize) -> DVec3 {
        self.dir_at(u as f64 + 0.5, v as f64 + 0.5)
    }

    /// Continuous pixel coordinates of a body-frame direction (x in [0, W), y in [0, H]).
    pub fn project(&self, d: DVec3) -> DVec2 {
        let (phi, theta) = dir_to_lonlat(d);
        DVec2::new(
            (phi / TAU + 0.5) * self.width as f64,
            (0.5 - theta / PI) * self.height as f64,
        )
    }

    /// Solid angle of one pixel in row v (for area-weighted statistics).
    pub fn pixel_solid_angle(&self, v: usize) -> f64 {
        let dphi = TAU / self.width as f64;
        let t0 = PI * (0.5 - v as f64 / self.height as f64);
        let t1 = PI * (0.5 - (v + 1) as f64 / self.height as f64);
        dphi * (t0.sin() - t1.sin()).abs()
    }
}

/// Longitude φ (0 forward, positive to the right) and latitude θ (positive up) → body dir.
pub fn lonlat_to_dir(phi: f64, theta: f64) -> DVec3 {
    let (st, ct) = theta.sin_cos();
    let (sp, cp) = phi.sin_cos();
    DVec3::new(ct * cp, -ct * sp, st)
}

/// Body direction → (φ in (−π, π], θ in [−π/2, π/2]).
pub fn dir_to_lonlat(d: DVec3) -> (f64, f64) {
    let n = d.normalize();
    let phi = (-n.y).atan2(n.x);
    let theta = n.z.clamp(-1.0, 1.0).asin();
    (phi, theta)
}

/// Pinhole intrinsics in the optical frame; pixel centres at (i + 0.5, j + 0.5).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Pinhole {
    pub width: usize,
    pub height: usize,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
}

impl Pinhole {
    /// A centred pinhole with the given horizontal field of view (square pixels).
    pub fn from_fov(width: usize, height: usize, hfov_deg: f64) -> Self {
        let fx = 0.5 * width as f64 / (0.5 * hfov_deg.to_radians()).tan();
        Self {
            width,
            height,
            fx,
            fy: fx,
            cx: 0.5 * width as f64,
            cy: 0.5 * height as f64,
        }
    }

    pub fn validate(&self) -> Result<(), GeometryError> {
        let ok = self.width > 0
            && self.height > 0
            && self.fx.is_finite()
            && self.fy.is_finite()
            && self.fx > 0.0
            && self.fy > 0.0
            && self.cx.is_finite()
            && self.cy.is_finite();
        if ok {
            Ok(())
        } else {
            Err(GeometryError::BadIntrinsics(format!("{self:?}")))
        }
    }

    /// Optical-frame ray (z = 1) through continuous pixel coordinates.
    pub fn ray(&self, x: f64, y: f64) -> DVec3 {
        DVec3::new((x - self.cx) / self.fx, (y - self.cy) / self.fy, 1.0)
    }

    /// Continuous pixel coordinates of an optical-frame point; `None` behind the camera.
    pub fn project(&self, p: DVec3) -> Option<DVec2> {
        if p.z <= 1e-9 {
            return None;
        }
        Some(DVec2::new(
            self.fx * p.x / p.z + self.cx,
            self.fy * p.y / p.z + self.cy,
        ))
    }

    /// Horizontal field of view in degrees.
    pub fn hfov_deg(&self) -> f64 {
        2.0 * (0.5 * self.width as f64 / self.fx).atan().to_degrees()
    }

    /// Row-major 3×3 K as in sensor_msgs/CameraInfo (with our +0.5 pixel-centre convention
    /// converted to ROS's integer-centre convention: c_ros = c − 0.5).
    pub fn k_ros(&self) -> [f64; 9] {
        [
            self.fx,
            0.0,
            self.cx - 0.5,
            0.0,
            self.fy,
            self.cy - 0.5,
            0.0,
            0.0,
            1.0,
        ]
    }

    /// Inverse of `k_ros`.
    pub fn from_k_ros(width: usize, height: usize, k: &[f64; 9]) -> Self {
        Self {
            width,
            height,
            fx: k[0],
            fy: k[4],
            cx: k[2] + 0.5,
            cy: k[5] + 0.5,
        }
    }
}

/// A perspective camera in the world: intrinsics plus the body-frame pose.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct PinholeCamera {
    pub intrinsics: Pinhole,
    /// `T_world_cam` of the camera's body frame (x forward); the optical frame is derived.
    pub pose: Pose,
}

impl PinholeCamera {
    /// Rotation optical → world.
    pub fn rot_world_optical(&self) -> DQuat {
        self.pose.rotation * optical_to_body_rotation()
    }

    /// World-to-optical transform (what a rasterizer's view matrix is).
    pub fn world_to_optical(&self) -> Pose {
        Pose::new(self.rot_world_optical(), self.pose.translation).inverse()
    }

    /// World-space unit ray direction through continuous pixel coordinates.
    pub fn world_ray(&self, x: f64, y: f64) -> DVec3 {
        (self.rot_world_optical() * self.intrinsics.ray(x, y)).normalize()
    }

    /// Camera centre in the world.
    pub fn centre(&self) -> DVec3 {
        self.pose.translation
    }
}

/// Cubemap faces, in py360convert's order F R B L U D, expressed in our body frame.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum CubeFace {
    Front,
    Right,
    Back,
    Left,
    Up,
    Down,
}

impl CubeFace {
    pub const ALL: [CubeFace; 6] = [
        CubeFace::Front,
        CubeFace::Right,
        CubeFace::Back,
        CubeFace::Left,
        CubeFace::Up,
        CubeFace::Down,
    ];

    /// Rotation from the face's own body frame (x = face normal) to the panorama body
    /// frame. Up's top image row points backward, Down's forward (as in py360convert).
    pub fn rotation(self) -> DQuat {
        use std::f64::consts::FRAC_PI_2;
        match self {
            CubeFace::Front => DQuat::IDENTITY,
            CubeFace::Right => DQuat::from_rotation_z(-FRAC_PI_2),
            CubeFace::Back => DQuat::from_rotation_z(PI),
            CubeFace::Left => DQuat::from_rotation_z(FRAC_PI_2),
            CubeFace::Up => DQuat::from_rotation_y(-FRAC_PI_2),
            CubeFace::Down => DQuat::from_rotation_y(FRAC_PI_2),
        }
    }

    /// The face a body direction falls on (largest absolute component).
    pub fn of_dir(d: DVec3) -> CubeFace {
        let a = d.abs();
        if a.x >= a.y && a.x >= a.z {
            if d.x >= 0.0 {
                CubeFace::Front
            } else {
                CubeFace::Back
            }
        } else if a.y >= a.z {
            if d.y >= 0.0 {
                CubeFace::Left
            } else {
                CubeFace::Right
            }
        } else if d.z >= 0.0 {
            CubeFace::Up
        } else {
            CubeFace::Down
        }
    }

    /// The 90° pinhole of a face with `size` pixels a side (f = size/2).
    pub fn intrinsics(size: usize) -> Pinhole {
        Pinhole::from_fov(size, size, 90.0)
    }

    /// The pinhole of a face of `size` core pixels with `pad` more on every side (the
    /// same focal length f = size/2, so the central `size` pixels are the 90° face):
    /// the overlap `padded_cubemap_to_erp` blends across the face edges.
    pub fn padded_intrinsics(size: usize, pad: usize) -> Pinhole {
        let n = size + 2 * pad;
        let f = 0.5 * size as f64;
        Pinhole {
            width: n,
            height: n,
            fx: f,
            fy: f,
            cx: 0.5 * n as f64,
            cy: 0.5 * n as f64,
        }
    }
}

/// Six cubemap face images in `CubeFace::ALL` order.
#[derive(Clone, Debug)]
pub struct Cubemap {
    pub size: usize,
    pub faces: Vec<ImageF32>,
}

/// Which of the five small views around a direction, or the wide one.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum ViewKind {
    Centre,
    YawLeft,
    YawRight,
    PitchUp,
    PitchDown,
    Wide,
}

/// Parameters of the 120-view set (20 directions × (centre + 4 offsets) + 20 wide views).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ViewSetParams {
    /// Image side in pixels (square views).
    pub size: usize,
    /// Field of view of the 100 regular views, degrees. 90° covers the sphere with overlap
    /// because the 20 directions' covering radius is 37.4° < 45°.
    pub fov_deg: f64,
    /// Field of view of the 20 wide views, degrees.
    pub wide_fov_deg: f64,
    /// Offset δ of the 4 side views in yaw and pitch, degrees.
    pub offset_deg: f64,
}

impl Default for ViewSetParams {
    fn default() -> Self {
        Self {
            size: 128,
            fov_deg: 90.0,
            wide_fov_deg: 120.0,
            offset_deg: 10.0,
        }
    }
}

/// One perspective view cut from a panorama: where it looks relative to the panorama body.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ViewSpec {
    /// Index in 0..120.
    pub index: usize,
    /// Which of the 20 directions.
    pub direction: usize,
    pub kind: ViewKind,
    /// Rotation from the view's body frame to the panorama body frame.
    pub rotation: DQuat,
    pub intrinsics: Pinhole,
}

impl ViewSpec {
    /// The world camera of this view for a panorama at `pano_pose`.
    pub fn camera(&self, pano_pose: &Pose) -> PinholeCamera {
        PinholeCamera {
            intrinsics: self.intrinsics,
            pose: Pose::new(pano_pose.rotation * self.rotation, pano_pose.translation),
        }
    }
}

/// The 20 unit directions of the regular dodecahedron's vertices:
/// (±1, ±1, ±1)/√3, (0, ±1/φ, ±φ)/√3, (±1/φ, ±φ, 0)/√3, (±φ, 0, ±1/φ)/√3, φ the golden ratio.
pub fn dodecahedron_directions() -> Vec<DVec3> {
    let g = (1.0 + 5f64.sqrt()) / 2.0;
    let ig = 1.0 / g;
    let mut v = Vec::with_capacity(20);
    for sx in [-1.0, 1.0] {
        for sy in [-1.0, 1.0] {
            for sz in [-1.0, 1.0] {
                v.push(DVec3::new(sx, sy, sz));
            }
        }
    }
    for a in [-1.0, 1.0] {
        for b in [-1.0, 1.0] {
            v.push(DVec3::new(0.0, a * ig, b * g));
            v.push(DVec3::new(a * ig, b * g, 0.0));
            v.push(DVec3::new(a * g, 0.0, b * ig));
        }
    }
    v.into_iter().map(|d| d.normalize()).collect()
}

/// The 120-view set: for each of the 20 directions a centre view, yaw ±δ, pitch ±δ, and
/// one wide-FoV view; indices run direction-major (6 views per direction).
pub fn view_set(params: &ViewSetParams) -> Vec<ViewSpec> {
    let regular = Pinhole::from_fov(params.size, params.size, params.fov_deg);
    let wide = Pinhole::from_fov(params.size, params.size, params.wide_fov_deg);
    let delta = params.offset_deg.to_radians();
    let mut out = Vec::with_capacity(120);
    for (di, d) in dodecahedron_directions().into_iter().enumerate() {
        let base = look_rotation(d, DVec3::Z);
        // Yaw turns about the panorama's up axis (longitude ± δ, the view stays upright);
        // pitch turns about the view's own left axis (x tips toward +z for "up").
        let id = DQuat::IDENTITY;
        let kinds = [
            (ViewKind::Centre, id, id, regular),
            (
                ViewKind::YawLeft,
                DQuat::from_rotation_z(delta),
                id,
                regular,
            ),
            (
                ViewKind::YawRight,
                DQuat::from_rotation_z(-delta),
                id,
                regular,
            ),
            (
                ViewKind::PitchUp,
                id,
                DQuat::from_rotation_y(-delta),
                regular,
            ),
            (
                ViewKind::PitchDown,
                id,
                DQuat::from_rotation_y(delta),
                regular,
            ),
            (ViewKind::Wide, id, id, wide),
        ];
        for (kind, pre, post, intr) in kinds {
            out.push(ViewSpec {
                index: out.len(),
                direction: di,
                kind,
                rotation: (pre * base * post).normalize(),
                intrinsics: intr,
            });
        }
    }
    out
}

/// Where every pixel of a perspective view falls in an ERP panorama of one size: the
/// continuous source coordinates, computed once (ray, rotation, longitude/latitude) and
/// reused for every panorama cut with the same view — the 120-view set is the same for
/// every camera and frame of a rig, so a rig computes its trigonometry once instead of
/// once per pixel per panorama. Sampling through it equals [`erp_to_pinhole`] exactly
/// (which is built on it).
#[derive(Clone, Debug)]
pub struct PinholeSampling {
    erp: (usize, usize),
    width: usize,
    height: usize,
    coords: Vec<DVec2>,
}

impl PinholeSampling {
    /// The source coordinates of view `intr` at `rot_pano_view` in a `erp_w`×`erp_h`
    /// panorama.
    pub fn new(erp_w: usize, erp_h: usize, rot_pano_view: DQuat, intr: &Pinhole) -> Self {
        let erp = Erp::new(erp_w, erp_h);
        let rot = rot_pano_view * optical_to_body_rotation();
        let mut coords = Vec::with_capacity(intr.width * intr.height);
        for y in 0..intr.height {
            for x in 0..intr.width {
                let ray = intr.ray(x as f64 + 0.5, y as f64 + 0.5);
                coords.push(erp.project(rot * ray));
            }
        }
        Self {
            erp: (erp_w, erp_h),
            width: intr.width,
            height: intr.height,
            coords,
        }
    }

    /// The view cut from `erp_img` (bilinear, or nearest for masks); `None` when the
    /// panorama is not the size this sampling was made for.
    pub fn sample(&self, erp_img: &ImageF32, nearest: bool) -> Option<ImageF32> {
        if (erp_img.width, erp_img.height) != self.erp {
            return None;
        }
        let ch = erp_img.channels;
        let mut out = ImageF32::new(self.width, self.height, ch);
        for (px, p) in out.data.chunks_mut(ch.max(1)).zip(&self.coords) {
            if nearest {
                erp_img.sample_nearest(p.x, p.y, true, px);
            } else {
                erp_img.sample_bilinear(p.x, p.y, true, px);
            }
        }
        Some(out)
    }
}

/// Resamples an ERP image into a perspective view rotated by `rot_pano_view` (view body →
/// panorama body). Bilinear for colour; nearest for depth/masks (no mixed surfaces).
pub fn erp_to_pinhole(
    erp_img: &ImageF32,
    rot_pano_view: DQuat,
    intr: &Pinhole,
    nearest: bool,
) -> ImageF32 {
    let sampling = PinholeSampling::new(erp_img.width, erp_img.height, rot_pano_view, intr);
    sampling
        .sample(erp_img, nearest)
        .unwrap_or_else(|| ImageF32::new(intr.width, intr.height, erp_img.channels))
}

/// Converts an ERP depth (range) view into a perspective view's optical z depth.
pub fn erp_range_to_pinhole_z(
    erp_range: &ImageF32,
    rot_pano_view: DQuat,
    intr: &Pinhole,
) -> ImageF32 {
    let mut out = erp_to_pinhole(erp_range, rot_pano_view, intr, true);
    for y in 0..intr.height {
        for x in 0..intr.width {
            let ray = intr.ray(x as f64 + 0.5, y as f64 + 0.5);
            let scale = 1.0 / ray.length();
            let v = out.get(x, y, 0);
            out.set(x, y, 0, (v as f64 * scale) as f32);
        }
    }
    out
}

/// Renders the six cube faces of an ERP image (bilinear).
pub fn erp_to_cubemap(erp_img: &ImageF32, size: usize) -> Cubemap {
    let intr = CubeFace::intrinsics(size);
    let faces = CubeFace::ALL
        .iter()
        .map(|f| erp_to_pinhole(erp_img, f.rotation(), &intr, false))
        .collect();
    Cubemap { size, faces }
}

/// Resamples a cubemap into an ERP image of the given size (bilinear within each face).
pub fn cubemap_to_erp(cube: &Cubemap, erp: Erp) -> ImageF32 {
    let ch = cube.faces.first().map(|f| f.channels).unwrap_or(3);
    let mut out = ImageF32::new(erp.width, erp.height, ch);
    let intr = CubeFace::intrinsics(cube.size);
    let inv: Vec<DQuat> = CubeFace::ALL
        .iter()
        .map(|f| (f.rotation() * optical_to_body_rotation()).conjugate())
        .collect();
    let mut px = vec![0.0f32; ch];
    for v in 0..erp.height {
        for u in 0..erp.width {
            let d = erp.pixel_dir(u, v);
            let face = CubeFace::of_dir(d);
            let fi = CubeFace::ALL.iter().position(|f| *f == face).unwrap_or(0);
            let p_opt = inv[fi] * d;
            let uv = intr
                .project(p_opt)
                .unwrap_or(DVec2::splat(0.5 * cube.size as f64));
            cube.faces[fi].sample_bilinear(uv.x, uv.y, false, &mut px);
            let i = out.idx(u, v, 0);
            out.data[i..i + ch].copy_from_slice(&px);
        }
    }
    out
}

/// Resamples a cubemap of padded faces (`CubeFace::padded_intrinsics(cube.size, pad)`:
/// `cube.size + 2·pad` pixels a side) into an ERP image without seams: every direction
/// takes each face that sees it within the padding, weighted by how far inside that
/// face it lies — `w = clamp((1 + m − s) / 2m, 0, 1)` with `s = max(|x/z|, |y/z|)` the
/// face's tangent coordinate (1 on its edge) and `m = 2·pad / size` the padding in those
/// units — and the weights are normalised. On a face edge both faces weigh the same and
/// the weight of each falls to 0 `pad` pixels beyond its edge, so a renderer whose faces
/// disagree near an edge (an EWA splat linearised about two view directions, a Jacobian
/// clamp) shows a gradual transition over 2·pad pixels instead of a step; a direction
/// deep inside a face takes that face alone, bilinearly. `pad == 0` is `cubemap_to_erp`.
pub fn padded_cubemap_to_erp(cube: &Cubemap, pad: usize, erp: Erp) -> ImageF32 {
    if pad == 0 {
        return cubemap_to_erp(cube, erp);
    }
    let ch = cube.faces.first().map(|f| f.channels).unwrap_or(3);
    let mut out = ImageF32::new(erp.width, erp.height, ch);
    let intr = CubeFace::padded_intrinsics(cube.size, pad);
    let m = 2.0 * pad as f64 / cube.size.max(1) as f64;
    let inv: Vec<DQuat> = CubeFace::ALL
        .iter()
        .map(|f| (f.rotation() * optical_to_body_rotation()).conjugate())
        .collect();
    let mut px = vec![0.0f32; ch];
    let mut acc = vec![0.0f64; ch];
    for v in 0..erp.height {
        for u in 0..erp.width {
            let d = erp.pixel_dir(u, v);
            acc.iter_mut().for_each(|a| *a = 0.0);
            let mut wsum = 0.0;
            for (fi, q) in inv.iter().enumerate() {
                let p = *q * d;
                if p.z <= 1e-9 {
                    continue;
                }
                let s = (p.x / p.z).abs().max((p.y / p.z).abs());
                let w = ((1.0 + m - s) / (2.0 * m)).clamp(0.0, 1.0);
                if w <= 0.0 {
                    continue;
                }
                let (Some(uv), Some(face)) = (intr.project(p), cube.faces.get(fi)) else {
                    continue;
                };
                face.sample_bilinear(uv.x, uv.y, false, &mut px);
                for (a, x) in acc.iter_mut().zip(&px) {
                    *a += w * *x as f64;
                }
                wsum += w;
            }
            let i = out.idx(u, v, 0);
            if wsum > 0.0 {
                for (o, a) in out.data[i..i + ch].iter_mut().zip(&acc) {
                    *o = (*a / wsum) as f32;
                }
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Padded faces of a smooth function of the direction resample to that function
    /// everywhere (also across the face edges); with faces that disagree by a constant
    /// (face k holds f + 0.1·k), the padded resampling has no step at the face edges: the
    /// largest column-to-column change at the ±45°, ±135° columns is at most the
    /// blend's gradient, while the unpadded resampling jumps by the full disagreement.
    #[test]
    fn padded_faces_resample_without_seams() {
        let (size, pad) = (32usize, 4usize);
        let intr = CubeFace::padded_intrinsics(size, pad);
        let n = size + 2 * pad;
        let f = |d: DVec3| 0.5 + 0.3 * d.x - 0.2 * d.y + 0.1 * d.z * d.x;
        let faces = |offset: f64, padded: bool| -> Cubemap {
            let faces = CubeFace::ALL
                .iter()
                .enumerate()
                .map(|(k, face)| {
                    let (w, pin) = if padded {
                        (n, intr)
                    } else {
                        (size, CubeFace::intrinsics(size))
                    };
                    let mut img = ImageF32::new(w, w, 1);
                    let rot = face.rotation() * optical_to_body_rotation();
                    for y in 0..w {
                        for x in 0..w {
                            let d = (rot * pin.ray(x as f64 + 0.5, y as f64 + 0.5)).normalize();
                            img.set(x, y, 0, (f(d) + offset * k as f64) as f32);
                        }
                    }
                    img
                })
                .collect();
            Cubemap { size, faces }
        };
        let erp = Erp::new(128, 64);
        let smooth = padded_cubemap_to_erp(&faces(0.0, true), pad, erp);
        for v in 0..64 {
            for u in 0..128 {
                let want = f(erp.pixel_dir(u, v));
                let got = smooth.get(u, v, 0) as f64;
                assert!((got - want).abs() < 0.01, "({u}, {v}): {got} vs {want}");
            }
        }
        // faces that disagree: the largest equatorial column step
        let step = |img: &ImageF32, u: usize| {
            (28..36)
                .map(|v| (img.get(u + 1, v, 0) - img.get(u, v, 0)).abs())
                .fold(0.0f32, f32::max)
        };
        let padded = padded_cubemap_to_erp(&faces(0.1, true), pad, erp);
        let plain = cubemap_to_erp(&faces(0.1, false), erp);
        let seams = [15usize, 47, 79, 111];
        let worst = |img: &ImageF32| seams.iter().map(|&u| step(img, u)).fold(0.0, f32::max);
        assert!(
            worst(&plain) > 0.09,
            "the unpadded resampling steps at an edge"
        );
        assert!(
            worst(&padded) < 0.05,
            "padded: a step of {} at an edge",
            worst(&padded)
        );
    }

    /// A sampling cuts the same view from every panorama of its size (the colour of a
    /// pixel is the panorama's at that pixel's direction), refuses other sizes, and the
    /// nearest cut of a {0, 1} mask stays in {0, 1}.
    #[test]
    fn a_pinhole_sampling_is_reused_across_panoramas() {
        let intr = Pinhole::from_fov(16, 16, 90.0);
        let rot = DQuat::from_rotation_z(0.7) * DQuat::from_rotation_x(0.2);
        let s = PinholeSampling::new(64, 32, rot, &intr);
        let erp = Erp::new(64, 32);
        for k in 0..3 {
            // a smooth panorama: colour = a function of the direction
            let mut img = ImageF32::new(64, 32, 3);
            for y in 0..32 {
                for x in 0..64 {
                    let d = erp.dir_at(x as f64 + 0.5, y as f64 + 0.5);
                    for c in 0..3 {
                        img.set(x, y, c, (0.5 + 0.4 * d[c] * (k + 1) as f64 / 3.0) as f32);
                    }
                }
            }
            let cut = s.sample(&img, false).expect("same size");
            let (x, y) = (5usize, 11usize);
            let d = rot * optical_to_body_rotation() * intr.ray(x as f64 + 0.5, y as f64 + 0.5);
            let d = d.normalize();
            for c in 0..3 {
                let want = 0.5 + 0.4 * d[c] * (k + 1) as f64 / 3.0;
                assert!(
                    (cut.get(x, y, c) as f64 - want).abs() < 0.02,
                    "panorama {k} channel {c}"
                );
            }
        }
        assert!(s.sample(&ImageF32::new(32, 16, 3), false).is_none());
        let mut mask = ImageF32::new(64, 32, 1);
        for (i, v) in mask.data.iter_mut().enumerate() {
            *v = (i % 3 == 0) as u8 as f32;
        }
        let m = s.sample(&mask, true).expect("mask");
        assert!(m.data.iter().all(|v| *v == 0.0 || *v == 1.0));
    }

    fn close(a: DVec3, b: DVec3, tol: f64) -> bool {
        (a - b).length() < tol
    }

    #[test]
    fn erp_known_directions() {
        let erp = Erp::new(1024, 512);
        // The centre column looks along body +x (its left edge is exactly φ = 0).
        let d = erp.dir_at(512.0, 256.0);
        assert!(close(d, DVec3::X, 1e-12), "{d}");
        // Top row looks up.
        assert!(erp.pixel_dir(100, 0).z > 0.999);
        assert!(erp.pixel_dir(100, 511).z < -0.999);
        // A quarter to the right of centre turns right (−y in the body frame).
        let r = erp.dir_at(768.0, 256.0);
        assert!(close(r, -DVec3::Y, 1e-12), "{r}");
        let l = erp.dir_at(256.0, 256.0);
        assert!(close(l, DVec3::Y, 1e-12), "{l}");
        // Both image edges look backward.
        assert!(close(erp.dir_at(0.0, 256.0), -DVec3::X, 1e-12));
    }

    #[test]
    fn erp_round_trip() {
        let erp = Erp::new(64, 32);
        for v in 0..32 {
            for u in 0..64 {
                let d = erp.pixel_dir(u, v);
                assert!((d.length() - 1.0).abs() < 1e-12);
                let p = erp.project(d);
                assert!((p.x - (u as f64 + 0.5)).abs() < 1e-9, "{u} {v} {p}");
                assert!((p.y - (v as f64 + 0.5)).abs() < 1e-9);
            }
        }
    }

    #[test]
    fn pinhole_round_trip_and_axes() {
        let k = Pinhole::from_fov(40, 30, 70.0);
        for (x, y) in [(0.5, 0.5), (20.0, 15.0), (39.5, 29.5), (3.25, 17.75)] {
            let r = k.ray(x, y) * 7.3;
            let p = k.project(r).unwrap();
            assert!((p.x - x).abs() < 1e-9 && (p.y - y).abs() < 1e-9);
        }
        assert!(k.project(DVec3::new(0.0, 0.0, -1.0)).is_none());
        assert!((k.hfov_deg() - 70.0).abs() < 1e-9);
        // Optical z is body x; optical x (right) is body −y; optical y (down) is body −z.
        assert_eq!(optical_to_body(DVec3::Z), DVec3::X);
        assert_eq!(optical_to_body(DVec3::X), -DVec3::Y);
        assert_eq!(optical_to_body(DVec3::Y), -DVec3::Z);
        let r = optical_to_body_rotation();
        for v in [DVec3::X, DVec3::Y, DVec3::new(0.3, -2.0, 1.0)] {
            assert!(close(r * v, optical_to_body(v), 1e-12));
            assert!(close(body_to_optical(optical_to_body(v)), v, 1e-12));
        }
        let kr = k.k_ros();
        assert_eq!(Pinhole::from_k_ros(40, 30, &kr), k);
    }

    #[test]
    fn camera_world_to_optical_consistent() {
        let pose = Pose::new(
            DQuat::from_euler(glam::EulerRot::ZYX, 0.4, -0.2, 0.1),
            DVec3::new(1.0, 2.0, 3.0),
        );
        let cam = PinholeCamera {
            intrinsics: Pinhole::from_fov(64, 48, 90.0),
            pose,
        };
        let w2o = cam.world_to_optical();
        let ray = cam.world_ray(10.5, 40.5);
        let p = cam.centre() + ray * 5.0;
        let po = w2o.transform_point(p);
        let px = cam.intrinsics.project(po).unwrap();
        assert!((px.x - 10.5).abs() < 1e-9 && (px.y - 40.5).abs() < 1e-9);
        // A point straight ahead along body x projects to the principal point.
        let ahead = pose.transform_point(DVec3::new(4.0, 0.0, 0.0));
        let c = cam.intrinsics.project(w2o.transform_point(ahead)).unwrap();
        assert!((c.x - 32.0).abs() < 1e-9 && (c.y - 24.0).abs() < 1e-9);
    }

    #[test]
    fn pose_validation_and_algebra() {
        assert!(Pose::try_from_parts([0.0, 0.0, 0.0, 1.0], [1.0, 2.0, 3.0]).is_ok());
        assert!(matches!(
            Pose::try_from_parts([0.0, 0.0, 0.0, f64::NAN], [0.0; 3]),
            Err(GeometryError::NonFinite(_))
        ));
        assert!(matches!(
            Pose::try_from_parts([0.0, 0.0, 0.0, 2.0], [0.0; 3]),
            Err(GeometryError::NonUnitQuaternion { .. })
        ));
        let a = Pose::look_along(DVec3::new(1.0, 0.0, 2.0), DVec3::new(0.0, 1.0, 0.0));
        let p = DVec3::new(0.3, -0.7, 5.0);
        assert!(close(
            a.inverse().transform_point(a.transform_point(p)),
            p,
            1e-12
        ));
        let c = a.compose(&a.inverse());
        assert!(close(c.transform_point(p), p, 1e-12));
        assert!(close(a.transform_vector(DVec3::X), DVec3::Y, 1e-12));
        assert!(close(a.transform_vector(DVec3::Z), DVec3::Z, 1e-12));
    }

    #[test]
    fn dodecahedron_neighbour_angle_and_covering_radius() {
        let dirs = dodecahedron_directions();
        assert_eq!(dirs.len(), 20);
        let expected = (5f64.sqrt() / 3.0).acos().to_degrees();
        assert!((expected - 41.81).abs() < 0.01);
        for (i, a) in dirs.iter().enumerate() {
            let mut angles: Vec<f64> = dirs
                .iter()
                .enumerate()
                .filter(|(j, _)| *j != i)
                .map(|(_, b)| a.dot(*b).clamp(-1.0, 1.0).acos().to_degrees())
                .collect();
            angles.sort_by(f64::total_cmp);
            for k in 0..3 {
                assert!((angles[k] - expected).abs() < 1e-6, "{i}: {angles:?}");
            }
            assert!(angles[3] > expected + 1.0);
        }
        // Covering radius: the farthest any direction is from its nearest view direction,
        // probed on a dense ERP grid.
        let erp = Erp::new(720, 360);
        let mut worst: f64 = 0.0;
        for v in 0..erp.height {
            for u in 0..erp.width {
                let d = erp.pixel_dir(u, v);
                let best = dirs.iter().map(|c| c.dot(d)).fold(-1.0, f64::max);
                worst = worst.max(best.clamp(-1.0, 1.0).acos().to_degrees());
            }
        }
        assert!(worst <= 37.4, "covering radius {worst}");
        assert!(worst > 37.0, "covering radius {worst}");
    }

    #[test]
    fn view_set_has_120_views_looking_where_claimed() {
        let p = ViewSetParams::default();
        let views = view_set(&p);
        assert_eq!(views.len(), 120);
        let dirs = dodecahedron_directions();
        for v in &views {
            let fwd = v.rotation * DVec3::X;
            let ang = fwd
                .dot(dirs[v.direction])
                .clamp(-1.0, 1.0)
                .acos()
                .to_degrees();
            let (lon, lat) = dir_to_lonlat(fwd);
            let (lon0, lat0) = dir_to_lonlat(dirs[v.direction]);
            let dlon = (lon - lon0 + 3.0 * PI).rem_euclid(TAU) - PI;
            match v.kind {
                ViewKind::Centre | ViewKind::Wide => assert!(ang < 1e-6),
                ViewKind::PitchUp | ViewKind::PitchDown => {
                    assert!((ang - p.offset_deg).abs() < 1e-6, "{ang}");
                    assert!(dlon.abs() < 1e-9);
                }
                ViewKind::YawLeft | ViewKind::YawRight => {
                    assert!((dlon.abs().to_degrees() - p.offset_deg).abs() < 1e-6);
                    assert!((lat - lat0).abs() < 1e-9);
                }
            }
            // Every view is upright: its left axis stays horizontal.
            assert!((v.rotation * DVec3::Y).z.abs() < 1e-9);
        }
        let up = views.iter().find(|v| v.kind == ViewKind::PitchUp).unwrap();
        let centre = views[up.direction * 6];
        assert!((up.rotation * DVec3::X).z > (centre.rotation * DVec3::X).z);
        let yl = views[1];
        assert_eq!(yl.kind, ViewKind::YawLeft);
        let (_, left_c) = centre_of(&views, yl.direction);
        // yaw left turns toward the centre view's +y (left)
        assert!((yl.rotation * DVec3::X).dot(left_c) > 0.0);
        assert!((views[5].intrinsics.hfov_deg() - p.wide_fov_deg).abs() < 1e-9);
    }

    fn centre_of(views: &[ViewSpec], d: usize) -> (DVec3, DVec3) {
        let c = views[d * 6];
        (c.rotation * DVec3::X, c.rotation * DVec3::Y)
    }

    /// A smooth colour function of direction, used to test resampling.
    fn smooth(d: DVec3) -> [f32; 3] {
        [
            (0.5 + 0.4 * d.x) as f32,
            (0.5 + 0.4 * d.y) as f32,
            (0.5 + 0.4 * d.z * d.x) as f32,
        ]
    }

    fn smooth_erp(erp: Erp) -> ImageF32 {
        let mut img = ImageF32::new(erp.width, erp.height, 3);
        for v in 0..erp.height {
            for u in 0..erp.width {
                let c = smooth(erp.pixel_dir(u, v));
                for (k, ck) in c.iter().enumerate() {
                    img.set(u, v, k, *ck);
                }
            }
        }
        img
    }

    #[test]
    fn erp_to_pinhole_samples_the_right_directions() {
        let erp = Erp::new(512, 256);
        let img = smooth_erp(erp);
        let views = view_set(&ViewSetParams {
            size: 32,
            ..Default::default()
        });
        let mut max_err: f32 = 0.0;
        for v in views.iter().step_by(7) {
            let out = erp_to_pinhole(&img, v.rotation, &v.intrinsics, false);
            for y in 0..32 {
                for x in 0..32 {
                    let ray = v.intrinsics.ray(x as f64 + 0.5, y as f64 + 0.5);
                    let d = v.rotation * optical_to_body(ray);
                    let e = smooth(d.normalize());
                    for (k, ek) in e.iter().enumerate() {
                        max_err = max_err.max((out.get(x, y, k) - ek).abs());
                    }
                }
            }
        }
        assert!(max_err < 0.01, "max error {max_err}");
    }

    #[test]
    fn cubemap_round_trip_is_continuous_across_seams() {
        let erp = Erp::new(256, 128);
        let img = smooth_erp(erp);
        let cube = erp_to_cubemap(&img, 96);
        // Front face centre looks forward.
        let f = &cube.faces[0];
        let c = f.pixel(48, 48);
        let e = smooth(DVec3::X);
        assert!((c[0] - e[0]).abs() < 0.01);
        let back = cubemap_to_erp(&cube, erp);
        let mut max_err: f32 = 0.0;
        for v in 0..erp.height {
            for u in 0..erp.width {
                for k in 0..3 {
                    max_err = max_err.max((back.get(u, v, k) - img.get(u, v, k)).abs());
                }
            }
        }
        // A smooth field stays smooth: no jumps at the face seams beyond interpolation error.
        assert!(max_err < 0.02, "max error {max_err}");
        // Seams: neighbouring ERP pixels across a face boundary differ little.
        let mut max_step: f32 = 0.0;
        for v in 0..erp.height {
            for u in 0..erp.width {
                let u2 = (u + 1) % erp.width;
                let fa = CubeFace::of_dir(erp.pixel_dir(u, v));
                let fb = CubeFace::of_dir(erp.pixel_dir(u2, v));
                if fa != fb {
                    for k in 0..3 {
                        max_step = max_step.max((back.get(u, v, k) - back.get(u2, v, k)).abs());
                    }
                }
            }
        }
        assert!(max_step < 0.03, "seam step {max_step}");
    }

    #[test]
    fn cube_faces_point_where_named() {
        assert_eq!(CubeFace::of_dir(DVec3::X), CubeFace::Front);
        assert_eq!(CubeFace::of_dir(-DVec3::Y), CubeFace::Right);
        assert_eq!(CubeFace::of_dir(DVec3::Y), CubeFace::Left);
        assert_eq!(CubeFace::of_dir(DVec3::Z), CubeFace::Up);
        for f in CubeFace::ALL {
            assert_eq!(CubeFace::of_dir(f.rotation() * DVec3::X), f);
        }
        // Up face: top image row (optical −y = body +z of the face frame) points backward.
        let top = CubeFace::Up.rotation() * DVec3::Z;
        assert!(close(top, -DVec3::X, 1e-12));
    }

    #[test]
    fn range_to_z_depth() {
        let erp = Erp::new(256, 128);
        let mut range = ImageF32::new(256, 128, 1);
        // A sphere of radius 5 around the camera: range 5 everywhere.
        range.data.fill(5.0);
        let intr = Pinhole::from_fov(16, 16, 90.0);
        let z = erp_range_to_pinhole_z(&range, DQuat::IDENTITY, &intr);
        let corner = z.get(0, 0, 0) as f64;
        let ray = intr.ray(0.5, 0.5);
        assert!((corner - 5.0 / ray.length()).abs() < 1e-4);
        let _ = erp;
    }
}
