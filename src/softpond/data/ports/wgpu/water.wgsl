// The water shader (paper §2.3-§4) from the kit's `water` uniforms, step by step as
// softpond/shading/water.py documents it, in the main pass after the scene. The projective
// coordinates follow the paper (v down); WebGPU's texture and framebuffer origins are both
// top-left, so this port's own maps are sampled at (u, v) unchanged. Outputs 1-5 are the
// intermediate stages that `softpond compare` checks one by one.

struct Water {
    eye: vec4f,
    light_dir: vec4f,
    light_ambient: vec4f,
    light_diffuse: vec4f,
    light_spec: vec4f,
    mtrl_ambient: vec4f,
    mtrl_diffuse: vec4f,
    mtrl_spec: vec4f,
    impurity_color: vec4f,
    wave_offset0: vec2f,
    wave_offset1: vec2f,
    ripple_scale: vec2f,
    map_step: vec2f,        // trilinear maps: d(uv)/dx = (1/W, 0), d(uv)/dy = (0, 1/H), output size
    terrain_extent: vec4f,  // x0, z0, x1, z1
    tex_scale: f32,         // the kit's water.tex_scale: wave-map repeats per unit of the mesh uv
    spec_power: f32,        // water.material.spec_power
    refract_bias: f32,
    refract_power: f32,
    murk: f32,
    bias_map_scale: f32,
    depth_falloff: f32,
    distance_falloff: f32,
    height: f32,            // the water plane's height (the depth fall-off)
    lod_bias: f32,          // the wave maps' LOD bias (the kit's textures.wave_map0.lod_bias)
    // the wave maps' sampler, for WAVE_BORDER: x, y the address modes of u and v (0 wrap,
    // 1 clamp, 2 mirror, 3 border), z the filter (0 nearest, 1 bilinear, 2 trilinear), w the levels
    wave_mode: vec4f,
    wave_border: vec4f,  // their border colour (the kit's border_color)
}
@group(0) @binding(1) var<uniform> wat: Water;
@group(0) @binding(2) var wave0_t: texture_2d<f32>;
@group(0) @binding(4) var wave1_t: texture_2d<f32>;
// @if WAVE_BORDER
// @else
@group(0) @binding(3) var wave0_s: sampler;
@group(0) @binding(5) var wave1_s: sampler;
// @endif
@group(0) @binding(6) var refract_t: texture_2d<f32>;
@group(0) @binding(7) var reflect_t: texture_2d<f32>;
@group(0) @binding(8) var map_s: sampler;
// @if BIAS_MAP
@group(0) @binding(9) var bias_t: texture_2d<f32>;
@group(0) @binding(10) var bias_s: sampler;
// @endif
// @if DEPTH_FALLOFF
@group(0) @binding(11) var height_t: texture_2d<f32>;
// @endif

struct VOut {
    @builtin(position) position: vec4f,
    @location(0) world: vec3f,
    @location(1) uv: vec2f,
    @location(2) clip: vec4f,  // the kit's clip position, interpolated: the paper's projTexC = posH
}

@vertex fn vs_water(@location(0) p: vec3f, @location(1) uv: vec2f) -> VOut {
    var o: VOut;
    let c = to_clip(p);
    o.position = to_position(c);
    o.world = p;
    o.uv = uv;
    o.clip = c;
    return o;
}

struct FOut {
    @location(0) color: vec4f,        // final
    @location(1) wave_normal: vec4f,  // xyz
    @location(2) uv: vec4f,           // projected_uv.xy, perturbation.xy
    @location(3) refract: vec4f,      // refract_color.rgb, fresnel
    @location(4) reflect: vec4f,      // reflect_color.rgb, 1: the water mask
    @location(5) specular: vec4f,     // specular.rgb
}

// the demo's constant TBN, T = (1,0,0), B = (0,0,-1), N = (0,1,0): world (x, y, z) -> (x, -z, y)
fn to_tangent(v: vec3f) -> vec3f { return vec3f(v.x, -v.z, v.y); }

fn sample_map(t: texture_2d<f32>, look: vec2f) -> vec3f {
    // @if MAP_TRILINEAR
    let lod = spec_lod(vec2f(textureDimensions(t, 0)), vec2f(wat.map_step.x, 0.0), vec2f(0.0, wat.map_step.y), 0.0);
    return textureSampleLevel(t, map_s, look, lod).rgb;
    // @else
    return textureSampleLevel(t, map_s, look, 0.0).rgb;
    // @endif
}

// @if WAVE_BORDER
// The wave maps filtered here, tap by tap (spec.md, Samplers), because a WebGPU sampler has no
// border colour: each tap's index addressed per axis, and a tap that `border` puts outside the
// texture reads wat.wave_border, weighted like any texel.
fn address(i: i32, n: i32, mode: i32) -> i32 {  // the texel index, -1 for the border colour
    if (i >= 0 && i < n) { return i; }
    if (mode == 0) { return ((i % n) + n) % n; }                // wrap
    if (mode == 1) { return clamp(i, 0, n - 1); }                // clamp
    if (mode == 2) {                                             // mirror: period 2n
        let m = ((i % (2 * n)) + 2 * n) % (2 * n);
        return select(m, 2 * n - 1 - m, m >= n);
    }
    return -1;                                                   // border
}

fn wave_texel(t: texture_2d<f32>, i: i32, j: i32, level: i32, size: vec2i) -> vec3f {
    let x = address(i, size.x, i32(wat.wave_mode.x));
    let y = address(j, size.y, i32(wat.wave_mode.y));
    if (x < 0 || y < 0) { return wat.wave_border.xyz; }
    return textureLoad(t, vec2i(x, y), level).xyz;
}

// A level's size from level 0's, halved and at least 1 (the kit's mip rule): not
// textureDimensions(t, level), which lavapipe was seen to get wrong.
fn level_size(t: texture_2d<f32>, level: i32) -> vec2i {
    return max(vec2i(textureDimensions(t, 0)) >> vec2u(u32(level)), vec2i(1));
}

// One axis of the bilinear footprint: x = t n - 0.5, i0 = floor(x), a = x - i0; a wrapped axis
// drops its whole repeats first, as softpond does.
fn axis_coord(t: f32, mode: i32) -> f32 {
    if (mode == 0) { return t - floor(t); }
    return t;
}

fn wave_bilinear(t: texture_2d<f32>, uv: vec2f, level: i32) -> vec3f {
    let size = level_size(t, level);
    let x = axis_coord(uv.x, i32(wat.wave_mode.x)) * f32(size.x) - 0.5;
    let y = axis_coord(uv.y, i32(wat.wave_mode.y)) * f32(size.y) - 0.5;
    let fx = floor(x);
    let fy = floor(y);
    let a = x - fx;
    let b = y - fy;
    let i = i32(fx);
    let j = i32(fy);
    let t00 = wave_texel(t, i, j, level, size);
    let t10 = wave_texel(t, i + 1, j, level, size);
    let t01 = wave_texel(t, i, j + 1, level, size);
    let t11 = wave_texel(t, i + 1, j + 1, level, size);
    return (1.0 - b) * ((1.0 - a) * t00 + a * t10) + b * ((1.0 - a) * t01 + a * t11);
}

// nearest: texel floor(u W) of level 0; bilinear: level 0; trilinear: levels floor(lod) and
// floor(lod) + 1 blended by frac(lod), lod (bias included) clamped to [0, levels - 1].
fn wave_sample(t: texture_2d<f32>, uv: vec2f, lod: f32) -> vec3f {
    let filt = i32(wat.wave_mode.z);
    if (filt == 0) {
        let size = level_size(t, 0);
        let i = i32(floor(axis_coord(uv.x, i32(wat.wave_mode.x)) * f32(size.x)));
        let j = i32(floor(axis_coord(uv.y, i32(wat.wave_mode.y)) * f32(size.y)));
        return wave_texel(t, i, j, 0, size);
    }
    if (filt == 1) { return wave_bilinear(t, uv, 0); }
    let lam = clamp(lod, 0.0, wat.wave_mode.w - 1.0);
    let k = floor(lam);
    let f = lam - k;
    let s0 = wave_bilinear(t, uv, i32(k));
    if (f > 0.0) { return (1.0 - f) * s0 + f * wave_bilinear(t, uv, i32(k) + 1); }
    return s0;
}
// @endif

// @if DEPTH_FALLOFF
// The terrain's height at world (x, z): bilinear between the grid vertices, clamped to the
// extent (the kit's terrain_height note: texel centres on the grid vertices).
fn height_at(xz: vec2f) -> f32 {
    let n = vec2i(textureDimensions(height_t, 0));
    let e = wat.terrain_extent;
    let fx = clamp((xz.x - e.x) / (e.z - e.x) * f32(n.x - 1), 0.0, f32(n.x) - 1.0);
    let fz = clamp((xz.y - e.y) / (e.w - e.y) * f32(n.y - 1), 0.0, f32(n.y) - 1.0);
    let i = min(i32(floor(fx)), n.x - 2);
    let j = min(i32(floor(fz)), n.y - 2);
    let tx = fx - f32(i);
    let tz = fz - f32(j);
    let h00 = textureLoad(height_t, vec2i(i, j), 0).r;
    let h10 = textureLoad(height_t, vec2i(i + 1, j), 0).r;
    let h01 = textureLoad(height_t, vec2i(i, j + 1), 0).r;
    let h11 = textureLoad(height_t, vec2i(i + 1, j + 1), 0).r;
    let a = h00 + (h10 - h00) * tx;
    let b = h01 + (h11 - h01) * tx;
    return a + (b - a) * tz;
}
// @endif

@fragment fn fs_water(i: VOut) -> FOut {
    // 1-2: the two scrolling wave maps, n = 2 texel - 1, normalT = normalize(0.5 (n0 + n1))
    let wuv = i.uv * wat.tex_scale;
    // the spec's LOD from the 2x2 quad's coarse differences (common.wgsl, spec_lod), the offsets
    // being constant: one derivative of wuv serves both maps, each with its own level-0 size
    let wdx = dpdxCoarse(wuv);
    let wdy = dpdyCoarse(wuv);
    let lod0 = spec_lod(vec2f(textureDimensions(wave0_t, 0)), wdx, wdy, wat.lod_bias);
    let lod1 = spec_lod(vec2f(textureDimensions(wave1_t, 0)), wdx, wdy, wat.lod_bias);
    // @if WAVE_BORDER
    let n0 = wave_sample(wave0_t, wuv + wat.wave_offset0, lod0) * 2.0 - 1.0;
    let n1 = wave_sample(wave1_t, wuv + wat.wave_offset1, lod1) * 2.0 - 1.0;
    // @else
    let n0 = textureSampleLevel(wave0_t, wave0_s, wuv + wat.wave_offset0, lod0).rgb * 2.0 - 1.0;
    let n1 = textureSampleLevel(wave1_t, wave1_s, wuv + wat.wave_offset1, lod1).rgb * 2.0 - 1.0;
    // @endif
    let normal = normalize_eps((n0 + n1) * 0.5, 1e-30);

    let to_eye = normalize_eps(to_tangent(wat.eye.xyz - i.world), 1e-30);
    let light_vec = normalize_eps(to_tangent(-wat.light_dir.xyz), 1e-30);

    // 3: Phong specular, r = reflect(-L, n) = 2 (L.n) n - L; none where L.n <= 0
    let ln = dot3(light_vec, normal);
    let s = max(ln, 0.0);
    let r = (2.0 * ln) * normal - light_vec;
    var spec_t = pow(max(dot3(r, to_eye), 0.0), wat.spec_power);
    if (s <= 0.0) { spec_t = 0.0; }

    // 4: projective texture coordinates (§3): u = 0.5 x/w + 0.5, v = -0.5 y/w + 0.5
    let inv_w = 1.0 / i.clip.w;
    let u = 0.5 * (i.clip.x * inv_w) + 0.5;
    let v = -0.5 * (i.clip.y * inv_w) + 0.5;

    // 5: ripple perturbation, v scaled by vPerturbMod = 1 - |v|^10
    let av = abs(v);
    let v2 = av * av;
    let v8 = (v2 * v2) * (v2 * v2);
    let perturb = vec2f(normal.x * wat.ripple_scale.x, (normal.z * wat.ripple_scale.y) * (1.0 - v2 * v8));

    // 6: both maps at the same perturbed coordinates (clamp to edge)
    let look = vec2f(u, v) + perturb;
    let reflect_col = sample_map(reflect_t, look);
    var refract_col = sample_map(refract_t, look);
    let murk = wat.murk;
    if (murk > 0.0) { refract_col = (1.0 - murk) * refract_col + murk * wat.impurity_color.xyz; }

    // 7: Fresnel weight (§4), the per-pixel bias map and the falloffs
    var bias = wat.refract_bias;
    // @if BIAS_MAP
    bias = bias + wat.bias_map_scale * textureSampleLevel(bias_t, bias_s, i.uv, 0.0).r;
    // @endif
    var wt = clamp(bias + pow(max(dot3(to_eye, normal), 0.0), wat.refract_power), 0.0, 1.0);
    // @if DEPTH_FALLOFF
    wt = wt / (1.0 + wat.depth_falloff * max(wat.height - height_at(i.world.xz), 0.0));
    // @endif
    if (wat.distance_falloff > 0.0) {
        let d = wat.eye.xyz - i.world;
        wt = wt / (1.0 + wat.distance_falloff * sqrt(dot3(d, d)));
    }

    // 8: lerp as (1 - w) a + w b, the material and the light
    let col = (1.0 - wt) * reflect_col + wt * refract_col;
    let specular = spec_t * (wat.mtrl_spec.xyz * wat.light_spec.xyz);
    let diffuse_mtrl = wat.mtrl_diffuse.xyz * col;
    // @if LUNA_DEMO
    let color = diffuse_mtrl * wat.light_diffuse.xyz + specular;  // the demo: no ambient, no s
    // @else
    let color = ((wat.mtrl_ambient.xyz * col) * wat.light_ambient.xyz + (diffuse_mtrl * s) * wat.light_diffuse.xyz) + specular;
    // @endif

    var o: FOut;
    o.color = vec4f(color, 1.0);  // the UNORM8 target saturates
    o.wave_normal = vec4f(normal, 0.0);
    o.uv = vec4f(u, v, perturb);
    o.refract = vec4f(refract_col, wt);
    o.reflect = vec4f(reflect_col, 1.0);
    o.specular = vec4f(specular, 0.0);
    return o;
}
