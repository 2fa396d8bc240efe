// Vertex shader of the scene's meshes (terrain, columns, sky, a scene file's textured meshes) in
// every pass. u_world_to_clip is the kit's row-vector M (clip = [p, 1] . M), its 16 numbers
// uploaded row by row into a column-major mat4 (port.js): GLSL holds transpose(M), and
// transpose(M) * vec4(p, 1) is the kit's clip position. The clip plane is evaluated on that
// position, before any remap (the kit's planes live in its clip space). Shading uses the
// unmirrored world position and normal, also in the mirrored reflection pass.
uniform mat4 u_world_to_clip;
uniform vec4 u_clip_plane;  // (a, b, c, d): kept where a x + b y + c z + d w >= 0

in vec3 in_position;
#ifdef HAS_NORMAL
in vec3 in_normal;
out vec3 v_normal;
#endif
#ifdef HAS_UV
in vec2 in_uv;
out vec2 v_uv;
#endif
#ifdef HAS_DIRECTION
in vec3 in_direction;
out vec3 v_direction;
#endif
out vec3 v_world;
#ifdef CLIP_DISCARD
out float v_clip_distance;
#endif

void main() {
    vec4 c = u_world_to_clip * vec4(in_position, 1.0);
    float distance = ((u_clip_plane.x * c.x + u_clip_plane.y * c.y) + u_clip_plane.z * c.z) + u_clip_plane.w * c.w;
#ifdef CLIP_DISTANCE
    gl_ClipDistance[0] = distance;  // WEBGL_clip_cull_distance
#endif
#ifdef CLIP_DISCARD
    v_clip_distance = distance;
#endif
    gl_Position = window_position(c);
    v_world = in_position;
#ifdef HAS_NORMAL
    v_normal = in_normal;
#endif
#ifdef HAS_UV
    v_uv = in_uv;
#endif
#ifdef HAS_DIRECTION
    v_direction = in_direction;
#endif
}
