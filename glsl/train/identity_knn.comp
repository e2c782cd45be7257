#version 460
// identity_knn: the k nearest neighbours by centre for Gaussian Grouping's 3D identity
// consistency term (semantics: src/reference/identity_consistency.rs, knn).
// Reads  means[3 g + i] (the scene's centres, [N x 3]), candidates[m] (the sampled Gaussians,
//        at most 200,000), queries[q] (the sampled queries, Gaussian ids, each a candidate).
// Writes neighbours[q * k + j] (the Gaussian id of the j-th nearest candidate of query q,
//        nearest first; 0xffffffff where fewer than k candidates are finite), and keeps the
//        running list in dist2[q * k + j] (squared distance, f32) and pos[q * k + j] (the
//        candidate's position) between dispatches.
// Shape: brute force, one invocation per query scanning every candidate in order with a
// private top-k list sorted by (squared distance, candidate position): 1,000 x 200,000
// distance evaluations per step, a fraction of a millisecond on a discrete GPU and no build
// step (a grid would need a sort of the candidates first). Ties go to the smaller candidate
// position (the displaced entries compare lexicographically; a new candidate, whose position
// is larger than every listed one, enters only when strictly nearer). The list is walked in
// loops of constant bound MAX_K (no dynamic index steps through the private arrays), and the
// walk only runs when a candidate beats the current k-th distance, which is rare after the
// first few hundred candidates. The candidates go in ranges [begin, end) of at most 32,768,
// one dispatch each, the list carried in dist2/pos: llvmpipe (lavapipe) stops any loop of a
// shader invocation after 65,535 iterations in all (its loop limiter), so one loop over
// 200,000 candidates silently ended at 65,535. A NaN or Inf centre never compares nearer, so it is never a
// neighbour (the host errors on a query left with fewer than k neighbours).
#include "lib/wide.glsl"
#include "lib/common.glsl"

layout(local_size_x_id = SPEC_WORKGROUP) in;
const uint MAX_K = 16;
#ifdef WIDE
WIDE_REF(readonly, Means, float)
#define means WIDE_AT(Means, 0)
#else
layout(std430, set = 0, binding = 0) readonly buffer Means { float means[]; };
#endif
layout(std430, set = 0, binding = 1) readonly buffer Candidates { uint candidates[]; };
layout(std430, set = 0, binding = 2) readonly buffer Queries { uint queries[]; };
layout(std430, set = 0, binding = 3) writeonly buffer Neighbours { uint neighbours[]; };
layout(std430, set = 0, binding = 4) buffer Dist2 { float dist2[]; };
layout(std430, set = 0, binding = 5) buffer Pos { uint pos[]; };

layout(push_constant) uniform Push {
    uint num_queries;
    uint num_candidates;
    uint k;
    uint begin;
    uint end;
} pc;

void main() {
    const uint q = flat_workgroup_id() * gl_WorkGroupSize.x + gl_LocalInvocationID.x;
    if (q >= pc.num_queries) return;
    const uint g = queries[q];
    const vec3 c = vec3(means[3 * g], means[3 * g + 1], means[3 * g + 2]);
    const float INF = uintBitsToFloat(0x7f800000u);
    float bd[MAX_K];
    uint bp[MAX_K];
    float worst = INF;
    for (uint j = 0; j < MAX_K; ++j) {
        const bool keep = pc.begin > 0 && j < pc.k;
        bd[j] = keep ? dist2[q * pc.k + j] : INF;
        bp[j] = keep ? pos[q * pc.k + j] : 0xffffffffu;
        if (j + 1 == pc.k) worst = bd[j];
    }
    for (uint m = pc.begin; m < pc.end; ++m) {
        const uint id = candidates[m];
        const vec3 d = vec3(means[3 * id], means[3 * id + 1], means[3 * id + 2]) - c;
        const float d2 = dot(d, d);
        if (!(d2 < worst)) continue;
        float cd = d2;
        uint cp = m;
        for (uint j = 0; j < MAX_K; ++j) {
            if (j < pc.k && (cd < bd[j] || (cd == bd[j] && cp < bp[j]))) {
                const float td = bd[j];
                const uint tp = bp[j];
                bd[j] = cd;
                bp[j] = cp;
                cd = td;
                cp = tp;
            }
            if (j + 1 == pc.k) worst = bd[j];
        }
    }
    for (uint j = 0; j < MAX_K; ++j) {
        if (j < pc.k) {
            neighbours[q * pc.k + j] = bp[j] == 0xffffffffu ? 0xffffffffu : candidates[bp[j]];
            dist2[q * pc.k + j] = bd[j];
            pos[q * pc.k + j] = bp[j];
        }
    }
}
