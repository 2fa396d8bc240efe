// The water shader (paper §2.3-§4), softpond/shading/water.py step by step, same formulas and order.
//
// Tangent space is the demo's constant TBN (T = (1,0,0), B = (0,0,-1), N = (0,1,0)): world
// (x, y, z) is (x, -z, y). The projective coordinates (u, v) follow the paper (v down, D3D);
// this port's reflection and refraction maps are GL render targets whose row 0 is the bottom
// of the picture, so they are sampled at (u, 1 - v) (at (u, v) with --y-flip projection). Outputs 1-5 are the debug stages that
// `softpond compare` checks one by one.
uniform sampler2D u_wave_map0;  // wrap, trilinear (softpond's mips)
uniform sampler2D u_wave_map1;
uniform sampler2D u_refract_map;  // this port's refraction pass, clamp to edge
uniform sampler2D u_reflect_map;
uniform sampler2D u_bias_map;      // bias_map (clamp, bilinear, level 0)
uniform sampler2D u_terrain_height; // depth_falloff: the height field, texelFetch + manual bilinear

uniform float u_tex_scale;
uniform vec2 u_wave_offset0;
uniform vec2 u_wave_offset1;
uniform float u_lod_bias;  // RenderSettings.lod_bias, added to the wave maps' LOD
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
uniform vec2 u_map_lod_step;    // trilinear maps: (1/W, 1/H) of the output

in vec3 v_world;
in vec2 v_uv;
in vec4 v_clip;

layout(location = 0) out vec4 out_color;        // final
layout(location = 1) out vec4 out_wave_normal;  // xyz
layout(location = 2) out vec4 out_uv;           // projected_uv.xy, perturbation.xy
layout(location = 3) out vec4 out_refract;      // refract_color.rgb, fresnel
layout(location = 4) out vec4 out_reflect;      // reflect_color.rgb, water mask
layout(location = 5) out vec4 out_specular;     // specular.rgb

vec3 to_tangent(vec3 v) { return vec3(v.x, -v.z, v.y); }

vec3 sample_map(sampler2D map, vec2 look) {
#ifdef Y_FLIPPED
    vec2 st = look;  // rendered with y flipped: the target's row 0 is the top, as in D3D
#else
    vec2 st = vec2(look.x, 1.0 - look.y);  // GL render target: row 0 at the bottom
#endif
#ifdef MAP_TRILINEAR
    return textureLod(map, st, spec_lod(map, vec2(u_map_lod_step.x, 0.0), vec2(0.0, u_map_lod_step.y), 0.0)).rgb;
#else
    return texture(map, st).rgb;
#endif
}

#ifdef DEPTH_FALLOFF
float height_at(vec2 xz) {  // softpond/scene/terrain.py height_at: bilinear, clamped
    ivec2 n = textureSize(u_terrain_height, 0);
    float fx = clamp((xz.x - u_terrain_extent.x) / (u_terrain_extent.z - u_terrain_extent.x) * float(n.x - 1), 0.0, float(n.x) - 1.0);
    float fz = clamp((xz.y - u_terrain_extent.y) / (u_terrain_extent.w - u_terrain_extent.y) * float(n.y - 1), 0.0, float(n.y) - 1.0);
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
    // 1-2: scrolling wave normal maps, averaged normal
    vec2 uv = v_uv * u_tex_scale;
    vec3 n0 = texture_spec(u_wave_map0, uv + u_wave_offset0, u_lod_bias).rgb * 2.0 - 1.0;
    vec3 n1 = texture_spec(u_wave_map1, uv + u_wave_offset1, u_lod_bias).rgb * 2.0 - 1.0;
    vec3 normal = normalize_eps(0.5 * (n0 + n1), 1e-30);

    vec3 to_eye = normalize_eps(to_tangent(u_eye - v_world), 1e-30);
    vec3 light_vec = normalize_eps(to_tangent(-u_light_dir), 1e-30);

    // 3: Phong specular
    float ln = dot3(light_vec, normal);
    float s = max(ln, 0.0);
    vec3 r = 2.0 * ln * normal - light_vec;  // reflect(-L, n)
    float spec_t = pow(max(dot3(r, to_eye), 0.0), u_spec_power);
    if (s <= 0.0) spec_t = 0.0;

    // 4: projective texture coordinates (v down, as in the paper)
    float inv_w = 1.0 / v_clip.w;
    float u = 0.5 * (v_clip.x * inv_w) + 0.5;
    float v = -0.5 * (v_clip.y * inv_w) + 0.5;

    // 5: ripple perturbation, v scaled by vPerturbMod = 1 - |v|^10 (x^10 = x^2 * x^8)
    float av = abs(v);
    float v2 = av * av;
    float v4 = v2 * v2;
    float v8 = v4 * v4;
    float v_perturb_mod = 1.0 - v2 * v8;
    vec2 perturb = vec2(normal.x * u_ripple_scale.x, normal.z * u_ripple_scale.y * v_perturb_mod);

    // 6: map lookups at the perturbed coordinates
    vec2 look = vec2(u, v) + perturb;
    vec3 reflect_col = sample_map(u_reflect_map, look);
    vec3 refract_col = sample_map(u_refract_map, look);
    if (u_murk > 0.0) refract_col = (1.0 - u_murk) * refract_col + u_murk * u_impurity_color;

    // 7: Fresnel weight, per-pixel bias, falloffs
    float bias = u_refract_bias;
#ifdef BIAS_MAP
    bias = bias + u_bias_map_scale * texture(u_bias_map, v_uv).r;
#endif
    float cos_t = max(dot3(to_eye, normal), 0.0);
    float refract_wt = clamp(bias + pow(cos_t, u_refract_power), 0.0, 1.0);
#ifdef DEPTH_FALLOFF
    float depth = max(u_water_height - height_at(v_world.xz), 0.0);
    refract_wt = refract_wt / (1.0 + u_depth_falloff * depth);
#endif
    if (u_distance_falloff > 0.0) {
        vec3 d = u_eye - v_world;
        refract_wt = refract_wt / (1.0 + u_distance_falloff * sqrt(dot3(d, d)));
    }

    // 8: lerp, material, lighting
    vec3 col = (1.0 - refract_wt) * reflect_col + refract_wt * refract_col;
    vec3 ambient = u_mtrl_ambient * col * u_light_ambient;
    vec3 diffuse_mtrl = u_mtrl_diffuse * col;
    vec3 specular = spec_t * (u_mtrl_spec * u_light_spec);
#ifdef LUNA_DEMO
    vec3 color = diffuse_mtrl * u_light_diffuse + specular;
#else
    vec3 color = (ambient + s * diffuse_mtrl * u_light_diffuse) + specular;
#endif

    out_color = vec4(color, 1.0);
    out_wave_normal = vec4(normal, 0.0);
    out_uv = vec4(u, v, perturb);
    out_refract = vec4(refract_col, refract_wt);
    out_reflect = vec4(reflect_col, 1.0);
    out_specular = vec4(specular, 0.0);
}
