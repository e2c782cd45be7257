//! `ComputePipeline`: a compute pass built from SPIR-V (embedded: a [`Shader`] of
//! [`crate::shaders`]). Its descriptor-set layout and push-constant range come from reflecting
//! that SPIR-V ([`super::reflect`]), so bindings are written once, in the GLSL; a
//! [`Pass`](super::Pass) adds the check of those bindings against a named bindings struct.
//! Specialisation constants set workgroup and subgroup sizes.

use std::sync::Arc;

use ash::vk;

use super::reflect::{check_spirv_structure, reflect, BindingInfo};
use super::Context;
use crate::error::{Error, Result, VkResultExt};
use crate::shaders::{spec, Shader};

pub struct ComputePipeline {
    ctx: Arc<Context>,
    name: String,
    pub(crate) pipeline: vk::Pipeline,
    pub(crate) layout: vk::PipelineLayout,
    pub(crate) set_layout: vk::DescriptorSetLayout,
    /// The bindings the pass's buffers go to (without a wide variant's address table).
    bindings: Vec<BindingInfo>,
    push_constant_size: u32,
    /// A wide variant: binding `WIDE_ADDRESS_BINDING` holds the addresses of the buffers it
    /// has no descriptor for ([`super::wide`]).
    wide: bool,
}

impl ComputePipeline {
    /// Builds a pipeline from SPIR-V bytes. `spec` sets specialisation constants by id
    /// (u32 values; ids in [`crate::shaders::spec`]: `spec::WORKGROUP` is the workgroup size,
    /// `local_size_x_id = SPEC_WORKGROUP`).
    pub fn new(ctx: &Arc<Context>, name: &str, spirv: &[u8], spec: &[(u32, u32)]) -> Result<Self> {
        ctx.register_validation_thread();
        let shader_err = |reason: String| Error::Shader { name: name.to_string(), reason };
        if !spirv.len().is_multiple_of(4) || spirv.len() < 20 {
            return Err(shader_err(format!("SPIR-V of {} bytes is not a whole module", spirv.len())));
        }
        let words = ash::util::read_spv(&mut std::io::Cursor::new(spirv)).map_err(|e| shader_err(format!("{e}")))?;
        check_spirv_structure(name, spirv)?;
        let mut refl = reflect(name, spirv)?;
        // A wide variant's address table (lib/wide.glsl) is the recorder's to bind, not the pass's.
        let table = refl.bindings.iter().position(super::wide::is_address_table);
        let wide_table = table.map(|i| refl.bindings.remove(i));
        if refl.push_constant_size > ctx.info().max_push_constants {
            return Err(shader_err(format!(
                "push constants of {} bytes exceed the device's {}",
                refl.push_constant_size,
                ctx.info().max_push_constants
            )));
        }
        if let Some(last) = refl.bindings.last().filter(|b| b.binding >= super::MAX_BINDINGS) {
            return Err(shader_err(format!(
                "binding {} is past the {} bindings a pass may have",
                last.binding,
                super::MAX_BINDINGS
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
            .chain(&wide_table)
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
        // Pin only when the workgroup is whole subgroups.
        let wg_x = spec.iter().find(|(id, _)| *id == spec::WORKGROUP).map(|(_, v)| *v);
        let whole_subgroups = wg_x.is_none_or(|x| x % ctx.info().subgroup_size.max(1) == 0);
        if ctx.info().subgroup_size_pinned && whole_subgroups {
            // Kernels size shared arrays from the subgroup size: pin it, with full subgroups.
            stage = stage.flags(vk::PipelineShaderStageCreateFlags::REQUIRE_FULL_SUBGROUPS).push_next(&mut required);
        }
        let create = [vk::ComputePipelineCreateInfo::default().stage(stage).layout(objects.layout)];
        let started = std::time::Instant::now();
        // SAFETY: all referenced objects are alive; the cache belongs to this device.
        let pipelines = unsafe { device.create_compute_pipelines(ctx.pipeline_cache, &create, None) };
        if ctx.log_pipelines {
            eprintln!("pipeline {name} {spec:?}: {:.1} ms", started.elapsed().as_secs_f64() * 1e3);
        }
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
            wide: wide_table.is_some(),
        })
    }

    /// Builds the embedded pass `shader` (e.g. [`crate::shaders::PROJECT`]).
    pub fn embedded(ctx: &Arc<Context>, shader: Shader, spec: &[(u32, u32)]) -> Result<Self> {
        Self::new(ctx, shader.name, shader.spirv, spec)
    }

    pub fn name(&self) -> &str {
        &self.name
    }
    /// The bindings the SPIR-V actually uses (the optimiser drops unused ones).
    pub fn bindings(&self) -> &[BindingInfo] {
        &self.bindings
    }
    /// Whether this is a wide variant (buffers without a descriptor come by address).
    pub fn is_wide(&self) -> bool {
        self.wide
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
        if !self.ctx.settled() {
            return; // a timed-out submission may still run it: leak it
        }
        // SAFETY: recorders borrow pipelines and wait for their work before they drop (a
        // timed-out one is `settled` above).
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
