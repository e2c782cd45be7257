//! An application that owns its Vulkan device hands it to vksplat (`Context::from_external`),
//! runs a pass, drops vksplat, and still owns a working device.

use std::time::Duration;

use ash::vk;
use vksplat::kernels::RadixSort;
use vksplat::vk::{Context, ExternalDevice};

#[test]
fn external_device_runs_passes_and_stays_owned_by_the_app() {
    // SAFETY (whole test): plain Vulkan object creation and destruction in the right order.
    unsafe {
        let entry = ash::Entry::load().expect("Vulkan loader");
        let app = vk::ApplicationInfo::default().api_version(vk::API_VERSION_1_3);
        let instance = entry.create_instance(&vk::InstanceCreateInfo::default().application_info(&app), None).unwrap();
        let physical = instance.enumerate_physical_devices().unwrap()[0];
        let family = instance
            .get_physical_device_queue_family_properties(physical)
            .iter()
            .position(|f| f.queue_flags.contains(vk::QueueFlags::COMPUTE))
            .unwrap() as u32;
        let priorities = [1.0f32];
        let queues = [vk::DeviceQueueCreateInfo::default().queue_family_index(family).queue_priorities(&priorities)];
        let device = instance
            .create_device(physical, &vk::DeviceCreateInfo::default().queue_create_infos(&queues), None)
            .unwrap();
        let queue = device.get_device_queue(family, 0);
        {
            let ctx = Context::from_external(
                ExternalDevice {
                    entry: entry.clone(),
                    instance: instance.clone(),
                    physical_device: physical,
                    device: device.clone(),
                    queue_family: family,
                    queue,
                    subgroup_size_control_enabled: false,
                    float32_atomic_add_enabled: false,
                },
                Duration::from_secs(60),
            )
            .unwrap();
            assert!(!ctx.info().subgroup_size_pinned, "not enabled by the app, so not used");
            let sort = RadixSort::new(&ctx).unwrap();
            let keys: Vec<u32> = (0..10_000u32).map(|i| i.wrapping_mul(2_654_435_761)).collect();
            let (got, _) = sort.sort_pairs(&ctx, &keys, None, 0, 32).unwrap();
            let mut want = keys.clone();
            want.sort_unstable();
            assert_eq!(got, want);
        }
        // vksplat is gone; the device is still the application's and still works.
        device.device_wait_idle().unwrap();
        device.destroy_device(None);
        instance.destroy_instance(None);
    }
}
