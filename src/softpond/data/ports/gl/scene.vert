// Vertex shader of the scene's meshes (terrain, columns, sky) in every pass.
//
// u_world_to_clip is softpond's row-vector matrix M (clip = [p, 1] . M), uploaded row by row into
// a column-major mat4 without transposing: GLSL then holds transpose(M), and
// transpose(M) * vec4(p, 1) is the same clip position.
// The clip distance is taken in softpond's clip space, before the z remap, where the exported
// plane lives. D3D clip z (0..w) becomes GL's (-w..w) with z' = 2z - w (GL 3.3 has no
// glClipControl): the window depth 0.5 z'/w + 0.5 = z/w is the same. With Y_FLIPPED
// (--y-flip projection) y is negated after the clip distance, so the picture lands upside
// down in GL's bottom-up window: row 0 holds its top row, as in D3D.
// Shading uses the unmirrored world position and normal, also in the mirrored reflection pass.

uniform mat4 u_world_to_clip;
uniform vec4 u_clip_plane;

in vec3 in_position;
#ifdef CLIP_INPUT
in vec4 in_clip;  // softpond's clip positions (--positions clip)
#endif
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

void main() {
#ifdef CLIP_INPUT
    vec4 c = in_clip;
#else
    vec4 c = u_world_to_clip * vec4(in_position, 1.0);
#endif
    gl_ClipDistance[0] = ((u_clip_plane.x * c.x + u_clip_plane.y * c.y) + u_clip_plane.z * c.z) + u_clip_plane.w * c.w;
#ifdef D3D_CLIP_Z
    gl_Position = vec4(c.x, c.y, 2.0 * c.z - c.w, c.w);
#else
    gl_Position = c;
#endif
#ifdef Y_FLIPPED
    gl_Position.y = -gl_Position.y;  // --y-flip projection: the picture upside down in GL's window
#endif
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
