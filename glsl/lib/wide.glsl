// lib/wide.glsl: buffers larger than the device's storage-buffer range, through device addresses.
//
// A pass includes this file first (it may enable extensions) and declares each buffer that may
// outgrow the range (per-Gaussian rows of many floats, per-intersection lists) as
//
//   #ifdef WIDE
//   WIDE_REF(readonly, Sh, float)
//   #define sh WIDE_AT(Sh, 2)
//   #else
//   layout(std430, set = 0, binding = 2) readonly buffer Sh { float sh[]; };
//   #endif
//
// build.rs then compiles the pass twice. The wide variant (WIDE defined) has no descriptor for
// those bindings: it reads binding i's address from wide_addresses[i], a table the recorder
// writes for each of its dispatches (src/vk/wide.rs), and indexes the same way as the narrow
// one. The recorder takes the wide variant only when a bound buffer is over the range (or the
// profile's wide_always is on), since descriptors are faster on some devices (lavapipe ~1.2x).
#ifndef VKSPLAT_WIDE_GLSL
#define VKSPLAT_WIDE_GLSL
#include "lib/wide_binding.glsl"
#ifdef WIDE
#extension GL_EXT_buffer_reference : require
#extension GL_EXT_buffer_reference_uvec2 : require
layout(std430, set = 0, binding = WIDE_ADDRESS_BINDING) restrict readonly buffer WideAddresses {
    uvec2 wide_addresses[];
};
// A pointer type `Block##Ref` to an array of T; qualifiers: readonly, writeonly or nothing.
#define WIDE_REF(qualifiers, Block, T) \
    layout(buffer_reference, std430, buffer_reference_align = 16) qualifiers buffer Block##Ref { T v[]; };
// The array of binding `binding` (declared with WIDE_REF(.., Block, ..)).
#define WIDE_AT(Block, binding) Block##Ref(wide_addresses[binding]).v
#endif
#endif
