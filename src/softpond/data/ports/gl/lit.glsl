// Per-pixel diffuse lighting of the lit materials (softpond/shading/materials.py, _lit):
// colour * (light.ambient * k_a + light.diffuse * max(n . toLight, 0)), n renormalized.
uniform vec3 u_to_light;  // -dirW / |dirW|, computed in float64 and rounded (manifest materials.to_light)
uniform vec3 u_light_ambient;
uniform vec3 u_light_diffuse;

vec3 lit(vec3 color, vec3 normal, float k_a) {
    vec3 n = normalize_eps(normal, 1e-20);
    float ndl = max(dot3(n, u_to_light), 0.0);
    vec3 light = u_light_ambient * k_a + u_light_diffuse * ndl;
    return color * light;
}
