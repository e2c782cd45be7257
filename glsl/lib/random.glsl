// random.glsl: counter-based randomness for passes that must be deterministic for a seed
// (densification's split samples, MCMC's multinomial draws and position noise): a PCG-style
// integer hash (Jarzynski & Olano 2020, one step), uniforms derived from it, and normals by
// Box-Muller. src/train/mcmc.rs mirrors hash_u32 on the host for its exact tests.
#ifndef VKSPLAT_RANDOM_GLSL
#define VKSPLAT_RANDOM_GLSL

uint hash_u32(uint v) {
    uint state = v * 747796405u + 2891336453u;
    uint word = ((state >> ((state >> 28u) + 4u)) ^ state) * 277803737u;
    return (word >> 22u) ^ word;
}

// Uniform in (0, 1]: never 0, so log() is finite.
float uniform01(uint key) {
    return (float(hash_u32(key) >> 8) + 1.0) * (1.0 / 16777216.0);
}

// Three independent standard normals for `key` (Box-Muller on the uniforms of key .. key+3).
vec3 normal3(uint key) {
    float u1 = uniform01(key), u2 = uniform01(key + 1u), u3 = uniform01(key + 2u), u4 = uniform01(key + 3u);
    const float TAU = 6.28318530718;
    float r1 = sqrt(-2.0 * log(u1)), r2 = sqrt(-2.0 * log(u3));
    return vec3(r1 * cos(TAU * u2), r1 * sin(TAU * u2), r2 * cos(TAU * u4));
}

#endif
