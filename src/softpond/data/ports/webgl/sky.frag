// The sky shader (spec.md, "The sky shader"): a horizon-to-zenith gradient, clouds on a plane
// one unit above the eye (bilinear, wrapped, level 0), haze below the horizon.
uniform sampler2D u_clouds;
uniform vec3 u_zenith;
uniform vec3 u_horizon;
uniform vec3 u_haze;
uniform vec3 u_cloud_color;
uniform float u_cloud_scale;
uniform vec2 u_cloud_cover;

in vec3 v_world;
in vec3 v_direction;
out vec4 frag_color;

void main() {
    clip_test();
    vec3 d = normalize_eps(v_direction, 1e-20);
    float up = d.y;
    float t = 1.0 - clamp(up, 0.0, 1.0);
    t = 1.0 - (t * t) * t;
    vec3 sky = lerp3(u_horizon, u_zenith, t);
    float inv = 1.0 / max(up, 0.02);
    vec2 cuv = vec2((d.x * inv) * u_cloud_scale, (d.z * inv) * u_cloud_scale);
    float density = textureLod(u_clouds, cuv, 0.0).r;
    float cover = (sstep(u_cloud_cover.x, u_cloud_cover.y, density) * sstep(0.03, 0.3, up)) * 0.85;
    sky = lerp3(sky, u_cloud_color, cover);
    float below = sstep(0.0, -0.12, up);
    frag_color = vec4(lerp3(sky, u_haze, below), 1.0);
}
