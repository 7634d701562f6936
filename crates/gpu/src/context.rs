//! Adapter choice, device creation and the compute-pipeline cache.
use std::collections::HashMap;
use std::sync::{Arc, Mutex, OnceLock};

use crate::{shaders, Batch, GpuError};

/// What the program runs on, for logs and reports.
#[derive(Clone, Debug)]
pub struct AdapterSummary {
    pub name: String,
    pub backend: String,
    pub device_type: String,
    pub driver: String,
    pub max_storage_buffer_binding_size: u64,
    pub max_buffer_size: u64,
    pub max_compute_workgroup_storage_size: u32,
    pub max_compute_invocations_per_workgroup: u32,
}

impl std::fmt::Display for AdapterSummary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} ({}, {}, driver {}; storage binding {} MiB, buffer {} MiB)",
            self.name,
            self.backend,
            self.device_type,
            self.driver,
            self.max_storage_buffer_binding_size >> 20,
            self.max_buffer_size >> 20
        )
    }
}

/// The program's GPU: device, queue, limits and cached pipelines.
pub struct GpuContext {
    pub device: wgpu::Device,
    pub queue: wgpu::Queue,
    pub limits: wgpu::Limits,
    pub adapter: AdapterSummary,
    /// The smallest subgroup the device may run, 0 without subgroup support (the device is
    /// opened with `Features::SUBGROUP` whenever the adapter has it).
    pub subgroup_min_size: u32,
    pipelines: Mutex<HashMap<(String, String), Arc<wgpu::ComputePipeline>>>,
}

static SHARED: OnceLock<Arc<GpuContext>> = OnceLock::new();
static SHARED_INIT: Mutex<()> = Mutex::new(());

fn device_type_rank(t: wgpu::DeviceType) -> u32 {
    match t {
        wgpu::DeviceType::DiscreteGpu => 0,
        wgpu::DeviceType::IntegratedGpu => 1,
        wgpu::DeviceType::VirtualGpu => 2,
        wgpu::DeviceType::Cpu => 3,
        wgpu::DeviceType::Other => 4,
    }
}

fn backend_rank(b: wgpu::Backend) -> u32 {
    match b {
        wgpu::Backend::Vulkan | wgpu::Backend::Metal | wgpu::Backend::Dx12 => 0,
        _ => 1,
    }
}

/// Whether an adapter matches a `DPOD_ADAPTER` filter: a backend name (`vulkan`, `metal`,
/// `dx12`, `gl`), a device type (`cpu`, `discrete`, `integrated`) or a case-insensitive
/// substring of the adapter name (e.g. `llvmpipe`, `nvidia`).
pub(crate) fn adapter_matches(info: &wgpu::AdapterInfo, filter: &str) -> bool {
    let f = filter.trim().to_ascii_lowercase();
    let backend = format!("{:?}", info.backend).to_ascii_lowercase();
    let kind = format!("{:?}", info.device_type).to_ascii_lowercase();
    backend == f
        || (f == "gl" && backend == "gl")
        || (f == "cpu" && info.device_type == wgpu::DeviceType::Cpu)
        || (f == "discrete" && kind == "discretegpu")
        || (f == "integrated" && kind == "integratedgpu")
        || info.name.to_ascii_lowercase().contains(&f)
}

impl GpuContext {
    /// The program's shared context, created on first use (see [`GpuContext::new`]).
    pub fn shared() -> Result<Arc<GpuContext>, GpuError> {
        if let Some(ctx) = SHARED.get() {
            return Ok(ctx.clone());
        }
        let _guard = SHARED_INIT.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(ctx) = SHARED.get() {
            return Ok(ctx.clone());
        }
        let filter = std::env::var("DPOD_ADAPTER")
            .ok()
            .filter(|s| !s.trim().is_empty());
        let ctx = Arc::new(Self::new(filter.as_deref())?);
        log::info!("dpod GPU adapter: {}", ctx.adapter);
        let _ = SHARED.set(ctx.clone());
        Ok(ctx)
    }

    /// Opens a device on the best adapter: a hardware GPU when present, else a CPU adapter such
    /// as lavapipe. `filter` (the `DPOD_ADAPTER` variable for [`GpuContext::shared`]) restricts
    /// the choice. The device gets the adapter's own limits, not wgpu's defaults.
    pub fn new(filter: Option<&str>) -> Result<Self, GpuError> {
        // No validation layers by default (slow, often absent); WGPU_DEBUG / WGPU_VALIDATION
        // turn them on, WGPU_BACKEND restricts the backends, as wgpu documents.
        let instance = wgpu::Instance::new(wgpu::InstanceDescriptor {
            backends: wgpu::Backends::all().with_env(),
            flags: wgpu::InstanceFlags::empty().with_env(),
            ..wgpu::InstanceDescriptor::new_without_display_handle()
        });
        let mut adapters: Vec<wgpu::Adapter> =
            pollster::block_on(instance.enumerate_adapters(wgpu::Backends::all()))
                .into_iter()
                .filter(|a| filter.is_none_or(|f| adapter_matches(&a.get_info(), f)))
                .collect();
        adapters.sort_by_key(|a| {
            let info = a.get_info();
            (
                backend_rank(info.backend),
                device_type_rank(info.device_type),
            )
        });
        let Some(adapter) = adapters.into_iter().next() else {
            return Err(GpuError::NoAdapter {
                filter: filter
                    .map(|f| format!(" matching DPOD_ADAPTER={f:?}"))
                    .unwrap_or_default(),
            });
        };
        let info = adapter.get_info();
        let limits = adapter.limits();
        let features = adapter.features() & wgpu::Features::SUBGROUP;
        let subgroup_min_size = if features.contains(wgpu::Features::SUBGROUP) {
            info.subgroup_min_size
        } else {
            0
        };
        let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
            label: Some("dpod"),
            required_features: features,
            required_limits: limits.clone(),
            memory_hints: wgpu::MemoryHints::Performance,
            ..Default::default()
        }))
        .map_err(|source| GpuError::RequestDevice {
            adapter: info.name.clone(),
            source,
        })?;
        let adapter = AdapterSummary {
            name: info.name.clone(),
            backend: format!("{:?}", info.backend),
            device_type: format!("{:?}", info.device_type),
            driver: format!("{} {}", info.driver, info.driver_info)
                .trim()
                .to_string(),
            max_storage_buffer_binding_size: limits.max_storage_buffer_binding_size,
            max_buffer_size: limits.max_buffer_size,
            max_compute_workgroup_storage_size: limits.max_compute_workgroup_storage_size,
            max_compute_invocations_per_workgroup: limits.max_compute_invocations_per_workgroup,
        };
        Ok(Self {
            device,
            queue,
            limits,
            adapter,
            subgroup_min_size,
            pipelines: Mutex::new(HashMap::new()),
        })
    }

    /// The compute pipeline for `entry` in the embedded shader `shader` (a path under
    /// `shaders/`), compiled once and cached. The layout is derived from the shader.
    pub fn pipeline(
        &self,
        shader: &str,
        entry: &str,
    ) -> Result<Arc<wgpu::ComputePipeline>, GpuError> {
        let key = (shader.to_string(), entry.to_string());
        if let Some(p) = self
            .pipelines
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .get(&key)
        {
            return Ok(p.clone());
        }
        let source =
            shaders::source(shader).ok_or_else(|| GpuError::UnknownShader(shader.to_string()))?;
        let scope = self.device.push_error_scope(wgpu::ErrorFilter::Validation);
        let module = self
            .device
            .create_shader_module(wgpu::ShaderModuleDescriptor {
                label: Some(shader),
                source: wgpu::ShaderSource::Wgsl(source.into()),
            });
        let pipeline = self
            .device
            .create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
                label: Some(&format!("{shader}:{entry}")),
                layout: None,
                module: &module,
                entry_point: Some(entry),
                compilation_options: Default::default(),
                cache: None,
            });
        if let Some(err) = pollster::block_on(scope.pop()) {
            return Err(GpuError::Pipeline {
                shader: shader.to_string(),
                entry: entry.to_string(),
                message: err.to_string(),
            });
        }
        let pipeline = Arc::new(pipeline);
        self.pipelines
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .insert(key, pipeline.clone());
        Ok(pipeline)
    }

    /// Starts recording a batch of dispatches and copies, submitted together.
    pub fn batch(&self, label: &str) -> Batch<'_> {
        Batch::new(self, label)
    }

    /// Blocks until all submitted work has finished.
    pub fn wait_idle(&self) -> Result<(), GpuError> {
        self.device
            .poll(wgpu::PollType::wait_indefinitely())
            .map(|_| ())
            .map_err(|e| GpuError::Device(e.to_string()))
    }

    /// Workgroup counts for `n` invocations of a 1D kernel (see [`crate::grid_1d`]).
    pub fn grid_1d(&self, n: u64, workgroup_size: u32) -> [u32; 3] {
        crate::grid_1d(
            n,
            workgroup_size,
            self.limits.max_compute_workgroups_per_dimension,
        )
    }

    /// Checks that a buffer of `bytes` fits the device limits for a storage binding.
    pub fn check_storage_size(&self, label: &str, bytes: u64) -> Result<(), GpuError> {
        if bytes > self.limits.max_buffer_size {
            return Err(GpuError::TooLarge {
                label: label.to_string(),
                bytes,
                limit: self.limits.max_buffer_size,
                which: "max_buffer_size",
            });
        }
        let binding = self.limits.max_storage_buffer_binding_size;
        if bytes > binding {
            return Err(GpuError::TooLarge {
                label: label.to_string(),
                bytes,
                limit: binding,
                which: "max_storage_buffer_binding_size",
            });
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::adapter_matches;

    fn info(name: &str, backend: wgpu::Backend, t: wgpu::DeviceType) -> wgpu::AdapterInfo {
        let mut info = wgpu::AdapterInfo::new(t, backend);
        info.name = name.into();
        info
    }

    #[test]
    fn adapter_filter_matches_backend_type_and_name() {
        let lvp = info(
            "llvmpipe (LLVM 15.0.6, 256 bits)",
            wgpu::Backend::Vulkan,
            wgpu::DeviceType::Cpu,
        );
        assert!(adapter_matches(&lvp, "vulkan"));
        assert!(adapter_matches(&lvp, "Vulkan"));
        assert!(adapter_matches(&lvp, "cpu"));
        assert!(adapter_matches(&lvp, "LLVMpipe"));
        assert!(!adapter_matches(&lvp, "gl"));
        assert!(!adapter_matches(&lvp, "discrete"));
        assert!(!adapter_matches(&lvp, "nvidia"));
        let nv = info(
            "NVIDIA H100",
            wgpu::Backend::Vulkan,
            wgpu::DeviceType::DiscreteGpu,
        );
        assert!(adapter_matches(&nv, "discrete"));
        assert!(adapter_matches(&nv, "h100"));
    }
}
