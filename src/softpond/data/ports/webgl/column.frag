// The column shader (spec.md, "The column shader"), and the textured shader of a scene file's
// meshes, which is the same with the mesh's own texture bound to u_stone ("The textured
// shader"): one trilinear, wrapped texture, lit.
uniform sampler2D u_stone;
uniform float u_tile;       // COLUMN_TILE or TEXTURED_TILE
uniform float u_ambient_k;  // COLUMN_AMBIENT or TEXTURED_AMBIENT
uniform float u_lod_bias;

in vec3 v_world;
in vec3 v_normal;
in vec2 v_uv;
out vec4 frag_color;

void main() {
    clip_test();
    vec3 c = sample_lod(u_stone, v_uv * u_tile, dFdx(v_uv) * u_tile, dFdy(v_uv) * u_tile, u_lod_bias).rgb;
    frag_color = vec4(lit(c, v_normal, u_ambient_k), 1.0);
}
