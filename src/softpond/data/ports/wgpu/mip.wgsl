// One mip step of this port's own maps (map_filter "trilinear"): softpond's box filter
// (docs/conventions.md "mips", softpond/texture/texture.py): per axis of source size n, output i
// is (s[2i] + s[2i+1]) / 2 for even n, the 3-tap ((m - i) s[2i] + m s[2i+1] + (i + 1) s[2i+2]) / n
// for odd n (m = n / 2, rounded down), a copy for n = 1. Drawn as one triangle over the level.

@group(0) @binding(0) var src: texture_2d<f32>;  // the level above, one level in the view

@vertex fn vs_full(@builtin(vertex_index) k: u32) -> @builtin(position) vec4f {
    let x = f32((k << 1u) & 2u);
    let y = f32(k & 2u);
    return vec4f(2.0 * x - 1.0, 1.0 - 2.0 * y, 0.0, 1.0);
}

struct Taps { idx: vec3i, wt: vec3f, }

fn taps(i: i32, n: i32) -> Taps {
    var t: Taps;
    if (n == 1) { t.idx = vec3i(0); t.wt = vec3f(1.0, 0.0, 0.0); return t; }
    if (n % 2 == 0) { t.idx = vec3i(2 * i, 2 * i + 1, 2 * i + 1); t.wt = vec3f(0.5, 0.5, 0.0); return t; }
    let m = n / 2;
    let fn_ = f32(n);
    t.idx = vec3i(2 * i, 2 * i + 1, 2 * i + 2);
    t.wt = vec3f(f32(m - i) / fn_, f32(m) / fn_, f32(i + 1) / fn_);
    return t;
}

@fragment fn fs_mip(@builtin(position) p: vec4f) -> @location(0) vec4f {
    let size = vec2i(textureDimensions(src, 0));
    let x = taps(i32(p.x), size.x);
    let y = taps(i32(p.y), size.y);
    var acc = vec4f(0.0);
    for (var ty = 0; ty < 3; ty++) {
        var row = vec4f(0.0);
        for (var tx = 0; tx < 3; tx++) {
            row += x.wt[tx] * textureLoad(src, vec2i(x.idx[tx], y.idx[ty]), 0);
        }
        acc += y.wt[ty] * row;
    }
    return acc;
}
