//! Sectio's GPU backend: the step and the cut of `sectio-core` as WGSL compute kernels on
//! wgpu (Vulkan, Metal, DX12, GL; lavapipe in CI), one invocation per particle as in the
//! paper's OpenCL version, with the state resident on the device.
//!
//! - [`adapters`] lists what wgpu finds; [`select`] picks one for a [`Backend`] choice.
//! - [`GpuEngine`] implements the core's [`Engine`] contract; [`engine_for`] gives the
//!   engine a `--backend` choice means (auto: a hardware adapter, else the CPU engine —
//!   never silently a software rasterizer).
//! - The kernels are in `src/shaders/`: `step.wgsl` (one integration) and `cut.wgsl`
//!   (the particles a blade move passes, the new masks), `obstacle.wgsl` (the blade
//!   holding the material back), `contact.wgsl` (particle contacts: the spatial hash by
//!   counting sort and prefix sum, the partners, the Jacobi passes). [`SHADERS`] lists
//!   them so that the
//!   tests validate each with naga; [`shader_source`] is what the device compiles: the
//!   module behind the prelude of constants that `uniforms.rs` writes from the core's
//!   definitions.

mod contacts;
mod gpu_engine;
pub mod uniforms;

use sectio_core::engine::{Backend, Engine};

pub use gpu_engine::{GpuEngine, PositionFeed, vec3s_bytes};

/// The WGSL modules, by file name, as written (without the prelude).
pub const SHADERS: [(&str, &str); 4] = [
    ("step.wgsl", include_str!("shaders/step.wgsl")),
    ("cut.wgsl", include_str!("shaders/cut.wgsl")),
    ("obstacle.wgsl", include_str!("shaders/obstacle.wgsl")),
    ("contact.wgsl", include_str!("shaders/contact.wgsl")),
];

/// The source the device compiles for `file`: [`uniforms::prelude`], then the module.
pub fn shader_source(file: &str) -> String {
    let body = SHADERS
        .iter()
        .find(|(name, _)| *name == file)
        .map_or("", |(_, src)| src);
    uniforms::prelude() + body
}

/// Why no GPU engine could be made.
#[derive(Debug, thiserror::Error)]
pub enum GpuError {
    #[error(
        "no GPU adapter found (wgpu saw {seen}); install a Vulkan driver, or mesa-vulkan-drivers for the lavapipe software adapter, or use --backend cpu"
    )]
    NoAdapter { seen: String },
    #[error("the adapter {adapter} refused a device: {message}")]
    Device { adapter: String, message: String },
}

/// One adapter as `sectio info --adapters` shows it.
#[derive(Clone, Debug)]
pub struct AdapterSummary {
    pub name: String,
    pub backend: String,
    pub device_type: wgpu::DeviceType,
    pub driver: String,
    /// Usable for Sectio: it runs compute shaders.
    pub compute: bool,
}

impl AdapterSummary {
    fn of(adapter: &wgpu::Adapter) -> Self {
        let info = adapter.get_info();
        AdapterSummary {
            name: info.name,
            backend: format!("{:?}", info.backend),
            device_type: info.device_type,
            driver: format!("{} {}", info.driver, info.driver_info)
                .trim()
                .to_string(),
            compute: has_compute(adapter),
        }
    }

    /// "discrete GPU", "CPU (software)", …
    pub fn kind(&self) -> &'static str {
        kind_name(self.device_type)
    }
}

fn kind_name(t: wgpu::DeviceType) -> &'static str {
    match t {
        wgpu::DeviceType::DiscreteGpu => "discrete GPU",
        wgpu::DeviceType::IntegratedGpu => "integrated GPU",
        wgpu::DeviceType::VirtualGpu => "virtual GPU",
        wgpu::DeviceType::Cpu => "CPU (software)",
        wgpu::DeviceType::Other => "other",
    }
}

fn has_compute(adapter: &wgpu::Adapter) -> bool {
    adapter
        .get_downlevel_capabilities()
        .flags
        .contains(wgpu::DownlevelFlags::COMPUTE_SHADERS)
}

/// The backends looked at: `WGPU_BACKEND` if set, else Vulkan, Metal and DX12 (GL's
/// compute is a subset, and probing it prints display-server noise on headless machines).
fn backends() -> wgpu::Backends {
    wgpu::Backends::from_env().unwrap_or(wgpu::Backends::PRIMARY)
}

fn instance() -> wgpu::Instance {
    let mut desc = wgpu::InstanceDescriptor::new_without_display_handle_from_env();
    desc.backends = backends();
    wgpu::Instance::new(desc)
}

fn all_adapters(instance: &wgpu::Instance) -> Vec<wgpu::Adapter> {
    pollster::block_on(instance.enumerate_adapters(backends()))
}

/// Every adapter wgpu finds on this machine (honours `WGPU_BACKEND`).
pub fn adapters() -> Vec<AdapterSummary> {
    all_adapters(&instance())
        .iter()
        .map(AdapterSummary::of)
        .collect()
}

/// Preference among adapters that run compute: hardware first (discrete, integrated,
/// virtual, other), software last; `None` for software when `hardware_only`.
fn rank(adapter: &wgpu::Adapter, hardware_only: bool) -> Option<u32> {
    if !has_compute(adapter) {
        return None;
    }
    let backend_bonus = match adapter.get_info().backend {
        wgpu::Backend::Gl => 1,
        _ => 0,
    };
    let r = match adapter.get_info().device_type {
        wgpu::DeviceType::DiscreteGpu => 0,
        wgpu::DeviceType::IntegratedGpu => 2,
        wgpu::DeviceType::VirtualGpu => 4,
        wgpu::DeviceType::Other => 6,
        wgpu::DeviceType::Cpu if hardware_only => return None,
        wgpu::DeviceType::Cpu => 8,
    };
    Some(r + backend_bonus)
}

/// The adapter a choice means: `Gpu`, the best adapter that runs compute (software ones
/// included); `Auto`, the best hardware one or `None`; `Cpu`, `None`.
pub fn select(backend: Backend) -> Result<Option<wgpu::Adapter>, GpuError> {
    if backend == Backend::Cpu {
        return Ok(None);
    }
    let found = all_adapters(&instance());
    let hardware_only = backend == Backend::Auto;
    let best = found
        .iter()
        .filter_map(|a| rank(a, hardware_only).map(|r| (r, a)))
        .min_by_key(|(r, _)| *r)
        .map(|(_, a)| a.clone());
    match (best, backend) {
        (Some(a), _) => Ok(Some(a)),
        (None, Backend::Gpu) => Err(GpuError::NoAdapter {
            seen: describe_all(&found),
        }),
        (None, _) => Ok(None),
    }
}

fn describe_all(found: &[wgpu::Adapter]) -> String {
    if found.is_empty() {
        return "no adapters at all".to_string();
    }
    found
        .iter()
        .map(|a| {
            let s = AdapterSummary::of(a);
            format!(
                "{} ({}, {}{})",
                s.name,
                s.backend,
                s.kind(),
                if s.compute { "" } else { ", no compute" }
            )
        })
        .collect::<Vec<_>>()
        .join("; ")
}

/// The GPU engine a `--backend` choice asks for, on the selected adapter; None when the
/// choice is `cpu` or `auto` finds no hardware GPU: then the simulation keeps its own CPU
/// engine, on its own threads.
pub fn engine_for(backend: Backend) -> Result<Option<GpuEngine>, GpuError> {
    select(backend)?
        .map(|adapter| GpuEngine::new(&adapter))
        .transpose()
}

/// Keep `device`'s uncaptured errors (wgpu's default handler panics) in a log, and print
/// each with `echo` in front unless `echo` is empty.
pub fn error_log(
    device: &wgpu::Device,
    echo: &'static str,
) -> std::sync::Arc<std::sync::Mutex<Vec<String>>> {
    let log = std::sync::Arc::new(std::sync::Mutex::new(Vec::new()));
    let sink = std::sync::Arc::clone(&log);
    device.on_uncaptured_error(std::sync::Arc::new(move |e: wgpu::Error| {
        if !echo.is_empty() {
            eprintln!("{echo}{e}");
        }
        if let Ok(mut v) = sink.lock() {
            v.push(e.to_string());
        }
    }));
    log
}

/// Map a staging buffer whose copies are submitted, wait for the device, and hand its
/// bytes to `read`; the buffer is unmapped again after.
pub fn with_mapped<R>(
    device: &wgpu::Device,
    staging: &wgpu::Buffer,
    read: impl FnOnce(&[u8]) -> R,
) -> Result<R, String> {
    let (tx, rx) = std::sync::mpsc::channel();
    staging.map_async(wgpu::MapMode::Read, .., move |r| {
        let _ = tx.send(r);
    });
    device
        .poll(wgpu::PollType::wait_indefinitely())
        .map_err(|e| format!("waiting for the GPU: {e}"))?;
    rx.recv()
        .map_err(|_| "the read-back was dropped".to_string())?
        .map_err(|e| format!("mapping the read-back: {e}"))?;
    let view = staging
        .get_mapped_range(..)
        .map_err(|e| format!("mapping the read-back: {e:?}"))?;
    let out = read(&view);
    drop(view);
    staging.unmap();
    Ok(out)
}

/// The GPU engine a backend choice asks for on a device that already exists (the
/// viewer's, the offscreen renderer's), so that drawing can read the engine's buffers:
/// `gpu`, or `auto` on a hardware adapter, gives the GPU engine on it; otherwise None
/// (the simulation's own CPU engine).
pub fn engine_on_device(
    backend: Backend,
    device: &wgpu::Device,
    queue: &wgpu::Queue,
    info: wgpu::AdapterInfo,
) -> Result<Option<GpuEngine>, GpuError> {
    let hardware = info.device_type != wgpu::DeviceType::Cpu;
    match backend {
        Backend::Gpu => GpuEngine::on_device(device.clone(), queue.clone(), info).map(Some),
        Backend::Auto if hardware => {
            GpuEngine::on_device(device.clone(), queue.clone(), info).map(Some)
        }
        _ => Ok(None),
    }
}

/// Put `engine` (when there is one) under `sim` in place of its CPU engine.
pub fn install_engine(
    sim: &mut sectio_core::sim::Simulation,
    engine: Option<GpuEngine>,
) -> Result<(), sectio_core::engine::EngineError> {
    match engine {
        Some(e) => sim.set_engine(Box::new(e) as Box<dyn Engine>),
        None => Ok(()),
    }
}

/// The first adapter that runs compute, software included, for tests: `None` when there
/// is none, unless `SECTIO_REQUIRE_GPU=1`, which makes that an error.
pub fn test_adapter() -> Result<Option<wgpu::Adapter>, String> {
    match select(Backend::Gpu) {
        Ok(a) => Ok(a),
        Err(e) if std::env::var("SECTIO_REQUIRE_GPU").as_deref() == Ok("1") => {
            Err(format!("SECTIO_REQUIRE_GPU=1 but no adapter: {e}"))
        }
        Err(e) => {
            eprintln!("skipping the GPU test: {e} (set SECTIO_REQUIRE_GPU=1 to make this fail)");
            Ok(None)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every WGSL module parses and validates with naga, with the capabilities WebGPU
    /// guarantees, so no adapter can refuse it for using more.
    #[test]
    fn every_wgsl_module_validates_with_naga() {
        for (name, _) in SHADERS {
            let src = &shader_source(name);
            let module = naga::front::wgsl::parse_str(src)
                .unwrap_or_else(|e| panic!("{name}: {}", e.emit_to_string(src)));
            let mut validator = naga::valid::Validator::new(
                naga::valid::ValidationFlags::all(),
                naga::valid::Capabilities::empty(),
            );
            if let Err(e) = validator.validate(&module) {
                panic!("{name}: {}", e.emit_to_string(src));
            }
            let entries: Vec<&str> = module
                .entry_points
                .iter()
                .map(|e| e.name.as_str())
                .collect();
            assert!(!entries.is_empty(), "{name} has no entry point");
        }
    }
}
