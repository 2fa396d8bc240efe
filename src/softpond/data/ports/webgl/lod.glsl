// The texture LOD of spec.md ("Samplers"), computed here and sampled with textureLod: texture()
// would let the implementation approximate the footprint (anywhere between the largest partial
// derivative and their sum) and round the level.
//   lambda = log2(max(|(du/dx W, dv/dx H)|, |(du/dy W, dv/dy H)|)) + lod_bias
// with W, H level 0's size, whatever level is read; a zero footprint reads level 0 whatever the
// bias. The sampler clamps lambda to its levels (TEXTURE_MAX_LOD: levels - 1; 0 for the
// nearest and bilinear samplers, which read level 0 only).
float spec_lod(sampler2D s, vec2 duv_dx, vec2 duv_dy, float bias) {
    vec2 size = vec2(textureSize(s, 0));
    vec2 a = duv_dx * size;
    vec2 b = duv_dy * size;
    float rho2 = max(a.x * a.x + a.y * a.y, b.x * b.x + b.y * b.y);
    return rho2 > 0.0 ? 0.5 * log2(rho2) + bias : -1000.0;
}

// sample(s, uv) at the spec's LOD of the screen derivatives duv_dx, duv_dy. The callers take
// them with dFdx/dFdy: differences across the 2x2 quad. This port's rows run top-down, as
// D3D's (window.glsl), so its quads pair the rows softpond's pair.
vec4 sample_lod(sampler2D s, vec2 uv, vec2 duv_dx, vec2 duv_dy, float bias) {
    return textureLod(s, uv, spec_lod(s, duv_dx, duv_dy, bias));
}
