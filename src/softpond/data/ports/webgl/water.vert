// Vertex shader of the water grid (main pass only). v_clip is the kit's clip position (D3D z,
// y up), interpolated perspective-correctly: the paper's projTexC = posH.
uniform mat4 u_world_to_clip;  // the kit's row-vector M, uploaded row by row (scene.vert)

in vec3 in_position;
in vec2 in_uv;
out vec3 v_world;
out vec2 v_uv;
out vec4 v_clip;

void main() {
    vec4 c = u_world_to_clip * vec4(in_position, 1.0);
    gl_Position = window_position(c);
    v_world = in_position;
    v_uv = in_uv;
    v_clip = c;
}
