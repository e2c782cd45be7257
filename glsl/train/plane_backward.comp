#version 460
// plane_backward: the feature planes' backward with float atomic adds (devices with
// shaderBufferFloat32AtomicAdd); see train/plane_backward_body.glsl.
#extension GL_EXT_shader_atomic_float : require
#define ATOMIC_FLOAT
#include "train/plane_backward_body.glsl"
