//! Bad shaders, bad arguments and validation errors come back as clear `Err`s.

mod common;

use vksplat::kernels::{RadixSort, Scan, ScanKind};
use vksplat::shaders::{self, spec};
use vksplat::vk::{Buffer, ComputePipeline, Pass, Recorder};
use vksplat::Error;

vksplat::bindings! {
    /// glsl/primitives/fill_u32.comp's one binding.
    struct FillBindings {
        dst: "Dst",
    }
}

#[test]
fn garbage_spirv_is_a_shader_error() {
    let ctx = common::ctx();
    let not_spirv = [0x07u8, 0x23, 0x02, 0x03, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15, 16, 17, 18, 19, 20];
    for bytes in [&not_spirv[..], &[0u8; 3][..], &[][..]] {
        match ComputePipeline::new(&ctx, "broken", bytes, &[]) {
            Err(Error::Shader { name, reason }) => {
                assert_eq!(name, "broken");
                assert!(!reason.is_empty());
            }
            Err(other) => panic!("expected a shader error, got {other}"),
            Ok(_) => panic!("garbage SPIR-V built a pipeline"),
        }
    }
    // Truncated real SPIR-V: cut a valid module in half.
    let spv = shaders::FILL_U32.spirv;
    let half = &spv[..(spv.len() / 2) & !3];
    assert!(matches!(ComputePipeline::new(&ctx, "half", half, &[(0, 64)]), Err(Error::Shader { .. })));
    // Every prefix of a real module is refused before it reaches the driver.
    for cut in (20..spv.len()).step_by(4) {
        let r = vksplat::vk::check_spirv_structure("prefix", &spv[..cut]);
        assert!(r.is_err(), "prefix of {cut} of {} bytes accepted", spv.len());
    }
    vksplat::vk::check_spirv_structure("whole", spv).unwrap();
    let _ = ctx.take_validation_messages();
}

#[test]
fn dispatch_checks_bindings_and_push_constants() {
    let ctx = common::ctx();
    let p = Pass::<FillBindings>::new(&ctx, shaders::FILL_U32, &[(spec::WORKGROUP, 64)]).unwrap();
    assert_eq!(p.pipeline().bindings().len(), 1, "reflected from the SPIR-V");
    assert_eq!(p.pipeline().push_constant_size(), 8);
    let a = Buffer::with_len::<u32>(&ctx, "a", 16).unwrap();
    let mut rec = Recorder::new(&ctx).unwrap();
    let err = rec.dispatch(&p, &FillBindings { dst: &a }, &[0u8; 4], [1, 1, 1]).unwrap_err();
    assert!(err.to_string().contains("8 bytes of push constants"), "{err}");
    let err = rec.dispatch(&p, &FillBindings { dst: &a }, &[0u8; 8], [u32::MAX, 1, 1]).unwrap_err();
    assert!(err.to_string().contains("workgroups"), "{err}");
    rec.submit_and_wait().unwrap();
    // A submitted recorder refuses more commands until reset.
    assert!(rec.fill(&a, 0, None).is_err());
    rec.reset().unwrap();
    rec.fill(&a, 7, None).unwrap();
    rec.submit_and_wait().unwrap();
    assert_eq!(a.download::<u32>(16).unwrap(), vec![7; 16]);
    common::assert_validation_clean(&ctx);
}

#[test]
fn bad_sizes_and_ranges_are_invalid_arguments() {
    let ctx = common::ctx();
    let sort = RadixSort::new(&ctx).unwrap();
    let scan = Scan::new(&ctx).unwrap();
    let keys = Buffer::with_len::<u32>(&ctx, "keys", 100).unwrap();
    let small = Buffer::with_len::<u32>(&ctx, "small", 10).unwrap();
    let scratch = sort.scratch(&ctx, 100).unwrap();
    let scan_scratch = scan.scratch(&ctx, 100).unwrap();
    let mut rec = Recorder::new(&ctx).unwrap();
    let bad_range = sort.record(&mut rec, &keys, None, 100, 30, 10, &scratch).unwrap_err();
    assert!(matches!(bad_range, Error::InvalidArgument(_)), "{bad_range}");
    let over = sort.record(&mut rec, &keys, None, 101, 0, 32, &scratch).unwrap_err();
    assert!(over.to_string().contains("scratch"), "{over}");
    let short_values = sort.record(&mut rec, &keys, Some(&small), 100, 0, 32, &scratch).unwrap_err();
    assert!(short_values.to_string().contains("\"small\""), "{short_values}");
    let short_out = scan.record(&mut rec, &keys, &small, 100, ScanKind::Exclusive, None, &scan_scratch).unwrap_err();
    assert!(short_out.to_string().contains("holds 10 u32"), "{short_out}");
    let mismatch = sort.sort_pairs(&ctx, &[1, 2, 3], Some(&[1, 2]), 0, 32).unwrap_err();
    assert!(mismatch.to_string().contains("3 keys but 2 values"), "{mismatch}");
    let upload = small.upload(&[0u32; 11]).unwrap_err();
    assert!(upload.to_string().contains("44 bytes"), "{upload}");
    drop(rec);
    common::assert_validation_clean(&ctx);
}

#[test]
fn validation_errors_are_caught() {
    let ctx = common::ctx();
    assert!(ctx.validation_enabled());
    // Provoke a validation error through raw ash: a zero-sized buffer is invalid usage.
    let info = ash::vk::BufferCreateInfo::default().size(0).usage(ash::vk::BufferUsageFlags::STORAGE_BUFFER);
    // SAFETY: deliberately invalid create info; the layer reports it, the driver may still
    // return a handle, which is destroyed right away.
    unsafe {
        if let Ok(b) = ctx.device().create_buffer(&info, None) {
            ctx.device().destroy_buffer(b, None);
        }
    }
    let msgs = ctx.take_validation_messages();
    assert!(msgs.iter().any(|m| m.contains("VUID-VkBufferCreateInfo-size")), "no validation message: {msgs:?}");
}

#[test]
fn device_info_is_sane() {
    let ctx = common::ctx();
    let info = ctx.info();
    assert!(info.subgroup_size.is_power_of_two() && info.subgroup_size >= 1);
    assert!(info.min_subgroup_size <= info.subgroup_size && info.subgroup_size <= info.max_subgroup_size);
    assert!(info.has_subgroup_ops(&["basic", "arithmetic", "ballot"]), "{:?}", info.subgroup_ops);
    assert!(info.max_storage_buffer_range >= 1 << 27 || info.device_type != "CPU");
    let wg = info.workgroup_size(256);
    assert!(wg >= info.subgroup_size && wg.is_multiple_of(info.subgroup_size));
    // The suite runs at several lavapipe widths: make sure each run really got its size.
    if let Some(width) = std::env::var("LP_NATIVE_VECTOR_WIDTH").ok().and_then(|w| w.parse::<u32>().ok()) {
        if info.name.contains("llvmpipe") {
            assert_eq!(info.subgroup_size, width / 32, "LP_NATIVE_VECTOR_WIDTH={width}");
        }
    }
    let text = info.to_string();
    assert!(text.contains(&info.name) && text.contains("subgroup size"));
}

#[test]
fn memory_exhaustion_is_an_error_not_a_panic() {
    let ctx = common::ctx();
    // 1 TiB cannot be allocated on any test machine.
    let err = Buffer::new(&ctx, "huge", 1 << 40, vksplat::vk::Memory::Device).unwrap_err();
    let text = err.to_string();
    eprintln!("1 TiB buffer: {text}");
    assert!(text.contains("huge") || text.contains("memory") || text.contains("vkCreateBuffer"), "{text}");
    let _ = ctx.take_validation_messages();
    // The context still works afterwards.
    let b = Buffer::from_slice(&ctx, "after", &[1u32, 2, 3]).unwrap();
    assert_eq!(b.download::<u32>(3).unwrap(), vec![1, 2, 3]);
    common::assert_validation_clean(&ctx);
}

/// A wait that times out leaves the work running: the buffers and pipelines it uses are kept
/// (leaked) rather than freed under it, so the validation layer sees no object destroyed while
/// in use, and dropping the context afterwards neither hangs nor crashes.
#[test]
fn a_timed_out_submission_keeps_what_it_uses_alive() {
    use std::time::Duration;
    use vksplat::vk::{Context, ContextOptions};
    let opts =
        ContextOptions { validation: true, fence_timeout: Duration::from_nanos(1), ..ContextOptions::from_env() };
    let ctx = Context::with_options(&opts).expect("context");
    // 64 MiB uploaded through a staging copy: far longer than 1 ns, so the wait times out with
    // the copy in flight and both buffers dropped on the error path.
    let data = vec![7u32; 16 << 20];
    let mut timed_out = 0;
    for _ in 0..3 {
        match Buffer::from_slice(&ctx, "big", &data) {
            Err(Error::Timeout(_)) => timed_out += 1,
            Err(other) => panic!("expected a timeout, got {other}"),
            Ok(_) => {}
        }
    }
    assert!(timed_out > 0, "no wait timed out at a 1 ns fence timeout");
    let sort = RadixSort::new(&ctx).expect("pipelines");
    let keys: Vec<u32> = (0..1u32 << 20).map(|i| i.wrapping_mul(2_654_435_761)).collect();
    assert!(sort.sort_pairs(&ctx, &keys, None, 0, 32).is_err(), "a 1 ns wait finished a 1M-key sort");
    drop(sort);
    let msgs = ctx.take_validation_messages();
    assert!(msgs.is_empty(), "objects destroyed while in use:\n{}", msgs.join("\n"));
    drop(ctx); // waits for the pending work at most one fence timeout, then leaks
}

/// Makes a call the validation layer reports (a buffer with no usage bits) on the calling thread.
fn raw_invalid_call(ctx: &vksplat::vk::Context) {
    use ash::vk;
    let info = vk::BufferCreateInfo::default().size(16).usage(vk::BufferUsageFlags::empty());
    // SAFETY: a valid device; the buffer, if the driver made one, is destroyed at once.
    unsafe {
        if let Ok(b) = ctx.device().create_buffer(&info, None) {
            ctx.device().destroy_buffer(b, None);
        }
    }
}

#[test]
fn validation_messages_from_other_threads_are_not_lost() {
    // A context of its own: a message from a thread that never checks goes to whichever thread
    // checks next, which on the shared context could be another test's.
    let mut opts = vksplat::vk::ContextOptions::from_env();
    opts.validation = true;
    let ctx = std::sync::Arc::new(vksplat::vk::Context::with_options(&opts).unwrap());
    assert!(ctx.take_validation_messages().is_empty());
    // A thread that makes raw calls and never checks (as a driver's own thread would): its
    // message reaches the next check here instead of dying with the thread.
    let c = std::sync::Arc::clone(&ctx);
    std::thread::spawn(move || raw_invalid_call(&c)).join().unwrap();
    let got = ctx.take_validation_messages();
    assert!(got.iter().any(|m| m.contains("usage")), "the other thread's message was lost: {got:?}");
    assert!(ctx.check_validation().is_ok(), "taken once");
    // A thread that uses the context through vksplat keeps its own messages.
    let c = std::sync::Arc::clone(&ctx);
    let (raised, checked) =
        (std::sync::Arc::new(std::sync::Barrier::new(2)), std::sync::Arc::new(std::sync::Barrier::new(2)));
    let (r2, k2) = (std::sync::Arc::clone(&raised), std::sync::Arc::clone(&checked));
    let worker = std::thread::spawn(move || {
        drop(Recorder::new(&c).unwrap());
        raw_invalid_call(&c);
        r2.wait();
        k2.wait();
        c.take_validation_messages()
    });
    raised.wait();
    let here = ctx.take_validation_messages();
    checked.wait();
    let there = worker.join().unwrap();
    assert!(here.is_empty(), "took another checking thread's message: {here:?}");
    assert!(there.iter().any(|m| m.contains("usage")), "the worker's own message: {there:?}");
    // A failing submit reports it: the message makes the next submit on the thread an Err.
    raw_invalid_call(&ctx);
    let buf = Buffer::with_len::<u32>(&ctx, "v", 4).unwrap();
    let mut rec = Recorder::new(&ctx).unwrap();
    rec.fill(&buf, 0, None).unwrap();
    assert!(matches!(rec.submit_and_wait(), Err(Error::Validation(_))));
}
