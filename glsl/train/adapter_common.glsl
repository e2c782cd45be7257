// train/adapter_common.glsl: what the adapter passes share (after their push constants).
#ifndef VKSPLAT_ADAPTER_COMMON_GLSL
#define VKSPLAT_ADAPTER_COMMON_GLSL

// Outputs of the adapter's network: position 3, log-scale 3, rotation 4, opacity 1, colour 3.
const uint ADAPTER_OUT = 14u;

// The residual's scale of output k (pc.scale: position, log-scale, rotation, opacity, colour).
float adapter_scale(uint k) {
    return k < 3u ? pc.scale[0] : k < 6u ? pc.scale[1] : k < 10u ? pc.scale[2] : k < 11u ? pc.scale[3] : pc.scale[4];
}

#endif
