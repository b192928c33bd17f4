//! Owns the device side of a resident training step (`train::resident` has the
//! contract): the model's parameters and Adam moments kept on the GPU between steps, the
//! gradient accumulator the batch's backward passes add into (`shaders/grad_acc.wgsl`),
//! the Adam update (`shaders/adam.wgsl`), and the copy back to the host.
//!
//! Layout: three parameter buffers as the forward pass binds them — geometry (means 3n,
//! motion 9n, rotation 4n, ω 4n), scale/opacity/time (log-scale 3n, opacity n, μ_t n,
//! s_t n), features + MLP (features fd·n, MLP weights) — and, per buffer, first and second
//! moments of the same layout. The accumulator is the three concatenated, which is also
//! the layout of the backward pass's gradient output, so accumulation is one add per word.
//! Beside them: the densification statistics (Σ norm, count, largest radius; n words
//! each, `shaders/densify_acc.wgsl` adds each view) and the step's loss sum (word 0 of
//! `loss`, the views' workgroup partials after it; `shaders/loss.wgsl`).

use super::context::{GpuContext, GpuError};
use crate::splat::{Appearance, Gaussians, ParamGroup};
use crate::train::adam::Adam;
use crate::train::densify::DensifyStats;

/// Where one parameter group lives: (buffer 0..3, first word, words).
fn placement(g: ParamGroup, n: usize, fd: usize, nw: usize) -> (usize, usize, usize) {
    match g {
        ParamGroup::Means => (0, 0, 3 * n),
        ParamGroup::Motion => (0, 3 * n, 9 * n),
        ParamGroup::Rotation => (0, 12 * n, 4 * n),
        ParamGroup::Omega => (0, 16 * n, 4 * n),
        ParamGroup::LogScale => (1, 0, 3 * n),
        ParamGroup::Opacity => (1, 3 * n, n),
        ParamGroup::TCenter => (1, 4 * n, n),
        ParamGroup::TScale => (1, 5 * n, n),
        ParamGroup::Features => (2, 0, fd * n),
        ParamGroup::Mlp => (2, fd * n, nw),
    }
}

/// Most column multipliers a group's rate may have (Full features use 9).
const MAX_COLUMNS: usize = 12;
/// Most groups in one parameter buffer.
const MAX_SEGMENTS: usize = 4;

/// The resident model, moments and accumulator of one model shape.
pub(super) struct Resident {
    pub n: usize,
    pub fd: usize,
    pub nw: usize,
    pub appearance: Appearance,
    /// geometry, scale/opacity/time, features + MLP.
    pub params: [wgpu::Buffer; 3],
    m1: [wgpu::Buffer; 3],
    m2: [wgpu::Buffer; 3],
    /// Gradient accumulator: the three buffers' words, concatenated.
    pub acc: wgpu::Buffer,
    tables: [wgpu::Buffer; 3],
    /// Densification statistics: Σ gradient norm (f32), views seen (u32), largest radius (f32).
    pub stats: [wgpu::Buffer; 3],
    /// Word 0: the step's view losses, word 1 its inter term; then one pass's
    /// per-workgroup partial sums.
    pub loss: wgpu::Buffer,
    /// Loss terms of the open step that ran on the device (their sums are in `loss`).
    pub device_terms: u32,
    /// Between `begin` and `adam`: forwards render `params`, backwards add into `acc`.
    pub in_step: bool,
    /// The device holds newer parameters and moments than the host.
    pub host_stale: bool,
}

fn words(n: usize, fd: usize, nw: usize) -> [usize; 3] {
    [20 * n, 6 * n, fd * n + nw]
}

fn buffer(ctx: &GpuContext, label: &str, words: usize, usage: wgpu::BufferUsages) -> wgpu::Buffer {
    ctx.device.create_buffer(&wgpu::BufferDescriptor {
        label: Some(label),
        size: (words as u64 * 4).max(64).next_multiple_of(16),
        usage,
        mapped_at_creation: false,
    })
}

impl Resident {
    /// Uploads `model`, `adam`'s moments (sizes checked by the caller: `Adam::check`) and
    /// the densification statistics (their length must be the model's).
    pub fn upload(
        ctx: &GpuContext,
        model: &Gaussians,
        adam: &Adam,
        stats: &DensifyStats,
    ) -> Result<Self, GpuError> {
        if stats.len() != model.len() {
            return Err(GpuError::Submit {
                stage: "resident upload".into(),
                reason: format!(
                    "densification statistics of {} Gaussians for a model of {}",
                    stats.len(),
                    model.len()
                ),
            });
        }
        let (n, fd, nw) = (model.len(), model.appearance.feature_dim(), model.mlp.len());
        let w = words(n, fd, nw);
        let total: usize = w.iter().sum();
        for (what, words) in [
            ("resident parameters", w[0].max(w[2])),
            ("gradient sum", total),
        ] {
            let bytes = words as u64 * 4;
            if bytes > ctx.max_binding() {
                return Err(GpuError::TooLarge {
                    what: what.into(),
                    bytes,
                    limit: ctx.max_binding(),
                });
            }
        }
        use wgpu::BufferUsages as U;
        let rw = U::STORAGE | U::COPY_SRC | U::COPY_DST;
        let names = ["geometry", "scale/opacity/time", "features + mlp"];
        let make = |kind: &str| -> [wgpu::Buffer; 3] {
            [0, 1, 2].map(|b| buffer(ctx, &format!("resident {kind} {}", names[b]), w[b], rw))
        };
        let r = Self {
            n,
            fd,
            nw,
            appearance: model.appearance,
            params: make("parameters"),
            m1: make("first moments"),
            m2: make("second moments"),
            acc: buffer(ctx, "resident gradient sum", total, rw),
            tables: [0, 1, 2].map(|_| {
                buffer(
                    ctx,
                    "adam segments",
                    4 * (1 + 5 * MAX_SEGMENTS),
                    U::STORAGE | U::COPY_DST,
                )
            }),
            stats: ["densify grad sum", "densify counts", "densify radii"]
                .map(|label| buffer(ctx, label, n, rw)),
            loss: buffer(ctx, "resident loss", 1 + 1024, rw),
            device_terms: 0,
            in_step: false,
            host_stale: false,
        };
        ctx.scoped("resident upload", || {
            for g in ParamGroup::ALL {
                let (b, at, len) = placement(g, n, fd, nw);
                if len == 0 {
                    continue;
                }
                let st = adam.state(g);
                for (buf, data) in [
                    (&r.params[b], model.group(g)),
                    (&r.m1[b], &st.m[..]),
                    (&r.m2[b], &st.v[..]),
                ] {
                    ctx.queue
                        .write_buffer(buf, at as u64 * 4, bytemuck::cast_slice(data));
                }
            }
            let q = &ctx.queue;
            q.write_buffer(&r.stats[0], 0, bytemuck::cast_slice(&stats.grad_accum));
            q.write_buffer(&r.stats[1], 0, bytemuck::cast_slice(&stats.count));
            q.write_buffer(&r.stats[2], 0, bytemuck::cast_slice(&stats.max_radius));
            ctx.queue.submit([]);
        })?;
        Ok(r)
    }

    /// The loss buffer with room for `partials` workgroup sums after the step's sum
    /// (grown, keeping the sum, when too small).
    pub fn loss_buffer(
        &mut self,
        ctx: &GpuContext,
        partials: usize,
    ) -> Result<wgpu::Buffer, GpuError> {
        let need = (1 + partials) as u64 * 4;
        if self.loss.size() < need {
            let bigger = buffer(
                ctx,
                "resident loss",
                2 + partials + partials / 4,
                wgpu::BufferUsages::STORAGE
                    | wgpu::BufferUsages::COPY_SRC
                    | wgpu::BufferUsages::COPY_DST,
            );
            ctx.scoped("resident loss buffer", || {
                let mut enc = ctx.device.create_command_encoder(&Default::default());
                enc.copy_buffer_to_buffer(&self.loss, 0, &bigger, 0, 16);
                ctx.queue.submit([enc.finish()]);
            })?;
            self.loss = bigger;
        }
        Ok(self.loss.clone())
    }

    /// Bytes of the densification statistics.
    pub fn stats_bytes(&self) -> u64 {
        3 * self.n as u64 * 4
    }

    /// Bytes of one copy of the parameters (the moments are two more such copies).
    pub fn bytes(&self) -> u64 {
        words(self.n, self.fd, self.nw).iter().sum::<usize>() as u64 * 4
    }

    /// Whether `model` has this copy's shape.
    pub fn fits(&self, model: &Gaussians) -> bool {
        model.len() == self.n && model.appearance == self.appearance && model.mlp.len() == self.nw
    }

    /// Zeroes the accumulator and opens a step.
    pub fn begin(&mut self, ctx: &GpuContext) -> Result<(), GpuError> {
        ctx.scoped("resident step start", || {
            let mut enc = ctx.device.create_command_encoder(&Default::default());
            enc.clear_buffer(&self.acc, 0, None);
            enc.clear_buffer(&self.loss, 0, Some(16));
            ctx.queue.submit([enc.finish()]);
        })?;
        self.in_step = true;
        self.device_terms = 0;
        Ok(())
    }

    /// One Adam update of every group with a positive rate (`Adam::step` on the host:
    /// same rates, bias corrections and per-group step counts, which advance here).
    pub fn adam(&mut self, ctx: &GpuContext, adam: &mut Adam) -> Result<(), GpuError> {
        let (n, fd, nw) = (self.n, self.fd, self.nw);
        let base = {
            let w = words(n, fd, nw);
            [0, w[0], w[0] + w[1]]
        };
        let (b1, b2, eps) = (adam.config.beta1, adam.config.beta2, adam.config.eps);
        let mut rows: [Vec<[u32; 4]>; 3] = Default::default();
        let mut updates = Vec::new();
        for g in ParamGroup::ALL {
            let (b, at, len) = placement(g, n, fd, nw);
            let step = adam.state(g).step;
            let lr = adam.config.lr(g, step, adam.extent);
            if lr <= 0.0 || len == 0 {
                continue;
            }
            let cols = adam.config.column_lr(g, self.appearance);
            let stride = cols.as_ref().map_or(1, |c| c.len().max(1));
            if stride > MAX_COLUMNS {
                return Err(GpuError::TooLarge {
                    what: format!("{}: {stride} learning-rate columns", g.name()),
                    bytes: stride as u64,
                    limit: MAX_COLUMNS as u64,
                });
            }
            let k = step + 1;
            let bc1 = 1.0 - b1.powi(k as i32);
            let bc2_sqrt = (1.0 - b2.powi(k as i32)).sqrt();
            let u = |x: usize| x as u32;
            let f = |x: f64| (x as f32).to_bits();
            let r = &mut rows[b];
            r.push([
                u(at),
                u(at + len),
                u(base[b] + at),
                u(if cols.is_some() { stride } else { 1 }),
            ]);
            r.push([f(lr / bc1), f(bc2_sqrt), 0, 0]);
            let mut mult = [1f32; MAX_COLUMNS];
            for (m, c) in mult.iter_mut().zip(cols.iter().flatten()) {
                *m = *c as f32;
            }
            for q in mult.chunks_exact(4) {
                r.push([q[0], q[1], q[2], q[3]].map(f32::to_bits));
            }
            updates.push(g);
        }
        let w = words(n, fd, nw);
        ctx.scoped("resident adam", || {
            let mut enc = ctx.device.create_command_encoder(&Default::default());
            for b in 0..3 {
                let segs = rows[b].len() / 5;
                if segs == 0 {
                    continue;
                }
                let mut table = vec![[
                    segs as u32,
                    (b1 as f32).to_bits(),
                    (b2 as f32).to_bits(),
                    (eps as f32).to_bits(),
                ]];
                table.extend_from_slice(&rows[b]);
                ctx.queue
                    .write_buffer(&self.tables[b], 0, bytemuck::cast_slice(&table));
                let bind = ctx.kernels.adam.bind(
                    &ctx.device,
                    &[
                        &self.tables[b],
                        &self.params[b],
                        &self.acc,
                        &self.m1[b],
                        &self.m2[b],
                    ],
                );
                let groups = (w[b] as u32).div_ceil(256);
                ctx.kernels.adam.dispatch(&mut enc, &bind, ctx.grid(groups));
            }
            ctx.queue.submit([enc.finish()]);
        })?;
        for g in updates {
            adam.state_mut(g).step += 1;
        }
        self.in_step = false;
        self.host_stale = true;
        Ok(())
    }

    /// The gradient sum as host `Gradients` (tests: the on-device loss's gradients).
    #[cfg(test)]
    pub fn gradient_sum(
        &self,
        ctx: &GpuContext,
        like: &Gaussians,
    ) -> Result<crate::splat::Gradients, GpuError> {
        let w = words(self.n, self.fd, self.nw);
        let total: usize = w.iter().sum();
        let staging = buffer(
            ctx,
            "gradient sum readback",
            total,
            wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
        );
        ctx.scoped("gradient sum readback", || {
            let mut enc = ctx.device.create_command_encoder(&Default::default());
            enc.copy_buffer_to_buffer(&self.acc, 0, &staging, 0, total as u64 * 4);
            ctx.queue.submit([enc.finish()]);
        })?;
        let all: Vec<f32> = bytemuck::pod_collect_to_vec(&ctx.read_back(
            &staging,
            total as u64 * 4,
            "gradient sum",
        )?);
        let start = [0, w[0], w[0] + w[1]];
        let mut g = like.zeros_like();
        for p in ParamGroup::ALL {
            let (b, at, len) = placement(p, self.n, self.fd, self.nw);
            g.group_mut(p).copy_from_slice(&all[start[b] + at..][..len]);
        }
        Ok(g)
    }

    /// The step's view-loss and inter sums that on-device terms left (8 bytes read back).
    pub fn loss_sum(&self, ctx: &GpuContext) -> Result<(f64, f64), GpuError> {
        let staging = buffer(
            ctx,
            "resident loss readback",
            2,
            wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
        );
        ctx.scoped("resident loss readback", || {
            let mut enc = ctx.device.create_command_encoder(&Default::default());
            enc.copy_buffer_to_buffer(&self.loss, 0, &staging, 0, 16);
            ctx.queue.submit([enc.finish()]);
        })?;
        let raw = ctx.read_back(&staging, 8, "resident loss readback")?;
        let word = |k: usize| {
            raw.get(4 * k..4 * k + 4)
                .map_or(0.0, |b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64)
        };
        Ok((word(0), word(1)))
    }

    /// Copies parameters and moments to the host when they are stale (one readback);
    /// returns the bytes read back.
    pub fn pull(
        &mut self,
        ctx: &GpuContext,
        model: &mut Gaussians,
        adam: &mut Adam,
        stats: &mut DensifyStats,
    ) -> Result<u64, GpuError> {
        if !self.host_stale {
            return Ok(0);
        }
        let n = self.n;
        let w = words(n, self.fd, self.nw);
        let total: usize = w.iter().sum();
        let staging = buffer(
            ctx,
            "resident readback",
            3 * total + 3 * n,
            wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
        );
        ctx.scoped("resident readback", || {
            let mut enc = ctx.device.create_command_encoder(&Default::default());
            let mut at = 0u64;
            for set in [&self.params, &self.m1, &self.m2] {
                for b in 0..3 {
                    let bytes = w[b] as u64 * 4;
                    if bytes > 0 {
                        enc.copy_buffer_to_buffer(&set[b], 0, &staging, at, bytes);
                    }
                    at += bytes;
                }
            }
            for s in &self.stats {
                if n > 0 {
                    enc.copy_buffer_to_buffer(s, 0, &staging, at, n as u64 * 4);
                }
                at += n as u64 * 4;
            }
            ctx.queue.submit([enc.finish()]);
        })?;
        let moved = (3 * total + 3 * n) as u64 * 4;
        let raw = ctx.read_back(&staging, moved, "resident readback")?;
        let all: Vec<f32> = bytemuck::pod_collect_to_vec(&raw[..3 * total * 4]);
        let tail = &raw[3 * total * 4..];
        let part = |k: usize| &tail[k * n * 4..(k + 1) * n * 4];
        *stats = DensifyStats {
            grad_accum: bytemuck::pod_collect_to_vec(part(0)),
            count: bytemuck::pod_collect_to_vec(part(1)),
            max_radius: bytemuck::pod_collect_to_vec(part(2)),
        };
        let start = [0, w[0], w[0] + w[1]];
        for g in ParamGroup::ALL {
            let (b, at, len) = placement(g, self.n, self.fd, self.nw);
            let from = |k: usize| &all[k * total + start[b] + at..][..len];
            model.group_mut(g).copy_from_slice(from(0));
            let st = adam.state_mut(g);
            st.m.copy_from_slice(from(1));
            st.v.copy_from_slice(from(2));
        }
        self.host_stale = false;
        Ok(moved)
    }
}
