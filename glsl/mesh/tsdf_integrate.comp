#version 460
// tsdf_integrate: fuses one depth frame into one chunk of the TSDF volume (Open3D
// ScalableTSDFVolume semantics; reference: src/reference/tsdf.rs).
// Reads: the view (an affine map from voxel index to camera space, intrinsics, image size,
// depth_trunc, sdf_trunc, min_alpha), the frame's depth, rgb and alpha images.
// Reads and writes: the chunk's tsdf_weight (vec2 per voxel: normalised TSDF, observations) and
// color (3 floats per voxel), running averages with weight 1 per observation.
// Shape: voxels are independent, so there are no atomics, no shared memory and no barriers: an
// invocation projects a voxel centre, reads one pixel (nearest, pixel centres at +0.5) and
// updates that voxel. Each invocation does `per_invocation` voxels, a workgroup a contiguous
// block of workgroup size × per_invocation, invocation t the voxels t, t + wg, ... (coalesced on
// GPUs; on lavapipe it cuts the per-workgroup overhead, which dominated with one voxel each).
// The host splits the volume into chunks of z slices (push constant z0) so each buffer stays
// within maxStorageBufferRange.
#include "lib/common.glsl"

layout(local_size_x_id = SPEC_WORKGROUP) in;
layout(std430, set = 0, binding = 0) readonly buffer View {
    vec4 rows[3];      // camera = rows · (i, j, k, 1): voxel_size·R and R·origin + t, per row
    vec4 intrinsics;   // fx, fy, cx, cy
    uvec2 size;        // width, height
    float depth_trunc;
    float sdf_trunc;
    float min_alpha;
    float pad0;
    float pad1;
    float pad2;
} view;
layout(std430, set = 0, binding = 1) readonly buffer Depth { float depth[]; };
layout(std430, set = 0, binding = 2) readonly buffer Rgb { float rgb[]; };
layout(std430, set = 0, binding = 3) readonly buffer Alpha { float alpha[]; };
layout(std430, set = 0, binding = 4) buffer TsdfWeight { vec2 tsdf_weight[]; };
layout(std430, set = 0, binding = 5) buffer Color { float color[]; };
layout(push_constant) uniform Push {
    uint nx;
    uint ny;
    uint z0;  // first z slice of this chunk
    uint n;   // voxels in this chunk
    uint per_invocation;
} pc;

bool is_finite(float x) { return abs(x) <= 3.4028234663852886e38; }

void fuse_voxel(uint l) {
    uint i = l % pc.nx;
    uint rest = l / pc.nx;
    uint j = rest % pc.ny;
    uint k = rest / pc.ny + pc.z0;
    vec4 g = vec4(float(i), float(j), float(k), 1.0);
    float z = dot(view.rows[2], g);
    if (!(z > 0.0)) return;
    float x = dot(view.rows[0], g);
    float y = dot(view.rows[1], g);
    float u = view.intrinsics.x * (x / z) + view.intrinsics.z;
    float v = view.intrinsics.y * (y / z) + view.intrinsics.w;
    if (!(u >= 0.0 && v >= 0.0 && u < float(view.size.x) && v < float(view.size.y))) return;
    uint px = min(uint(u), view.size.x - 1u);
    uint py = min(uint(v), view.size.y - 1u);
    uint p = py * view.size.x + px;
    float d = depth[p];
    if (!(d > 0.0 && d <= view.depth_trunc)) return;  // also rejects NaN
    if (!(alpha[p] >= view.min_alpha)) return;
    vec3 c = vec3(rgb[3u * p], rgb[3u * p + 1u], rgb[3u * p + 2u]);
    if (!(is_finite(c.r) && is_finite(c.g) && is_finite(c.b))) return;
    float sdf = d - z;  // projective distance along the camera z
    if (sdf < -view.sdf_trunc) return;
    float t = min(sdf / view.sdf_trunc, 1.0);
    vec2 tw = tsdf_weight[l];
    float w1 = tw.y + 1.0;
    tsdf_weight[l] = vec2((tw.x * tw.y + t) / w1, w1);
    for (uint q = 0u; q < 3u; q++) {
        color[3u * l + q] = (color[3u * l + q] * tw.y + c[q]) / w1;
    }
}

void main() {
    uint base = flat_workgroup_id() * gl_WorkGroupSize.x * pc.per_invocation + gl_LocalInvocationID.x;
    for (uint m = 0u; m < pc.per_invocation; m++) {
        uint l = base + m * gl_WorkGroupSize.x;
        if (l >= pc.n) return;
        fuse_voxel(l);
    }
}
