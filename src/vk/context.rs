//! `Context`: instance (+ validation), physical-device choice, logical device, one compute
//! queue, the memory allocator and a pipeline cache. Everything else in `vk/` borrows it.

use std::ffi::{c_char, CStr, CString};
use std::mem::ManuallyDrop;
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;

use ash::vk;
use gpu_allocator::vulkan::{Allocator, AllocatorCreateDesc};

use super::debug::DebugMessenger;
use super::profile::{DeviceProfile, ProfileOverride};
use super::reuse::{Reuse, SubmissionCounters};
use crate::error::{Error, Result, VkResultExt};

const VALIDATION_LAYER: &CStr = c"VK_LAYER_KHRONOS_validation";

/// How to build a [`Context`]. `ContextOptions::from_env()` reads `VKSPLAT_VALIDATION`,
/// `VKSPLAT_DEVICE` and `VKSPLAT_LOG_PIPELINES`; those (and `VKSPLAT_VALIDATION_PRINT`, read by
/// the validation messenger) are the only environment variables the library reads. Kernel shapes come from
/// [`DeviceProfile::for_device`] plus `tune`, never from the environment.
#[derive(Clone, Debug)]
pub struct ContextOptions {
    /// Enable `VK_LAYER_KHRONOS_validation` and a debug messenger that turns every
    /// validation error or warning into an `Err` from the next submit.
    pub validation: bool,
    /// Pick a device by index (`"1"`) or by a case-insensitive substring of its name
    /// (`"llvmpipe"`, `"nvidia"`). `None`: discrete > integrated > virtual > CPU.
    pub device: Option<String>,
    /// Upper bound on any wait for the GPU; a hang becomes `Error::Timeout` (default 300 s;
    /// the CLI's `--fence-timeout`).
    pub fence_timeout: Duration,
    /// Overrides of the device's kernel profile, applied in order (`vksplat --tune key=value`).
    pub tune: Vec<ProfileOverride>,
    /// Enable `bufferDeviceAddress` where the device has it (default): the wide pass variants
    /// (`vk::wide`) then reach buffers over `maxStorageBufferRange`. `false` leaves it off, as on
    /// a device without it: every buffer is created without `SHADER_DEVICE_ADDRESS` and a buffer
    /// over the range is refused at allocation.
    pub buffer_device_address: bool,
    /// Print each pipeline build (pass, specialisation constants, the driver's time) to
    /// stderr (`VKSPLAT_LOG_PIPELINES=1`): where a start-up's shader compilation goes.
    pub log_pipelines: bool,
}

impl Default for ContextOptions {
    fn default() -> Self {
        Self {
            validation: false,
            device: None,
            fence_timeout: Duration::from_secs(300),
            tune: Vec::new(),
            buffer_device_address: true,
            log_pipelines: false,
        }
    }
}

impl ContextOptions {
    /// The defaults with `VKSPLAT_VALIDATION=1|true` and `VKSPLAT_DEVICE` applied.
    pub fn from_env() -> Self {
        Self {
            validation: matches!(std::env::var("VKSPLAT_VALIDATION").as_deref(), Ok("1") | Ok("true")),
            device: std::env::var("VKSPLAT_DEVICE").ok().filter(|s| !s.is_empty()),
            log_pipelines: std::env::var("VKSPLAT_LOG_PIPELINES").is_ok_and(|v| v == "1"),
            ..Self::default()
        }
    }
}

/// What the chosen device can do; printed by `vksplat info`, used to size kernels.
#[derive(Clone, Debug)]
pub struct DeviceInfo {
    pub index: usize,
    pub name: String,
    pub device_type: &'static str,
    pub vendor_id: u32,
    pub device_id: u32,
    pub api_version: String,
    pub driver_name: String,
    pub driver_info: String,
    /// Subgroup size the kernels are specialised for (and pinned to when the device allows).
    pub subgroup_size: u32,
    pub min_subgroup_size: u32,
    pub max_subgroup_size: u32,
    /// True when pipelines pin `subgroup_size` with full subgroups (VK 1.3 size control).
    pub subgroup_size_pinned: bool,
    pub subgroup_ops: Vec<&'static str>,
    pub max_shared_memory: u32,
    pub max_storage_buffer_range: u32,
    pub max_workgroup_invocations: u32,
    /// Most subgroups one workgroup may hold (VK 1.3); with a pinned subgroup size this caps
    /// the workgroup at `subgroup_size * max_workgroup_subgroups`.
    pub max_workgroup_subgroups: u32,
    pub max_workgroup_count: [u32; 3],
    pub max_push_constants: u32,
    /// `maxPerStageDescriptorStorageBuffers`: a pass with more bindings is refused.
    pub max_storage_buffers_per_stage: u32,
    pub float32_atomic_add: bool,
    /// `bufferDeviceAddress` (Vulkan 1.2), enabled when present: passes with a wide variant
    /// reach buffers over `max_storage_buffer_range` through their addresses ([`super::wide`]).
    pub buffer_device_address: bool,
    /// `minStorageBufferOffsetAlignment`.
    pub min_storage_buffer_offset_alignment: u64,
    /// The largest single buffer: `maxMemoryAllocationSize`, and `maxBufferSize` where the
    /// device reports it (Vulkan 1.3).
    pub max_buffer_bytes: u64,
    pub timestamp_period_ns: f32,
    pub timestamp_valid_bits: u32,
    pub queue_family: u32,
}

impl DeviceInfo {
    /// Whether the device supports every subgroup operation the kernels use.
    pub fn has_subgroup_ops(&self, needed: &[&str]) -> bool {
        needed.iter().all(|n| self.subgroup_ops.contains(n))
    }

    /// The largest workgroup size not above `wanted` that the device accepts for our
    /// pipelines (invocation limit; subgroup-count limit when the subgroup size is pinned),
    /// rounded down to a multiple of the subgroup size.
    pub fn workgroup_size(&self, wanted: u32) -> u32 {
        let mut wg = wanted.min(self.max_workgroup_invocations);
        if self.subgroup_size_pinned {
            wg = wg.min(self.subgroup_size.saturating_mul(self.max_workgroup_subgroups));
        }
        let s = self.subgroup_size.max(1);
        if wg >= s {
            wg - wg % s
        } else {
            wg.max(1)
        }
    }
}

impl std::fmt::Display for DeviceInfo {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        writeln!(f, "device:                  [{}] {} ({})", self.index, self.name, self.device_type)?;
        writeln!(f, "vendor/device id:        {:#06x}/{:#06x}", self.vendor_id, self.device_id)?;
        writeln!(f, "api version:             {}", self.api_version)?;
        writeln!(f, "driver:                  {} {}", self.driver_name, self.driver_info)?;
        writeln!(
            f,
            "subgroup size:           {} (min {}, max {}, pinned: {})",
            self.subgroup_size, self.min_subgroup_size, self.max_subgroup_size, self.subgroup_size_pinned
        )?;
        writeln!(f, "subgroup ops:            {}", self.subgroup_ops.join(" "))?;
        writeln!(f, "shared memory:           {} bytes", self.max_shared_memory)?;
        writeln!(f, "max storage buffer:      {} bytes", self.max_storage_buffer_range)?;
        writeln!(
            f,
            "max workgroup size:      {} ({} subgroups)",
            self.max_workgroup_invocations, self.max_workgroup_subgroups
        )?;
        writeln!(f, "max workgroup count:     {:?}", self.max_workgroup_count)?;
        writeln!(f, "max push constants:      {} bytes", self.max_push_constants)?;
        writeln!(f, "float32 atomic add:      {}", self.float32_atomic_add)?;
        writeln!(f, "buffer device address:   {}", self.buffer_device_address)?;
        writeln!(f, "largest buffer:          {} bytes", self.max_buffer_bytes)?;
        write!(
            f,
            "timestamps:              {} ns/tick, {} valid bits",
            self.timestamp_period_ns, self.timestamp_valid_bits
        )
    }
}

/// The Vulkan device and everything shared by all passes. `Sync`: the queue and the allocator
/// are behind mutexes, so tests and tools may share one context across threads.
pub struct Context {
    pub(crate) device: ash::Device,
    pub(crate) allocator: ManuallyDrop<Mutex<Allocator>>,
    pub(crate) queue: Mutex<vk::Queue>,
    pub(crate) pipeline_cache: vk::PipelineCache,
    pub(crate) fence_timeout: Duration,
    /// [`ContextOptions::log_pipelines`].
    pub(crate) log_pipelines: bool,
    info: DeviceInfo,
    /// The kernel shapes chosen at creation, and the overrides that made them.
    profile: DeviceProfile,
    tune: Vec<ProfileOverride>,
    debug: Option<DebugMessenger>,
    instance: ash::Instance,
    /// False for a context made with [`Context::from_external`]: the embedding application
    /// owns (and destroys) the instance and device.
    owns_device: bool,
    /// Submissions that timed out ([`Recorder::submit_and_wait`](super::Recorder)): their fence and
    /// the recorder's own objects, kept until the fence signals. While any is pending, buffers
    /// and pipelines that drop are leaked instead of freed (the GPU may still use them).
    pending: Mutex<Vec<PendingSubmission>>,
    /// Recorder objects and staging buffers kept between submissions (`vk::reuse`).
    pub(crate) reuse: Reuse,
    _entry: ash::Entry,
}

/// A timed-out submission's fence and the objects only it uses.
pub(crate) struct PendingSubmission {
    pub(crate) fence: vk::Fence,
    pub(crate) pool: vk::CommandPool,
    pub(crate) query_pool: vk::QueryPool,
    pub(crate) descriptor_pools: Vec<vk::DescriptorPool>,
}

/// Handles of a Vulkan device created by the embedding application, for
/// [`Context::from_external`]. The device must have been created with Vulkan 1.2+, one queue
/// of `queue_family` (compute capable), and, for subgroup pinning, the 1.3 features
/// `subgroupSizeControl` + `computeFullSubgroups` (`subgroup_size_control_enabled`).
pub struct ExternalDevice {
    pub entry: ash::Entry,
    pub instance: ash::Instance,
    pub physical_device: vk::PhysicalDevice,
    pub device: ash::Device,
    pub queue_family: u32,
    pub queue: vk::Queue,
    /// Whether the device was created with subgroupSizeControl and computeFullSubgroups.
    pub subgroup_size_control_enabled: bool,
    /// Whether VK_EXT_shader_atomic_float with shaderBufferFloat32AtomicAdd was enabled.
    pub float32_atomic_add_enabled: bool,
    /// Whether the device was created with `bufferDeviceAddress` (Vulkan 1.2 features). Then
    /// passes reach buffers larger than the storage-buffer range through their addresses; the
    /// application's own buffers bound to such passes need `SHADER_DEVICE_ADDRESS` usage.
    pub buffer_device_address_enabled: bool,
}

fn vk_version(v: u32) -> String {
    format!("{}.{}.{}", vk::api_version_major(v), vk::api_version_minor(v), vk::api_version_patch(v))
}

fn type_rank(t: vk::PhysicalDeviceType) -> u32 {
    match t {
        vk::PhysicalDeviceType::DISCRETE_GPU => 0,
        vk::PhysicalDeviceType::INTEGRATED_GPU => 1,
        vk::PhysicalDeviceType::VIRTUAL_GPU => 2,
        vk::PhysicalDeviceType::CPU => 3,
        _ => 4,
    }
}

fn type_name(t: vk::PhysicalDeviceType) -> &'static str {
    match t {
        vk::PhysicalDeviceType::DISCRETE_GPU => "discrete GPU",
        vk::PhysicalDeviceType::INTEGRATED_GPU => "integrated GPU",
        vk::PhysicalDeviceType::VIRTUAL_GPU => "virtual GPU",
        vk::PhysicalDeviceType::CPU => "CPU",
        _ => "other",
    }
}

fn subgroup_op_names(flags: vk::SubgroupFeatureFlags) -> Vec<&'static str> {
    let all = [
        (vk::SubgroupFeatureFlags::BASIC, "basic"),
        (vk::SubgroupFeatureFlags::VOTE, "vote"),
        (vk::SubgroupFeatureFlags::ARITHMETIC, "arithmetic"),
        (vk::SubgroupFeatureFlags::BALLOT, "ballot"),
        (vk::SubgroupFeatureFlags::SHUFFLE, "shuffle"),
        (vk::SubgroupFeatureFlags::SHUFFLE_RELATIVE, "shuffle_relative"),
        (vk::SubgroupFeatureFlags::CLUSTERED, "clustered"),
        (vk::SubgroupFeatureFlags::QUAD, "quad"),
    ];
    all.iter().filter(|(f, _)| flags.contains(*f)).map(|(_, n)| *n).collect()
}

fn cstr_field(raw: &[c_char]) -> String {
    // SAFETY: Vulkan guarantees these fixed arrays are NUL-terminated.
    unsafe { CStr::from_ptr(raw.as_ptr()) }.to_string_lossy().into_owned()
}

/// The features we query and (where present) enable, kept together so the chain's
/// pointers stay valid while it is used.
#[derive(Default)]
struct FeatureChain {
    v12: vk::PhysicalDeviceVulkan12Features<'static>,
    v13: vk::PhysicalDeviceVulkan13Features<'static>,
    atomic_float: vk::PhysicalDeviceShaderAtomicFloatFeaturesEXT<'static>,
}

impl Context {
    /// Creates a context with `ContextOptions::from_env()`.
    pub fn new() -> Result<Arc<Self>> {
        Self::with_options(&ContextOptions::from_env())
    }

    pub fn with_options(opts: &ContextOptions) -> Result<Arc<Self>> {
        // SAFETY: loading the system Vulkan loader; failure is reported as an error.
        let entry = unsafe { ash::Entry::load() }.map_err(|e| Error::Loader(e.to_string()))?;

        let app_name = CString::from(c"vksplat");
        let app = vk::ApplicationInfo::default()
            .application_name(&app_name)
            .engine_name(&app_name)
            .api_version(vk::API_VERSION_1_3);
        let mut layers: Vec<*const c_char> = Vec::new();
        let mut extensions: Vec<*const c_char> = Vec::new();
        let mut enumerate_portability = false;
        // SAFETY: plain queries on a loaded entry.
        let available_ext = unsafe { entry.enumerate_instance_extension_properties(None) }
            .vk_ctx("vkEnumerateInstanceExtensionProperties")?;
        let has_ext = |name: &CStr| available_ext.iter().any(|e| e.extension_name_as_c_str() == Ok(name));
        if has_ext(ash::khr::portability_enumeration::NAME) {
            extensions.push(ash::khr::portability_enumeration::NAME.as_ptr());
            enumerate_portability = true;
        }
        if opts.validation {
            // SAFETY: plain query.
            let available_layers =
                unsafe { entry.enumerate_instance_layer_properties() }.vk_ctx("vkEnumerateInstanceLayerProperties")?;
            if !available_layers.iter().any(|l| l.layer_name_as_c_str() == Ok(VALIDATION_LAYER)) {
                return Err(Error::Loader(
                    "VKSPLAT_VALIDATION=1 but VK_LAYER_KHRONOS_validation is not installed \
                     (Debian/Ubuntu: apt-get install vulkan-validationlayers)"
                        .into(),
                ));
            }
            if !has_ext(ash::ext::debug_utils::NAME) {
                return Err(Error::Loader("validation requested but VK_EXT_debug_utils is missing".into()));
            }
            layers.push(VALIDATION_LAYER.as_ptr());
            extensions.push(ash::ext::debug_utils::NAME.as_ptr());
        }
        let flags = if enumerate_portability {
            vk::InstanceCreateFlags::ENUMERATE_PORTABILITY_KHR
        } else {
            vk::InstanceCreateFlags::empty()
        };
        let instance_info = vk::InstanceCreateInfo::default()
            .application_info(&app)
            .enabled_layer_names(&layers)
            .enabled_extension_names(&extensions)
            .flags(flags);
        // SAFETY: all pointers in instance_info outlive the call.
        let instance = unsafe { entry.create_instance(&instance_info, None) }.vk_ctx("vkCreateInstance")?;
        // From here on, `guard` destroys the instance on early return.
        let guard = InstanceGuard { instance: Some(instance.clone()) };

        let debug = if opts.validation { Some(DebugMessenger::new(&entry, &instance)?) } else { None };

        let picked = Self::pick_device(&instance, opts.device.as_deref()).and_then(|(pd, mut info)| {
            info.buffer_device_address &= opts.buffer_device_address;
            Ok((pd, DeviceProfile::for_device_with(&info, &opts.tune)?, info))
        });
        let (physical, profile, info) = match picked {
            Ok(v) => v,
            Err(e) => {
                drop(debug);
                return Err(e);
            }
        };
        let result = Self::create_device(&instance, physical, &info);
        let (device, info) = match result {
            Ok(v) => v,
            Err(e) => {
                drop(debug);
                return Err(e);
            }
        };
        // SAFETY: queue family/index were requested at device creation.
        let queue = unsafe { device.get_device_queue(info.queue_family, 0) };
        let allocator = Allocator::new(&AllocatorCreateDesc {
            instance: instance.clone(),
            device: device.clone(),
            physical_device: physical,
            debug_settings: Default::default(),
            buffer_device_address: info.buffer_device_address,
            allocation_sizes: Default::default(),
        });
        let allocator = match allocator {
            Ok(a) => a,
            Err(e) => {
                // SAFETY: nothing was created on the device yet.
                unsafe { device.destroy_device(None) };
                drop(debug);
                return Err(e.into());
            }
        };
        // SAFETY: valid device; an empty cache.
        let pipeline_cache = unsafe { device.create_pipeline_cache(&vk::PipelineCacheCreateInfo::default(), None) }
            .vk_ctx("vkCreatePipelineCache")?;
        std::mem::forget(guard);
        Ok(Arc::new(Self {
            device,
            allocator: ManuallyDrop::new(Mutex::new(allocator)),
            queue: Mutex::new(queue),
            pipeline_cache,
            fence_timeout: opts.fence_timeout,
            log_pipelines: opts.log_pipelines,
            info,
            profile,
            tune: opts.tune.clone(),
            debug,
            instance,
            owns_device: true,
            pending: Mutex::new(Vec::new()),
            reuse: Reuse::default(),
            _entry: entry,
        }))
    }

    /// Wraps a device the application already has (a renderer embedding vksplat): vksplat
    /// allocates its own memory and pipelines on it and submits to `queue` (callers must not
    /// use that queue from other threads while vksplat submits, as Vulkan requires), and
    /// destroys only what it created. The application keeps the instance and device alive
    /// until this context and everything made from it is dropped.
    pub fn from_external(ext: ExternalDevice, fence_timeout: Duration) -> Result<Arc<Self>> {
        Self::from_external_tuned(ext, fence_timeout, &[])
    }

    /// [`from_external`](Self::from_external) with overrides of the device's kernel profile.
    pub fn from_external_tuned(
        ext: ExternalDevice,
        fence_timeout: Duration,
        tune: &[ProfileOverride],
    ) -> Result<Arc<Self>> {
        let index = {
            // SAFETY: plain query on the caller's valid instance.
            let all = unsafe { ext.instance.enumerate_physical_devices() }.vk_ctx("vkEnumeratePhysicalDevices")?;
            all.iter().position(|&p| p == ext.physical_device).ok_or_else(|| {
                Error::NoDevice(format!(
                    "from_external: the physical device is not one of the instance's {} devices",
                    all.len()
                ))
            })?
        };
        let mut info = Self::query_info(&ext.instance, ext.physical_device, index).map_err(Error::NoDevice)?;
        info.subgroup_size_pinned &= ext.subgroup_size_control_enabled;
        info.float32_atomic_add &= ext.float32_atomic_add_enabled;
        info.buffer_device_address &= ext.buffer_device_address_enabled;
        if ext.queue_family != info.queue_family {
            info.queue_family = ext.queue_family;
        }
        let profile = DeviceProfile::for_device_with(&info, tune)?;
        let allocator = Allocator::new(&AllocatorCreateDesc {
            instance: ext.instance.clone(),
            device: ext.device.clone(),
            physical_device: ext.physical_device,
            debug_settings: Default::default(),
            buffer_device_address: info.buffer_device_address,
            allocation_sizes: Default::default(),
        })?;
        // SAFETY: valid device; an empty cache owned by this context.
        let pipeline_cache = unsafe { ext.device.create_pipeline_cache(&vk::PipelineCacheCreateInfo::default(), None) }
            .vk_ctx("vkCreatePipelineCache")?;
        Ok(Arc::new(Self {
            device: ext.device,
            allocator: ManuallyDrop::new(Mutex::new(allocator)),
            queue: Mutex::new(ext.queue),
            pipeline_cache,
            fence_timeout,
            log_pipelines: false,
            info,
            profile,
            tune: tune.to_vec(),
            debug: None,
            instance: ext.instance,
            owns_device: false,
            pending: Mutex::new(Vec::new()),
            reuse: Reuse::default(),
            _entry: ext.entry,
        }))
    }

    /// The raw handles, for applications that record vksplat's buffers into their own work.
    pub fn instance(&self) -> &ash::Instance {
        &self.instance
    }

    pub(crate) fn pick_device(
        instance: &ash::Instance,
        selector: Option<&str>,
    ) -> Result<(vk::PhysicalDevice, DeviceInfo)> {
        // SAFETY: plain query on a valid instance.
        let devices = unsafe { instance.enumerate_physical_devices() }.vk_ctx("vkEnumeratePhysicalDevices")?;
        if devices.is_empty() {
            return Err(Error::NoDevice(
                "the Vulkan loader found no device (install mesa-vulkan-drivers for lavapipe)".into(),
            ));
        }
        let mut candidates: Vec<(vk::PhysicalDevice, DeviceInfo)> = Vec::new();
        let mut skipped = Vec::new();
        for (i, &pd) in devices.iter().enumerate() {
            match Self::query_info(instance, pd, i) {
                Ok(info) => candidates.push((pd, info)),
                Err(why) => skipped.push(why),
            }
        }
        let names =
            || candidates.iter().map(|(_, i)| format!("[{}] {}", i.index, i.name)).collect::<Vec<_>>().join(", ");
        if let Some(sel) = selector {
            let found = if let Ok(idx) = sel.parse::<usize>() {
                candidates.iter().position(|(_, i)| i.index == idx)
            } else {
                let s = sel.to_lowercase();
                candidates.iter().position(|(_, i)| i.name.to_lowercase().contains(&s))
            };
            return match found {
                Some(p) => Ok(candidates.swap_remove(p)),
                None => Err(Error::NoDevice(format!(
                    "no usable device matches {sel:?}; usable: {}; skipped: {}",
                    names(),
                    if skipped.is_empty() { "none".into() } else { skipped.join("; ") }
                ))),
            };
        }
        // SAFETY: plain query.
        let rank =
            |pd: vk::PhysicalDevice| type_rank(unsafe { instance.get_physical_device_properties(pd) }.device_type);
        candidates.sort_by_key(|(pd, i)| (rank(*pd), i.index));
        if candidates.is_empty() {
            return Err(Error::NoDevice(format!("no device meets vksplat's needs: {}", skipped.join("; "))));
        }
        Ok(candidates.swap_remove(0))
    }

    /// Reads what the kernels need to know; `Err(reason)` when the device cannot run them.
    fn query_info(instance: &ash::Instance, pd: vk::PhysicalDevice, index: usize) -> Result<DeviceInfo, String> {
        // SAFETY: plain queries on a valid physical device; the chained structs outlive the calls.
        unsafe {
            let props = instance.get_physical_device_properties(pd);
            let name = cstr_field(&props.device_name);
            if props.api_version < vk::API_VERSION_1_2 {
                return Err(format!("{name}: Vulkan {} < 1.2", vk_version(props.api_version)));
            }
            let mut subgroup = vk::PhysicalDeviceSubgroupProperties::default();
            let mut size_control = vk::PhysicalDeviceSubgroupSizeControlProperties::default();
            let mut driver = vk::PhysicalDeviceDriverProperties::default();
            let mut maintenance3 = vk::PhysicalDeviceMaintenance3Properties::default();
            let mut maintenance4 = vk::PhysicalDeviceMaintenance4Properties::default();
            let mut props2 = vk::PhysicalDeviceProperties2::default()
                .push_next(&mut subgroup)
                .push_next(&mut driver)
                .push_next(&mut maintenance3);
            let is13 = props.api_version >= vk::API_VERSION_1_3;
            if is13 {
                props2 = props2.push_next(&mut size_control).push_next(&mut maintenance4);
            }
            instance.get_physical_device_properties2(pd, &mut props2);

            let mut chain = FeatureChain::default();
            let exts = instance.enumerate_device_extension_properties(pd).unwrap_or_default();
            let has_atomic_float =
                exts.iter().any(|e| e.extension_name_as_c_str() == Ok(ash::ext::shader_atomic_float::NAME));
            let mut features2 = vk::PhysicalDeviceFeatures2::default().push_next(&mut chain.v12);
            if is13 {
                features2 = features2.push_next(&mut chain.v13);
            }
            if has_atomic_float {
                features2 = features2.push_next(&mut chain.atomic_float);
            }
            instance.get_physical_device_features2(pd, &mut features2);

            let families = instance.get_physical_device_queue_family_properties(pd);
            // Prefer a compute queue family; any graphics family also does compute.
            let family = families
                .iter()
                .enumerate()
                .filter(|(_, f)| f.queue_flags.contains(vk::QueueFlags::COMPUTE))
                .min_by_key(|(_, f)| f.queue_flags.contains(vk::QueueFlags::GRAPHICS) as u32)
                .map(|(i, f)| (i as u32, f.timestamp_valid_bits));
            let Some((queue_family, timestamp_valid_bits)) = family else {
                return Err(format!("{name}: no compute queue"));
            };
            if !subgroup.supported_stages.contains(vk::ShaderStageFlags::COMPUTE) {
                return Err(format!("{name}: no subgroup operations in compute shaders"));
            }
            let pinnable = is13
                && chain.v13.subgroup_size_control == vk::TRUE
                && chain.v13.compute_full_subgroups == vk::TRUE
                && size_control.required_subgroup_size_stages.contains(vk::ShaderStageFlags::COMPUTE);
            let (min_sg, max_sg) = if is13 {
                (size_control.min_subgroup_size.max(1), size_control.max_subgroup_size.max(1))
            } else {
                (subgroup.subgroup_size, subgroup.subgroup_size)
            };
            Ok(DeviceInfo {
                index,
                name,
                device_type: type_name(props.device_type),
                vendor_id: props.vendor_id,
                device_id: props.device_id,
                api_version: vk_version(props.api_version),
                driver_name: cstr_field(&driver.driver_name),
                driver_info: cstr_field(&driver.driver_info),
                subgroup_size: subgroup.subgroup_size,
                min_subgroup_size: min_sg,
                max_subgroup_size: max_sg,
                subgroup_size_pinned: pinnable,
                subgroup_ops: subgroup_op_names(subgroup.supported_operations),
                max_shared_memory: props.limits.max_compute_shared_memory_size,
                max_storage_buffer_range: props.limits.max_storage_buffer_range,
                max_workgroup_invocations: props.limits.max_compute_work_group_invocations,
                max_workgroup_subgroups: if is13 { size_control.max_compute_workgroup_subgroups } else { u32::MAX },
                max_workgroup_count: props.limits.max_compute_work_group_count,
                max_push_constants: props.limits.max_push_constants_size,
                max_storage_buffers_per_stage: props.limits.max_per_stage_descriptor_storage_buffers,
                float32_atomic_add: has_atomic_float && chain.atomic_float.shader_buffer_float32_atomic_add == vk::TRUE,
                buffer_device_address: chain.v12.buffer_device_address == vk::TRUE,
                min_storage_buffer_offset_alignment: props.limits.min_storage_buffer_offset_alignment.max(1),
                max_buffer_bytes: if is13 {
                    maintenance3.max_memory_allocation_size.min(maintenance4.max_buffer_size)
                } else {
                    maintenance3.max_memory_allocation_size
                },
                timestamp_period_ns: props.limits.timestamp_period,
                timestamp_valid_bits,
                queue_family,
            })
        }
    }

    fn create_device(
        instance: &ash::Instance,
        pd: vk::PhysicalDevice,
        info: &DeviceInfo,
    ) -> Result<(ash::Device, DeviceInfo)> {
        let priorities = [1.0f32];
        let queue_info =
            [vk::DeviceQueueCreateInfo::default().queue_family_index(info.queue_family).queue_priorities(&priorities)];
        let mut ext_names: Vec<*const c_char> = Vec::new();
        let mut v13 = vk::PhysicalDeviceVulkan13Features::default();
        let mut atomic_float = vk::PhysicalDeviceShaderAtomicFloatFeaturesEXT::default();
        let mut v12 = vk::PhysicalDeviceVulkan12Features::default().buffer_device_address(info.buffer_device_address);
        if info.subgroup_size_pinned {
            v13 = v13.subgroup_size_control(true).compute_full_subgroups(true);
        }
        if info.float32_atomic_add {
            ext_names.push(ash::ext::shader_atomic_float::NAME.as_ptr());
            atomic_float = atomic_float.shader_buffer_float32_atomic_add(true);
        }
        let mut create =
            vk::DeviceCreateInfo::default().queue_create_infos(&queue_info).enabled_extension_names(&ext_names);
        if info.buffer_device_address {
            create = create.push_next(&mut v12);
        }
        if info.subgroup_size_pinned {
            create = create.push_next(&mut v13);
        }
        if info.float32_atomic_add {
            create = create.push_next(&mut atomic_float);
        }
        // SAFETY: everything referenced by `create` lives until the call returns.
        let device = unsafe { instance.create_device(pd, &create, None) }.vk_ctx("vkCreateDevice")?;
        Ok((device, info.clone()))
    }

    pub fn info(&self) -> &DeviceInfo {
        &self.info
    }

    /// The kernel shapes of this context: [`DeviceProfile::for_device`] with
    /// [`ContextOptions::tune`] applied. Kernels built with `new(ctx)` read it.
    pub fn profile(&self) -> &DeviceProfile {
        &self.profile
    }

    /// The context's profile with `overrides` applied after the context's own ones, for
    /// kernels built with another shape on the same device (`Renderer::with_profile`,
    /// `TrainStep::with_profile`, ...: the benches' same-run comparisons).
    pub fn profile_with(&self, overrides: &[ProfileOverride]) -> Result<DeviceProfile> {
        let all: Vec<ProfileOverride> = self.tune.iter().chain(overrides).copied().collect();
        DeviceProfile::for_device_with(&self.info, &all)
    }

    pub fn device(&self) -> &ash::Device {
        &self.device
    }

    pub(crate) fn allocator(&self) -> MutexGuard<'_, Allocator> {
        // A panic while holding the lock leaves the allocator consistent (its calls are atomic).
        self.allocator.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Keeps a timed-out submission's objects until its fence signals ([`Self::settled`]).
    pub(crate) fn defer_timed_out(&self, p: PendingSubmission) {
        self.pending.lock().unwrap_or_else(|e| e.into_inner()).push(p);
    }

    /// True when no timed-out submission is still running: destroys the objects of those whose
    /// fence has signaled since (a poll, no wait). Buffers and pipelines leak rather than free
    /// while this is false, so nothing the GPU may still read or write is released.
    pub(crate) fn settled(&self) -> bool {
        let mut pending = self.pending.lock().unwrap_or_else(|e| e.into_inner());
        pending.retain(|p| {
            // SAFETY: our own fence; a status query does not block.
            let done = unsafe { self.device.get_fence_status(p.fence) }.unwrap_or(false);
            if done {
                // SAFETY: the submission finished, so none of its objects is in use.
                unsafe {
                    for d in &p.descriptor_pools {
                        self.device.destroy_descriptor_pool(*d, None);
                    }
                    self.device.destroy_query_pool(p.query_pool, None);
                    self.device.destroy_fence(p.fence, None);
                    self.device.destroy_command_pool(p.pool, None);
                }
            }
            !done
        });
        pending.is_empty()
    }

    /// Waits (at most the fence timeout) for every timed-out submission; true if all finished.
    fn wait_pending(&self) -> bool {
        let fences: Vec<vk::Fence> =
            self.pending.lock().unwrap_or_else(|e| e.into_inner()).iter().map(|p| p.fence).collect();
        if !fences.is_empty() {
            let timeout = self.fence_timeout.as_nanos().min(u64::MAX as u128) as u64;
            // SAFETY: our own fences.
            let _ = unsafe { self.device.wait_for_fences(&fences, true, timeout) };
        }
        self.settled()
    }

    pub(crate) fn queue(&self) -> MutexGuard<'_, vk::Queue> {
        self.queue.lock().unwrap_or_else(|p| p.into_inner())
    }

    pub fn validation_enabled(&self) -> bool {
        self.debug.is_some()
    }

    /// Validation messages (errors and validation warnings) raised on this thread since the
    /// last call, and those raised on threads that never check (a driver's own threads, an
    /// application thread making raw calls on [`Context::device`]): see `vk::debug`.
    pub fn take_validation_messages(&self) -> Vec<String> {
        self.debug.as_ref().map_or_else(Vec::new, |d| d.sink().take_for_current_thread())
    }

    /// Marks the calling thread as one whose validation messages it checks itself (recorders
    /// and pipelines do this before their first call), so a check on another thread leaves them.
    pub(crate) fn register_validation_thread(&self) {
        if let Some(d) = &self.debug {
            d.sink().register_current_thread();
        }
    }

    /// Returns `Err(Error::Validation)` if this thread raised validation messages.
    pub fn check_validation(&self) -> Result<()> {
        let m = self.take_validation_messages();
        if m.is_empty() {
            Ok(())
        } else {
            Err(Error::Validation(m))
        }
    }

    /// Bytes of device and host-visible memory the context's allocator has handed out and not
    /// had back (every live `Buffer`, and the staging buffers the context keeps for reuse).
    pub fn allocated_bytes(&self) -> u64 {
        self.allocator().generate_report().total_allocated_bytes
    }

    /// Submissions made so far and the recorder objects and staging buffers created for them
    /// (the rest were reused); subtract two readings to count a step's.
    pub fn submission_counters(&self) -> SubmissionCounters {
        self.reuse.counters()
    }

    /// Waits (bounded) until the device is idle.
    pub fn wait_idle(&self) -> Result<()> {
        let _q = self.queue();
        // SAFETY: the queue lock is held, so no submission races with this.
        unsafe { self.device.device_wait_idle() }.vk_ctx("vkDeviceWaitIdle")
    }
}

impl Drop for Context {
    fn drop(&mut self) {
        if !self.wait_pending() {
            // A timed-out submission is still running after another fence timeout: waiting for
            // the device could hang, and destroying it would free memory it uses. Leak it all
            // (the process keeps running; the driver reclaims it at exit).
            return;
        }
        // SAFETY: all objects created from this context borrow it, so they are gone by now;
        // no submission is pending, and the device is idled before destruction.
        unsafe {
            let _ = self.device.device_wait_idle();
            let (slots, staging) = self.reuse.drain();
            for s in slots {
                for d in s.descriptor_pools {
                    self.device.destroy_descriptor_pool(d, None);
                }
                self.device.destroy_query_pool(s.query_pool, None);
                self.device.destroy_fence(s.fence, None);
                self.device.destroy_command_pool(s.pool, None);
            }
            for b in staging {
                self.device.destroy_buffer(b.raw, None);
                let _ = self.allocator.lock().unwrap_or_else(|p| p.into_inner()).free(b.allocation);
            }
            self.device.destroy_pipeline_cache(self.pipeline_cache, None);
            ManuallyDrop::drop(&mut self.allocator);
            if self.owns_device {
                self.device.destroy_device(None);
                self.debug.take();
                self.instance.destroy_instance(None);
            }
        }
    }
}

/// Destroys the instance if context creation fails halfway.
struct InstanceGuard {
    instance: Option<ash::Instance>,
}

impl Drop for InstanceGuard {
    fn drop(&mut self) {
        if let Some(i) = self.instance.take() {
            // SAFETY: only reached on an error path, before anything else owns the instance;
            // the debug messenger (if any) was dropped before this guard.
            unsafe { i.destroy_instance(None) };
        }
    }
}
