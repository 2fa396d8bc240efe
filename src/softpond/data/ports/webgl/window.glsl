// Vertex shaders only: from the kit's clip space (D3D's) to WebGL's.
//
// The kit's clip-space z is 0..w (clip_z "d3d"); WebGL's is -w..w and WebGL 2 has no clip
// control in its core, so z' = 2z - w: the window depth 0.5 z'/w + 0.5 is the kit's z/w. A kit
// with clip_z "gl" is used as it is. y is negated: WebGL's window rows run bottom-up, so the
// picture lands upside down in them and its row 0 (the kit's top row) is the target's first
// row in memory, as in D3D. readPixels then returns the kit's rows in order, the maps are
// sampled at (u, v) unchanged, the scissor is the kit's, and the 2x2 derivative quads pair
// the rows D3D pairs, also for an odd height. Mirroring the picture mirrors every winding:
// port.js sets gl.frontFace(gl.CCW) for D3D's clockwise front faces.
vec4 window_position(vec4 c) {
#ifdef D3D_CLIP_Z
    float z = 2.0 * c.z - c.w;
#else
    float z = c.z;
#endif
    return vec4(c.x, -c.y, z, c.w);
}
