// Fragment shaders only (dFdx/dFdy): the texture LOD of spec.md.

// The LOD of spec.md ("Samplers"), computed here and sampled with textureLod: texture()
// lets the implementation approximate the footprint (anywhere between the largest partial
// derivative and their sum) and round the level, so the hardware's LOD differs from the spec's
// by fractions of a level. lambda = log2(max(|(du/dx W, dv/dx H)|, |(du/dy W, dv/dy H)|)) + bias,
// W and H those of level 0; a zero footprint reads level 0 (whatever the bias).
float spec_lod(sampler2D s, vec2 duv_dx, vec2 duv_dy, float bias) {
    vec2 size = vec2(textureSize(s, 0));
    vec2 a = duv_dx * size;
    vec2 b = duv_dy * size;
    float rho2 = max(a.x * a.x + a.y * a.y, b.x * b.x + b.y * b.y);
    return rho2 > 0.0 ? 0.5 * log2(rho2) + bias : -1000.0;
}

// texture(s, uv, bias) with the spec's LOD: the screen derivatives of uv (dFdx/dFdy, the
// 2x2 quad's differences), then textureLod.
vec4 texture_spec(sampler2D s, vec2 uv, float bias) {
    return textureLod(s, uv, spec_lod(s, dFdx(uv), dFdy(uv), bias));
}
