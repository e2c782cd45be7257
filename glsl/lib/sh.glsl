// lib/sh.glsl: the real spherical-harmonics basis constants (Inria's computeColorFromSH, in
// reference::sh's order) shared by render/sh_color.comp and backward/sh_backward.comp.
#ifndef VKSPLAT_SH_GLSL
#define VKSPLAT_SH_GLSL

const float SH_C0 = 0.28209479177387814;
const float SH_C1 = 0.4886025119029199;
const float SH_C2[5] = float[5](1.0925484305920792, -1.0925484305920792, 0.31539156525252005,
                                -1.0925484305920792, 0.5462742152960396);
const float SH_C3[7] = float[7](-0.5900435899266435, 2.890611442640554, -0.4570457994644658,
                                0.3731763325901154, -0.4570457994644658, 1.445305721320277,
                                -0.5900435899266435);

#endif
