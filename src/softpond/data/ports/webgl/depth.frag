// Copies a depth texture into a float colour target, so that readPixels can read it (WebGL 2
// reads no depth buffer back): one texel per pixel, no filtering.
uniform highp sampler2D u_depth;
out vec4 frag_color;

void main() {
    frag_color = vec4(texelFetch(u_depth, ivec2(gl_FragCoord.xy), 0).r);
}
