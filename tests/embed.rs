//! An application that owns its Vulkan device hands it to vksplat (`Context::from_external`),
//! runs a pass, drops vksplat, and still owns a working device.

use std::time::Duration;

use ash::vk;
use vksplat::kernels::RadixSort;
use vksplat::vk::{Context, ExternalDevice};

/// The application's own instance and device (the first physical device, its first compute
/// queue family, one queue), made with plain ash as an application would.
struct AppDevice {
    entry: ash::Entry,
    instance: ash::Instance,
    physical: vk::PhysicalDevice,
    family: u32,
    device: ash::Device,
    queue: vk::Queue,
}

impl AppDevice {
    /// SAFETY (caller): destroy the device, then the instance, after every user is gone.
    unsafe fn new() -> Self {
        // SAFETY: plain Vulkan object creation on a loaded entry.
        unsafe {
            let entry = ash::Entry::load().expect("Vulkan loader");
            let app = vk::ApplicationInfo::default().api_version(vk::API_VERSION_1_3);
            let instance =
                entry.create_instance(&vk::InstanceCreateInfo::default().application_info(&app), None).unwrap();
            let physical = instance.enumerate_physical_devices().unwrap()[0];
            let family = instance
                .get_physical_device_queue_family_properties(physical)
                .iter()
                .position(|f| f.queue_flags.contains(vk::QueueFlags::COMPUTE))
                .unwrap() as u32;
            let priorities = [1.0f32];
            let queues =
                [vk::DeviceQueueCreateInfo::default().queue_family_index(family).queue_priorities(&priorities)];
            let device = instance
                .create_device(physical, &vk::DeviceCreateInfo::default().queue_create_infos(&queues), None)
                .unwrap();
            let queue = device.get_device_queue(family, 0);
            Self { entry, instance, physical, family, device, queue }
        }
    }

    /// What vksplat is handed (no optional features enabled by the app).
    fn external(
        entry: &ash::Entry,
        instance: &ash::Instance,
        physical: vk::PhysicalDevice,
        family: u32,
        device: &ash::Device,
        queue: vk::Queue,
    ) -> ExternalDevice {
        ExternalDevice {
            entry: entry.clone(),
            instance: instance.clone(),
            physical_device: physical,
            device: device.clone(),
            queue_family: family,
            queue,
            subgroup_size_control_enabled: false,
            float32_atomic_add_enabled: false,
            buffer_device_address_enabled: false,
        }
    }
}

#[test]
fn external_device_runs_passes_and_stays_owned_by_the_app() {
    // SAFETY (whole test): plain Vulkan object creation and destruction in the right order.
    unsafe {
        let AppDevice { entry, instance, physical, family, device, queue } = AppDevice::new();
        {
            let ctx = Context::from_external(
                AppDevice::external(&entry, &instance, physical, family, &device, queue),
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

/// A buffer the application allocates itself (host-visible, so it can fill and read it without
/// vksplat), holding `values`.
struct AppBuffer {
    buffer: vk::Buffer,
    memory: vk::DeviceMemory,
    bytes: u64,
}

impl AppBuffer {
    /// SAFETY (caller): `device` is valid and outlives the buffer; `destroy` before the device.
    unsafe fn new(
        instance: &ash::Instance,
        physical: vk::PhysicalDevice,
        device: &ash::Device,
        values: &[f32],
    ) -> Self {
        let bytes = (4 * values.len().max(1)) as u64;
        let usage = vk::BufferUsageFlags::STORAGE_BUFFER
            | vk::BufferUsageFlags::TRANSFER_SRC
            | vk::BufferUsageFlags::TRANSFER_DST;
        let buffer = device.create_buffer(&vk::BufferCreateInfo::default().size(bytes).usage(usage), None).unwrap();
        let req = device.get_buffer_memory_requirements(buffer);
        let props = instance.get_physical_device_memory_properties(physical);
        let want = vk::MemoryPropertyFlags::HOST_VISIBLE | vk::MemoryPropertyFlags::HOST_COHERENT;
        let index = (0..props.memory_type_count)
            .find(|&i| {
                req.memory_type_bits & (1 << i) != 0 && props.memory_types[i as usize].property_flags.contains(want)
            })
            .expect("a host-visible memory type");
        let memory = device
            .allocate_memory(
                &vk::MemoryAllocateInfo::default().allocation_size(req.size).memory_type_index(index),
                None,
            )
            .unwrap();
        device.bind_buffer_memory(buffer, memory, 0).unwrap();
        let b = Self { buffer, memory, bytes };
        b.write(device, values);
        b
    }

    unsafe fn write(&self, device: &ash::Device, values: &[f32]) {
        let ptr = device.map_memory(self.memory, 0, self.bytes, vk::MemoryMapFlags::empty()).unwrap() as *mut f32;
        std::ptr::copy_nonoverlapping(values.as_ptr(), ptr, values.len());
        device.unmap_memory(self.memory);
    }

    unsafe fn read(&self, device: &ash::Device, len: usize) -> Vec<f32> {
        let ptr = device.map_memory(self.memory, 0, self.bytes, vk::MemoryMapFlags::empty()).unwrap() as *const f32;
        let v = std::slice::from_raw_parts(ptr, len).to_vec();
        device.unmap_memory(self.memory);
        v
    }

    unsafe fn destroy(&self, device: &ash::Device) {
        device.destroy_buffer(self.buffer, None);
        device.free_memory(self.memory, None);
    }
}

/// An application (or ML framework) keeps the Gaussians, their C-channel features and the
/// gradients in its own buffers on its own device: vksplat renders the features from them and
/// writes dL/d(every attribute) into them, bit for bit what it computes in its own buffers.
#[test]
fn features_and_gradients_live_in_the_applications_buffers() {
    use vksplat::attributes::AttributeSpec;
    use vksplat::render::{
        BackwardOptions, FeatureGradients, FeatureInput, GpuGradients, GpuScene, PixelGradients, RenderOptions,
        Renderer,
    };
    use vksplat::vk::Buffer;
    const C: usize = 12;
    // SAFETY (whole test): plain Vulkan object creation and destruction in the right order; the
    // wrapped buffers outlive every vksplat object that uses them (dropped in the inner block).
    unsafe {
        let AppDevice { entry, instance, physical, family, device, queue } = AppDevice::new();
        // A small scene: a grid of Gaussians in front of the camera, C features each.
        let mut scene = vksplat::scene::GaussianScene { sh_degree: 0, ..Default::default() };
        for i in 0..40 {
            let (x, y) = ((i % 8) as f32 * 0.25 - 0.9, (i / 8) as f32 * 0.3 - 0.6);
            scene.means.push([x, y, 3.0 + 0.05 * i as f32]);
            scene.log_scales.push([-2.0, -2.3, -2.6]);
            scene.quats.push([1.0, 0.1 * (i % 3) as f32, 0.0, 0.2]);
            scene.opacity_logits.push(0.5);
            scene.sh.extend([0.3, -0.2, 0.1]);
        }
        let features: Vec<f32> = (0..40 * C).map(|i| ((i * 37) % 101) as f32 / 50.0 - 1.0).collect();
        scene.add_attribute(AttributeSpec::features(C as u32), features.clone()).unwrap();
        let camera =
            vksplat::camera::Camera::look_at(48, 32, 40.0, 40.0, glam::Vec3::ZERO, glam::Vec3::Z, glam::Vec3::NEG_Y);
        let pixels = 48 * 32;
        let dl_df: Vec<f32> = (0..C * pixels).map(|i| ((i * 13) % 29) as f32 / 14.0 - 1.0).collect();
        let dl_drgb: Vec<f32> = (0..3 * pixels).map(|i| ((i * 7) % 11) as f32 / 5.0 - 1.0).collect();
        let values = scene.attribute_values();
        let app_params: Vec<AppBuffer> =
            values.iter().map(|v| AppBuffer::new(&instance, physical, &device, v)).collect();
        let app_grads: Vec<AppBuffer> =
            values.iter().map(|v| AppBuffer::new(&instance, physical, &device, &vec![f32::NAN; v.len()])).collect();
        let app_dl_df = AppBuffer::new(&instance, physical, &device, &dl_df);
        let (grads_app, features_app) = {
            let ctx = Context::from_external(
                AppDevice::external(&entry, &instance, physical, family, &device, queue),
                Duration::from_secs(120),
            )
            .unwrap();
            let wrap = |b: &AppBuffer, name: &str| Buffer::from_external(&ctx, b.buffer, b.bytes, name).unwrap();
            let schema = scene.schema();
            let n = scene.len() as u32;
            let options = RenderOptions { background: [0.1, 0.2, 0.3], ..RenderOptions::default() };
            let bg = [0.5f32; C];
            let rgb_grad = Buffer::from_slice(&ctx, "dL/drgb", &dl_drgb).unwrap();
            let mut renderer = Renderer::new(&ctx).unwrap();
            let deterministic = BackwardOptions { mode: vksplat::render::BackwardMode::Deterministic };
            // vksplat's own buffers first.
            let own = GpuScene::upload(&ctx, &scene).unwrap();
            let own_input = FeatureInput { background: &bg, ..FeatureInput::of_scene(&own).unwrap() };
            let want = renderer.render_features(&own, &camera, &options, &own_input).unwrap();
            assert!(want.num_intersections > 0);
            let own_grads = GpuGradients::new(&ctx, &own).unwrap();
            let own_dl_df = Buffer::from_slice(&ctx, "dL/dF", &dl_df).unwrap();
            let fg = FeatureGradients {
                features: own_input.features,
                pixels: &own_dl_df,
                out: own_grads.attribute("features").unwrap(),
            };
            renderer
                .backward_with_features(&own, &PixelGradients::rgb(&rgb_grad), &fg, &own_grads, &deterministic)
                .unwrap();
            // Then the application's: the scene, its features, dL/dF and every gradient.
            let params: Vec<Buffer> =
                app_params.iter().zip(schema.attributes()).map(|(b, a)| wrap(b, &a.name)).collect();
            let app_scene = GpuScene::from_buffers(&schema, params, n).unwrap();
            let grad_bufs: Vec<Buffer> =
                app_grads.iter().zip(schema.attributes()).map(|(b, a)| wrap(b, &a.name)).collect();
            let app_grad =
                GpuGradients::from_params(&ctx, GpuScene::from_buffers(&schema, grad_bufs, n).unwrap()).unwrap();
            let dl_df_ext = wrap(&app_dl_df, "app dL/dF");
            let input = FeatureInput { background: &bg, ..FeatureInput::of_scene(&app_scene).unwrap() };
            let got = renderer.render_features(&app_scene, &camera, &options, &input).unwrap();
            assert_eq!(got.rgb, want.rgb);
            assert_eq!(got.features, want.features, "features rendered from the application's buffer");
            let fg = FeatureGradients {
                features: input.features,
                pixels: &dl_df_ext,
                out: app_grad.attribute("features").unwrap(),
            };
            renderer
                .backward_with_features(&app_scene, &PixelGradients::rgb(&rgb_grad), &fg, &app_grad, &deterministic)
                .unwrap();
            (own_grads.download().unwrap(), want.features.clone())
        };
        assert!(!features_app.is_empty());
        // Read the application's gradient buffers back without vksplat.
        for ((buffer, want), name) in app_grads.iter().zip(grads_app.attribute_values()).zip([
            "means",
            "log_scales",
            "quats",
            "opacity_logits",
            "sh",
            "features",
        ]) {
            let got = buffer.read(&device, want.len());
            assert_eq!(
                got.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
                want.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
                "gradient of {name} in the application's buffer"
            );
            assert!(got.iter().all(|v| v.is_finite()), "{name}: a gradient left unwritten");
        }
        device.device_wait_idle().unwrap();
        for b in app_params.iter().chain(&app_grads).chain([&app_dl_df]) {
            b.destroy(&device);
        }
        device.destroy_device(None);
        instance.destroy_instance(None);
    }
}

/// A renderer's frame: vksplat records into the application's command buffer
/// (`Recorder::for_command_buffer`), the application ends, submits and waits for it with its own
/// fence; the colour equals `Renderer::render`'s bit for bit, for two frames from two cameras
/// through the same command buffer, and the recorder refuses to submit or reset itself.
#[test]
fn frame_recorded_into_the_applications_command_buffer_equals_render() {
    use vksplat::render::{GpuScene, RenderOptions, Renderer};
    use vksplat::vk::{Buffer, Recorder};
    let scene = vksplat::io::load_scene("../shared/data/3dgs-ply-donut-sh0/donut_fused.ply").expect("donut").scene;
    // SAFETY (whole test): plain Vulkan object creation, use and destruction in the right order;
    // every submission is waited for before the recorder or a buffer it used goes.
    unsafe {
        let AppDevice { entry, instance, physical, family, device, queue } = AppDevice::new();
        let pool = device
            .create_command_pool(
                &vk::CommandPoolCreateInfo::default()
                    .queue_family_index(family)
                    .flags(vk::CommandPoolCreateFlags::RESET_COMMAND_BUFFER),
                None,
            )
            .unwrap();
        let cmd = device
            .allocate_command_buffers(
                &vk::CommandBufferAllocateInfo::default().command_pool(pool).command_buffer_count(1),
            )
            .unwrap()[0];
        let fence = device.create_fence(&vk::FenceCreateInfo::default(), None).unwrap();
        {
            let ctx = Context::from_external(
                AppDevice::external(&entry, &instance, physical, family, &device, queue),
                Duration::from_secs(60),
            )
            .unwrap();
            let gpu_scene = GpuScene::upload(&ctx, &scene).unwrap();
            let mut renderer = Renderer::new(&ctx).unwrap();
            let options = RenderOptions { background: [0.1, 0.2, 0.3], ..Default::default() };
            let cams =
                [(30.0, 20.0), (-100.0, 50.0)].map(|(az, el)| scene.framed_orbit_camera(67, 45, az, el, None).unwrap());
            let color = Buffer::with_len::<f32>(&ctx, "app frame colour", 3 * 67 * 45).unwrap();
            for cam in &cams {
                let want = renderer.render(&gpu_scene, cam, &options).unwrap();
                let plan = renderer.prepare_frame(&gpu_scene, cam, &options, want.num_intersections + 7).unwrap();
                device.reset_command_buffer(cmd, vk::CommandBufferResetFlags::empty()).unwrap();
                device.begin_command_buffer(cmd, &vk::CommandBufferBeginInfo::default()).unwrap();
                let mut rec = Recorder::for_command_buffer(&ctx, cmd).unwrap();
                let r = &mut rec;
                r.timestamp("start").unwrap();
                renderer.record_frame(r, &gpu_scene, &plan, &color, None).unwrap();
                r.timestamp("end").unwrap();
                r.barrier_after().unwrap();
                assert!(r.submit_and_wait().is_err(), "an external recorder must not submit");
                assert!(r.reset().is_err(), "an external recorder must not reset the application's buffer");
                device.end_command_buffer(cmd).unwrap();
                let cmds = [cmd];
                device.queue_submit(queue, &[vk::SubmitInfo::default().command_buffers(&cmds)], fence).unwrap();
                device.wait_for_fences(&[fence], true, 60_000_000_000).unwrap();
                device.reset_fences(&[fence]).unwrap();
                let status = renderer.frame_status(&plan).unwrap();
                assert_eq!(status.num_intersections, want.num_intersections);
                assert!(!status.overflowed);
                let stamps = r.timings().unwrap();
                assert!(
                    ctx.info().timestamp_valid_bits == 0 || stamps.between("start", "end").is_some_and(|ns| ns > 0.0)
                );
                let got: Vec<f32> = color.download_all().unwrap();
                assert_eq!(got.len(), want.rgb.len());
                let differ = got.iter().zip(&want.rgb).filter(|(a, b)| a.to_bits() != b.to_bits()).count();
                assert_eq!(differ, 0, "{differ} colour values differ from render");
                drop(rec);
            }
        }
        device.device_wait_idle().unwrap();
        device.destroy_fence(fence, None);
        device.destroy_command_pool(pool, None);
        device.destroy_device(None);
        instance.destroy_instance(None);
    }
}
