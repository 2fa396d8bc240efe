// Helpers shared by every shader of the GL port: softpond's formulas, in its order of operations.
// (GLSL's smoothstep is undefined for edge0 >= edge1, which softpond's materials use, and mix()
// may be evaluated as a*(1-t) + b*t: softpond writes a + (b - a)*t.)

float sstep(float e0, float e1, float x) {
    float t = clamp((x - e0) / (e1 - e0), 0.0, 1.0);
    return t * t * (3.0 - 2.0 * t);
}

vec3 lerp3(vec3 a, vec3 b, float t) { return a + (b - a) * t; }

float dot3(vec3 a, vec3 b) { return (a.x * b.x + a.y * b.y) + a.z * b.z; }

// softpond's normalize: v / max(|v|, eps), with a correctly rounded sqrt and division.
vec3 normalize_eps(vec3 v, float eps) { return v / max(sqrt(dot3(v, v)), eps); }
