//! Adapter choice, device creation with the adapter's real limits, and the
//! kernel variants picked for it.

use super::conv::SUBGROUP_WIDTH;
use crate::error::{Error, Result};
use std::sync::Arc;

/// Environment variable that selects an adapter by a substring of its name.
pub const ADAPTER_ENV: &str = "PAIRLOC_ADAPTER";
/// Environment variable that overrides the convolution variant chosen for
/// the adapter (for benchmarks and comparisons).
pub const CONV_VARIANT_ENV: &str = "PAIRLOC_CONV_VARIANT";

/// How the convolution kernels are blocked for this adapter.
///
/// llvmpipe runs 8 invocations as one AVX2 vector: loads that are the same for
/// every lane are one scalar load and a broadcast, loads that differ per lane
/// are 8 scalar loads. So on CPU adapters each workgroup owns a few output
/// pixels (their input reads are workgroup-uniform) and its lanes span output
/// channels. Real GPUs prefer tiles staged in workgroup memory.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum ConvVariant {
    /// Lanes over output channels (4 each), 4 output pixels per workgroup held
    /// in registers; input reads are uniform across the workgroup.
    UniformInput,
    /// 8-lane subgroups: each lane gathers three pixels' inputs and shares
    /// them by subgroup broadcast; 24 pixels x 32 channels per subgroup.
    Subgroup,
    /// 64x64 output tile per workgroup, operands staged in workgroup memory.
    Tiled,
}

impl ConvVariant {
    /// The variant with its shape (the subgroup kernel's pixels as given).
    pub fn describe(&self, subgroup_pixels: u32) -> String {
        match self {
            ConvVariant::UniformInput => "uniform-input (4 px/workgroup, 4 ch/lane)".to_string(),
            ConvVariant::Subgroup => format!("subgroup-broadcast ({subgroup_pixels} px x {} ch per {SUBGROUP_WIDTH}-lane subgroup)", 4 * SUBGROUP_WIDTH),
            ConvVariant::Tiled => "workgroup-tiled (64x64 tile, 4x4 per lane)".to_string(),
        }
    }

    /// The variant's short name, as `parse` takes it.
    pub fn name(&self) -> &'static str {
        match self {
            ConvVariant::UniformInput => "uniform-input",
            ConvVariant::Subgroup => "subgroup",
            ConvVariant::Tiled => "tiled",
        }
    }

    /// Parses a variant's short name: `subgroup`, `uniform-input`, `tiled`.
    pub fn parse(name: &str) -> Option<Self> {
        match name {
            "uniform-input" => Some(ConvVariant::UniformInput),
            "tiled" => Some(ConvVariant::Tiled),
            "subgroup" => Some(ConvVariant::Subgroup),
            _ => None,
        }
    }

    /// The variant that suits an adapter: on CPUs the subgroup kernel where
    /// subgroups are exactly 8 wide (measured 2.1x faster than uniform-input
    /// on llvmpipe), on GPUs the tiled one.
    pub fn for_adapter(info: &wgpu::AdapterInfo, features: wgpu::Features) -> Self {
        let eight_wide = info.subgroup_min_size == SUBGROUP_WIDTH && info.subgroup_max_size == SUBGROUP_WIDTH;
        match info.device_type {
            wgpu::DeviceType::Cpu if eight_wide && features.contains(wgpu::Features::SUBGROUP) => ConvVariant::Subgroup,
            wgpu::DeviceType::Cpu => ConvVariant::UniformInput,
            _ => ConvVariant::Tiled,
        }
    }

    /// Whether the adapter can run this variant.
    pub fn supported(&self, gpu: &Gpu) -> bool {
        match self {
            ConvVariant::Subgroup => gpu.has_subgroups_of_width(SUBGROUP_WIDTH),
            _ => true,
        }
    }
}

/// A wgpu device on the chosen adapter, with what kernels need to know of it.
pub struct Gpu {
    pub device: wgpu::Device,
    pub queue: wgpu::Queue,
    pub info: wgpu::AdapterInfo,
    pub limits: wgpu::Limits,
    pub conv_variant: ConvVariant,
    /// Whether shader modules keep naga's bounds checks (see [`Gpu::shader`]).
    pub bounds_checks: bool,
    /// Output pixels per workgroup of the subgroup conv kernel.
    pub subgroup_pixels: u32,
    /// Where [`Gpu::sibling`] opens another device (native builds).
    #[cfg_attr(target_arch = "wasm32", allow(dead_code))]
    adapter: wgpu::Adapter,
}

/// Set (to anything but `0`) to keep naga's shader bounds checks in a
/// release build; debug builds always keep them.
pub const BOUNDS_CHECKS_ENV: &str = "PAIRLOC_SHADER_BOUNDS_CHECKS";

#[cfg(not(target_arch = "wasm32"))]
fn type_rank(t: wgpu::DeviceType) -> u8 {
    match t {
        wgpu::DeviceType::DiscreteGpu => 0,
        wgpu::DeviceType::IntegratedGpu => 1,
        wgpu::DeviceType::VirtualGpu => 2,
        wgpu::DeviceType::Cpu => 3,
        wgpu::DeviceType::Other => 4,
    }
}

impl Gpu {
    /// Opens the best Vulkan adapter: discrete GPU, then integrated, then CPU
    /// (lavapipe). `filter` (or else `$PAIRLOC_ADAPTER`) picks the first adapter
    /// whose name contains it, case-insensitively. Blocking: native builds
    /// (in a browser, [`Gpu::open`]).
    pub fn new(filter: Option<&str>) -> Result<Self> {
        super::block_on(Self::open(filter))
    }

    /// As [`Gpu::new`], awaiting the adapter and device; in a browser
    /// (wasm32) the page's WebGPU adapter (`filter` is not used there).
    pub async fn open(filter: Option<&str>) -> Result<Self> {
        #[cfg(target_arch = "wasm32")]
        {
            let _ = filter;
            Self::open_browser().await
        }
        #[cfg(not(target_arch = "wasm32"))]
        {
            Self::open_vulkan(filter).await
        }
    }

    #[cfg(target_arch = "wasm32")]
    async fn open_browser() -> Result<Self> {
        let mut desc = wgpu::InstanceDescriptor::new_without_display_handle();
        desc.backends = wgpu::Backends::BROWSER_WEBGPU;
        let instance = wgpu::Instance::new(desc);
        let options = wgpu::RequestAdapterOptions { power_preference: wgpu::PowerPreference::HighPerformance, ..Default::default() };
        let adapter = instance.request_adapter(&options).await.map_err(|e| Error::NoWebGpu { reason: e.to_string() })?;
        Self::from_adapter(adapter).await
    }

    #[cfg(not(target_arch = "wasm32"))]
    async fn open_vulkan(filter: Option<&str>) -> Result<Self> {
        let env_filter = std::env::var(ADAPTER_ENV).ok().filter(|s| !s.is_empty());
        let filter = filter.map(str::to_string).or(env_filter);
        let mut desc = wgpu::InstanceDescriptor::new_without_display_handle();
        desc.backends = wgpu::Backends::VULKAN;
        let instance = wgpu::Instance::new(desc);
        let mut adapters = instance.enumerate_adapters(wgpu::Backends::VULKAN).await;
        if adapters.is_empty() {
            return Err(Error::NoAdapter { filter: String::new() });
        }
        adapters.sort_by_key(|a| type_rank(a.get_info().device_type));
        let adapter = match &filter {
            None => adapters.remove(0),
            Some(f) => {
                let needle = f.to_lowercase();
                match adapters.iter().position(|a| a.get_info().name.to_lowercase().contains(&needle)) {
                    Some(i) => adapters.remove(i),
                    None => {
                        let available =
                            adapters.iter().map(|a| a.get_info().name).collect::<Vec<_>>().join(", ");
                        return Err(Error::AdapterNotFound { filter: f.clone(), available });
                    }
                }
            }
        };
        Self::from_adapter(adapter).await
    }

    async fn from_adapter(adapter: wgpu::Adapter) -> Result<Self> {
        let mut info = adapter.get_info();
        if info.name.is_empty() {
            // WebGPU hides the name unless asked; say what is known.
            info.name = ["WebGPU", &info.driver, &info.driver_info].iter().filter(|s| !s.is_empty()).copied().collect::<Vec<_>>().join(" ");
        }
        // Ask for what the adapter really has: wgpu's defaults are WebGPU's
        // (16 KiB workgroup memory, 128 MiB bindings), lavapipe has more.
        let limits = adapter.limits();
        let desc = wgpu::DeviceDescriptor {
            label: Some("pairloc"),
            // Timestamps only for gpu::profile's kernel times (tools and
            // benchmarks); having them enabled costs nothing otherwise.
            required_features: adapter.features() & (wgpu::Features::SUBGROUP | wgpu::Features::TIMESTAMP_QUERY),
            required_limits: limits.clone(),
            experimental_features: wgpu::ExperimentalFeatures::disabled(),
            memory_hints: wgpu::MemoryHints::Performance,
            trace: wgpu::Trace::Off,
        };
        let (device, queue) = adapter
            .request_device(&desc)
            .await
            .map_err(|e| Error::Device { adapter: info.name.clone(), reason: e.to_string() })?;
        let conv_variant = match std::env::var(CONV_VARIANT_ENV) {
            Ok(name) if !name.is_empty() => ConvVariant::parse(&name)
                .ok_or_else(|| Error::Invalid(format!("${CONV_VARIANT_ENV}={name:?} is not a variant (subgroup, uniform-input, tiled)")))?,
            _ => ConvVariant::for_adapter(&info, adapter.features()),
        };
        let bounds_checks = cfg!(debug_assertions) || std::env::var(BOUNDS_CHECKS_ENV).is_ok_and(|v| !v.is_empty() && v != "0");
        let subgroup_pixels = super::conv::subgroup_pixels()?;
        let gpu = Gpu { device, queue, info, limits, conv_variant, bounds_checks, subgroup_pixels, adapter };
        if !conv_variant.supported(&gpu) {
            return Err(Error::Invalid(format!("conv variant {} is not supported on {}", conv_variant.name(), gpu.info.name)));
        }
        Ok(gpu)
    }

    /// Another device on this one's adapter, with its settings (conv
    /// variant, bounds checks) and its own queue.
    #[cfg(not(target_arch = "wasm32"))]
    pub fn sibling(&self) -> Result<Gpu> {
        let mut gpu = super::block_on(Self::from_adapter(self.adapter.clone()))?;
        gpu.conv_variant = self.conv_variant;
        gpu.bounds_checks = self.bounds_checks;
        Ok(gpu)
    }

    /// The device for work that runs on another thread beside this
    /// device's (a second image's SIFT, a query's SIFT during the backbone):
    /// on a CPU adapter a [`Gpu::sibling`], since lavapipe runs one queue's
    /// submissions one after another, and each device's on its own CPU
    /// threads, so two devices keep the cores busy through each other's
    /// readbacks and small dispatches (measured: docs/performance.md);
    /// elsewhere this device, shared (one GPU context; the other thread's
    /// submissions queue behind this one's), and in a browser this device.
    pub fn beside(self: &Arc<Self>) -> Result<Arc<Gpu>> {
        #[cfg(not(target_arch = "wasm32"))]
        if self.info.device_type == wgpu::DeviceType::Cpu {
            return Ok(Arc::new(self.sibling()?));
        }
        Ok(self.clone())
    }

    /// Overrides the convolution variant (tests and benchmarks compare them);
    /// `None` where the adapter cannot run it.
    pub fn with_conv_variant(mut self, variant: ConvVariant) -> Option<Self> {
        variant.supported(&self).then(|| {
            self.conv_variant = variant;
            self
        })
    }

    /// Human-readable report: adapter, driver, limits that matter, variants.
    pub fn describe(&self) -> String {
        let i = &self.info;
        let l = &self.limits;
        format!(
            "adapter:            {}\n\
             type:               {:?}\n\
             backend:            {:?}\n\
             driver:             {} ({})\n\
             workgroup memory:   {} KiB\n\
             invocations/group:  {}\n\
             storage binding:    {} MiB\n\
             max buffer:         {} MiB\n\
             storage buffers:    {} per stage\n\
             conv kernel:        {}\n\
             bounds checks:      {}\n",
            i.name,
            i.device_type,
            i.backend,
            i.driver,
            i.driver_info,
            l.max_compute_workgroup_storage_size / 1024,
            l.max_compute_invocations_per_workgroup,
            l.max_storage_buffer_binding_size / (1024 * 1024),
            l.max_buffer_size / (1024 * 1024),
            l.max_storage_buffers_per_shader_stage,
            self.conv_variant.describe(self.subgroup_pixels),
            if self.bounds_checks { "on" } else { "off (release build)" },
        )
    }

    /// Whether the device runs subgroup operations (WebGPU's `subgroups`).
    pub fn has_subgroups(&self) -> bool {
        self.device.features().contains(wgpu::Features::SUBGROUP)
    }

    /// Whether subgroups are exactly `width` lanes wide, as the subgroup
    /// kernels (conv, retrieval scans, matching) are written for.
    pub fn has_subgroups_of_width(&self, width: u32) -> bool {
        self.has_subgroups() && self.info.subgroup_min_size == width && self.info.subgroup_max_size == width
    }

    /// Blocks until all submitted work is done.
    pub fn wait(&self) -> Result<()> {
        self.device
            .poll(wgpu::PollType::wait_indefinitely())
            .map(|_| ())
            .map_err(|e| Error::Gpu(e.to_string()))
    }
}
