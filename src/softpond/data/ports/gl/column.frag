// The stone columns (softpond/shading/materials.py, _column): one trilinear, wrapped texture, lit.
uniform sampler2D u_stone;
uniform float u_tile;
uniform float u_ambient_k;
uniform float u_lod_bias;  // RenderSettings.lod_bias

in vec3 v_world;
in vec3 v_normal;
in vec2 v_uv;
out vec4 frag_color;

void main() {
    vec3 c = texture_spec(u_stone, v_uv * u_tile, u_lod_bias).rgb;
    frag_color = vec4(lit(c, v_normal, u_ambient_k), 1.0);
}
