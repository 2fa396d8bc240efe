// The scene's materials (terrain, column, sky) in the three passes: the shaders of
// softpond/shading/materials.py (the kit's `materials` constants), paper §2.1-§2.2.
// Shading uses the unmirrored world position and normal, also in the mirrored reflection pass:
// only the clip position comes from the pass's (mirrored) matrix.

struct Material {
    to_light: vec4f,       // -L / |L| (the kit's materials.to_light)
    light_ambient: vec4f,
    light_diffuse: vec4f,
    mud_tint: vec4f,
    tile: f32,             // texture repeats per unit of the mesh uv
    ambient_k: f32,        // k_a of the lighting
    water_height: f32,     // the terrain's layer edges are relative to it
    lod_bias: f32,         // the material's textures' LOD bias (the kit's per-texture lod_bias)
    // sky
    zenith: vec4f,
    horizon: vec4f,
    haze: vec4f,
    cloud_color: vec4f,
    cloud_scale: f32,
    cloud_cover: vec2f,    // the cloud cover's smoothstep edges (lo, hi)
}
@group(0) @binding(1) var<uniform> mat_u: Material;

struct VOut {
    @builtin(position) position: vec4f,
    @location(0) world: vec3f,
    @location(1) attr: vec3f,   // normal (terrain, column) or direction (sky)
    @location(2) uv: vec2f,
    @location(3) plane_dist: f32,
    // @if CLIP_HW
    @builtin(clip_distances) clip_distances: array<f32, 1>,
    // @endif
}

// What the fragment shaders read (clip_distances is a vertex output only).
struct FIn {
    @builtin(position) position: vec4f,
    @location(0) world: vec3f,
    @location(1) attr: vec3f,
    @location(2) uv: vec2f,
    @location(3) plane_dist: f32,
}

fn vertex(p: vec3f, attr: vec3f, uv: vec2f) -> VOut {
    var o: VOut;
    let c = to_clip(p);
    o.position = to_position(c);
    o.world = p;
    o.attr = attr;
    o.uv = uv;
    o.plane_dist = plane_distance(c);
    // @if CLIP_HW
    o.clip_distances[0] = o.plane_dist;
    // @endif
    return o;
}

@vertex fn vs_lit(@location(0) p: vec3f, @location(1) n: vec3f, @location(2) uv: vec2f) -> VOut {
    return vertex(p, n, uv);
}

@vertex fn vs_sky(@location(0) p: vec3f, @location(1) d: vec3f) -> VOut {
    return vertex(p, d, vec2f(0.0));
}

// Without hardware clip distances: the fragment is dropped where the interpolated plane
// distance is negative (after the texture lookups, which need uniform control flow).
fn clip_fragment(i: FIn) {
    // @if CLIP_DISCARD
    if (i.plane_dist < 0.0) { discard; }
    // @endif
}

// colour (ambient k_a + diffuse max(n . -L, 0)), n renormalized (materials._lit)
fn lit(color: vec3f, normal: vec3f, k_a: f32) -> vec3f {
    let n = normalize_eps(normal, 1e-20);
    let ndl = max(dot3(n, mat_u.to_light.xyz), 0.0);
    let light = mat_u.light_ambient.xyz * k_a + mat_u.light_diffuse.xyz * ndl;
    return color * light;
}

// @if TERRAIN
@group(0) @binding(2) var sand_t: texture_2d<f32>;
@group(0) @binding(3) var sand_s: sampler;
@group(0) @binding(4) var grass_t: texture_2d<f32>;
@group(0) @binding(5) var grass_s: sampler;
@group(0) @binding(6) var rock_t: texture_2d<f32>;
@group(0) @binding(7) var rock_s: sampler;

// sand, grass and rock by height and slope, mud under the water (materials._terrain)
@fragment fn fs_terrain(i: FIn) -> @location(0) vec4f {
    let tile = mat_u.tile;
    let bias = mat_u.lod_bias;
    let uv = i.uv * tile;
    let duv_dx = dpdxCoarse(uv);  // the spec's LOD (common.wgsl, spec_lod)
    let duv_dy = dpdyCoarse(uv);
    var sand = textureSampleLevel(sand_t, sand_s, uv, spec_lod(vec2f(textureDimensions(sand_t, 0)), duv_dx, duv_dy, bias)).rgb;
    let grass = textureSampleLevel(grass_t, grass_s, uv, spec_lod(vec2f(textureDimensions(grass_t, 0)), duv_dx, duv_dy, bias)).rgb;
    let rock = textureSampleLevel(rock_t, rock_s, uv, spec_lod(vec2f(textureDimensions(rock_t, 0)), duv_dx, duv_dy, bias)).rgb;
    let y = i.world.y;
    let n = normalize_eps(i.attr, 1e-20);
    let w = mat_u.water_height;
    let mud = sstep(w - 0.3, w - 3.0, y);
    sand = sand * lerp3(vec3f(1.0), mat_u.mud_tint.xyz, mud);
    let grass_w = sstep(w + 1.0, w + 3.0, y);
    let rock_w = max(sstep(w + 24.0, w + 38.0, y), sstep(0.82, 0.66, n.y) * (1.0 - mud));
    let color = lerp3(lerp3(sand, grass, grass_w), rock, rock_w);
    clip_fragment(i);
    return vec4f(lit(color, n, mat_u.ambient_k), 1.0);
}
// @endif

// @if COLUMN
@group(0) @binding(2) var stone_t: texture_2d<f32>;
@group(0) @binding(3) var stone_s: sampler;

@fragment fn fs_column(i: FIn) -> @location(0) vec4f {
    let uv = i.uv * mat_u.tile;
    let lod = spec_lod(vec2f(textureDimensions(stone_t, 0)), dpdxCoarse(uv), dpdyCoarse(uv), mat_u.lod_bias);
    let c = textureSampleLevel(stone_t, stone_s, uv, lod).rgb;
    clip_fragment(i);
    return vec4f(lit(c, i.attr, mat_u.ambient_k), 1.0);
}
// @endif

// @if SKY
@group(0) @binding(2) var clouds_t: texture_2d<f32>;
@group(0) @binding(3) var clouds_s: sampler;

// gradient, clouds on a plane above the eye, haze below the horizon (materials._sky)
@fragment fn fs_sky(i: FIn) -> @location(0) vec4f {
    let d = normalize_eps(i.attr, 1e-20);
    let up = d.y;
    var t = 1.0 - clamp(up, 0.0, 1.0);
    t = 1.0 - t * t * t;
    var sky = lerp3(mat_u.horizon.xyz, mat_u.zenith.xyz, t);
    let inv = 1.0 / max(up, 0.02);
    let scale = mat_u.cloud_scale;
    let uv = vec2f((d.x * inv) * scale, (d.z * inv) * scale);
    let density = textureSampleLevel(clouds_t, clouds_s, uv, 0.0).r;  // bilinear, level 0
    let cover = sstep(mat_u.cloud_cover.x, mat_u.cloud_cover.y, density) * sstep(0.03, 0.3, up) * 0.85;
    sky = lerp3(sky, mat_u.cloud_color.xyz, cover);
    let below = sstep(0.0, -0.12, up);
    clip_fragment(i);
    return vec4f(lerp3(sky, mat_u.haze.xyz, below), 1.0);
}
// @endif
