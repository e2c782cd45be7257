//! `ComputePipeline`: a compute pass built from embedded SPIR-V. Its descriptor-set layout
//! and push-constant range come from reflecting that SPIR-V (rspirv-reflect), so bindings are
//! written once, in the GLSL. Specialisation constants set workgroup and subgroup sizes.

use std::sync::Arc;

use ash::vk;

use super::Context;
use crate::error::{Error, Result, VkResultExt};

/// One reflected storage-buffer binding of set 0.
#[derive(Clone, Debug)]
pub struct BindingInfo {
    pub binding: u32,
    /// The GLSL block's type name (`Dst` in `buffer Dst { ... }`).
    pub name: String,
    pub descriptor_type: vk::DescriptorType,
}

pub struct ComputePipeline {
    ctx: Arc<Context>,
    name: String,
    pub(crate) pipeline: vk::Pipeline,
    pub(crate) layout: vk::PipelineLayout,
    pub(crate) set_layout: vk::DescriptorSetLayout,
    bindings: Vec<BindingInfo>,
    push_constant_size: u32,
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
            bindings.push(BindingInfo { binding: *binding, name: info.name.clone(), descriptor_type });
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

impl ComputePipeline {
    /// Builds a pipeline from SPIR-V bytes. `spec` sets specialisation constants by id
    /// (u32 values; by convention id 0 is the workgroup size `local_size_x_id = 0`).
    pub fn new(ctx: &Arc<Context>, name: &str, spirv: &[u8], spec: &[(u32, u32)]) -> Result<Self> {
        let shader_err = |reason: String| Error::Shader { name: name.to_string(), reason };
        if !spirv.len().is_multiple_of(4) || spirv.len() < 20 {
            return Err(shader_err(format!("SPIR-V of {} bytes is not a whole module", spirv.len())));
        }
        let words = ash::util::read_spv(&mut std::io::Cursor::new(spirv)).map_err(|e| shader_err(format!("{e}")))?;
        check_spirv_structure(name, spirv)?;
        let refl = reflect(name, spirv)?;
        if refl.push_constant_size > ctx.info().max_push_constants {
            return Err(shader_err(format!(
                "push constants of {} bytes exceed the device's {}",
                refl.push_constant_size,
                ctx.info().max_push_constants
            )));
        }
        let buffers =
            refl.bindings.iter().filter(|b| b.descriptor_type == vk::DescriptorType::STORAGE_BUFFER).count() as u32;
        if buffers > ctx.info().max_storage_buffers_per_stage {
            return Err(shader_err(format!(
                "{buffers} storage buffers exceed the device's {} per stage",
                ctx.info().max_storage_buffers_per_stage
            )));
        }
        let device = &ctx.device;
        let layout_bindings: Vec<vk::DescriptorSetLayoutBinding> = refl
            .bindings
            .iter()
            .map(|b| {
                vk::DescriptorSetLayoutBinding::default()
                    .binding(b.binding)
                    .descriptor_type(b.descriptor_type)
                    .descriptor_count(1)
                    .stage_flags(vk::ShaderStageFlags::COMPUTE)
            })
            .collect();
        let mut objects = PipelineObjects { device: Some(device.clone()), ..Default::default() };
        // SAFETY: valid device; bindings reference local data.
        objects.set_layout = unsafe {
            device.create_descriptor_set_layout(
                &vk::DescriptorSetLayoutCreateInfo::default().bindings(&layout_bindings),
                None,
            )
        }
        .vk_ctx("vkCreateDescriptorSetLayout")?;
        let ranges = [vk::PushConstantRange::default()
            .stage_flags(vk::ShaderStageFlags::COMPUTE)
            .offset(0)
            .size(refl.push_constant_size)];
        let set_layouts = [objects.set_layout];
        let mut layout_info = vk::PipelineLayoutCreateInfo::default().set_layouts(&set_layouts);
        if refl.push_constant_size > 0 {
            layout_info = layout_info.push_constant_ranges(&ranges);
        }
        // SAFETY: valid device and layout info.
        objects.layout =
            unsafe { device.create_pipeline_layout(&layout_info, None) }.vk_ctx("vkCreatePipelineLayout")?;
        // SAFETY: words is valid SPIR-V produced by our build (or the caller's).
        objects.module =
            unsafe { device.create_shader_module(&vk::ShaderModuleCreateInfo::default().code(&words), None) }
                .map_err(|r| shader_err(format!("vkCreateShaderModule: {r}")))?;

        let entries: Vec<vk::SpecializationMapEntry> = spec
            .iter()
            .enumerate()
            .map(|(i, (id, _))| vk::SpecializationMapEntry::default().constant_id(*id).offset(4 * i as u32).size(4))
            .collect();
        let data: Vec<u8> = spec.iter().flat_map(|(_, v)| v.to_ne_bytes()).collect();
        let spec_info = vk::SpecializationInfo::default().map_entries(&entries).data(&data);
        let entry = std::ffi::CString::new(refl.entry_point.clone()).map_err(|e| shader_err(e.to_string()))?;
        let mut required = vk::PipelineShaderStageRequiredSubgroupSizeCreateInfo::default()
            .required_subgroup_size(ctx.info().subgroup_size);
        let mut stage = vk::PipelineShaderStageCreateInfo::default()
            .stage(vk::ShaderStageFlags::COMPUTE)
            .module(objects.module)
            .name(&entry)
            .specialization_info(&spec_info);
        // Pin only when the workgroup (spec constant 0, by convention) is whole subgroups.
        let wg_x = spec.iter().find(|(id, _)| *id == 0).map(|(_, v)| *v);
        let whole_subgroups = wg_x.is_none_or(|x| x % ctx.info().subgroup_size.max(1) == 0);
        if ctx.info().subgroup_size_pinned && whole_subgroups {
            // Kernels size shared arrays from the subgroup size: pin it, with full subgroups.
            stage = stage.flags(vk::PipelineShaderStageCreateFlags::REQUIRE_FULL_SUBGROUPS).push_next(&mut required);
        }
        let create = [vk::ComputePipelineCreateInfo::default().stage(stage).layout(objects.layout)];
        // SAFETY: all referenced objects are alive; the cache belongs to this device.
        let pipelines = unsafe { device.create_compute_pipelines(ctx.pipeline_cache, &create, None) };
        let pipeline = match pipelines {
            Ok(p) => p[0],
            Err((_, r)) => return Err(shader_err(format!("vkCreateComputePipelines: {r}"))),
        };
        // SAFETY: the module is no longer needed once the pipeline exists.
        unsafe { device.destroy_shader_module(objects.module, None) };
        objects.module = vk::ShaderModule::null();
        let (set_layout, layout) = (objects.set_layout, objects.layout);
        std::mem::forget(objects);
        ctx.check_validation().map_err(|e| shader_err(e.to_string()))?;
        Ok(Self {
            ctx: ctx.clone(),
            name: name.to_string(),
            pipeline,
            layout,
            set_layout,
            bindings: refl.bindings,
            push_constant_size: refl.push_constant_size,
        })
    }

    /// Builds the embedded pass `name` (a `glsl/<name>.comp`).
    pub fn embedded(ctx: &Arc<Context>, name: &str, spec: &[(u32, u32)]) -> Result<Self> {
        let spirv = crate::shaders::ALL
            .iter()
            .find(|(n, _)| *n == name)
            .map(|(_, s)| *s)
            .ok_or_else(|| Error::Shader { name: name.to_string(), reason: "no such embedded shader".into() })?;
        Self::new(ctx, name, spirv, spec)
    }

    pub fn name(&self) -> &str {
        &self.name
    }
    /// The bindings the SPIR-V actually uses (the optimiser drops unused ones).
    pub fn bindings(&self) -> &[BindingInfo] {
        &self.bindings
    }
    /// How many buffers a dispatch takes: one per binding slot 0..=highest used binding.
    pub fn binding_slots(&self) -> usize {
        self.bindings.last().map_or(0, |b| b.binding as usize + 1)
    }
    pub fn push_constant_size(&self) -> u32 {
        self.push_constant_size
    }
    pub fn context(&self) -> &Arc<Context> {
        &self.ctx
    }
}

impl Drop for ComputePipeline {
    fn drop(&mut self) {
        // SAFETY: recorders borrow pipelines and wait for their work before they drop.
        unsafe {
            self.ctx.device.destroy_pipeline(self.pipeline, None);
            self.ctx.device.destroy_pipeline_layout(self.layout, None);
            self.ctx.device.destroy_descriptor_set_layout(self.set_layout, None);
        }
    }
}

/// Owns the half-built objects during `ComputePipeline::new`, destroying them on error.
#[derive(Default)]
struct PipelineObjects {
    device: Option<ash::Device>,
    set_layout: vk::DescriptorSetLayout,
    layout: vk::PipelineLayout,
    module: vk::ShaderModule,
}

impl Drop for PipelineObjects {
    fn drop(&mut self) {
        if let Some(d) = &self.device {
            // SAFETY: objects are unused (creation failed); null handles are ignored.
            unsafe {
                d.destroy_shader_module(self.module, None);
                d.destroy_pipeline_layout(self.layout, None);
                d.destroy_descriptor_set_layout(self.set_layout, None);
            }
        }
    }
}
