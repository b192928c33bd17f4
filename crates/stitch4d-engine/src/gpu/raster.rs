//! Owns `GpuBackend`, the wgpu implementation of `splat::Backend<f32>`. Forward:
//! upload of the model, then two submissions per render —
//! 1. `project` (time functions, EWA projection, tile counts) and the exclusive scan of
//!    the counts; the one unavoidable readback is the intersection total (4 bytes), which
//!    sizes the key buffers (gsplat reads it back too);
//! 2. `emit` (tile/depth keys), the radix sort, per-tile `ranges`, `raster` (one workgroup
//!    per 16×16 tile) and `finish` (Lite colour or the Full MLP decode, alpha, depth), then
//!    one copy of the images and radii into a staging buffer.
//!
//! Semantics are the CPU reference's (`splat::backend` docs); `gpu::tests` compares them.
//! Buffers live here and only grow, so steady-state renders allocate nothing on the GPU.
//! The per-pixel state the backward pass needs (blended features, final transmittance,
//! last contributor) and the sorted intersections stay on the device; `backward` uploads
//! the pixel gradients, runs the decoder (Full), rasterizer and projection backward, and
//! reads every parameter gradient back once.
//!
//! Training steps are resident (`train::resident`, `gpu::resident`): the model and its
//! Adam moments are uploaded once and stay on the device; inside a step, forwards render
//! the device copy (no upload), backwards add into a device gradient sum (no gradient
//! readback; only the n mean2d norms densification needs come back), and Adam runs on
//! the device. A batch view of a resident step (`ResidentStep::view_step`) also computes
//! its loss on the device (`shaders/loss.wgsl`, against targets cached there by
//! `gpu::targets`) straight into the backward pass's pixel-gradient planes, and adds the
//! view to densification statistics kept there (`shaders/densify_acc.wgsl`): per view
//! only the 4-byte intersection count comes back (it sizes the sort), per step the 4-byte
//! loss sum.

use super::context::{GpuContext, GpuError};
use super::resident::Resident;
use super::sort::{bits_for, uniform, RadixSort, ScanPlan};
use super::targets::{TargetCache, DEFAULT_TARGET_BUDGET};
use crate::geometry::PinholeCamera;
use crate::splat::consts::TILE_SIZE;
use crate::splat::project::Cam;
use crate::splat::{
    Backend, Gaussians, Gradients, PixelGrads, RenderOptions, RenderOutput, RenderStats,
    SplatError, ViewStats,
};
use crate::train::adam::Adam;
use crate::train::densify::DensifyStats;
use crate::train::loss::LossError;
use crate::train::resident::{
    host_inter_step, host_view_step, DeviceLosses, ResidentStep, ViewStepError, ViewTarget,
};
use crate::train::seam::SeamError;
use std::sync::Arc;
use std::time::Instant;

/// The per-render uniform (`Frame` in shaders/frame.wgsl): 12 × vec4.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, bytemuck::Pod, bytemuck::Zeroable)]
struct FrameUniform {
    rot: [[f32; 4]; 3],
    trans: [f32; 4],
    centre: [f32; 4],
    intr: [f32; 4],
    lim: [f32; 4],
    size: [u32; 4],
    model: [u32; 4],
    bg: [[f32; 4]; 3],
}

/// A device buffer that is reallocated only when a request exceeds its size.
struct Grow {
    label: &'static str,
    usage: wgpu::BufferUsages,
    buf: Option<wgpu::Buffer>,
}

impl Grow {
    fn storage(label: &'static str) -> Self {
        Self {
            label,
            usage: wgpu::BufferUsages::STORAGE
                | wgpu::BufferUsages::COPY_SRC
                | wgpu::BufferUsages::COPY_DST,
            buf: None,
        }
    }

    fn staging(label: &'static str) -> Self {
        Self {
            label,
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            buf: None,
        }
    }

    /// A buffer of at least `bytes` bytes (grown by 1/4 when too small), and never less
    /// than one 48-byte `Splat` (an empty array binding must still hold one element).
    fn get(&mut self, ctx: &GpuContext, bytes: u64) -> wgpu::Buffer {
        let need = bytes.max(64).next_multiple_of(16);
        match &self.buf {
            Some(b) if b.size() >= need => b.clone(),
            _ => {
                let size = (need + need / 4)
                    .next_multiple_of(16)
                    .min(ctx.limits.max_buffer_size.max(need));
                let b = ctx.device.create_buffer(&wgpu::BufferDescriptor {
                    label: Some(self.label),
                    size,
                    usage: self.usage,
                    mapped_at_creation: false,
                });
                self.buf = Some(b.clone());
                b
            }
        }
    }
}

/// The GPU rasterizer (forward). Create with `GpuBackend::new` on a shared `GpuContext`.
pub struct GpuBackend {
    ctx: Arc<GpuContext>,
    frame: wgpu::Buffer,
    finish_params: wgpu::Buffer,
    ranges_params: wgpu::Buffer,
    /// `shaders/grad_acc.wgsl`'s params (written per resident backward).
    acc_params: wgpu::Buffer,
    /// `shaders/loss.wgsl`'s and `shaders/densify_acc.wgsl`'s params.
    loss_params: wgpu::Buffer,
    densify_params: wgpu::Buffer,
    total_staging: wgpu::Buffer,
    geom: Grow,
    gpar: Grow,
    feat_in: Grow,
    splats: Grow,
    feat_out: Grow,
    counts: Grow,
    radii: Grow,
    keys: [Grow; 3],
    isect_gid: Grow,
    ranges: Grow,
    state: Grow,
    images: Grow,
    staging: Grow,
    v_pix: Grow,
    isect_grads: Grow,
    grads_out: Grow,
    mlp_partials: Grow,
    grads_staging: Grow,
    loss_tmp: Grow,
    loss_tmp2: Grow,
    /// The inter-location term's two renders (colour, interleaved).
    inter_imgs: [Grow; 2],
    targets: TargetCache,
    count_scan: Option<ScanPlan>,
    sorter: Option<RadixSort>,
    out: RenderOutput<f32>,
    /// What the last successful forward left on the device for `backward`.
    last: Option<FwdInfo>,
    /// The model and Adam state kept on the device between training steps.
    resident: Option<Resident>,
    traffic: Traffic,
}

/// Bytes this backend moved between host and device (model, moments, pixel gradients,
/// images, parameter gradients, counts; not the few-word uniforms), for benches and the
/// tests that check a resident step moves no model.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize)]
pub struct Traffic {
    pub uploaded: u64,
    pub read_back: u64,
}

/// The shape of the last forward (the device keeps its splats, sorted intersections and
/// per-pixel state until the next forward).
#[derive(Clone, Copy, Debug)]
struct FwdInfo {
    n: usize,
    appearance: crate::splat::Appearance,
    ray_origin: bool,
    width: usize,
    height: usize,
    n_isect: u32,
    tiles: (u32, u32),
    /// The sorted values live in `keys[2]` (true) or in the sorter's second set.
    sorted_in_keys: bool,
    /// Rendered from the resident parameters inside a resident step.
    resident: bool,
}

impl std::fmt::Debug for GpuBackend {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("GpuBackend")
            .field("ctx", &self.ctx)
            .finish_non_exhaustive()
    }
}

fn bytes_of(words: usize) -> u64 {
    words as u64 * 4
}

impl GpuBackend {
    pub fn new(ctx: Arc<GpuContext>) -> Self {
        let frame = ctx.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("frame"),
            size: std::mem::size_of::<FrameUniform>() as u64,
            usage: wgpu::BufferUsages::UNIFORM | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let total_staging = ctx.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("intersection total"),
            size: 16,
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        Self {
            finish_params: uniform(&ctx, "finish params", [0; 4]),
            ranges_params: uniform(&ctx, "ranges params", [0; 4]),
            acc_params: uniform(&ctx, "gradient sum params", [0; 4]),
            loss_params: uniform(&ctx, "loss params", [0; 12]),
            densify_params: uniform(&ctx, "densify params", [0; 8]),
            frame,
            total_staging,
            geom: Grow::storage("geometry"),
            gpar: Grow::storage("scale/opacity/time"),
            feat_in: Grow::storage("features + mlp"),
            splats: Grow::storage("splats"),
            feat_out: Grow::storage("splatted features"),
            counts: Grow::storage("tile counts / offsets"),
            radii: Grow::storage("radii"),
            keys: [
                Grow::storage("key hi"),
                Grow::storage("key lo"),
                Grow::storage("key value"),
            ],
            isect_gid: Grow::storage("intersection gaussian"),
            ranges: Grow::storage("tile ranges"),
            state: Grow::storage("pixel state"),
            images: Grow::storage("images"),
            staging: Grow::staging("readback"),
            v_pix: Grow::storage("pixel gradients"),
            isect_grads: Grow::storage("intersection gradients"),
            grads_out: Grow::storage("parameter gradients"),
            mlp_partials: Grow::storage("mlp gradient partials"),
            grads_staging: Grow::staging("gradient readback"),
            loss_tmp: Grow::storage("loss window sums"),
            loss_tmp2: Grow::storage("loss gradient maps"),
            inter_imgs: [
                Grow::storage("inter render 1"),
                Grow::storage("inter render 2"),
            ],
            targets: TargetCache::new(DEFAULT_TARGET_BUDGET),
            count_scan: None,
            sorter: None,
            out: RenderOutput::default(),
            last: None,
            resident: None,
            traffic: Traffic::default(),
            ctx,
        }
    }

    /// Host ↔ device bytes moved so far (see `Traffic`).
    pub fn traffic(&self) -> Traffic {
        self.traffic
    }

    /// The open resident step's gradient sum (tests of the on-device loss).
    #[cfg(test)]
    pub(super) fn resident_gradient_sum(&self, like: &Gaussians<f32>) -> Option<Gradients<f32>> {
        let r = self.resident.as_ref().filter(|r| r.in_step)?;
        r.gradient_sum(&self.ctx, like).ok()
    }

    /// The context (adapter) this backend renders on.
    pub fn context(&self) -> &Arc<GpuContext> {
        &self.ctx
    }

    fn check_size(&self, what: &str, bytes: u64) -> Result<(), GpuError> {
        let limit = self.ctx.max_binding();
        if bytes > limit {
            return Err(GpuError::TooLarge {
                what: what.into(),
                bytes,
                limit,
            });
        }
        Ok(())
    }

    fn forward_gpu(
        &mut self,
        model: &Gaussians<f32>,
        camera: &PinholeCamera,
        t: f64,
        opts: &RenderOptions<f32>,
        read_back: bool,
    ) -> Result<(), GpuError> {
        // Whatever happens below overwrites the device state the last forward left.
        self.last = None;
        let ctx = self.ctx.clone();
        let n = model.len();
        let fd = model.appearance.feature_dim();
        let cam = Cam::<f32>::from_pinhole_clamped(camera, opts.jacobian_clamp_of.as_ref());
        let (w, h) = (cam.width, cam.height);
        let np = w * h;
        let tiles_x = w.div_ceil(TILE_SIZE);
        let tiles_y = h.div_ceil(TILE_SIZE);
        let n_tiles = tiles_x * tiles_y;
        let too_many = |what: &str, count: usize| GpuError::TooLarge {
            what: what.into(),
            bytes: bytes_of(count),
            limit: bytes_of(u32::MAX as usize),
        };
        let n32 = u32::try_from(n + 1).map_err(|_| too_many("Gaussian count", n))?;
        u32::try_from(5 * np).map_err(|_| too_many("image", 5 * np))?;
        for (what, words) in [
            ("geometry parameters (20 per Gaussian)", 20 * n),
            ("splatted features", fd * n + model.mlp.len()),
            ("projected splats (12 words per Gaussian)", 12 * n),
            ("per-pixel state", (fd + 3) * np),
            ("output images", 5 * np),
        ] {
            self.check_size(what, bytes_of(words))?;
        }

        // Upload (structure of arrays, group after group; see shaders/project.wgsl), or,
        // inside a resident step, the device's own copy (see `gpu::resident`).
        let t0 = Instant::now();
        let q = &ctx.queue;
        let in_step = self.resident.as_ref().is_some_and(|r| r.in_step);
        let mut uploaded = 0u64;
        let (geom, gpar, feat_in) = match self.resident.as_ref().filter(|r| r.in_step) {
            Some(r) => {
                if !r.fits(model) {
                    return Err(GpuError::Submit {
                        stage: "resident forward".into(),
                        reason: format!(
                            "the step's model has {} Gaussians ({:?}), this one {} ({:?})",
                            r.n, r.appearance, n, model.appearance
                        ),
                    });
                }
                (
                    r.params[0].clone(),
                    r.params[1].clone(),
                    r.params[2].clone(),
                )
            }
            None => {
                let geom = self.geom.get(&ctx, bytes_of(20 * n));
                let gpar = self.gpar.get(&ctx, bytes_of(6 * n));
                let feat_in = self.feat_in.get(&ctx, bytes_of(fd * n + model.mlp.len()));
                let mut put = |buf: &wgpu::Buffer, word: usize, data: &[f32]| {
                    if !data.is_empty() {
                        q.write_buffer(buf, bytes_of(word), bytemuck::cast_slice(data));
                        uploaded += bytes_of(data.len());
                    }
                };
                put(&geom, 0, &model.means);
                put(&geom, 3 * n, &model.motion);
                put(&geom, 12 * n, &model.rotation);
                put(&geom, 16 * n, &model.omega);
                put(&gpar, 0, &model.log_scale);
                put(&gpar, 3 * n, &model.opacity);
                put(&gpar, 4 * n, &model.t_center);
                put(&gpar, 5 * n, &model.t_scale);
                put(&feat_in, 0, &model.features);
                put(&feat_in, fd * n, &model.mlp);
                (geom, gpar, feat_in)
            }
        };
        let mut bg = [[0f32; 4]; 3];
        for (c, v) in opts.background.iter().enumerate().take(9) {
            bg[c / 4][c % 4] = *v;
        }
        let mut fu = FrameUniform {
            rot: [0; 3].map(|_| [0.0; 4]),
            trans: [cam.t[0], cam.t[1], cam.t[2], t as f32],
            centre: [cam.centre[0], cam.centre[1], cam.centre[2], 0.0],
            intr: [cam.fx, cam.fy, cam.cx, cam.cy],
            lim: [cam.lim_x[0], cam.lim_x[1], cam.lim_y[0], cam.lim_y[1]],
            size: [w as u32, h as u32, tiles_x as u32, tiles_y as u32],
            model: [
                n as u32,
                fd as u32,
                model.ray_origin_input as u32,
                opts.detach_dt as u32,
            ],
            bg,
        };
        for (r, row) in fu.rot.iter_mut().zip(cam.r) {
            *r = [row[0], row[1], row[2], 0.0];
        }
        q.write_buffer(&self.frame, 0, bytemuck::bytes_of(&fu));

        // Submission 1: projection, tile counts, their exclusive scan, the total.
        let splats = self.splats.get(&ctx, 48 * n as u64);
        let feat_out = self.feat_out.get(&ctx, bytes_of(fd * n));
        let counts = self.counts.get(&ctx, bytes_of(n + 1));
        let radii = self.radii.get(&ctx, bytes_of(n));
        if self.count_scan.as_ref().is_some_and(|s| s.capacity() < n32) {
            self.count_scan = None;
        }
        let scan = self
            .count_scan
            .get_or_insert_with(|| ScanPlan::with_capacity(&ctx, n32 + n32 / 4));
        scan.set_len(&ctx, n32);
        let k = &ctx.kernels;
        let total_staging = &self.total_staging;
        let frame = &self.frame;
        ctx.scoped("projection", || {
            let mut enc = ctx.device.create_command_encoder(&Default::default());
            enc.clear_buffer(&counts, 0, None);
            let b = k.project.bind(
                &ctx.device,
                &[
                    frame, &geom, &gpar, &feat_in, &splats, &feat_out, &counts, &radii,
                ],
            );
            k.project
                .dispatch(&mut enc, &b, ctx.grid((n as u32).div_ceil(256)));
            scan.encode(&ctx, &mut enc, &counts);
            enc.copy_buffer_to_buffer(&counts, bytes_of(n), total_staging, 0, 4);
            ctx.queue.submit([enc.finish()]);
        })?;
        self.traffic.uploaded += uploaded;
        let raw = ctx.read_back(&self.total_staging, 4, "intersection count readback")?;
        self.traffic.read_back += 4;
        let n_isect = raw
            .get(..4)
            .map(|b| u32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .unwrap_or(0);
        let projection_ms = t0.elapsed().as_secs_f64() * 1e3;

        // Submission 2: keys, sort, ranges, raster, finish, one copy out.
        let t1 = Instant::now();
        self.check_size("intersection keys", bytes_of(n_isect as usize))?;
        let keys = [
            self.keys[0].get(&ctx, bytes_of(n_isect as usize)),
            self.keys[1].get(&ctx, bytes_of(n_isect as usize)),
            self.keys[2].get(&ctx, bytes_of(n_isect as usize)),
        ];
        if self.sorter.as_ref().is_some_and(|s| s.capacity() < n_isect) {
            self.sorter = None;
        }
        let sorter = self
            .sorter
            .get_or_insert_with(|| RadixSort::with_capacity(&ctx, n_isect + n_isect / 4));
        sorter.prepare(&ctx, n_isect, bits_for(n_tiles as u32));
        ctx.queue.write_buffer(
            &self.ranges_params,
            0,
            bytemuck::cast_slice(&[n_isect, 0u32, 0, 0]),
        );
        ctx.queue.write_buffer(
            &self.finish_params,
            0,
            bytemuck::cast_slice(&[(fd * n) as u32, 0u32, 0, 0]),
        );
        let isect_gid = self.isect_gid.get(&ctx, bytes_of(n_isect as usize));
        let ranges = self.ranges.get(&ctx, bytes_of(2 * n_tiles));
        let state = self.state.get(&ctx, bytes_of((fd + 3) * np));
        let images = self.images.get(&ctx, bytes_of(5 * np));
        let radii_at = bytes_of(5 * np).next_multiple_of(256);
        let staging_bytes = radii_at + bytes_of(n);
        let staging = self.staging.get(&ctx, staging_bytes);
        let (ranges_params, finish_params) = (&self.ranges_params, &self.finish_params);
        let sorted_in_keys = ctx.scoped("sort and rasterization", || {
            let mut enc = ctx.device.create_command_encoder(&Default::default());
            enc.clear_buffer(&ranges, 0, None);
            let mut sorted = [&keys[0], &keys[1], &keys[2]];
            let mut in_keys = true;
            if n_isect > 0 {
                let b = k.emit.bind(
                    &ctx.device,
                    &[
                        frame, &splats, &counts, &keys[0], &keys[1], &keys[2], &isect_gid,
                    ],
                );
                k.emit
                    .dispatch(&mut enc, &b, ctx.grid((n as u32).div_ceil(256)));
                in_keys = sorter.encode(&ctx, &mut enc, sorted);
                if !in_keys {
                    sorted = [&sorter.alt[0], &sorter.alt[1], &sorter.alt[2]];
                }
                let b = k
                    .ranges
                    .bind(&ctx.device, &[ranges_params, sorted[0], &ranges]);
                k.ranges
                    .dispatch(&mut enc, &b, ctx.grid(n_isect.div_ceil(256)));
            }
            let b = k.raster.bind(
                &ctx.device,
                &[
                    frame, &ranges, sorted[2], &isect_gid, &splats, &feat_out, &state,
                ],
            );
            k.raster
                .dispatch(&mut enc, &b, (tiles_x as u32, tiles_y as u32));
            let b = k.finish.bind(
                &ctx.device,
                &[frame, &state, &feat_in, &images, finish_params],
            );
            k.finish
                .dispatch(&mut enc, &b, ctx.grid((np as u32).div_ceil(256)));
            if read_back {
                enc.copy_buffer_to_buffer(&images, 0, &staging, 0, bytes_of(5 * np));
                if n > 0 {
                    enc.copy_buffer_to_buffer(&radii, 0, &staging, radii_at, bytes_of(n));
                }
            }
            ctx.queue.submit([enc.finish()]);
            in_keys
        })?;
        let info = FwdInfo {
            n,
            appearance: model.appearance,
            ray_origin: model.ray_origin_input,
            width: w,
            height: h,
            n_isect,
            tiles: (tiles_x as u32, tiles_y as u32),
            sorted_in_keys,
            resident: in_step,
        };
        if !read_back {
            // The images stay on the device for the on-device loss; `self.out` is stale.
            self.last = Some(info);
            return Ok(());
        }
        let raw = ctx.read_back(&staging, staging_bytes, "image readback")?;
        self.traffic.read_back += staging_bytes;
        let blend_ms = t1.elapsed().as_secs_f64() * 1e3;
        let t2 = Instant::now();
        let floats: Vec<f32> = bytemuck::pod_collect_to_vec(&raw[..bytes_of(5 * np) as usize]);
        let out = &mut self.out;
        out.width = w;
        out.height = h;
        out.color.clear();
        out.color.extend_from_slice(&floats[..3 * np]);
        out.alpha.clear();
        out.alpha.extend_from_slice(&floats[3 * np..4 * np]);
        out.depth.clear();
        out.depth.extend_from_slice(&floats[4 * np..5 * np]);
        out.radii = bytemuck::pod_collect_to_vec(&raw[radii_at as usize..]);
        out.stats = RenderStats {
            projection_ms,
            sort_ms: 0.0,
            blend_ms,
            decode_ms: t2.elapsed().as_secs_f64() * 1e3,
            visible: out.radii.iter().filter(|r| **r > 0).count(),
            intersections: n_isect as usize,
            gaussian_pixel_evals: 0,
        };
        self.last = Some(info);
        Ok(())
    }

    /// Backward of the last forward on the device: the rasterizer backward per tile, the
    /// per-Gaussian sum of intersection rows and the projection backward, then one
    /// readback of every parameter gradient (Full: the decoder backward first, its MLP
    /// gradients summed per workgroup on the device and over workgroups here).
    /// `up: None`: the pixel gradients are on the device already (an on-device loss
    /// wrote them). `norms` (resident steps only for the last two): where the mean2d
    /// norms go — see `NormSink`.
    fn backward_gpu(
        &mut self,
        model: &Gaussians<f32>,
        up: Option<&PixelGrads<f32>>,
        grads: &mut Gradients<f32>,
        norms: NormSink,
    ) -> Result<ViewStats<f32>, SplatError> {
        let device_stats = match norms {
            NormSink::Stats(f) => Some(f),
            _ => None,
        };
        let discard = matches!(norms, NormSink::Discard);
        let Some(last) = self.last else {
            return Err(SplatError::NoForward("no forward pass yet".into()));
        };
        if last.n != model.len()
            || last.appearance != model.appearance
            || last.ray_origin != model.ray_origin_input
        {
            return Err(SplatError::NoForward(format!(
                "last forward had {} Gaussians ({:?}), backward got {} ({:?})",
                last.n,
                last.appearance,
                model.len(),
                model.appearance
            )));
        }
        let np = last.width * last.height;
        if let Some(up) = up {
            crate::splat::check_backward_inputs(model, up, grads, np)?;
        }
        // A resident forward's gradients go into the step's device accumulator.
        let resident = match (&self.resident, last.resident) {
            (Some(r), true) if r.in_step => Some((
                [
                    r.params[0].clone(),
                    r.params[1].clone(),
                    r.params[2].clone(),
                ],
                r.acc.clone(),
                r.stats.clone(),
            )),
            (_, true) => {
                return Err(SplatError::NoForward(
                    "the last forward belonged to a resident step that has ended".into(),
                ))
            }
            _ => None,
        };
        let n = last.n;
        let fd = model.appearance.feature_dim();
        let krow = 7 + fd;
        // Upstream planes: ∂L/∂features (fd; Full: ∂L/∂rgb in the first 3, which the
        // decoder backward turns into the 9 feature gradients in place), ∂L/∂depth, ∂L/∂alpha.
        let full = model.appearance == crate::splat::Appearance::Full;
        let ctx = self.ctx.clone();
        let err = |e: GpuError| SplatError::Backend(e.to_string());
        if !matches!(norms, NormSink::ReadBack) && resident.is_none() {
            return Err(SplatError::Backend(
                "device-side gradient norms outside a resident step".into(),
            ));
        }
        self.check_size(
            "intersection gradients",
            bytes_of(last.n_isect as usize * krow),
        )
        .map_err(err)?;
        let v_pix = self.v_pix.get(&ctx, bytes_of((fd + 2) * np));
        if let Some(up) = up {
            let mut planes = vec![0f32; (fd + 2) * np];
            for p in 0..np {
                for c in 0..3 {
                    planes[c * np + p] = up.color[3 * p + c];
                }
            }
            if let Some(d) = up.depth {
                planes[fd * np..(fd + 1) * np].copy_from_slice(d);
            }
            if let Some(a) = up.alpha {
                planes[(fd + 1) * np..].copy_from_slice(a);
            }
            ctx.queue
                .write_buffer(&v_pix, 0, bytemuck::cast_slice(&planes));
            self.traffic.uploaded += bytes_of(planes.len());
        }
        let isect_grads = self
            .isect_grads
            .get(&ctx, bytes_of(last.n_isect as usize * krow));
        let out_words = (27 + fd) * n;
        let nw = model.mlp.len();
        // Full: the decoder backward's workgroups (each sums its pixels' MLP gradients).
        let dec_groups = if full {
            np.div_ceil(256).clamp(1, 64)
        } else {
            0
        };
        let partial_words = dec_groups * nw;
        let grads_out = self.grads_out.get(&ctx, bytes_of(out_words));
        let partials = self.mlp_partials.get(&ctx, bytes_of(partial_words));
        let staging = self
            .grads_staging
            .get(&ctx, bytes_of(out_words + partial_words));
        let bufs = (
            self.ranges.get(&ctx, 0),
            if last.sorted_in_keys {
                self.keys[2].get(&ctx, 0)
            } else {
                match &self.sorter {
                    Some(s) => s.alt[2].clone(),
                    None => return Err(SplatError::NoForward("no sorted intersections".into())),
                }
            },
            self.isect_gid.get(&ctx, 0),
            self.splats.get(&ctx, 0),
            self.feat_out.get(&ctx, 0),
            self.state.get(&ctx, 0),
        );
        let [geom, gpar, feat_in] = match &resident {
            Some((p, _, _)) => p.clone(),
            None => [
                self.geom.get(&ctx, 0),
                self.gpar.get(&ctx, 0),
                self.feat_in.get(&ctx, 0),
            ],
        };
        let counts = self.counts.get(&ctx, 0);
        let main_words = (26 + fd) * n;
        let acc_params = resident.as_ref().map(|_| {
            ctx.queue.write_buffer(
                &self.acc_params,
                0,
                bytemuck::cast_slice(&[main_words as u32, nw as u32, dec_groups as u32, 0]),
            );
            &self.acc_params
        });
        if let Some([batch, scale]) = device_stats {
            let words: [u32; 8] = [
                n as u32,
                main_words as u32,
                0,
                0,
                batch.to_bits(),
                scale.to_bits(),
                0,
                0,
            ];
            ctx.queue
                .write_buffer(&self.densify_params, 0, bytemuck::cast_slice(&words));
        }
        let radii = self.radii.get(&ctx, 0);
        let densify_params = &self.densify_params;
        let k = &ctx.kernels;
        let frame = &self.frame;
        ctx.scoped("backward", || {
            let mut enc = ctx.device.create_command_encoder(&Default::default());
            enc.clear_buffer(&isect_grads, 0, None);
            let (ranges, vals, gid, splats, feats, state) = &bufs;
            if full {
                // The partial sums are read back after the parameter gradients.
                let b = k.decode_bwd.bind(
                    &ctx.device,
                    &[
                        frame,
                        state,
                        &feat_in,
                        &v_pix,
                        &partials,
                        &self.finish_params,
                    ],
                );
                k.decode_bwd.dispatch(&mut enc, &b, (dec_groups as u32, 1));
                if resident.is_none() {
                    enc.copy_buffer_to_buffer(
                        &partials,
                        0,
                        &staging,
                        bytes_of(out_words),
                        bytes_of(partial_words),
                    );
                }
            }
            let b = k.raster_bwd.bind(
                &ctx.device,
                &[
                    frame,
                    ranges,
                    vals,
                    gid,
                    splats,
                    feats,
                    state,
                    &v_pix,
                    &isect_grads,
                ],
            );
            k.raster_bwd.dispatch(&mut enc, &b, last.tiles);
            let b = k.project_bwd.bind(
                &ctx.device,
                &[
                    frame,
                    &geom,
                    &gpar,
                    &feat_in,
                    &counts,
                    &isect_grads,
                    &grads_out,
                ],
            );
            k.project_bwd
                .dispatch(&mut enc, &b, ctx.grid((n as u32).div_ceil(256)));
            match (&resident, &acc_params) {
                (Some((_, acc, stats)), Some(params)) => {
                    // Resident: add into the step's sum; the mean2d norms go into the
                    // device's statistics or come back.
                    let b = k
                        .grad_acc
                        .bind(&ctx.device, &[params, &grads_out, &partials, acc]);
                    let words = (main_words + nw) as u32;
                    k.grad_acc
                        .dispatch(&mut enc, &b, ctx.grid(words.div_ceil(256)));
                    if device_stats.is_some() {
                        let b = k.densify_acc.bind(
                            &ctx.device,
                            &[
                                densify_params,
                                &radii,
                                &grads_out,
                                &stats[0],
                                &stats[1],
                                &stats[2],
                            ],
                        );
                        k.densify_acc
                            .dispatch(&mut enc, &b, ctx.grid((n as u32).div_ceil(256)));
                    } else if !discard {
                        enc.copy_buffer_to_buffer(
                            &grads_out,
                            bytes_of(main_words),
                            &staging,
                            0,
                            bytes_of(n),
                        );
                    }
                }
                _ => enc.copy_buffer_to_buffer(&grads_out, 0, &staging, 0, bytes_of(out_words)),
            }
            ctx.queue.submit([enc.finish()]);
        })
        .map_err(err)?;
        if device_stats.is_some() || discard {
            return Ok(ViewStats {
                mean2d_grad_norm: Vec::new(),
            });
        }
        if resident.is_some() {
            let raw = ctx
                .read_back(&staging, bytes_of(n), "mean2d norm readback")
                .map_err(err)?;
            self.traffic.read_back += bytes_of(n);
            return Ok(ViewStats {
                mean2d_grad_norm: bytemuck::pod_collect_to_vec(&raw),
            });
        }
        let raw = ctx
            .read_back(
                &staging,
                bytes_of(out_words + partial_words),
                "gradient readback",
            )
            .map_err(err)?;
        self.traffic.read_back += bytes_of(out_words + partial_words);
        let g: Vec<f32> = bytemuck::pod_collect_to_vec(&raw);
        let add = |dst: &mut [f32], src: &[f32]| {
            for (d, s) in dst.iter_mut().zip(src) {
                *d += *s;
            }
        };
        add(&mut grads.means, &g[..3 * n]);
        add(&mut grads.motion, &g[3 * n..12 * n]);
        add(&mut grads.rotation, &g[12 * n..16 * n]);
        add(&mut grads.omega, &g[16 * n..20 * n]);
        add(&mut grads.log_scale, &g[20 * n..23 * n]);
        add(&mut grads.opacity, &g[23 * n..24 * n]);
        add(&mut grads.t_center, &g[24 * n..25 * n]);
        add(&mut grads.t_scale, &g[25 * n..26 * n]);
        add(&mut grads.features, &g[26 * n..(26 + fd) * n]);
        // MLP: the workgroups' partial sums, added in workgroup order.
        for part in g[out_words..].chunks_exact(nw.max(1)) {
            add(&mut grads.mlp, part);
        }
        Ok(ViewStats {
            mean2d_grad_norm: g[(26 + fd) * n..(27 + fd) * n].to_vec(),
        })
    }
}

/// The checks `train::loss::view_loss` makes, for the on-device loss: the target has the
/// camera's size and 3 channels, λ in [0, 1], β finite and ≥ 0, a weight map of the
/// camera's size with 1 or 3 channels. Returns the weight mode of `shaders/loss.wgsl`
/// (weight values are checked when the map is first uploaded).
fn check_target(target: &ViewTarget, camera: &PinholeCamera) -> Result<u32, LossError> {
    let (w, h) = (camera.intrinsics.width, camera.intrinsics.height);
    let img = target.image;
    if (img.width, img.height, img.channels) != (w, h, 3) {
        return Err(LossError::Shape {
            what: "render vs target",
            a: (w, h, 3),
            b: (img.width, img.height, img.channels),
        });
    }
    if !(0.0..=1.0).contains(&target.lambda) {
        return Err(LossError::BadWeight(format!(
            "lambda {} not in [0, 1]",
            target.lambda
        )));
    }
    if !target.view_weight.is_finite() || target.view_weight < 0.0 {
        return Err(LossError::BadWeight(format!(
            "view weight {}",
            target.view_weight
        )));
    }
    match target.weight_map {
        None => Ok(0),
        Some(m) if m.width == w && m.height == h && (m.channels == 1 || m.channels == 3) => {
            Ok(m.channels as u32)
        }
        Some(m) => Err(LossError::Shape {
            what: "weight map vs render",
            a: (m.width, m.height, m.channels),
            b: (w, h, 3),
        }),
    }
}

impl GpuBackend {
    /// One batch view of a resident step with the loss on the device: the forward (no
    /// readback), `shaders/loss.wgsl` into the pixel-gradient planes and the step's loss
    /// sum, the backward into the accumulator and the device's densification statistics.
    #[allow(clippy::too_many_arguments)]
    fn device_loss(
        &mut self,
        model: &Gaussians<f32>,
        grads: &mut Gradients<f32>,
        camera: &PinholeCamera,
        t: f64,
        opts: &RenderOptions<f32>,
        target: &ViewTarget,
        weight_mode: u32,
        batch: usize,
    ) -> Result<(), ViewStepError> {
        let ctx = self.ctx.clone();
        let err = |e: GpuError| SplatError::Backend(e.to_string());
        if let Some(m) = target.weight_map {
            if !self.targets.contains(m) {
                if let Some(bad) = m.data.iter().find(|v| !v.is_finite() || **v < 0.0) {
                    return Err(LossError::BadWeight(format!("weight map value {bad}")).into());
                }
            }
        }
        self.forward_gpu(model, camera, t, opts, false)
            .map_err(err)?;
        let (tbuf, up_t) = self.targets.get(&ctx, target.image).map_err(err)?;
        let wbuf = match target.weight_map {
            Some(m) => {
                let (b, up_w) = self.targets.get(&ctx, m).map_err(err)?;
                self.traffic.uploaded += up_w;
                b
            }
            None => tbuf.clone(),
        };
        self.traffic.uploaded += up_t;
        let (w, h) = (camera.intrinsics.width, camera.intrinsics.height);
        let np = w * h;
        let ns = 3 * np;
        let fd = model.appearance.feature_dim();
        let groups = ctx.grid((ns as u32).div_ceil(256));
        let partials = (groups.0 * groups.1) as usize;
        let b = batch.max(1);
        // c = β/(N·batch): the loss of `view_loss` divided by the batch, N = W·H·3
        let coef = target.view_weight as f64 / (ns as f64 * b as f64);
        let words: [u32; 12] = [
            w as u32,
            h as u32,
            weight_mode,
            partials as u32,
            (target.lambda as f32).to_bits(),
            (coef as f32).to_bits(),
            (crate::metrics::SSIM_C1 as f32).to_bits(),
            (crate::metrics::SSIM_C2 as f32).to_bits(),
            0,
            0,
            0,
            0,
        ];
        ctx.queue
            .write_buffer(&self.loss_params, 0, bytemuck::cast_slice(&words));
        let tmp = self.loss_tmp.get(&ctx, bytes_of(5 * ns));
        let tmp2 = self.loss_tmp2.get(&ctx, bytes_of(3 * ns));
        let v_pix = self.v_pix.get(&ctx, bytes_of((fd + 2) * np));
        let images = self.images.get(&ctx, 0);
        let Some(r) = self.resident.as_mut() else {
            return Err(
                SplatError::Backend("on-device loss outside a resident step".into()).into(),
            );
        };
        let loss = r.loss_buffer(&ctx, partials).map_err(err)?;
        r.device_terms += 1;
        // the device statistics change with this view
        r.host_stale = true;
        let k = &ctx.kernels;
        let params = &self.loss_params;
        ctx.scoped("on-device loss", || {
            let mut enc = ctx.device.create_command_encoder(&Default::default());
            enc.clear_buffer(&v_pix, 0, Some(bytes_of((fd + 2) * np)));
            let bufs = [params, &images, &tbuf, &wbuf, &tmp, &tmp2, &v_pix, &loss];
            for (i, kernel) in k.loss[..5].iter().enumerate() {
                let g = if i == 4 { (1, 1) } else { groups };
                kernel.dispatch(&mut enc, &kernel.bind(&ctx.device, &bufs), g);
            }
            ctx.queue.submit([enc.finish()]);
        })
        .map_err(err)?;
        let scale = 0.5 * (np as f32).sqrt();
        let sink = if target.densify {
            NormSink::Stats([b as f32, scale])
        } else {
            NormSink::Discard
        };
        self.backward_gpu(model, None, grads, sink)?;
        Ok(())
    }

    /// The inter-location term inside a resident step on the device
    /// (`shaders/loss.wgsl` inter_grad): c1 and c2 rendered (no readback) and their
    /// colours kept, ∂L/∂Î₂ into the pixel gradients with the value added to the step's
    /// inter sum, c2's backward, c1 rendered again, ∂L/∂Î₁, c1's backward (the host
    /// order of `host_inter_step`); the norms stay on the device, unused.
    #[allow(clippy::too_many_arguments)]
    fn device_inter(
        &mut self,
        model: &Gaussians<f32>,
        grads: &mut Gradients<f32>,
        c1: &PinholeCamera,
        c2: &PinholeCamera,
        t: f64,
        opts: &RenderOptions<f32>,
        weight: f64,
    ) -> Result<(), ViewStepError> {
        let (w, h) = (c1.intrinsics.width, c1.intrinsics.height);
        if (w, h) != (c2.intrinsics.width, c2.intrinsics.height) {
            return Err(SeamError::Shape {
                a: (w, h, 3),
                b: (c2.intrinsics.width, c2.intrinsics.height, 3),
            }
            .into());
        }
        if w < 2 || h < 2 {
            return Err(SeamError::TooSmall { w, h }.into());
        }
        crate::splat::check_render_inputs(model, c1, t, opts)?;
        crate::splat::check_render_inputs(model, c2, t, opts)?;
        let ctx = self.ctx.clone();
        let err = |e: GpuError| SplatError::Backend(e.to_string());
        let np = w * h;
        let ns = 3 * np;
        let fd = model.appearance.feature_dim();
        let imgs = [
            self.inter_imgs[0].get(&ctx, bytes_of(ns)),
            self.inter_imgs[1].get(&ctx, bytes_of(ns)),
        ];
        for (cam, dst) in [(c1, &imgs[0]), (c2, &imgs[1])] {
            self.forward_gpu(model, cam, t, opts, false).map_err(err)?;
            let images = self.images.get(&ctx, 0);
            ctx.scoped("inter render copy", || {
                let mut enc = ctx.device.create_command_encoder(&Default::default());
                enc.copy_buffer_to_buffer(&images, 0, dst, 0, bytes_of(ns));
                ctx.queue.submit([enc.finish()]);
            })
            .map_err(err)?;
        }
        let m = (3 * ((w - 1) * h + w * (h - 1))) as f64;
        let groups = ctx.grid((ns as u32).div_ceil(256));
        let partials = (groups.0 * groups.1) as usize;
        let v_pix = self.v_pix.get(&ctx, bytes_of((fd + 2) * np));
        let Some(r) = self.resident.as_mut() else {
            return Err(
                SplatError::Backend("on-device inter term outside a resident step".into()).into(),
            );
        };
        let loss = r.loss_buffer(&ctx, partials).map_err(err)?;
        r.device_terms += 1;
        // (sign of the gradient, whether this pass adds the value)
        for (k, (sign, value)) in [(-1.0f32, 1.0f32), (1.0, 0.0)].into_iter().enumerate() {
            if k == 1 {
                self.forward_gpu(model, c1, t, opts, false).map_err(err)?;
            }
            let words: [u32; 12] = [
                w as u32,
                h as u32,
                0,
                partials as u32,
                ((weight / m) as f32).to_bits(),
                sign.to_bits(),
                value.to_bits(),
                0,
                1,
                0,
                0,
                0,
            ];
            ctx.queue
                .write_buffer(&self.loss_params, 0, bytemuck::cast_slice(&words));
            let tmp = self.loss_tmp.get(&ctx, 64);
            let tmp2 = self.loss_tmp2.get(&ctx, 64);
            let kern = &ctx.kernels.loss;
            let params = &self.loss_params;
            // A = c1's render, B = c2's (binding 2 and 1, as L depends on A − B)
            let bufs = [
                params, &imgs[1], &imgs[0], &imgs[0], &tmp, &tmp2, &v_pix, &loss,
            ];
            ctx.scoped("on-device inter term", || {
                let mut enc = ctx.device.create_command_encoder(&Default::default());
                enc.clear_buffer(&v_pix, 0, Some(bytes_of((fd + 2) * np)));
                kern[5].dispatch(&mut enc, &kern[5].bind(&ctx.device, &bufs), groups);
                if value > 0.0 {
                    kern[4].dispatch(&mut enc, &kern[4].bind(&ctx.device, &bufs), (1, 1));
                }
                ctx.queue.submit([enc.finish()]);
            })
            .map_err(err)?;
            self.backward_gpu(model, None, grads, NormSink::Discard)?;
        }
        Ok(())
    }
}

/// Where a resident backward's mean2d gradient norms go.
#[derive(Clone, Copy, Debug)]
enum NormSink {
    /// Back to the host (`ViewStats`).
    ReadBack,
    /// Into the device's densification statistics, with (batch, ½·√(W·H)).
    Stats([f32; 2]),
    /// Nowhere (the inter-location term: the host path ignores them too).
    Discard,
}

impl Backend<f32> for GpuBackend {
    fn forward(
        &mut self,
        model: &Gaussians<f32>,
        camera: &PinholeCamera,
        t: f64,
        opts: &RenderOptions<f32>,
    ) -> Result<&RenderOutput<f32>, SplatError> {
        crate::splat::check_render_inputs(model, camera, t, opts)?;
        self.forward_gpu(model, camera, t, opts, true)
            .map_err(|e| SplatError::Backend(e.to_string()))?;
        Ok(&self.out)
    }

    fn backward(
        &mut self,
        model: &Gaussians<f32>,
        upstream: &PixelGrads<f32>,
        grads: &mut Gradients<f32>,
    ) -> Result<ViewStats<f32>, SplatError> {
        self.backward_gpu(model, Some(upstream), grads, NormSink::ReadBack)
    }
}

impl ResidentStep for GpuBackend {
    fn begin_step(
        &mut self,
        model: &Gaussians<f32>,
        adam: &Adam,
        stats: &DensifyStats,
    ) -> Result<bool, SplatError> {
        let err = |e: GpuError| SplatError::Backend(e.to_string());
        adam.check(model)
            .map_err(|e| SplatError::Backend(format!("resident step: {e}")))?;
        if let Some(r) = &self.resident {
            if r.in_step {
                return Err(SplatError::Backend(
                    "resident step started twice (the last one never finished)".into(),
                ));
            }
            if !r.fits(model) {
                return Err(SplatError::Backend(format!(
                    "resident step: the device holds {} Gaussians ({:?}), the model has {} \
                     ({:?}); pull and release after changing the model",
                    r.n,
                    r.appearance,
                    model.len(),
                    model.appearance
                )));
            }
        } else {
            let r = Resident::upload(&self.ctx, model, adam, stats).map_err(err)?;
            self.traffic.uploaded += r.bytes() * 3 + r.stats_bytes();
            self.resident = Some(r);
        }
        let ctx = self.ctx.clone();
        if let Some(r) = self.resident.as_mut() {
            r.begin(&ctx).map_err(err)?;
        }
        Ok(true)
    }

    fn view_step(
        &mut self,
        model: &Gaussians<f32>,
        grads: &mut Gradients<f32>,
        stats: &mut DensifyStats,
        camera: &PinholeCamera,
        t: f64,
        opts: &RenderOptions<f32>,
        target: &ViewTarget,
        batch: usize,
    ) -> Result<Option<f64>, ViewStepError> {
        if !self.resident.as_ref().is_some_and(|r| r.in_step) {
            return host_view_step(self, model, grads, stats, camera, t, opts, target, batch)
                .map(Some);
        }
        crate::splat::check_render_inputs(model, camera, t, opts)?;
        let weight_mode = check_target(target, camera)?;
        self.device_loss(model, grads, camera, t, opts, target, weight_mode, batch)?;
        Ok(None)
    }

    fn inter_step(
        &mut self,
        model: &Gaussians<f32>,
        grads: &mut Gradients<f32>,
        c1: &PinholeCamera,
        c2: &PinholeCamera,
        t: f64,
        opts: &RenderOptions<f32>,
        weight: f64,
    ) -> Result<Option<f64>, ViewStepError> {
        if !self.resident.as_ref().is_some_and(|r| r.in_step) {
            return host_inter_step(self, model, grads, c1, c2, t, opts, weight).map(Some);
        }
        self.device_inter(model, grads, c1, c2, t, opts, weight)?;
        Ok(None)
    }

    fn finish_step(
        &mut self,
        model: &Gaussians<f32>,
        adam: &mut Adam,
    ) -> Result<DeviceLosses, SplatError> {
        let ctx = self.ctx.clone();
        let err = |e: GpuError| SplatError::Backend(e.to_string());
        match self.resident.as_mut() {
            Some(r) if r.in_step && r.fits(model) => {
                let terms = r.device_terms;
                r.adam(&ctx, adam).map_err(err)?;
                if terms == 0 {
                    return Ok(DeviceLosses::default());
                }
                let (views, inter) = r.loss_sum(&ctx).map_err(err)?;
                self.traffic.read_back += 8;
                Ok(DeviceLosses { views, inter })
            }
            _ => Err(SplatError::Backend(
                "finish_step without a matching resident step".into(),
            )),
        }
    }

    fn abort_step(&mut self) {
        if let Some(r) = self.resident.as_mut() {
            r.in_step = false;
        }
    }

    fn pull(
        &mut self,
        model: &mut Gaussians<f32>,
        adam: &mut Adam,
        stats: &mut DensifyStats,
    ) -> Result<(), SplatError> {
        let ctx = self.ctx.clone();
        let Some(r) = self.resident.as_mut() else {
            return Ok(());
        };
        if r.in_step || !r.fits(model) {
            return Err(SplatError::Backend(
                "pull: the host model does not match the resident one, or a step is open".into(),
            ));
        }
        adam.check(model)
            .map_err(|e| SplatError::Backend(format!("pull: {e}")))?;
        let moved = r
            .pull(&ctx, model, adam, stats)
            .map_err(|e| SplatError::Backend(e.to_string()))?;
        self.traffic.read_back += moved;
        Ok(())
    }

    fn release(&mut self) {
        if self.resident.as_ref().is_some_and(|r| r.host_stale) {
            tracing::warn!("resident model released without a pull: its last steps are lost");
        }
        self.resident = None;
    }
}
