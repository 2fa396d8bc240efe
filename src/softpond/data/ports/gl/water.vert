// Vertex shader of the water grid (main pass only). v_clip is softpond's clip position (D3D z),
// interpolated perspective-correctly: the paper's projTexC = posH.
uniform mat4 u_world_to_clip;  // softpond's row-vector M, uploaded without transposing (scene.vert)

in vec3 in_position;
in vec2 in_uv;
#ifdef CLIP_INPUT
in vec4 in_clip;
#endif
out vec3 v_world;
out vec2 v_uv;
out vec4 v_clip;

void main() {
#ifdef CLIP_INPUT
    vec4 c = in_clip;
#else
    vec4 c = u_world_to_clip * vec4(in_position, 1.0);
#endif
#ifdef D3D_CLIP_Z
    gl_Position = vec4(c.x, c.y, 2.0 * c.z - c.w, c.w);
#else
    gl_Position = c;
#endif
#ifdef Y_FLIPPED
    gl_Position.y = -gl_Position.y;  // --y-flip projection: the picture upside down in GL's window
#endif
    v_world = in_position;
    v_uv = in_uv;
    v_clip = c;
}
