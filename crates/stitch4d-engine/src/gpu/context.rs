//! Owns the wgpu device: adapter choice (`AdapterPreference`), device creation with
//! WebGPU default limits (only the buffer-size limits are raised to what the adapter
//! offers), the compiled kernels, error capture (validation and out-of-memory errors
//! become `GpuError`s instead of wgpu's default panic), and blocking buffer readback.

use super::kernels::Kernels;
use std::sync::Arc;

/// Errors of the GPU backend.
#[derive(Debug, thiserror::Error, Clone, PartialEq)]
pub enum GpuError {
    /// Occurs when no adapter of the requested kind exists (no Vulkan/Metal/DX12 driver,
    /// or only a CPU adapter where a hardware GPU was required).
    #[error("no GPU adapter: {0}")]
    NoAdapter(String),
    /// Occurs when the adapter refuses to create a device.
    #[error("GPU device request failed on {adapter}: {reason}")]
    Device { adapter: String, reason: String },
    /// Occurs when wgpu reports a validation or out-of-memory error for submitted work.
    #[error("GPU error during {stage}: {reason}")]
    Submit { stage: String, reason: String },
    /// Occurs when a buffer would exceed the device's limits (model or image too large).
    #[error(
        "{what} needs {bytes} bytes, more than this device's limit of {limit} bytes per buffer"
    )]
    TooLarge {
        what: String,
        bytes: u64,
        limit: u64,
    },
}

/// Which adapters `GpuContext::new` accepts.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum AdapterPreference {
    /// A hardware GPU only (discrete, integrated or virtual); CPU adapters are refused.
    HardwareOnly,
    /// Hardware first, else a CPU adapter such as Mesa's lavapipe (the CI path).
    AllowCpu,
}

/// One adapter as logged and reported by benches.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct AdapterSummary {
    pub name: String,
    pub backend: String,
    pub device_type: String,
    pub driver: String,
}

/// A device, its queue and the compiled kernels; shared by every `GpuBackend` made from it.
pub struct GpuContext {
    pub(crate) device: wgpu::Device,
    pub(crate) queue: wgpu::Queue,
    pub(crate) kernels: Kernels,
    pub(crate) limits: wgpu::Limits,
    /// Workgroups per grid dimension before a job goes 2D (65,535; tests lower it).
    group_limit: u32,
    summary: AdapterSummary,
}

impl std::fmt::Debug for GpuContext {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("GpuContext")
            .field("adapter", &self.summary)
            .finish_non_exhaustive()
    }
}

fn is_hardware(t: wgpu::DeviceType) -> bool {
    matches!(
        t,
        wgpu::DeviceType::DiscreteGpu
            | wgpu::DeviceType::IntegratedGpu
            | wgpu::DeviceType::VirtualGpu
    )
}

fn rank(t: wgpu::DeviceType) -> u8 {
    match t {
        wgpu::DeviceType::DiscreteGpu => 0,
        wgpu::DeviceType::IntegratedGpu => 1,
        wgpu::DeviceType::VirtualGpu => 2,
        wgpu::DeviceType::Other => 3,
        wgpu::DeviceType::Cpu => 4,
    }
}

impl GpuContext {
    /// Opens the best adapter allowed by `pref` (discrete > integrated > virtual > other >
    /// CPU; `STITCH4D_GPU_ADAPTER=<substring>` picks by name instead) and compiles the
    /// kernels. Logs the chosen adapter.
    pub fn new(pref: AdapterPreference) -> Result<Arc<Self>, GpuError> {
        Self::with_group_limit(pref, super::kernels::MAX_GROUPS_PER_DIM)
    }

    /// As `new`, but jobs of more than `group_limit` workgroups run as 2D grids (tests use
    /// a small limit to exercise the multi-row dispatch path on small inputs).
    pub fn with_group_limit(
        pref: AdapterPreference,
        group_limit: u32,
    ) -> Result<Arc<Self>, GpuError> {
        let instance = wgpu::Instance::new(wgpu::InstanceDescriptor {
            backends: wgpu::Backends::PRIMARY,
            ..wgpu::InstanceDescriptor::new_without_display_handle()
        });
        let mut adapters = pollster::block_on(instance.enumerate_adapters(wgpu::Backends::PRIMARY));
        let seen: Vec<String> = adapters
            .iter()
            .map(|a| {
                let i = a.get_info();
                format!("{} ({:?}, {:?})", i.name, i.device_type, i.backend)
            })
            .collect();
        if let Ok(want) = std::env::var("STITCH4D_GPU_ADAPTER") {
            let want = want.to_lowercase();
            adapters.retain(|a| a.get_info().name.to_lowercase().contains(&want));
        }
        if pref == AdapterPreference::HardwareOnly {
            adapters.retain(|a| is_hardware(a.get_info().device_type));
        }
        adapters.sort_by_key(|a| rank(a.get_info().device_type));
        let Some(adapter) = adapters.into_iter().next() else {
            return Err(GpuError::NoAdapter(if seen.is_empty() {
                "wgpu found no Vulkan/Metal/DX12 adapter (on Debian, `apt install \
                 mesa-vulkan-drivers` gives the lavapipe CPU adapter)"
                    .into()
            } else {
                format!(
                    "none of the adapters found is acceptable ({:?}): {}",
                    pref,
                    seen.join(", ")
                )
            }));
        };
        let info = adapter.get_info();
        let summary = AdapterSummary {
            name: info.name.clone(),
            backend: format!("{:?}", info.backend),
            device_type: format!("{:?}", info.device_type),
            driver: format!("{} {}", info.driver, info.driver_info)
                .trim()
                .to_string(),
        };
        // WebGPU's default limits (8 storage buffers per stage, 16 KiB workgroup memory,
        // 65,535 workgroups per dimension), so the kernels run on any conformant device;
        // only the buffer sizes are raised to the adapter's, for large scenes.
        let al = adapter.limits();
        let limits = wgpu::Limits {
            max_storage_buffer_binding_size: al.max_storage_buffer_binding_size,
            max_buffer_size: al.max_buffer_size,
            ..wgpu::Limits::default()
        };
        let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
            label: Some("stitch4d"),
            required_features: wgpu::Features::empty(),
            required_limits: limits.clone(),
            experimental_features: wgpu::ExperimentalFeatures::disabled(),
            memory_hints: wgpu::MemoryHints::Performance,
            trace: wgpu::Trace::Off,
        }))
        .map_err(|e| GpuError::Device {
            adapter: info.name.clone(),
            reason: e.to_string(),
        })?;
        // Errors outside an error scope must not abort the process (wgpu's default).
        device.on_uncaptured_error(Arc::new(|e: wgpu::Error| {
            tracing::error!("uncaptured GPU error: {e}");
        }));
        let scope = device.push_error_scope(wgpu::ErrorFilter::Validation);
        let kernels = Kernels::new(&device);
        if let Some(e) = pollster::block_on(scope.pop()) {
            return Err(GpuError::Device {
                adapter: info.name,
                reason: format!("kernel compilation: {e}"),
            });
        }
        tracing::info!(
            "GPU backend on {} ({}, {}, driver {})",
            summary.name,
            summary.device_type,
            summary.backend,
            summary.driver
        );
        Ok(Arc::new(Self {
            device,
            queue,
            kernels,
            limits,
            group_limit,
            summary,
        }))
    }

    /// The adapter this context runs on.
    pub fn adapter(&self) -> &AdapterSummary {
        &self.summary
    }

    /// The dispatch grid for `groups` workgroups (see `kernels::grid`).
    pub(crate) fn grid(&self, groups: u32) -> (u32, u32) {
        super::kernels::grid(groups, self.group_limit)
    }

    /// Largest storage buffer binding, bytes.
    pub(crate) fn max_binding(&self) -> u64 {
        self.limits
            .max_storage_buffer_binding_size
            .min(self.limits.max_buffer_size)
    }

    /// Runs `f` (which records and submits work) inside validation and out-of-memory error
    /// scopes and waits for the device; any error becomes `GpuError::Submit` naming `stage`.
    pub(crate) fn scoped<T>(&self, stage: &str, f: impl FnOnce() -> T) -> Result<T, GpuError> {
        let oom = self.device.push_error_scope(wgpu::ErrorFilter::OutOfMemory);
        let val = self.device.push_error_scope(wgpu::ErrorFilter::Validation);
        let out = f();
        let e_val = pollster::block_on(val.pop());
        let e_oom = pollster::block_on(oom.pop());
        match e_val.or(e_oom) {
            Some(e) => Err(GpuError::Submit {
                stage: stage.into(),
                reason: e.to_string(),
            }),
            None => Ok(out),
        }
    }

    /// Maps `buf` (MAP_READ) for `bytes` bytes, waits, and copies it out.
    pub(crate) fn read_back(
        &self,
        buf: &wgpu::Buffer,
        bytes: u64,
        stage: &str,
    ) -> Result<Vec<u8>, GpuError> {
        if bytes == 0 {
            return Ok(Vec::new());
        }
        let slice = buf.slice(0..bytes);
        let (tx, rx) = std::sync::mpsc::channel();
        slice.map_async(wgpu::MapMode::Read, move |r| {
            let _ = tx.send(r);
        });
        self.device
            .poll(wgpu::PollType::wait_indefinitely())
            .map_err(|e| GpuError::Submit {
                stage: stage.into(),
                reason: e.to_string(),
            })?;
        match rx.recv() {
            Ok(Ok(())) => {}
            Ok(Err(e)) => {
                return Err(GpuError::Submit {
                    stage: stage.into(),
                    reason: format!("readback map failed: {e}"),
                })
            }
            Err(_) => {
                return Err(GpuError::Submit {
                    stage: stage.into(),
                    reason: "readback callback was dropped".into(),
                })
            }
        }
        let data = slice.get_mapped_range().to_vec();
        buf.unmap();
        Ok(data)
    }
}
