// compensated.glsl: error-free transformations and the compensated dot product the projection
// passes (project, project_2dgs) use for the camera-space centre, plus a stable sigmoid.
// See project.comp's header for why the depth needs them.
#ifndef VKSPLAT_COMPENSATED_GLSL
#define VKSPLAT_COMPENSATED_GLSL

// Error-free transformation a + b = s + e (Knuth's TwoSum). `precise` (SPIR-V NoContraction)
// keeps every rounding where it is written; SPIR-V never allows reassociation.
float two_sum(float a, float b, out float e) {
    precise float s = a + b;
    precise float bv = s - a;
    precise float av = s - bv;
    precise float err = (a - av) + (b - bv);
    e = err;
    return s;
}

// Veltkamp's split a = hi + lo, each half with at most 12 significant bits.
void split(float a, out float hi, out float lo) {
    precise float c = 4097.0 * a;
    precise float h = c - (c - a);
    precise float l = a - h;
    hi = h;
    lo = l;
}

// Error-free transformation a * b = p + e (Dekker's TwoProduct), without fma on purpose:
// lavapipe lowers fma to a multiply and an add, which would make e zero. Factors above 1e30
// (where the split could overflow) keep e = 0: such Gaussians are culled or far outside any
// view anyway.
float two_prod(float a, float b, out float e) {
    precise float p = a * b;
    float err = 0.0;
    if (abs(a) < 1e30 && abs(b) < 1e30) {
        float ah, al, bh, bl;
        split(a, ah, al);
        split(b, bh, bl);
        precise float x = ((ah * bh - p) + ah * bl + al * bh) + al * bl;
        err = x;
    }
    e = err;
    return p;
}

// t + dot(r, m) as (rounded sum, residual), as accurate as if computed in twice the working
// precision (Ogita, Rump and Oishi's Dot2).
vec2 dot2(vec3 r, float t, vec3 m) {
    precise float s = t;
    precise float c = 0.0;
    for (int j = 0; j < 3; ++j) {
        float prod_err;
        const float prod = two_prod(r[j], m[j], prod_err);
        float sum_err;
        s = two_sum(s, prod, sum_err);
        c += sum_err + prod_err;
    }
    float lo;
    const float hi = two_sum(s, c, lo);
    return vec2(hi, lo);
}

float sigmoid(float x) {
    // Stable on both sides (exp of a large positive argument would overflow).
    if (x >= 0.0) return 1.0 / (1.0 + exp(-x));
    float e = exp(x);
    return e / (1.0 + e);
}

#endif
