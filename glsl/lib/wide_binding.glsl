// lib/wide_binding.glsl: the binding of the wide variants' address table (lib/wide.glsl), one
// past the last binding a pass may have (vk::MAX_BINDINGS), so it never meets a pass's own.
#ifndef VKSPLAT_WIDE_BINDING_GLSL
#define VKSPLAT_WIDE_BINDING_GLSL
#define WIDE_ADDRESS_BINDING 24 // binding of the WideAddresses table in a wide variant
#endif
