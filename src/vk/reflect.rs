//! Reading SPIR-V: the descriptor bindings and push-constant size of a compute module
//! (rspirv-reflect), a structural check before any module reaches the driver, and the member
//! offsets of a named struct (rspirv), which tests compare with the Rust mirror of that struct
//! ([`GpuStruct`], [`gpu_struct!`](crate::gpu_struct)).

use ash::vk;

use crate::error::{Error, Result};

/// One reflected storage-buffer binding of set 0.
#[derive(Clone, Debug)]
pub struct BindingInfo {
    pub binding: u32,
    /// The GLSL block's type name (`Dst` in `buffer Dst { ... }`).
    pub name: String,
    pub descriptor_type: vk::DescriptorType,
}

/// Reflected interface of a SPIR-V compute module.
pub struct Reflection {
    pub bindings: Vec<BindingInfo>,
    pub push_constant_size: u32,
    pub entry_point: String,
}

/// Reads bindings and push constants from SPIR-V. Only set 0 with storage or uniform
/// buffers is supported; anything else is a clear error.
pub fn reflect(name: &str, spirv: &[u8]) -> Result<Reflection> {
    let shader_err = |reason: String| Error::Shader { name: name.to_string(), reason };
    let module =
        rspirv_reflect::Reflection::new_from_spirv(spirv).map_err(|e| shader_err(format!("reflection: {e}")))?;
    let sets = module.get_descriptor_sets().map_err(|e| shader_err(format!("reflection: {e}")))?;
    let block_names = block_names(spirv).map_err(shader_err)?;
    let mut bindings = Vec::new();
    for (set, set_bindings) in &sets {
        if *set != 0 {
            return Err(shader_err(format!("uses descriptor set {set}; only set 0 is supported")));
        }
        for (binding, info) in set_bindings {
            let descriptor_type = match info.ty {
                rspirv_reflect::DescriptorType::STORAGE_BUFFER => vk::DescriptorType::STORAGE_BUFFER,
                rspirv_reflect::DescriptorType::UNIFORM_BUFFER => vk::DescriptorType::UNIFORM_BUFFER,
                other => return Err(shader_err(format!("binding {binding} has unsupported type {other:?}"))),
            };
            if !matches!(info.binding_count, rspirv_reflect::BindingCount::One) {
                return Err(shader_err(format!("binding {binding} is an array; only single buffers are supported")));
            }
            let name =
                block_names.iter().find(|(b, _)| b == binding).map_or_else(|| info.name.clone(), |e| e.1.clone());
            bindings.push(BindingInfo { binding: *binding, name, descriptor_type });
        }
    }
    bindings.sort_by_key(|b| b.binding);
    if let Some(last) = bindings.last() {
        if last.binding >= 64 {
            return Err(shader_err(format!("binding {} is too high (bindings are 0..n)", last.binding)));
        }
    }
    let push = module.get_push_constant_range().map_err(|e| shader_err(format!("reflection: {e}")))?;
    let push_constant_size = push.map(|p| p.offset + p.size).unwrap_or(0);
    Ok(Reflection { bindings, push_constant_size, entry_point: "main".to_string() })
}

/// `(binding, block type name)` of every set-0 interface variable: the `OpName` of the struct its
/// pointer type points to (rspirv-reflect reports the variable's own name, empty for GLSL's
/// instance-less `buffer Name { ... };`). Bindings whose block has no name are left out.
fn block_names(spirv: &[u8]) -> std::result::Result<Vec<(u32, String)>, String> {
    use rspirv::dr::Operand;
    use rspirv::spirv::{Decoration, Op};
    let words: Vec<u32> = spirv.chunks_exact(4).map(|c| u32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect();
    let module = rspirv::dr::load_words(&words).map_err(|e| format!("SPIR-V does not parse: {e}"))?;
    let decoration = |target: u32, which: Decoration| {
        module.annotations.iter().find_map(|inst| match inst.operands.as_slice() {
            [Operand::IdRef(t), Operand::Decoration(d), Operand::LiteralBit32(v)]
                if inst.class.opcode == Op::Decorate && *t == target && *d == which =>
            {
                Some(*v)
            }
            _ => None,
        })
    };
    let name_of = |target: u32| {
        module.debug_names.iter().find_map(|inst| match inst.operands.as_slice() {
            [Operand::IdRef(t), Operand::LiteralString(n)] if inst.class.opcode == Op::Name && *t == target => {
                Some(n.clone())
            }
            _ => None,
        })
    };
    let type_of = |id: u32| module.types_global_values.iter().find(|t| t.result_id == Some(id));
    let mut names = Vec::new();
    for var in module.types_global_values.iter().filter(|t| t.class.opcode == Op::Variable) {
        let (Some(id), Some(ptr)) = (var.result_id, var.result_type) else { continue };
        let (Some(0), Some(binding)) = (decoration(id, Decoration::DescriptorSet), decoration(id, Decoration::Binding))
        else {
            continue;
        };
        let pointee = type_of(ptr).and_then(|p| match p.operands.get(1) {
            Some(Operand::IdRef(t)) if p.class.opcode == Op::TypePointer => Some(*t),
            _ => None,
        });
        if let Some(name) = pointee.and_then(name_of).filter(|n| !n.is_empty()) {
            names.push((binding, name));
        }
    }
    Ok(names)
}

/// Structural check before any SPIR-V reaches the driver (drivers may crash on malformed
/// modules; lavapipe does): it parses, has a GLCompute entry point whose function is defined,
/// every function is closed and every block ends in a terminator, all ids are below the
/// bound. Not a full validator: shaders are validated by glslang/spirv-opt at build time.
pub fn check_spirv_structure(name: &str, spirv: &[u8]) -> Result<()> {
    use rspirv::spirv::{ExecutionModel, Op};
    let shader_err = |reason: String| Error::Shader { name: name.to_string(), reason };
    // Walk the instruction stream first: every instruction's word count must fit (the
    // parser below trusts them).
    if !spirv.len().is_multiple_of(4) || spirv.len() < 20 {
        return Err(shader_err(format!("{} bytes is not a whole SPIR-V module", spirv.len())));
    }
    let words: Vec<u32> = spirv.chunks_exact(4).map(|c| u32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect();
    if words[0] != 0x0723_0203 {
        return Err(shader_err(format!("bad SPIR-V magic {:#010x}", words[0])));
    }
    let mut at = 5;
    while at < words.len() {
        let count = (words[at] >> 16) as usize;
        if count == 0 || at + count > words.len() {
            return Err(shader_err(format!(
                "instruction at word {at} claims {count} words; module is truncated or corrupt"
            )));
        }
        at += count;
    }
    let module = rspirv::dr::load_words(&words).map_err(|e| shader_err(format!("SPIR-V does not parse: {e}")))?;
    let bound = module.header.as_ref().map(|h| h.bound).ok_or_else(|| shader_err("no SPIR-V header".into()))?;
    let entry = module
        .entry_points
        .iter()
        .find(|e| matches!(e.operands.first(), Some(rspirv::dr::Operand::ExecutionModel(ExecutionModel::GLCompute))))
        .ok_or_else(|| shader_err("no GLCompute entry point".into()))?;
    let entry_fn = match entry.operands.get(1) {
        Some(rspirv::dr::Operand::IdRef(id)) => *id,
        _ => return Err(shader_err("malformed OpEntryPoint".into())),
    };
    let mut found_entry = false;
    for f in &module.functions {
        let def = f.def.as_ref().ok_or_else(|| shader_err("function without OpFunction".into()))?;
        if f.end.is_none() {
            return Err(shader_err("function without OpFunctionEnd (truncated module?)".into()));
        }
        if f.blocks.is_empty() {
            return Err(shader_err("function without a body".into()));
        }
        for b in &f.blocks {
            let last = b.instructions.last().map(|i| i.class.opcode);
            let terminated = matches!(
                last,
                Some(
                    Op::Return
                        | Op::ReturnValue
                        | Op::Branch
                        | Op::BranchConditional
                        | Op::Switch
                        | Op::Kill
                        | Op::Unreachable
                        | Op::TerminateInvocation
                )
            );
            if !terminated {
                return Err(shader_err("basic block without a terminator (truncated module?)".into()));
            }
            for inst in &b.instructions {
                if inst.result_id.is_some_and(|id| id >= bound) {
                    return Err(shader_err(format!(
                        "id {} is not below the bound {bound}",
                        inst.result_id.unwrap_or(0)
                    )));
                }
            }
        }
        found_entry |= def.result_id == Some(entry_fn);
    }
    if !found_entry {
        return Err(shader_err(format!("entry point function %{entry_fn} is not defined (truncated module?)")));
    }
    Ok(())
}

/// The std430/std140 layout of one struct type in a SPIR-V module, as its decorations say.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct StructLayout {
    /// `(member name, byte offset)` in declaration order (names from `OpMemberName`, empty if
    /// the module has none; offsets from `OpMemberDecorate Offset`).
    pub members: Vec<(String, u32)>,
    /// Byte end of the last member (offset + size; `None` where a member's size is not known
    /// from the module: a runtime array or an undecorated array).
    pub end: Option<u32>,
}

/// The layouts of every struct type named `name` (`OpName`) in `spirv` (one per distinct
/// layout glslang emitted; empty where the module has no such struct).
pub fn struct_layouts(spirv: &[u8], name: &str) -> Result<Vec<StructLayout>> {
    use rspirv::dr::Operand;
    use rspirv::spirv::{Decoration, Op};
    let shader_err = |reason: String| Error::Shader { name: name.to_string(), reason };
    if !spirv.len().is_multiple_of(4) {
        return Err(shader_err(format!("{} bytes is not a whole SPIR-V module", spirv.len())));
    }
    let words: Vec<u32> = spirv.chunks_exact(4).map(|c| u32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect();
    let module = rspirv::dr::load_words(&words).map_err(|e| shader_err(format!("SPIR-V does not parse: {e}")))?;
    let id = |op: Option<&Operand>| match op {
        Some(Operand::IdRef(id)) => Some(*id),
        _ => None,
    };
    let lit = |op: Option<&Operand>| match op {
        Some(Operand::LiteralBit32(v)) => Some(*v),
        _ => None,
    };
    let string = |op: Option<&Operand>| match op {
        Some(Operand::LiteralString(s)) => Some(s.clone()),
        _ => None,
    };
    let mut member_names: Vec<(u32, u32, String)> = Vec::new();
    let mut targets = Vec::new();
    for inst in &module.debug_names {
        match inst.class.opcode {
            Op::Name if string(inst.operands.get(1)).as_deref() == Some(name) => {
                targets.extend(id(inst.operands.first()));
            }
            Op::MemberName => {
                if let (Some(t), Some(m), Some(n)) =
                    (id(inst.operands.first()), lit(inst.operands.get(1)), string(inst.operands.get(2)))
                {
                    member_names.push((t, m, n));
                }
            }
            _ => {}
        }
    }
    let mut offsets: Vec<(u32, u32, u32)> = Vec::new();
    let mut strides: Vec<(u32, u32)> = Vec::new();
    for inst in &module.annotations {
        match (inst.class.opcode, inst.operands.get(2), inst.operands.get(1)) {
            (Op::MemberDecorate, Some(Operand::Decoration(Decoration::Offset)), _) => {
                if let (Some(t), Some(m), Some(o)) =
                    (id(inst.operands.first()), lit(inst.operands.get(1)), lit(inst.operands.get(3)))
                {
                    offsets.push((t, m, o));
                }
            }
            (Op::Decorate, _, Some(Operand::Decoration(Decoration::ArrayStride))) => {
                if let (Some(t), Some(s)) = (id(inst.operands.first()), lit(inst.operands.get(2))) {
                    strides.push((t, s));
                }
            }
            _ => {}
        }
    }
    let types = &module.types_global_values;
    let find = |tid: u32| types.iter().find(|t| t.result_id == Some(tid));
    // Byte size of a type, where the module determines it.
    fn size_of<'m>(
        tid: u32,
        find: &dyn Fn(u32) -> Option<&'m rspirv::dr::Instruction>,
        strides: &[(u32, u32)],
        offsets: &[(u32, u32, u32)],
    ) -> Option<u32> {
        let t = find(tid)?;
        let word = |i: usize| match t.operands.get(i) {
            Some(Operand::LiteralBit32(v)) => Some(*v),
            _ => None,
        };
        let idref = |i: usize| match t.operands.get(i) {
            Some(Operand::IdRef(v)) => Some(*v),
            _ => None,
        };
        match t.class.opcode {
            Op::TypeInt | Op::TypeFloat => Some(word(0)? / 8),
            Op::TypeVector | Op::TypeMatrix => Some(size_of(idref(0)?, find, strides, offsets)? * word(1)?),
            Op::TypeArray => {
                let len = find(idref(1)?)?;
                let n = match len.operands.first() {
                    Some(Operand::LiteralBit32(v)) if len.class.opcode == Op::Constant => *v,
                    _ => return None,
                };
                let stride = strides.iter().find(|(s, _)| *s == tid)?.1;
                Some(n * stride)
            }
            Op::TypeStruct => {
                let mut end = 0;
                for (m, member) in t.operands.iter().enumerate() {
                    let Operand::IdRef(mt) = member else { return None };
                    let off = offsets.iter().find(|(s, i, _)| *s == tid && *i as usize == m)?.2;
                    end = end.max(off + size_of(*mt, find, strides, offsets)?);
                }
                Some(end)
            }
            _ => None,
        }
    }
    let mut layouts = Vec::new();
    for tid in targets {
        let Some(t) = find(tid).filter(|t| t.class.opcode == Op::TypeStruct) else { continue };
        let mut members = Vec::with_capacity(t.operands.len());
        for m in 0..t.operands.len() as u32 {
            let member = member_names.iter().find(|(s, i, _)| *s == tid && *i == m).map(|e| e.2.clone());
            let offset = offsets.iter().find(|(s, i, _)| *s == tid && *i == m).map(|e| e.2).ok_or_else(|| {
                shader_err(format!("member {m} of struct %{tid} has no Offset decoration (not in a buffer?)"))
            })?;
            members.push((member.unwrap_or_default(), offset));
        }
        let end = size_of(tid, &find, &strides, &offsets);
        let layout = StructLayout { members, end };
        if !layouts.contains(&layout) {
            layouts.push(layout);
        }
    }
    Ok(layouts)
}

/// A Rust struct that mirrors a GLSL struct in GPU memory (declare it with
/// [`gpu_struct!`](crate::gpu_struct)): its field names, in order, with their offsets.
pub trait GpuStruct: bytemuck::Pod {
    /// The GLSL struct's type name.
    const GLSL_NAME: &'static str;
    /// `(field name, byte offset)` in declaration order (`std::mem::offset_of!`).
    const FIELDS: &'static [(&'static str, usize)];
}

/// Checks the Rust mirror `T` against every layout of its GLSL struct in `spirv`: the same
/// member names in the same order at the same offsets, and the same size (where the module
/// determines it; a Rust struct may only round it up to a multiple of 16). Returns how many
/// layouts were checked (0: the module does not have the struct).
pub fn check_gpu_struct<T: GpuStruct>(shader: &str, spirv: &[u8]) -> Result<usize> {
    let layouts = struct_layouts(spirv, T::GLSL_NAME)?;
    let err = |reason: String| Error::Shader { name: shader.to_string(), reason };
    let rust: Vec<(String, u32)> = T::FIELDS.iter().map(|(n, o)| (n.to_string(), *o as u32)).collect();
    for layout in &layouts {
        if layout.members != rust {
            return Err(err(format!(
                "struct {}: the SPIR-V has members {:?}, the Rust mirror {:?}",
                T::GLSL_NAME,
                layout.members,
                rust
            )));
        }
        let size = std::mem::size_of::<T>();
        if let Some(end) = layout.end.map(|e| e as usize) {
            // At least the GLSL struct's bytes, at most its size rounded up to 16.
            let allowed = end..=end.next_multiple_of(16);
            if !allowed.contains(&size) {
                return Err(err(format!(
                    "struct {}: the SPIR-V's ends at byte {end}, the Rust mirror has {size} bytes",
                    T::GLSL_NAME
                )));
            }
        }
    }
    Ok(layouts.len())
}

/// Declares a `#[repr(C)]` Rust struct that mirrors a GLSL struct (`as "GlslName"`) and
/// implements [`GpuStruct`] for it, so a test can hold it against the SPIR-V
/// ([`check_gpu_struct`]). Every field's name must be the GLSL member's.
///
/// ```
/// vksplat::gpu_struct! {
///     /// The push constants of a pass.
///     #[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
///     pub struct Push as "Push" {
///         n: u32,
///         value: u32,
///     }
/// }
/// assert_eq!(<Push as vksplat::vk::GpuStruct>::FIELDS, &[("n", 0), ("value", 4)]);
/// ```
#[macro_export]
macro_rules! gpu_struct {
    (
        $(#[$meta:meta])*
        $vis:vis struct $name:ident as $glsl:literal {
            $($(#[$fmeta:meta])* $field:ident : $ty:ty),* $(,)?
        }
    ) => {
        $(#[$meta])*
        #[repr(C)]
        $vis struct $name {
            $($(#[$fmeta])* pub $field: $ty,)*
        }
        impl $crate::vk::GpuStruct for $name {
            const GLSL_NAME: &'static str = $glsl;
            const FIELDS: &'static [(&'static str, usize)] =
                &[$((stringify!($field), ::std::mem::offset_of!($name, $field))),*];
        }
    };
}
