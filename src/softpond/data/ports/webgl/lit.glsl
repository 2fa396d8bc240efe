// Lighting of the lit materials (spec.md, "Lighting of the lit materials"):
//   n = normalize20(n); ndl = max(dot(n, to_light), 0)
//   light = light.ambient k_a + light.diffuse ndl;  result = colour light
uniform vec3 u_to_light;  // the kit's materials.to_light: -L / |L| in float64, rounded
uniform vec3 u_light_ambient;
uniform vec3 u_light_diffuse;

vec3 lit(vec3 color, vec3 normal, float k_a) {
    vec3 n = normalize_eps(normal, 1e-20);
    float ndl = max(dot3(n, u_to_light), 0.0);
    vec3 light = u_light_ambient * k_a + u_light_diffuse * ndl;
    return color * light;
}
