// The terrain material (softpond/shading/materials.py, _terrain): sand, grass and rock layers by
// height and slope, sand darkened towards mud under the water; textures trilinear, wrapped.
uniform sampler2D u_sand;
uniform sampler2D u_grass;
uniform sampler2D u_rock;
uniform float u_tile;
uniform float u_ambient_k;
uniform float u_water_height;
uniform vec3 u_mud_tint;
uniform float u_lod_bias;  // RenderSettings.lod_bias, added to the LOD (as D3D's MipLODBias)

in vec3 v_world;
in vec3 v_normal;
in vec2 v_uv;
out vec4 frag_color;

void main() {
    float y = v_world.y;
    vec3 n = normalize_eps(v_normal, 1e-20);
    float w = u_water_height;
    vec2 uv = v_uv * u_tile;
    vec3 sand = texture_spec(u_sand, uv, u_lod_bias).rgb;
    vec3 grass = texture_spec(u_grass, uv, u_lod_bias).rgb;
    vec3 rock = texture_spec(u_rock, uv, u_lod_bias).rgb;
    float mud = sstep(w - 0.3, w - 3.0, y);
    sand = sand * lerp3(vec3(1.0), u_mud_tint, mud);
    float grass_w = sstep(w + 1.0, w + 3.0, y);
    float rock_w = max(sstep(w + 24.0, w + 38.0, y), sstep(0.82, 0.66, n.y) * (1.0 - mud));
    vec3 color = lerp3(lerp3(sand, grass, grass_w), rock, rock_w);
    frag_color = vec4(lit(color, n, u_ambient_k), 1.0);
}
