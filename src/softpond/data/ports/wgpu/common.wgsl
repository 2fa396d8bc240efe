// Shared by every shader of the WebGPU port: the pass uniforms, the vertex transform and
// softpond's helpers, written from the kit's conventions (its README.md and docs/conventions.md).
//
// Lines between `// @if NAME`, `// @else` and `// @endif` are kept or dropped by render.py
// (WGSL has no preprocessor). Names: CLIP_HW (the adapter's `clip-distances` feature),
// CLIP_DISCARD (no such feature: discard on the interpolated plane distance), GL_Z (a kit
// with clip_z "gl").

struct Pass {
    world_to_clip: mat4x4f,  // the kit's row-vector M, row by row: WGSL's columns are M's rows
    clip_plane: vec4f,       // (a, b, c, d) in the kit's clip space; (0, 0, 0, 1) for none
    size: vec4f,             // target width, height, 1/output width, 1/output height
}
@group(0) @binding(0) var<uniform> pass_u: Pass;

// clip = [p, 1] . M. Uploaded row by row, the column-major mat4x4f holds transpose(M), and
// transpose(M) * p is the same row-vector product.
fn to_clip(p: vec3f) -> vec4f { return pass_u.world_to_clip * vec4f(p, 1.0); }

// The kit's clip position -> WebGPU's. x, y: WebGPU's NDC has y up and its framebuffer origin
// top-left, as D3D's: unchanged. z: WebGPU clips 0 <= z <= w like D3D, so a "d3d" kit is
// unchanged and a "gl" kit (-w..w) is mapped by z' = 0.5 (z + w): window depth
// z'/w = 0.5 z/w + 0.5, the kit's own.
fn to_position(c: vec4f) -> vec4f {
    // @if GL_Z
    return vec4f(c.x, c.y, 0.5 * (c.z + c.w), c.w);
    // @else
    return c;
    // @endif
}

// The plane's distance in the kit's clip space, before the z remap (where the plane lives).
fn plane_distance(c: vec4f) -> f32 {
    let q = pass_u.clip_plane;
    return ((q.x * c.x + q.y * c.y) + q.z * c.z) + q.w * c.w;
}

fn dot3(a: vec3f, b: vec3f) -> f32 { return (a.x * b.x + a.y * b.y) + a.z * b.z; }

// softpond's normalize: v / max(|v|, eps) (docs/conventions.md, materials and water shader).
fn normalize_eps(v: vec3f, eps: f32) -> vec3f { return v / max(sqrt(dot3(v, v)), eps); }

// smoothstep as softpond defines it, also for e0 > e1 (WGSL's is undefined there) and as a
// step where float32 cannot tell the edges apart.
fn sstep(e0: f32, e1: f32, x: f32) -> f32 {
    if (e1 - e0 == 0.0) { return select(0.0, 1.0, x >= e0); }
    let t = clamp((x - e0) / (e1 - e0), 0.0, 1.0);
    return t * t * (3.0 - 2.0 * t);
}

// a + (b - a) t, softpond's lerp (WGSL's mix may be evaluated as a (1 - t) + b t).
fn lerp3(a: vec3f, b: vec3f, t: f32) -> vec3f { return a + (b - a) * t; }

// The LOD of spec.md ("Samplers"), computed here and sampled with textureSampleLevel:
// textureSample lets the implementation approximate the footprint (anywhere between the largest
// partial derivative and their sum) and round the level, so the hardware's LOD differs from the
// spec's by fractions of a level. lambda = log2(max(|(du/dx W, dv/dx H)|, |(du/dy W, dv/dy H)|))
// + bias, W and H those of level 0 (`size`); a zero footprint reads level 0 (whatever the bias).
fn spec_lod(size: vec2f, duv_dx: vec2f, duv_dy: vec2f, bias: f32) -> f32 {
    let a = duv_dx * size;
    let b = duv_dy * size;
    let rho2 = max(a.x * a.x + a.y * a.y, b.x * b.x + b.y * b.y);
    if (rho2 > 0.0) { return 0.5 * log2(rho2) + bias; }
    return -1000.0;
}
