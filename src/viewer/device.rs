//! `WindowDevice`: the viewer's own Vulkan instance, window surface, device and queue, created
//! as an embedding application creates them (surface extensions, `VK_KHR_swapchain`, and the
//! optional features vksplat can use where the device has them) and handed to vksplat through
//! [`Context::from_external`](crate::vk::Context::from_external). Destroyed in reverse order
//! on drop, after everything vksplat made on it is gone (the viewer drops its context first).

use std::ffi::{c_char, CStr};

use ash::vk;
use raw_window_handle::{HasDisplayHandle, HasWindowHandle};

use crate::error::{Error, Result, VkResultExt};
use crate::vk::{Context, ContextOptions, DebugMessenger, DeviceInfo, ExternalDevice};

const VALIDATION_LAYER: &CStr = c"VK_LAYER_KHRONOS_validation";

pub(crate) struct WindowDevice {
    entry: ash::Entry,
    pub(crate) instance: ash::Instance,
    messenger: Option<DebugMessenger>,
    pub(crate) surface_loader: ash::khr::surface::Instance,
    pub(crate) surface: vk::SurfaceKHR,
    pub(crate) physical: vk::PhysicalDevice,
    pub(crate) device: ash::Device,
    pub(crate) family: u32,
    queue: vk::Queue,
    subgroup_size_control: bool,
    float32_atomic_add: bool,
    pub(crate) info: DeviceInfo,
}

fn window_err(what: &str, e: impl std::fmt::Display) -> Error {
    Error::Window(format!("{what}: {e}"))
}

impl WindowDevice {
    /// Instance (with validation when `options.validation`), a surface for `window`, the device
    /// `options.device` selects (else vksplat's usual pick) and a queue family that computes and
    /// presents to that surface.
    pub(crate) fn new(window: &winit::window::Window, options: &ContextOptions) -> Result<Self> {
        let display = window.display_handle().map_err(|e| window_err("display handle", e))?.as_raw();
        let window_handle = window.window_handle().map_err(|e| window_err("window handle", e))?.as_raw();
        // SAFETY: loading the system Vulkan loader; failure is reported as an error.
        let entry = unsafe { ash::Entry::load() }.map_err(|e| Error::Loader(e.to_string()))?;
        let mut extensions: Vec<*const c_char> = ash_window::enumerate_required_extensions(display)
            .map_err(|e| window_err("no Vulkan surface extension for this window system", e))?
            .to_vec();
        let mut layers: Vec<*const c_char> = Vec::new();
        if options.validation {
            // SAFETY: plain query on a loaded entry.
            let available =
                unsafe { entry.enumerate_instance_layer_properties() }.vk_ctx("vkEnumerateInstanceLayerProperties")?;
            if !available.iter().any(|l| l.layer_name_as_c_str() == Ok(VALIDATION_LAYER)) {
                return Err(Error::Loader(
                    "VKSPLAT_VALIDATION=1 but VK_LAYER_KHRONOS_validation is not installed \
                     (Debian/Ubuntu: apt-get install vulkan-validationlayers)"
                        .into(),
                ));
            }
            layers.push(VALIDATION_LAYER.as_ptr());
            extensions.push(ash::ext::debug_utils::NAME.as_ptr());
        }
        let app_name = c"vksplat view";
        let app = vk::ApplicationInfo::default()
            .application_name(app_name)
            .engine_name(c"vksplat")
            .api_version(vk::API_VERSION_1_3);
        let create = vk::InstanceCreateInfo::default()
            .application_info(&app)
            .enabled_layer_names(&layers)
            .enabled_extension_names(&extensions);
        // SAFETY: every pointer in `create` outlives the call.
        let instance = unsafe { entry.create_instance(&create, None) }.vk_ctx("vkCreateInstance")?;
        // From here on a partly built device is torn down by `Partial`'s drop on error.
        let mut partial = Partial { instance: Some(instance.clone()), messenger: None, surface: None };
        let messenger = if options.validation { Some(DebugMessenger::new(&entry, &instance)?) } else { None };
        partial.messenger = messenger;
        let surface_loader = ash::khr::surface::Instance::new(&entry, &instance);
        // SAFETY: the handles come from a live window that outlives the surface (the viewer
        // drops this device before its window).
        let surface = unsafe { ash_window::create_surface(&entry, &instance, display, window_handle, None) }
            .vk_ctx("vkCreate*SurfaceKHR")?;
        partial.surface = Some((surface_loader.clone(), surface));

        let (physical, mut info) = Context::pick_device(&instance, options.device.as_deref())?;
        // The compute family vksplat would pick, if it can present; else any that computes and presents.
        // SAFETY: plain queries on a valid instance, device and surface.
        let families = unsafe { instance.get_physical_device_queue_family_properties(physical) };
        let presents = |f: u32| {
            unsafe { surface_loader.get_physical_device_surface_support(physical, f, surface) }.unwrap_or(false)
        };
        let computes = |f: u32| families[f as usize].queue_flags.contains(vk::QueueFlags::COMPUTE);
        let family = std::iter::once(info.queue_family)
            .chain(0..families.len() as u32)
            .find(|&f| computes(f) && presents(f))
            .ok_or_else(|| {
                Error::NoDevice(format!("{}: no queue family computes and presents to this window", info.name))
            })?;
        info.queue_family = family;

        // The features vksplat uses where present (as Context::new enables them), and the swapchain.
        let mut device_extensions = vec![ash::khr::swapchain::NAME.as_ptr()];
        let mut v13 = vk::PhysicalDeviceVulkan13Features::default();
        let mut atomic_float = vk::PhysicalDeviceShaderAtomicFloatFeaturesEXT::default();
        if info.subgroup_size_pinned {
            v13 = v13.subgroup_size_control(true).compute_full_subgroups(true);
        }
        if info.float32_atomic_add {
            device_extensions.push(ash::ext::shader_atomic_float::NAME.as_ptr());
            atomic_float = atomic_float.shader_buffer_float32_atomic_add(true);
        }
        let priorities = [1.0f32];
        let queues = [vk::DeviceQueueCreateInfo::default().queue_family_index(family).queue_priorities(&priorities)];
        let mut create =
            vk::DeviceCreateInfo::default().queue_create_infos(&queues).enabled_extension_names(&device_extensions);
        if info.subgroup_size_pinned {
            create = create.push_next(&mut v13);
        }
        if info.float32_atomic_add {
            create = create.push_next(&mut atomic_float);
        }
        // SAFETY: everything `create` points to lives until the call returns.
        let device = unsafe { instance.create_device(physical, &create, None) }.vk_ctx("vkCreateDevice")?;
        // SAFETY: queue 0 of `family` was requested above.
        let queue = unsafe { device.get_device_queue(family, 0) };
        let messenger = partial.messenger.take();
        partial.surface = None;
        partial.instance = None;
        Ok(Self {
            entry,
            instance,
            messenger,
            surface_loader,
            surface,
            physical,
            device,
            family,
            queue,
            subgroup_size_control: info.subgroup_size_pinned,
            float32_atomic_add: info.float32_atomic_add,
            info,
        })
    }

    /// What vksplat is handed: this device and queue, and the optional features enabled on it.
    pub(crate) fn external(&self) -> ExternalDevice {
        ExternalDevice {
            entry: self.entry.clone(),
            instance: self.instance.clone(),
            physical_device: self.physical,
            device: self.device.clone(),
            queue_family: self.family,
            queue: self.queue,
            subgroup_size_control_enabled: self.subgroup_size_control,
            float32_atomic_add_enabled: self.float32_atomic_add,
            buffer_device_address_enabled: false,
        }
    }

    /// Validation messages raised so far (none without validation).
    pub(crate) fn take_validation_messages(&self) -> Vec<String> {
        self.messenger.as_ref().map(|m| m.sink().take_for_current_thread()).unwrap_or_default()
    }
}

impl Drop for WindowDevice {
    fn drop(&mut self) {
        // SAFETY: the viewer drops its swapchain, its frame objects and vksplat's context (and
        // with it everything vksplat created) before this; waiting idle makes sure none of it
        // is still executing. Then children before parents.
        unsafe {
            let _ = self.device.device_wait_idle();
            self.device.destroy_device(None);
            self.surface_loader.destroy_surface(self.surface, None);
        }
        self.messenger = None;
        // SAFETY: every child of the instance is destroyed above.
        unsafe { self.instance.destroy_instance(None) };
    }
}

/// What `WindowDevice::new` has built so far, destroyed if it returns early.
#[derive(Default)]
struct Partial {
    instance: Option<ash::Instance>,
    messenger: Option<DebugMessenger>,
    surface: Option<(ash::khr::surface::Instance, vk::SurfaceKHR)>,
}

impl Drop for Partial {
    fn drop(&mut self) {
        if let Some((loader, surface)) = self.surface.take() {
            // SAFETY: created on `instance`, which is still alive; nothing uses it yet.
            unsafe { loader.destroy_surface(surface, None) };
        }
        self.messenger = None;
        if let Some(instance) = self.instance.take() {
            // SAFETY: its children were destroyed just above; no device was created.
            unsafe { instance.destroy_instance(None) };
        }
    }
}
