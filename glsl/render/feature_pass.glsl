// render/feature_pass.glsl: what the feature blends (blend_features.comp, blend_2dgs_features.comp)
// add to their splat kind's blend: the bindings of one chunk of feature channels and its staging
// and output. The including blend declares bindings 0 .. FEATURE_BINDING - 1 (its splat data)
// and defines FEATURE_BINDING.
// Reads  features[N * total_channels] (per splat, row-major: channel c of splat g at
//        g * total_channels + c), feature_background[total_channels].
// Writes out_features[total_channels * P], channel-major (channel c of pixel idx at c * P + idx):
//        for the chunk's channels c0 .. c0 + CHANNELS - 1 (those below total_channels) the blend
//        sum(f w) + T_final * background[c]. Channels past total_channels are staged as 0 and
//        not written, so the last chunk may be partial.
// One pass per chunk of CHANNELS channels (push constant channel_offset = c0), all over the same
// sorted intersections: the chunk bounds the per-invocation accumulators (PIXELS * CHANNELS
// floats) and the staged features (BATCH * CHANNELS floats of shared memory) on every device.
#ifndef VKSPLAT_FEATURE_PASS_GLSL
#define VKSPLAT_FEATURE_PASS_GLSL
#include "lib/wide.glsl"

#ifdef WIDE
WIDE_REF(readonly, Features, float)
#define features WIDE_AT(Features, FEATURE_BINDING)
#else
layout(std430, set = 0, binding = FEATURE_BINDING) readonly buffer Features { float features[]; };
#endif
layout(std430, set = 0, binding = FEATURE_BINDING + 1) readonly buffer FeatureBackground {
    float feature_background[];
};
layout(std430, set = 0, binding = FEATURE_BINDING + 2) writeonly buffer OutFeatures { float out_features[]; };
layout(push_constant) uniform FeaturePush {
    uint total_channels;
    uint channel_offset;
} fpc;

#define FEATURE_STAGE(l, g) \
    for (uint c = 0; c < CHANNELS; ++c) { \
        const uint ch = fpc.channel_offset + c; \
        s_features[l * CHANNELS + c] = ch < fpc.total_channels ? features[g * fpc.total_channels + ch] : 0.0; \
    }

#define BLEND_WRITE_ALL(k, idx) \
    for (uint c = 0; c < CHANNELS; ++c) { \
        const uint ch = fpc.channel_offset + c; \
        if (ch < fpc.total_channels) { \
            out_features[ch * (width * height) + idx] = acc[k * CHANNELS + c] + T[k] * feature_background[ch]; \
        } \
    }

#endif
