//! Named bindings are checked against the SPIR-V when a pass is built: a bindings struct whose
//! fields do not name the shader's blocks in binding order is refused with a clear shader
//! error, and a correct one dispatches.

mod common;

use vksplat::shaders::{self, spec};
use vksplat::vk::{BindingLayout, Buffer, ComputePipeline, Pass, Recorder};
use vksplat::Error;

vksplat::bindings! {
    /// glsl/primitives/gather_u32.comp as it is: Values, Indices, OutValues.
    struct GatherBindings {
        values: "Values",
        indices: "Indices",
        out_values: "OutValues",
    }
}

vksplat::bindings! {
    /// The first two bindings swapped.
    struct Misordered {
        indices: "Indices",
        values: "Values",
        out_values: "OutValues",
    }
}

vksplat::bindings! {
    /// The output misnamed.
    struct Misnamed {
        values: "Values",
        indices: "Indices",
        out: "Output",
    }
}

vksplat::bindings! {
    /// One binding short.
    struct TooFew {
        values: "Values",
        indices: "Indices",
    }
}

vksplat::bindings! {
    /// A trailing field the shader does not have (allowed: a binding the optimiser dropped).
    struct OneMore {
        values: "Values",
        indices: "Indices",
        out_values: "OutValues",
        unused: "Unused",
    }
}

/// `Pass::new`'s refusal of `L` for gather_u32, as (binding, expected, found) in the message.
fn refusal<L: BindingLayout>() -> String {
    let ctx = common::ctx();
    match Pass::<L>::new(&ctx, shaders::GATHER_U32, &[(spec::WORKGROUP, 64)]) {
        Err(Error::Shader { name, reason }) => {
            assert_eq!(name, "gather_u32", "the error names the pass");
            reason
        }
        Err(other) => panic!("expected a shader error, got {other}"),
        Ok(_) => panic!("{} was accepted for gather_u32", L::STRUCT),
    }
}

#[test]
fn misordered_bindings_are_refused() {
    let reason = refusal::<Misordered<'static>>();
    assert!(reason.contains("binding 0"), "{reason}");
    assert!(reason.contains("Misordered.indices"), "{reason}");
    assert!(reason.contains("\"Indices\"") && reason.contains("\"Values\""), "{reason}");
}

#[test]
fn misnamed_bindings_are_refused() {
    let reason = refusal::<Misnamed<'static>>();
    assert!(reason.contains("binding 2"), "{reason}");
    assert!(reason.contains("expects block \"Output\""), "{reason}");
    assert!(reason.contains("has \"OutValues\""), "{reason}");
}

#[test]
fn missing_bindings_are_refused() {
    let reason = refusal::<TooFew<'static>>();
    assert!(reason.contains("binding 2 (block \"OutValues\") has no field in TooFew"), "{reason}");
}

#[test]
fn wrapped_pipelines_are_checked_too() {
    let ctx = common::ctx();
    let p = ComputePipeline::embedded(&ctx, shaders::GATHER_U32, &[(spec::WORKGROUP, 64)]).unwrap();
    assert!(matches!(Pass::<Misordered>::from_pipeline(p), Err(Error::Shader { .. })));
    let p = ComputePipeline::embedded(&ctx, shaders::GATHER_U32, &[(spec::WORKGROUP, 64)]).unwrap();
    assert!(Pass::<GatherBindings>::from_pipeline(p).is_ok());
}

#[test]
fn matching_bindings_dispatch() {
    let ctx = common::ctx();
    for pass in [
        Pass::<GatherBindings>::new(&ctx, shaders::GATHER_U32, &[(spec::WORKGROUP, 64)]).map(|_| ()),
        Pass::<OneMore>::new(&ctx, shaders::GATHER_U32, &[(spec::WORKGROUP, 64)]).map(|_| ()),
    ] {
        pass.expect("a struct naming every binding in order is accepted");
    }
    let pass = Pass::<OneMore>::new(&ctx, shaders::GATHER_U32, &[(spec::WORKGROUP, 64)]).unwrap();
    let values = Buffer::from_slice(&ctx, "values", &[10u32, 11, 12, 13]).unwrap();
    let indices = Buffer::from_slice(&ctx, "indices", &[3u32, 0, 2]).unwrap();
    let out = Buffer::with_len::<u32>(&ctx, "out", 3).unwrap();
    let mut rec = Recorder::new(&ctx).unwrap();
    let push: Vec<u8> = [3u32, 4].iter().flat_map(|v| v.to_ne_bytes()).collect(); // n, values_len
    let bindings = OneMore { values: &values, indices: &indices, out_values: &out, unused: &out };
    rec.dispatch(&pass, &bindings, &push, [1, 1, 1]).unwrap();
    rec.submit_and_wait().unwrap();
    assert_eq!(out.download::<u32>(3).unwrap(), vec![13, 10, 12]);
    common::assert_validation_clean(&ctx);
}

/// Every pass compiled from glsl/ has a unique name and a path under a layer folder.
#[test]
fn shader_ids_are_unique() {
    let mut names: Vec<&str> = shaders::ALL.iter().map(|s| s.name).collect();
    names.sort_unstable();
    let before = names.len();
    names.dedup();
    assert_eq!(names.len(), before, "duplicate pass names");
    for s in shaders::ALL {
        assert!(s.path.ends_with(&format!("/{}.comp", s.name)), "{} at {}", s.name, s.path);
    }
    assert_eq!(shaders::PROJECT.path, "render/project.comp");
}
