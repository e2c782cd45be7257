#version 460
// gather_rows: out_rows[i][c] = rows[indices[i]][c] for i < n, c < row_len (f32 or u32 bits:
// the pass moves 32-bit words). Densification and pruning use it once per parameter buffer
// (and per optimizer moment) to keep, duplicate or reorder Gaussians.
// One invocation per output word; an index past the source reads as zero words.
#include "lib/wide.glsl"
#include "lib/common.glsl"

layout(local_size_x_id = SPEC_WORKGROUP) in;
#ifdef WIDE
WIDE_REF(readonly, Rows, uint)
#define rows WIDE_AT(Rows, 0)
#else
layout(std430, set = 0, binding = 0) readonly buffer Rows { uint rows[]; };
#endif
layout(std430, set = 0, binding = 1) readonly buffer Indices { uint indices[]; };
#ifdef WIDE
WIDE_REF(writeonly, OutRows, uint)
#define out_rows WIDE_AT(OutRows, 2)
#else
layout(std430, set = 0, binding = 2) writeonly buffer OutRows { uint out_rows[]; };
#endif
layout(push_constant) uniform Push {
    uint n;
    uint row_len;
    uint src_rows;
} pc;

void main() {
    uint w = flat_workgroup_id() * gl_WorkGroupSize.x + gl_LocalInvocationID.x;
    if (w >= pc.n * pc.row_len) return;
    uint i = w / pc.row_len;
    uint c = w - i * pc.row_len;
    uint j = indices[i];
    out_rows[w] = j < pc.src_rows ? rows[j * pc.row_len + c] : 0u;
}
