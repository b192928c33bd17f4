//! Owns the compute pipelines built from `shaders/*.wgsl` and their explicit bind group
//! layouts. Each kernel lists its bindings here in the order of the shader's `@binding`
//! indices, so a bind group is made from a plain slice of buffers (`Kernel::bind`).

/// How a kernel uses one binding.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Use {
    Uniform,
    Read,
    ReadWrite,
}

/// A compute pipeline and the one bind group layout (group 0) it takes.
#[derive(Debug)]
pub(crate) struct Kernel {
    pub pipeline: wgpu::ComputePipeline,
    pub layout: wgpu::BindGroupLayout,
    name: &'static str,
}

impl Kernel {
    fn new(
        device: &wgpu::Device,
        name: &'static str,
        source: &str,
        entry: &str,
        uses: &[Use],
    ) -> Self {
        let entries: Vec<wgpu::BindGroupLayoutEntry> = uses
            .iter()
            .enumerate()
            .map(|(i, u)| wgpu::BindGroupLayoutEntry {
                binding: i as u32,
                visibility: wgpu::ShaderStages::COMPUTE,
                ty: wgpu::BindingType::Buffer {
                    ty: match u {
                        Use::Uniform => wgpu::BufferBindingType::Uniform,
                        Use::Read => wgpu::BufferBindingType::Storage { read_only: true },
                        Use::ReadWrite => wgpu::BufferBindingType::Storage { read_only: false },
                    },
                    has_dynamic_offset: false,
                    min_binding_size: None,
                },
                count: None,
            })
            .collect();
        let layout = device.create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
            label: Some(name),
            entries: &entries,
        });
        let pl = device.create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
            label: Some(name),
            bind_group_layouts: &[Some(&layout)],
            immediate_size: 0,
        });
        let module = device.create_shader_module(wgpu::ShaderModuleDescriptor {
            label: Some(name),
            source: wgpu::ShaderSource::Wgsl(source.into()),
        });
        let pipeline = device.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
            label: Some(name),
            layout: Some(&pl),
            module: &module,
            entry_point: Some(entry),
            compilation_options: Default::default(),
            cache: None,
        });
        Self {
            pipeline,
            layout,
            name,
        }
    }

    /// A bind group with `buffers[i]` at binding i (whole buffers).
    pub fn bind(&self, device: &wgpu::Device, buffers: &[&wgpu::Buffer]) -> wgpu::BindGroup {
        let entries: Vec<wgpu::BindGroupEntry> = buffers
            .iter()
            .enumerate()
            .map(|(i, b)| wgpu::BindGroupEntry {
                binding: i as u32,
                resource: b.as_entire_binding(),
            })
            .collect();
        device.create_bind_group(&wgpu::BindGroupDescriptor {
            label: Some(self.name),
            layout: &self.layout,
            entries: &entries,
        })
    }

    /// Records one dispatch of `groups` workgroups (x, y) with `bind`.
    pub fn dispatch(
        &self,
        enc: &mut wgpu::CommandEncoder,
        bind: &wgpu::BindGroup,
        groups: (u32, u32),
    ) {
        if groups.0 == 0 || groups.1 == 0 {
            return;
        }
        let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor {
            label: Some(self.name),
            timestamp_writes: None,
        });
        pass.set_pipeline(&self.pipeline);
        pass.set_bind_group(0, bind, &[]);
        pass.dispatch_workgroups(groups.0, groups.1, 1);
    }
}

/// Most workgroups per grid dimension (WebGPU `maxComputeWorkgroupsPerDimension`).
pub(crate) const MAX_GROUPS_PER_DIM: u32 = 65_535;

/// A 2D grid of at least `groups` workgroups with at most `per_dim` in x (the kernels
/// flatten it back and skip the surplus), so jobs of any size respect the per-dimension
/// limit.
pub(crate) fn grid(groups: u32, per_dim: u32) -> (u32, u32) {
    let per_dim = per_dim.clamp(1, MAX_GROUPS_PER_DIM);
    if groups <= per_dim {
        (groups, 1)
    } else {
        (per_dim, groups.div_ceil(per_dim))
    }
}

const COMMON: &str = include_str!("../../../../shaders/common.wgsl");
const FRAME: &str = include_str!("../../../../shaders/frame.wgsl");
const GAUSS: &str = include_str!("../../../../shaders/gauss.wgsl");
const DECODER: &str = include_str!("../../../../shaders/decoder.wgsl");

/// Every kernel of the backend.
#[derive(Debug)]
pub(crate) struct Kernels {
    pub project: Kernel,
    pub emit: Kernel,
    pub scan_blocks: Kernel,
    pub add_block_offsets: Kernel,
    pub histogram: Kernel,
    pub scatter: Kernel,
    pub ranges: Kernel,
    pub raster: Kernel,
    pub finish: Kernel,
    pub raster_bwd: Kernel,
    pub decode_bwd: Kernel,
    pub project_bwd: Kernel,
    pub grad_acc: Kernel,
    pub adam: Kernel,
    /// The passes of `shaders/loss.wgsl` (one bind group layout): stats_h, stats_v,
    /// grad_h, grad_v, reduce, and the inter-location term's inter_grad.
    pub loss: [Kernel; 6],
    pub densify_acc: Kernel,
}

/// `shaders/loss.wgsl` with the SSIM window of `metrics::ssim_taps` prepended (one
/// source for the taps of both backends).
fn loss_source() -> String {
    let taps: Vec<String> = crate::metrics::ssim_taps()
        .iter()
        .map(|t| format!("{:.9e}", *t as f32))
        .collect();
    format!(
        "{COMMON}\nvar<private> TAPS: array<f32, {}> = array<f32, {}>({});\n{}",
        taps.len(),
        taps.len(),
        taps.join(", "),
        include_str!("../../../../shaders/loss.wgsl")
    )
}

impl Kernels {
    pub fn new(device: &wgpu::Device) -> Self {
        use Use::*;
        let framed = |body: &str| format!("{COMMON}\n{FRAME}\n{body}");
        let plain = |body: &str| format!("{COMMON}\n{body}");
        let gaussian = |body: &str| format!("{COMMON}\n{FRAME}\n{GAUSS}\n{body}");
        let project = gaussian(include_str!("../../../../shaders/project.wgsl"));
        let emit = framed(include_str!("../../../../shaders/emit.wgsl"));
        let scan = plain(include_str!("../../../../shaders/scan.wgsl"));
        let sort = plain(include_str!("../../../../shaders/sort.wgsl"));
        let ranges = plain(include_str!("../../../../shaders/ranges.wgsl"));
        let raster = framed(include_str!("../../../../shaders/raster.wgsl"));
        let decoding = |body: &str| format!("{COMMON}\n{FRAME}\n{DECODER}\n{body}");
        let finish = decoding(include_str!("../../../../shaders/finish.wgsl"));
        let sort_uses = [
            Uniform, Read, Read, Read, ReadWrite, ReadWrite, ReadWrite, ReadWrite,
        ];
        Self {
            project: Kernel::new(
                device,
                "project",
                &project,
                "main",
                &[
                    Uniform, Read, Read, Read, ReadWrite, ReadWrite, ReadWrite, ReadWrite,
                ],
            ),
            emit: Kernel::new(
                device,
                "emit",
                &emit,
                "main",
                &[
                    Uniform, Read, Read, ReadWrite, ReadWrite, ReadWrite, ReadWrite,
                ],
            ),
            scan_blocks: Kernel::new(
                device,
                "scan_blocks",
                &scan,
                "scan_blocks",
                &[Uniform, ReadWrite, ReadWrite],
            ),
            add_block_offsets: Kernel::new(
                device,
                "add_block_offsets",
                &scan,
                "add_block_offsets",
                &[Uniform, ReadWrite, ReadWrite],
            ),
            histogram: Kernel::new(device, "histogram", &sort, "histogram", &sort_uses),
            scatter: Kernel::new(device, "scatter", &sort, "scatter", &sort_uses),
            ranges: Kernel::new(
                device,
                "ranges",
                &ranges,
                "main",
                &[Uniform, Read, ReadWrite],
            ),
            raster: Kernel::new(
                device,
                "raster",
                &raster,
                "main",
                &[Uniform, Read, Read, Read, Read, Read, ReadWrite],
            ),
            finish: Kernel::new(
                device,
                "finish",
                &finish,
                "main",
                &[Uniform, Read, Read, ReadWrite, Uniform],
            ),
            raster_bwd: Kernel::new(
                device,
                "raster_bwd",
                &framed(include_str!("../../../../shaders/raster_bwd.wgsl")),
                "main",
                &[Uniform, Read, Read, Read, Read, Read, Read, Read, ReadWrite],
            ),
            decode_bwd: Kernel::new(
                device,
                "decode_bwd",
                &decoding(include_str!("../../../../shaders/decode_bwd.wgsl")),
                "main",
                &[Uniform, Read, Read, ReadWrite, ReadWrite, Uniform],
            ),
            project_bwd: Kernel::new(
                device,
                "project_bwd",
                &gaussian(include_str!("../../../../shaders/project_bwd.wgsl")),
                "main",
                &[Uniform, Read, Read, Read, Read, Read, ReadWrite],
            ),
            grad_acc: Kernel::new(
                device,
                "grad_acc",
                &plain(include_str!("../../../../shaders/grad_acc.wgsl")),
                "main",
                &[Uniform, Read, Read, ReadWrite],
            ),
            adam: Kernel::new(
                device,
                "adam",
                &plain(include_str!("../../../../shaders/adam.wgsl")),
                "main",
                &[Read, ReadWrite, Read, ReadWrite, ReadWrite],
            ),
            loss: {
                let src = loss_source();
                let uses = [
                    Uniform, Read, Read, Read, ReadWrite, ReadWrite, ReadWrite, ReadWrite,
                ];
                [
                    "stats_h",
                    "stats_v",
                    "grad_h",
                    "grad_v",
                    "reduce",
                    "inter_grad",
                ]
                .map(|entry| Kernel::new(device, entry, &src, entry, &uses))
            },
            densify_acc: Kernel::new(
                device,
                "densify_acc",
                &plain(include_str!("../../../../shaders/densify_acc.wgsl")),
                "main",
                &[Uniform, Read, Read, ReadWrite, ReadWrite, ReadWrite],
            ),
        }
    }
}
