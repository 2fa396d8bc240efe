// The water shader (spec.md, "The water shader"), step by step in the spec's order.
//
// Tangent space is the demo's constant TBN: world (x, y, z) is (x, -z, y). The projective
// coordinates follow the paper (v down); this port's maps have row 0 at the top (window.glsl),
// so they are sampled at (u, v) unchanged. With DEBUG_OUTPUTS (float targets: port.js) outputs
// 1-5 hold the intermediate stages that `softpond compare` checks one by one.
uniform sampler2D u_wave_map0;       // wave_filter, wrap, the kit's mips
uniform sampler2D u_wave_map1;
uniform sampler2D u_refract_map;     // this port's refraction pass: map_filter, clamp
uniform sampler2D u_reflect_map;
uniform sampler2D u_bias_map;        // BIAS_MAP: bilinear, clamp, level 0
uniform sampler2D u_terrain_height;  // DEPTH_FALLOFF: the height field, read with texelFetch

uniform float u_tex_scale;
uniform vec2 u_wave_offset0;   // frac(velocity time), the kit's
uniform vec2 u_wave_offset1;
uniform float u_lod_bias;
uniform vec3 u_eye;
uniform vec3 u_light_dir;
uniform vec3 u_light_ambient;
uniform vec3 u_light_diffuse;
uniform vec3 u_light_spec;
uniform vec3 u_mtrl_ambient;
uniform vec3 u_mtrl_diffuse;
uniform vec3 u_mtrl_spec;
uniform float u_spec_power;
uniform float u_refract_bias;
uniform float u_refract_power;
uniform vec2 u_ripple_scale;
uniform float u_murk;
uniform vec3 u_impurity_color;
uniform float u_bias_map_scale;
uniform float u_depth_falloff;
uniform float u_distance_falloff;
uniform float u_water_height;
uniform vec4 u_terrain_extent;  // x0, z0, x1, z1
uniform vec2 u_map_lod_step;    // MAP_TRILINEAR: (1/W, 1/H) of the main target

in vec3 v_world;
in vec2 v_uv;
in vec4 v_clip;

#ifdef WATER_AT_PIXEL
uniform mat4 u_world_to_clip;  // the kit's M, as in water.vert
uniform vec2 u_target_size;    // the main target's (W, H)
uniform vec3 u_u_of_xz;        // the grid's uv, affine in world x and z: u = k0 + k1 x + k2 z (port.js, waterPlane)
uniform vec3 u_v_of_xz;

// The water's attributes at this pixel's centre, without the rasterizer's snapping: a GPU
// snaps the vertices to its sub-pixel grid (SwiftShader: 1/16 pixel, Vulkan's least) and
// interpolates the snapped triangle, so its values are those of a point up to 1/32 pixel away
// (softpond snaps for coverage only and interpolates the unsnapped triangle). The water is the
// plane y = height: the point is where the ray through the pixel's centre meets it,
// p = (x, height, z) with c = M p on that ray (c.x - X c.w = 0, c.y - Y c.w = 0, (X, Y) the
// centre in NDC).
void water_at_pixel(out vec3 p, out vec2 uv, out vec4 c) {
    vec2 ndc = vec2(2.0 * gl_FragCoord.x / u_target_size.x - 1.0,
                    1.0 - 2.0 * gl_FragCoord.y / u_target_size.y);  // the target's rows are the kit's
    vec4 a = u_world_to_clip[0];  // c = x a + z b + k
    vec4 b = u_world_to_clip[2];
    vec4 k = u_water_height * u_world_to_clip[1] + u_world_to_clip[3];
    vec2 fa = a.xy - ndc * a.w;
    vec2 fb = b.xy - ndc * b.w;
    vec2 fk = k.xy - ndc * k.w;
    float det = fa.x * fb.y - fb.x * fa.y;
    float x = (fb.x * fk.y - fk.x * fb.y) / det;
    float z = (fk.x * fa.y - fa.x * fk.y) / det;
    p = vec3(x, u_water_height, z);
    c = u_world_to_clip * vec4(p, 1.0);
    uv = vec2(dot(u_u_of_xz, vec3(1.0, x, z)), dot(u_v_of_xz, vec3(1.0, x, z)));
}
#endif

layout(location = 0) out vec4 out_color;        // final
#ifdef DEBUG_OUTPUTS
layout(location = 1) out vec4 out_wave_normal;  // wave_normal.xyz
layout(location = 2) out vec4 out_uv;           // projected_uv.xy, perturbation.xy
layout(location = 3) out vec4 out_refract;      // refract_color.rgb, fresnel
layout(location = 4) out vec4 out_reflect;      // reflect_color.rgb, water mask
layout(location = 5) out vec4 out_specular;     // specular.rgb
#endif

vec3 tangent(vec3 v) { return vec3(v.x, -v.z, v.y); }

#ifdef WAVE_BORDER
// WebGL 2 has no border colour: where the wave maps' address has `border`, they are filtered
// here as the spec's Samplers say, every tap addressed per axis with texelFetch, a tap out of
// range the border colour, weighted like any texel.
uniform ivec2 u_wave_address;  // per axis: 0 wrap, 1 clamp, 2 mirror, 3 border (port.js, WAVE_MODES)
uniform int u_wave_filter;     // 0 nearest, 1 bilinear, 2 trilinear
uniform vec4 u_wave_border;    // the border colour, the texture's own values
uniform float u_wave_levels;   // the mip levels uploaded

int wave_index(int i, int n, int mode) {
    if (mode == 0) return i - n * int(floor(float(i) / float(n)));     // wrap: i mod n
    if (mode == 1) return clamp(i, 0, n - 1);                            // clamp
    if (mode == 2) {                                                     // mirror: period 2n
        int k = i - 2 * n * int(floor(float(i) / float(2 * n)));
        return k < n ? k : 2 * n - 1 - k;
    }
    return (i >= 0 && i < n) ? i : -1;                                   // border
}

vec3 wave_texel(sampler2D s, int level, ivec2 i) {
    ivec2 n = textureSize(s, level);
    int x = wave_index(i.x, n.x, u_wave_address.x);
    int y = wave_index(i.y, n.y, u_wave_address.y);
    return (x < 0 || y < 0) ? u_wave_border.rgb : texelFetch(s, ivec2(x, y), level).rgb;
}

// bilinear: x = u W - 0.5, i0 = floor(x), a = x - i0: (1 - b)((1 - a) t00 + a t10) + b((1 - a) t01 + a t11)
vec3 wave_bilinear(sampler2D s, int level, vec2 uv) {
    vec2 x = uv * vec2(textureSize(s, level)) - 0.5;
    vec2 i0 = floor(x);
    vec2 f = x - i0;
    ivec2 i = ivec2(i0);
    vec3 t00 = wave_texel(s, level, i);
    vec3 t10 = wave_texel(s, level, i + ivec2(1, 0));
    vec3 t01 = wave_texel(s, level, i + ivec2(0, 1));
    vec3 t11 = wave_texel(s, level, i + ivec2(1, 1));
    return (1.0 - f.y) * ((1.0 - f.x) * t00 + f.x * t10) + f.y * ((1.0 - f.x) * t01 + f.x * t11);
}

vec3 sample_wave(sampler2D s, vec2 uv, vec2 duv_dx, vec2 duv_dy, float bias) {
    if (u_wave_filter == 0) return wave_texel(s, 0, ivec2(floor(uv * vec2(textureSize(s, 0)))));  // nearest: floor(u W)
    if (u_wave_filter == 1) return wave_bilinear(s, 0, uv);
    float lambda = clamp(spec_lod(s, duv_dx, duv_dy, bias), 0.0, u_wave_levels - 1.0);
    int l0 = int(floor(lambda));
    vec3 a = wave_bilinear(s, l0, uv);
    float t = lambda - float(l0);
    return t > 0.0 ? a + (wave_bilinear(s, l0 + 1, uv) - a) * t : a;
}
#else
vec3 sample_wave(sampler2D s, vec2 uv, vec2 duv_dx, vec2 duv_dy, float bias) {
    return sample_lod(s, uv, duv_dx, duv_dy, bias).rgb;
}
#endif

vec3 sample_map(sampler2D map, vec2 look) {
#ifdef MAP_TRILINEAR
    // constant derivatives (1/W, 0) and (0, 1/H); the LOD from the map's own size
    return textureLod(map, look, spec_lod(map, vec2(u_map_lod_step.x, 0.0), vec2(0.0, u_map_lod_step.y), 0.0)).rgb;
#else
    return textureLod(map, look, 0.0).rgb;
#endif
}

#ifdef DEPTH_FALLOFF
// The terrain height below p (spec.md: bilinear on the height field, clamped), one texel per
// grid vertex, row j along z.
float ground_at(vec2 xz) {
    ivec2 n = textureSize(u_terrain_height, 0);
    vec4 e = u_terrain_extent;
    float fx = clamp((xz.x - e.x) / (e.z - e.x) * float(n.x - 1), 0.0, float(n.x - 1));
    float fz = clamp((xz.y - e.y) / (e.w - e.y) * float(n.y - 1), 0.0, float(n.y - 1));
    int i = min(int(floor(fx)), n.x - 2);
    int j = min(int(floor(fz)), n.y - 2);
    float tx = fx - float(i);
    float tz = fz - float(j);
    float h00 = texelFetch(u_terrain_height, ivec2(i, j), 0).r;
    float h10 = texelFetch(u_terrain_height, ivec2(i + 1, j), 0).r;
    float h01 = texelFetch(u_terrain_height, ivec2(i, j + 1), 0).r;
    float h11 = texelFetch(u_terrain_height, ivec2(i + 1, j + 1), 0).r;
    float a = h00 + (h10 - h00) * tx;
    float b = h01 + (h11 - h01) * tx;
    return a + (b - a) * tz;
}
#endif

void main() {
#ifdef WATER_AT_PIXEL
    vec3 p;
    vec2 uv_mesh;
    vec4 clip;
    water_at_pixel(p, uv_mesh, clip);
#else
    vec3 p = v_world;
    vec2 uv_mesh = v_uv;
    vec4 clip = v_clip;
#endif
    // 2. the averaged normal: both lookups at the derivatives of uv times tex_scale
    vec2 uv = uv_mesh * u_tex_scale;
    vec2 dx = dFdx(uv_mesh) * u_tex_scale;
    vec2 dy = dFdy(uv_mesh) * u_tex_scale;
    vec3 n0 = sample_wave(u_wave_map0, uv + u_wave_offset0, dx, dy, u_lod_bias) * 2.0 - 1.0;
    vec3 n1 = sample_wave(u_wave_map1, uv + u_wave_offset1, dx, dy, u_lod_bias) * 2.0 - 1.0;
    vec3 normal = normalize_eps((n0 + n1) * 0.5, 1e-30);
    vec3 to_eye = normalize_eps(tangent(u_eye - p), 1e-30);
    vec3 L = normalize_eps(tangent(-u_light_dir), 1e-30);

    // 3. Phong specular
    float ln = dot3(L, normal);
    float s = max(ln, 0.0);
    vec3 r = (2.0 * ln) * normal - L;
    float t = spec_pow(max(dot3(r, to_eye), 0.0), u_spec_power);
    if (s <= 0.0) t = 0.0;
    vec3 specular = t * (u_mtrl_spec * u_light_spec);

    // 4. projective texture coordinates (v down)
    float iw = 1.0 / clip.w;
    float u = 0.5 * (clip.x * iw) + 0.5;
    float v = -0.5 * (clip.y * iw) + 0.5;

    // 5. ripple perturbation, v scaled by 1 - |v|^10 (products only)
    float x = abs(v);
    float x2 = x * x;
    float x4 = x2 * x2;
    float x8 = x4 * x4;
    float vmod = 1.0 - x2 * x8;
    vec2 perturb = vec2(normal.x * u_ripple_scale.x, (normal.z * u_ripple_scale.y) * vmod);

    // 6. the map lookups at the same point
    vec2 look = vec2(u + perturb.x, v + perturb.y);
    vec3 reflect_col = sample_map(u_reflect_map, look);
    vec3 refract_col = sample_map(u_refract_map, look);
    if (u_murk > 0.0) refract_col = (1.0 - u_murk) * refract_col + u_murk * u_impurity_color;

    // 7. the Fresnel weight (paper §4), then the fall-offs, after the saturate
    float bias = u_refract_bias;
#ifdef BIAS_MAP
    bias = bias + u_bias_map_scale * textureLod(u_bias_map, uv_mesh, 0.0).r;
#endif
    float wt = clamp(bias + spec_pow(max(dot3(to_eye, normal), 0.0), u_refract_power), 0.0, 1.0);
#ifdef DEPTH_FALLOFF
    wt = wt / (1.0 + u_depth_falloff * max(u_water_height - ground_at(p.xz), 0.0));
#endif
    if (u_distance_falloff > 0.0) {
        vec3 d = u_eye - p;
        wt = wt / (1.0 + u_distance_falloff * sqrt(dot3(d, d)));
    }

    // 8. the colour
    vec3 col = (1.0 - wt) * reflect_col + wt * refract_col;
#ifdef LUNA_DEMO
    vec3 color = (u_mtrl_diffuse * col) * u_light_diffuse + specular;
#else
    vec3 color = ((u_mtrl_ambient * col) * u_light_ambient + ((u_mtrl_diffuse * col) * s) * u_light_diffuse) + specular;
#endif

    out_color = vec4(color, 1.0);
#ifdef DEBUG_OUTPUTS
    out_wave_normal = vec4(normal, 0.0);
    out_uv = vec4(u, v, perturb);
    out_refract = vec4(refract_col, wt);
    out_reflect = vec4(reflect_col, 1.0);
    out_specular = vec4(specular, 0.0);
#endif
}
