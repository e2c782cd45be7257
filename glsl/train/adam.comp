#version 460
// adam: one Adam step over a flat parameter array (one dispatch per parameter buffer, each
// with its own learning rate; params, grads and both moments share the SoA layout, so the
// optimizer never needs to know what a parameter means). Rows of row_len values may give
// their first head_len values another rate, lr_head: the SH buffer [gaussian][coeff][rgb]
// holds the DC terms (rate 2.5e-3) and the rest (rate / 20) interleaved.
// Reads  params, grads, exp_avg (m), exp_avg_sq (v) [0..n).
// Writes params, exp_avg, exp_avg_sq in place; grads are left for the caller to zero.
// Bias correction as torch.optim.Adam: step_size = lr / (1 - beta1^t),
//   p -= step_size * m / (sqrt(v) / sqrt(1 - beta2^t) + eps). A non-finite gradient element is
// skipped (parameter and moments unchanged) so one bad pixel cannot poison the scene.
#include "lib/wide.glsl"
#include "lib/common.glsl"

layout(local_size_x_id = SPEC_WORKGROUP) in;
#ifdef WIDE
WIDE_REF(, Params, float)
#define params WIDE_AT(Params, 0)
#else
layout(std430, set = 0, binding = 0) buffer Params { float params[]; };
#endif
#ifdef WIDE
WIDE_REF(readonly, Grads, float)
#define grads WIDE_AT(Grads, 1)
#else
layout(std430, set = 0, binding = 1) readonly buffer Grads { float grads[]; };
#endif
#ifdef WIDE
WIDE_REF(, ExpAvg, float)
#define exp_avg WIDE_AT(ExpAvg, 2)
#else
layout(std430, set = 0, binding = 2) buffer ExpAvg { float exp_avg[]; };
#endif
#ifdef WIDE
WIDE_REF(, ExpAvgSq, float)
#define exp_avg_sq WIDE_AT(ExpAvgSq, 3)
#else
layout(std430, set = 0, binding = 3) buffer ExpAvgSq { float exp_avg_sq[]; };
#endif
// Nonzero: skip the step (the training step's gate, glsl/train/step_gate.comp: its frame overflowed
// the intersection capacity or its loss is not finite, so the step is rerun or refused).
layout(std430, set = 0, binding = 4) readonly buffer StepGate { uint step_gate; };
layout(push_constant) uniform Push {
    uint n;
    float lr;
    float beta1;
    float beta2;
    float eps;
    float bias_correction1; // 1 - beta1^t
    float bias_correction2_sqrt; // sqrt(1 - beta2^t)
    uint row_len;  // 1 = one rate for everything
    uint head_len; // values at the start of each row that use lr_head
    float lr_head;
} pc;

void main() {
    uint i = flat_workgroup_id() * gl_WorkGroupSize.x + gl_LocalInvocationID.x;
    if (i >= pc.n || step_gate != 0u) return;
    float g = grads[i];
    if (!finite1(g)) return;
    float m = pc.beta1 * exp_avg[i] + (1.0 - pc.beta1) * g;
    float v = pc.beta2 * exp_avg_sq[i] + (1.0 - pc.beta2) * g * g;
    exp_avg[i] = m;
    exp_avg_sq[i] = v;
    float denom = sqrt(v) / pc.bias_correction2_sqrt + pc.eps;
    float lr = (i % pc.row_len) < pc.head_len ? pc.lr_head : pc.lr;
    params[i] -= (lr / pc.bias_correction1) * m / denom;
}
