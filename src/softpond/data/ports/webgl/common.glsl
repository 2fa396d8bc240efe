// Helpers of every fragment shader of the WebGL port: the spec's notation (spec.md, "Notation"),
// in its order of operations. GLSL's smoothstep is undefined for e0 >= e1, which the materials
// use, and mix() may be evaluated as a (1 - t) + b t where the spec writes a + (b - a) t.

// smoothstep(e0, e1, x): t = clamp((x - e0) / (e1 - e0), 0, 1), then (t t)(3 - 2 t); a step where
// e1 - e0 is 0.
float sstep(float e0, float e1, float x) {
    float span = e1 - e0;
    if (span == 0.0) return x >= e0 ? 1.0 : 0.0;
    float t = clamp((x - e0) / span, 0.0, 1.0);
    return (t * t) * (3.0 - 2.0 * t);
}

vec3 lerp3(vec3 a, vec3 b, float t) { return a + (b - a) * t; }

// dot(a, b) = (a.x b.x + a.y b.y) + a.z b.z
float dot3(vec3 a, vec3 b) { return (a.x * b.x + a.y * b.y) + a.z * b.z; }

// normalize20 / normalize30: v / max(sqrt(dot(v, v)), floor), one division per component.
vec3 normalize_eps(vec3 v, float floor_) { return v / max(sqrt(dot3(v, v)), floor_); }

// pow(x, p) for x >= 0 as HLSL has it: pow(x, 0) = 1, pow(0, p) = 0 for p > 0 (GLSL leaves
// pow(0, p <= 0) undefined).
float spec_pow(float x, float p) {
    if (p == 0.0) return 1.0;
    return x == 0.0 ? 0.0 : pow(x, p);
}

#ifdef CLIP_DISCARD
// Without WEBGL_clip_cull_distance: the plane's distance, interpolated from the vertices, is the
// plane's own value at the pixel centre; a fragment on the removed side is dropped.
in float v_clip_distance;
void clip_test() { if (v_clip_distance < 0.0) discard; }
#else
void clip_test() {}
#endif
