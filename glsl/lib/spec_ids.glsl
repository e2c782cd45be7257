// lib/spec_ids.glsl: the specialisation-constant ids of every pass, one id per meaning (a pass
// declares the ones it has: `layout(constant_id = SPEC_BATCH) const uint BATCH = 256;`). The
// one definition: build.rs turns every `#define SPEC_NAME N` below into
// `vksplat::shaders::spec::NAME`, which the host uses to build the specialisation map.
#ifndef VKSPLAT_SPEC_IDS_GLSL
#define VKSPLAT_SPEC_IDS_GLSL

#define SPEC_WORKGROUP 0      // workgroup size x (local_size_x_id): every pass
#define SPEC_PIXELS 1         // pixels per invocation (blends, blend backwards, surface_loss)
#define SPEC_CHANNELS 2       // blended feature channels (forward blends)
#define SPEC_BATCH 3          // splats staged in shared memory per batch (blends, blend backwards)
#define SPEC_BOUNDS 4         // 1: alpha-box slot walks (blends, blend backwards)
#define SPEC_SPR 5            // pixel slots per tile row of the slot walks
#define SPEC_DETERMINISTIC 6  // 1: per-intersection partials, no atomics (blend backward _cas)
#define SPEC_PART_SIZE 7      // floats of the deterministic partials in shared memory
#define SPEC_RECORD_LEN 8     // floats per gradient record (backward_reduce, sh_backward)
#define SPEC_ITEMS 9          // elements per invocation (scan, radix sort)
#define SPEC_MAX_SUBGROUPS 10 // most subgroups a workgroup can have (shared-memory sizing)
#define SPEC_MLP_LAYERS 11    // layers of a per-row MLP (lib/mlp.glsl)
#define SPEC_MLP_D0 12        // its widths: input, then each layer's output
#define SPEC_MLP_D1 13
#define SPEC_MLP_D2 14
#define SPEC_MLP_D3 15
#define SPEC_MLP_D4 16
#define SPEC_MLP_SHARED 17    // floats of an MLP's parameters held in shared memory (mlp_forward_shared)

#endif
