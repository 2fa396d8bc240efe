// The terrain shader (spec.md, "The terrain shader"): sand, grass and rock by height and slope,
// the sand darkened towards mud under the water; its textures trilinear and wrapped.
uniform sampler2D u_sand;
uniform sampler2D u_grass;
uniform sampler2D u_rock;
uniform float u_tile;           // TERRAIN_TILE
uniform float u_ambient_k;      // TERRAIN_AMBIENT
uniform float u_water_height;   // materials.water_height
uniform vec3 u_mud_tint;        // MUD_TINT
uniform float u_lod_bias;

in vec3 v_world;
in vec3 v_normal;
in vec2 v_uv;
out vec4 frag_color;

void main() {
    clip_test();
    float y = v_world.y;
    float w = u_water_height;
    vec3 n = normalize_eps(v_normal, 1e-20);  // normalized here, and again in lit()
    vec2 uv = v_uv * u_tile;
    vec2 dx = dFdx(v_uv) * u_tile;            // the uv derivatives times TERRAIN_TILE too
    vec2 dy = dFdy(v_uv) * u_tile;
    vec3 sand = sample_lod(u_sand, uv, dx, dy, u_lod_bias).rgb;
    vec3 grass = sample_lod(u_grass, uv, dx, dy, u_lod_bias).rgb;
    vec3 rock = sample_lod(u_rock, uv, dx, dy, u_lod_bias).rgb;
    float mud = sstep(w - 0.3, w - 3.0, y);  // 0 above the water's edge, 1 three units below
    sand = sand * lerp3(vec3(1.0), u_mud_tint, mud);
    float grass_w = sstep(w + 1.0, w + 3.0, y);
    float rock_w = max(sstep(w + 24.0, w + 38.0, y), sstep(0.82, 0.66, n.y) * (1.0 - mud));
    vec3 color = lerp3(lerp3(sand, grass, grass_w), rock, rock_w);
    frag_color = vec4(lit(color, n, u_ambient_k), 1.0);
}
