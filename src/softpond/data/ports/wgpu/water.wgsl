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
    // x: tex_scale, y: spec_power, z: refract_bias, w: refract_power
    p0: vec4f,
    // x: murk, y: bias_map_scale, z: depth_falloff, w: distance_falloff
    p1: vec4f,
    // x: water height, y: lod bias
    p2: vec4f,
}
@group(0) @binding(1) var<uniform> wat: Water;
@group(0) @binding(2) var wave0_t: texture_2d<f32>;
@group(0) @binding(3) var wave0_s: sampler;
@group(0) @binding(4) var wave1_t: texture_2d<f32>;
@group(0) @binding(5) var wave1_s: sampler;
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
    let wuv = i.uv * wat.p0.x;
    // the spec's LOD from the 2x2 quad's coarse differences (common.wgsl, spec_lod), the offsets
    // being constant: one derivative of wuv serves both maps, each with its own level-0 size
    let wdx = dpdxCoarse(wuv);
    let wdy = dpdyCoarse(wuv);
    let lod0 = spec_lod(vec2f(textureDimensions(wave0_t, 0)), wdx, wdy, wat.p2.y);
    let lod1 = spec_lod(vec2f(textureDimensions(wave1_t, 0)), wdx, wdy, wat.p2.y);
    let n0 = textureSampleLevel(wave0_t, wave0_s, wuv + wat.wave_offset0, lod0).rgb * 2.0 - 1.0;
    let n1 = textureSampleLevel(wave1_t, wave1_s, wuv + wat.wave_offset1, lod1).rgb * 2.0 - 1.0;
    let normal = normalize_eps((n0 + n1) * 0.5, 1e-30);

    let to_eye = normalize_eps(to_tangent(wat.eye.xyz - i.world), 1e-30);
    let light_vec = normalize_eps(to_tangent(-wat.light_dir.xyz), 1e-30);

    // 3: Phong specular, r = reflect(-L, n) = 2 (L.n) n - L; none where L.n <= 0
    let ln = dot3(light_vec, normal);
    let s = max(ln, 0.0);
    let r = (2.0 * ln) * normal - light_vec;
    var spec_t = pow(max(dot3(r, to_eye), 0.0), wat.p0.y);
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
    let murk = wat.p1.x;
    if (murk > 0.0) { refract_col = (1.0 - murk) * refract_col + murk * wat.impurity_color.xyz; }

    // 7: Fresnel weight (§4), the per-pixel bias map and the falloffs
    var bias = wat.p0.z;
    // @if BIAS_MAP
    bias = bias + wat.p1.y * textureSampleLevel(bias_t, bias_s, i.uv, 0.0).r;
    // @endif
    var wt = clamp(bias + pow(max(dot3(to_eye, normal), 0.0), wat.p0.w), 0.0, 1.0);
    // @if DEPTH_FALLOFF
    wt = wt / (1.0 + wat.p1.z * max(wat.p2.x - height_at(i.world.xz), 0.0));
    // @endif
    if (wat.p1.w > 0.0) {
        let d = wat.eye.xyz - i.world;
        wt = wt / (1.0 + wat.p1.w * sqrt(dot3(d, d)));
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
