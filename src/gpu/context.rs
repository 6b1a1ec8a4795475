//! Headless wgpu device creation: Vulkan by default, `WGPU_BACKEND` / `WGPU_ADAPTER_NAME`
//! honoured, the adapter's own limits requested (not the defaults), `FLOAT32_FILTERABLE` enabled
//! when present, and a handler that logs every uncaptured validation error.

use std::sync::Arc;

use crate::error::{Error, Result};

/// A device and its queue, with what was learnt about the adapter.
pub struct GpuContext {
    pub adapter: wgpu::Adapter,
    pub device: wgpu::Device,
    pub queue: wgpu::Queue,
    pub info: wgpu::AdapterInfo,
}

/// Mesa's window-system probing prints `error: XDG_RUNTIME_DIR is invalid or not set in the
/// environment.` at every adapter enumeration when the variable is unset (headless machines,
/// containers, CI): not an error for lfdrr, which never opens a window, but it reads like one.
/// When the variable is unset (and only then), this points it at a private directory
/// (`$TMPDIR/lfdrr-runtime-$USER`, mode 0700); a value the user set is never touched. Call it
/// before other threads read the environment (the CLI's `main`, a test's first device).
pub fn quiet_headless_runtime_dir() {
    if std::env::var_os("XDG_RUNTIME_DIR").is_some() {
        return;
    }
    let user = std::env::var("USER").unwrap_or_else(|_| "user".into());
    let dir = std::env::temp_dir().join(format!("lfdrr-runtime-{user}"));
    if std::fs::create_dir_all(&dir).is_err() {
        return;
    }
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        if std::fs::set_permissions(&dir, std::fs::Permissions::from_mode(0o700)).is_err() {
            return;
        }
    }
    std::env::set_var("XDG_RUNTIME_DIR", &dir);
}

async fn headless_adapter_async() -> Result<wgpu::Adapter> {
    let backends = wgpu::Backends::from_env().unwrap_or(wgpu::Backends::VULKAN);
    let mut desc = wgpu::InstanceDescriptor::new_without_display_handle().with_env();
    desc.backends = backends;
    let instance = wgpu::Instance::new(desc);
    let adapters = instance.enumerate_adapters(backends).await;
    if adapters.is_empty() {
        return Err(Error::Gpu(format!(
            "no GPU adapter found for backends {backends:?}. On a machine without a GPU install \
             Mesa's lavapipe (Debian: `apt-get install -y mesa-vulkan-drivers`)"
        )));
    }
    match std::env::var("WGPU_ADAPTER_NAME") {
        Ok(want) => {
            let want_lc = want.to_lowercase();
            let names: Vec<String> = adapters.iter().map(|a| a.get_info().name).collect();
            adapters
                .into_iter()
                .find(|a| a.get_info().name.to_lowercase().contains(&want_lc))
                .ok_or_else(|| {
                    Error::Gpu(format!(
                        "WGPU_ADAPTER_NAME={want} matches none of the adapters {names:?}"
                    ))
                })
        }
        Err(_) => instance
            .request_adapter(&wgpu::RequestAdapterOptions {
                power_preference: wgpu::PowerPreference::from_env()
                    .unwrap_or(wgpu::PowerPreference::HighPerformance),
                force_fallback_adapter: false,
                compatible_surface: None,
                ..Default::default()
            })
            .await
            .map_err(|e| Error::Gpu(format!("no suitable adapter: {e}"))),
    }
}

impl GpuContext {
    /// Creates a headless device. Errors clearly when no adapter exists (e.g. lavapipe missing).
    pub fn new_headless() -> Result<Self> {
        Self::on_adapter(Self::headless_adapter()?)
    }

    /// The adapter [`GpuContext::new_headless`] takes (`WGPU_BACKEND`, `WGPU_ADAPTER_NAME`
    /// honoured): enumerate once, then make devices on it with [`GpuContext::on_adapter`] (the
    /// tests share one per process).
    pub fn headless_adapter() -> Result<wgpu::Adapter> {
        pollster::block_on(headless_adapter_async())
    }

    /// A fresh device and queue on `adapter`: its own limits, `FLOAT32_FILTERABLE` and
    /// `TIMESTAMP_QUERY` where it has them, uncaptured errors logged.
    pub fn on_adapter(adapter: wgpu::Adapter) -> Result<Self> {
        pollster::block_on(Self::on_adapter_async(adapter))
    }

    async fn on_adapter_async(adapter: wgpu::Adapter) -> Result<Self> {
        let info = adapter.get_info();
        // TIMESTAMP_QUERY only serves `lfdrr profile` (gpu/profile.rs); off otherwise.
        let features = adapter.features()
            & (wgpu::Features::FLOAT32_FILTERABLE | wgpu::Features::TIMESTAMP_QUERY);
        let (device, queue) = adapter
            .request_device(&wgpu::DeviceDescriptor {
                label: Some("lfdrr"),
                required_features: features,
                required_limits: adapter.limits(),
                experimental_features: wgpu::ExperimentalFeatures::disabled(),
                memory_hints: wgpu::MemoryHints::Performance,
                trace: wgpu::Trace::Off,
            })
            .await
            .map_err(|e| Error::Gpu(format!("{}: request_device failed: {e}", info.name)))?;
        device.on_uncaptured_error(Arc::new(|e: wgpu::Error| {
            tracing::error!("wgpu uncaptured error: {e}");
        }));
        tracing::info!(
            "GPU adapter: {} ({:?}, driver {} {})",
            info.name,
            info.backend,
            info.driver,
            info.driver_info
        );
        Ok(GpuContext {
            adapter,
            device,
            queue,
            info,
        })
    }

    /// One line naming the adapter, for logs, tests and bench tables.
    pub fn adapter_line(&self) -> String {
        adapter_line(&self.info)
    }

    /// Whether hardware filtering of r32float textures is available on this device.
    pub fn float32_filterable(&self) -> bool {
        self.device
            .features()
            .contains(wgpu::Features::FLOAT32_FILTERABLE)
    }

    /// A multi-line description: adapter, driver, features and the limits lfdrr depends on.
    pub fn describe(&self) -> String {
        let l = self.device.limits();
        let f = self.adapter.features();
        let has = |x: wgpu::Features| if f.contains(x) { "yes" } else { "no" };
        format!(
            "adapter: {}\n  type: {:?}\n  backend: {:?}\n  driver: {} ({})\n  vendor/device: {:#06x}/{:#06x}\n\
             features:\n  FLOAT32_FILTERABLE: {}\n  SHADER_F16: {}\n  TIMESTAMP_QUERY: {}\n\
             limits:\n  max_texture_dimension_3d: {}\n  max_storage_buffer_binding_size: {} MiB\n  \
             max_buffer_size: {} MiB\n  max_compute_workgroups_per_dimension: {}\n  \
             max_compute_invocations_per_workgroup: {}\n  max_storage_buffers_per_shader_stage: {}",
            self.info.name,
            self.info.device_type,
            self.info.backend,
            self.info.driver,
            self.info.driver_info,
            self.info.vendor,
            self.info.device,
            has(wgpu::Features::FLOAT32_FILTERABLE),
            has(wgpu::Features::SHADER_F16),
            has(wgpu::Features::TIMESTAMP_QUERY),
            l.max_texture_dimension_3d,
            l.max_storage_buffer_binding_size >> 20,
            l.max_buffer_size >> 20,
            l.max_compute_workgroups_per_dimension,
            l.max_compute_invocations_per_workgroup,
            l.max_storage_buffers_per_shader_stage,
        )
    }
}

/// The machine, for a report's header next to [`GpuContext::adapter_line`]: CPU model and
/// cores (`AMD EPYC 7B13, 2 cores`).
pub fn machine_line() -> String {
    let cpu = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("model name"))
                .map(|l| l.split(':').nth(1).unwrap_or("").trim().to_string())
        })
        .unwrap_or_else(|| "unknown CPU".into());
    let cores = std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1);
    format!("{cpu}, {cores} cores")
}

/// Runs `f` inside a validation error scope and turns a captured error into [`Error::Gpu`].
pub fn with_validation<T>(device: &wgpu::Device, what: &str, f: impl FnOnce() -> T) -> Result<T> {
    let scope = device.push_error_scope(wgpu::ErrorFilter::Validation);
    let oom = device.push_error_scope(wgpu::ErrorFilter::OutOfMemory);
    let out = f();
    let oom_err = pollster::block_on(oom.pop());
    let val_err = pollster::block_on(scope.pop());
    if let Some(e) = oom_err {
        return Err(Error::DeviceLimit(format!(
            "{what}: out of device memory: {e}"
        )));
    }
    if let Some(e) = val_err {
        return Err(Error::Gpu(format!("{what}: {e}")));
    }
    Ok(out)
}

/// An adapter in one line: name, device type, backend, driver (what reports and results name).
pub fn adapter_line(info: &wgpu::AdapterInfo) -> String {
    format!(
        "{} ({:?}, {:?}, driver: {} {})",
        info.name, info.device_type, info.backend, info.driver, info.driver_info
    )
}
