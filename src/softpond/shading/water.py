"""The water shader (paper §2.3-§4), vectorized over the water's pixels, float32.

Step by step, with the paper's names (docs/reference.md, "The original demo", gives the
demo's shader):

1. wave map offsets: two normal maps scroll at ``wave_velocity0/1`` (§2.3); the offsets are
   ``frac(velocity·t)``, computed in float64 so that large times keep their precision (the
   maps wrap, so dropping whole repeats changes nothing);
2. averaged normal: ``normalT = normalize(0.5·(n0 + n1))`` with ``n = 2·texel - 1`` (the maps
   sampled with ``RenderSettings.wave_filter``, trilinear by default, ``lod_bias`` added to the LOD);
3. Phong specular: ``r = reflect(-L, n)``, ``t = pow(max(r·toEye, 0), spec_power)``, zero where
   ``s = max(L·n, 0)`` is zero;
4. projective texture coordinates (§3): ``u = 0.5·x/w + 0.5``, ``v = -0.5·y/w + 0.5``;
5. ripple perturbation (§3-§4): ``perturbVec = normalT.xz · ripple_scale``, its v component
   scaled by ``vPerturbMod = 1 - |v|^10`` so lookups near the bottom edge are not clamped;
6. reflection and refraction map lookups at the same perturbed coordinates (bilinear, clamp);
7. Fresnel weight (§4): ``refractWt = saturate(refract_bias + pow(max(toEye·n, 0), refract_power))``;
8. ``lerp(reflectCol, refractCol, refractWt)`` modulated by the material's ambient and diffuse
   terms, plus the specular term.

Tangent space is the demo's constant TBN, T = (1,0,0), B = (0,0,-1), N = (0,1,0), so a world
vector (x, y, z) is (x, -z, y) in tangent space and ``normalT.xz`` is the normal map's
(tangent, normal) pair, exactly as the paper's code reads it.

The paper's extensions (§2.3, §4 notes), off by default: an impurity layer (``murk`` blends
the refracted colour towards ``impurity_color``), a per-pixel bias map, and refraction weights
that fall off with water depth and viewing distance. ``profile="luna-demo"`` reproduces the
original demo's final colour instead (docs/reference.md, "The original demo", step 6): the
ambient term is computed but not added, and the diffuse term is not scaled by ``s``.

Bit-reproducibility: only +, -, *, /, sqrt, min/max and ``detmath`` (pow), in a fixed order.
Arithmetic is float32 as on a GPU; ``RenderSettings.precision = "float64"`` runs the same steps
in float64 (the texture lookups stay float32), as the accuracy reference of the benchmarks.
"""

from __future__ import annotations

import numpy as np

from .. import detmath
from . import ambiguity, formulas
from .formulas import final_mix, murk_mix  # step 6's and step 8's blends, which the kernel compiles
from ..raster import channel_rows
from ..scene.model import Scene
from ..scene.samplers import samplers

F32 = np.float32


def wave_offsets(velocity0, velocity1, time: float) -> tuple[np.ndarray, np.ndarray]:
    """The two wave map offsets at ``time`` seconds: frac(velocity·t) per axis, float32.

    The demo accumulates ``offset += vel·dt`` and wraps when it reaches 1; as a function of t
    that is the fractional part. float64 keeps t up to ~1e9 s accurate to 1e-7 uv.
    """
    out = []
    for vel in (velocity0, velocity1):
        v = np.asarray(vel, dtype=np.float64) * float(time)
        out.append(np.fmod(v, 1.0).astype(F32))
    return out[0], out[1]


# Where a temporary is the shader's own, the steps below update it in place (``x *= 2``, not
# ``x = x * 2``): each fresh (3, P) array costs page faults on first touch, which on these
# machines take longer than the arithmetic. The operations and their order are those of the
# plain expressions in the comments, so the bits are the same.


def _dot3(a, b):
    """Row-wise dot product of (3, P) vectors (or (3, 1) constants), in a fixed order."""
    return formulas.dot3(a[0], a[1], a[2], b[0], b[1], b[2])


def _normalize(v):
    """v / max(|v|, 1e-30) row-wise, in place (``v`` is a temporary of the shader)."""
    n = _dot3(v, v)
    np.sqrt(n, out=n)
    np.maximum(n, v.dtype.type(1e-30), out=n)
    v /= n
    return v


def to_tangent(v):
    """World (x, y, z) -> tangent (x, -z, y) for the demo's TBN (see module docs); (3, P)."""
    out = np.empty_like(v)
    out[0] = v[0]
    np.negative(v[2], out=out[1])
    out[2] = v[1]
    return out


def fresnel_weight(cos_theta, refract_bias, refract_power):
    """The paper's §4 refraction weight ``saturate(b + pow(max(cos θ, 0), p))``.

    ``cos_theta`` = dot(to_eye, normal); ``refract_bias`` a number or per-pixel array; the
    dtype of ``cos_theta`` (float32 or float64) is kept.
    """
    c = np.asarray(cos_theta)
    F = c.dtype.type if c.dtype in (np.float32, np.float64) else F32
    c = formulas.maximum(c.astype(F, copy=False), F(0.0))
    return formulas.refract_weight(np.asarray(refract_bias, dtype=F), detmath.pow(c, F(refract_power)))



# The stages that read a map's texels; a map no pixel weighs is left out only when none is kept.
MAP_READERS = {"refraction": ("refraction_map", "refraction_depth", "refract_color"),
               "reflection": ("reflection_map", "reflection_depth", "reflect_color")}


def weightless_map(water) -> tuple[str, bool] | None:
    """The map that ``fresnel_weight`` gives no share at any water pixel, from the settings:
    ``(map, certain)``, or None.

    - ``("reflection", True)``: ``refract_bias >= 1`` with no bias map and no fall-off. Then
      ``b + pow(...) >= 1`` in any rounding (the pow is >= 0), so the weight is exactly 1 and
      step 8's ``(1 - 1) reflect + 1 refract`` takes no bit of the reflection map (0 times a
      finite texel is +0).
    - ``("refraction", False)``: ``refract_bias <= -1`` with no bias map. The weight is 0
      unless ``pow(cos θ, p)`` exceeds 1, which only a rounded ``cos θ`` just above 1 can make:
      likely, not certain, so the pipeline shades the water first and draws the refraction map
      after all if any pixel's weight is not 0 (the fall-offs keep a 0 at 0).
    """
    if water.bias_map is not None:  # a per-pixel bias: no bound from the settings alone
        return None
    b = F32(water.refract_bias)
    if b >= F32(1.0) and water.depth_falloff == 0.0 and water.distance_falloff == 0.0:
        return "reflection", True
    if b <= F32(-1.0):
        return "refraction", False
    return None


def murk_blend(refract_col, u):
    """The impurity layer (step 6) on a (3, P) colour, ``u`` the frame's ``Water`` record:
    ``murk_mix`` with its ``murk`` and ``murk_color``; the colour unchanged where ``murk`` is
    0. The physical reference tints its traced refraction with this same function."""
    if not u.murk > 0.0:
        return refract_col
    return murk_mix(refract_col, u.murk, u.murk_color[:, None])


def water_color(reflect_col, refract_col, refract_wt, s, specular, u):
    """Step 8 (``final_mix``) of (3, P) colours, (P,) weight and light term ``s`` = max(L.n, 0),
    ``u`` the ``Water`` record. The physical reference calls it with its traced colours and
    weight, so the two frames differ only where the components differ."""
    return final_mix(reflect_col, refract_col, refract_wt, s, specular, u.diffuse[:, None], u.ambient[:, None],
                     u.light_diffuse[:, None], u.light_ambient[:, None], u.luna_demo)


def light_term(normal, u):
    """``s = max(L.n, 0)`` of (3, P) tangent-space normals, ``u`` the ``Water`` record."""
    F = type(u.murk)
    return formulas.maximum(_dot3(u.to_light[:, None], normal), F(0.0))


def wave_normal(frag, water, u, use):
    """Steps 1-2: the two scrolling wave maps sampled at the fragments' uv (``tex_scale``, the
    offsets, the uv derivatives scaled alike), each texel expanded to ``2 texel - 1``, and the
    normalized average, (3, P)."""
    F = type(u.murk)
    uv = frag.attributes["uv"].astype(F, copy=False) * u.tex_scale
    duv_dx = frag.dx["uv"] * u.tex_scale
    duv_dy = frag.dy["uv"] * u.tex_scale
    c0, c1 = uv + u.wave_offset0, uv + u.wave_offset1
    if use["wave_map0"].filter == "nearest":  # the conforming other texel, when asked (shading.ambiguity)
        c0, c1 = ambiguity.select(c0, water.wave_map0, frag.pixels), ambiguity.select(c1, water.wave_map1, frag.pixels)
    n0 = channel_rows(use["wave_map0"].sample(water.wave_map0, c0, uv_dx=duv_dx, uv_dy=duv_dy)[:, :3], F)
    n0 *= F(2.0)  # n0 = 2 texel - 1
    n0 -= F(1.0)
    n1 = channel_rows(use["wave_map1"].sample(water.wave_map1, c1, uv_dx=duv_dx, uv_dy=duv_dy)[:, :3], F)
    n1 *= F(2.0)
    n1 -= F(1.0)
    n0 += n1  # normal = normalize(0.5 (n0 + n1))
    n0 *= F(0.5)
    return _normalize(n0)


def refraction_weight(frag, water, u, use, cos_theta, to_eye_vector, terrain_height):
    """Step 7: the Fresnel weight of the refraction from ``cos_theta`` = toEye.n, its bias (plus
    the bias map's texel, weighted, where the scene has one), then the depth fall-off (where the
    terrain height below each pixel is given) and the distance fall-off (``to_eye_vector`` the
    unnormalized eye - position, (3, P)), (P,)."""
    F = type(u.murk)
    bias = np.full(cos_theta.shape, u.refract_bias, dtype=F)
    if u.bias_map:
        bias_texel = use["bias_map"].sample(water.bias_map, frag.attributes["uv"])[:, 0]
        bias = formulas.fresnel_bias(bias, u.bias_map_scale, bias_texel.astype(F))
    refract_wt = fresnel_weight(cos_theta, bias, u.refract_power)
    if u.depth_falloff > 0.0 and terrain_height is not None:
        depth = formulas.water_depth(u.height, terrain_height.astype(F))
        refract_wt = formulas.falloff(refract_wt, u.depth_falloff, depth)
    if u.distance_falloff > 0.0:
        d = to_eye_vector
        refract_wt = formulas.falloff(refract_wt, u.distance_falloff, formulas.eye_distance(d[0], d[1], d[2]))
    return refract_wt


def shade_water(frag, scene: Scene, refraction_map, reflection_map, time: float,
                terrain_height=None, *, uniforms) -> dict[str, np.ndarray]:
    """Shade the water's pixels.

    frag: the water mesh's fragments in the main pass (``passes.Fragments``): ``position`` (P,3)
    world, ``attributes["uv"]`` (P,2) with its derivatives ``dx["uv"]``/``dy["uv"]``, ``clip``
    (P,4) the interpolated clip position (the demo's ``projTexC = posH``), ``size`` (W, H) of
    the target. refraction_map / reflection_map: Textures of the maps.
    terrain_height: optional (P,) terrain height below each pixel (for ``depth_falloff``).
    uniforms: the frame's ``shading.uniforms.Water`` record (``frame_uniforms(...).water``);
    every constant below is one of its fields. The frame builds it, the shader only reads it.
    Returns per-pixel stages, channels first ((k, P) arrays, ``fresnel`` (P,)): ``wave_normal``,
    ``projected_uv``, ``perturbation``, ``fresnel``, ``specular``, ``reflect_color``,
    ``refract_color``, ``color`` (the final water colour).
    """
    u = uniforms
    F = type(u.murk)
    w = scene.water

    def c3(v):  # a constant colour or vector as a (3, 1) column, broadcast over the rows
        return v[:, None]

    use = samplers(scene.render)  # every lookup through its sampler (scene.samplers)
    normal = wave_normal(frag, w, u, use)  # 1-2

    # vectors in tangent space
    eye = c3(u.eye)
    position = channel_rows(frag.position, F)
    to_eye = _normalize(to_tangent(eye - position))
    light_vec = c3(u.to_light)  # normalize(to_tangent(-light.direction))

    # 3: Phong specular
    ln = _dot3(light_vec, normal)
    s = formulas.maximum(ln, F(0.0))
    r = formulas.reflect(ln, normal, light_vec)
    r_dot_eye = formulas.maximum(_dot3(r, to_eye), F(0.0))
    spec_t = detmath.pow(r_dot_eye, u.spec_power).astype(F, copy=False)

    # 4: projective texture coordinates
    clip = channel_rows(frag.clip, F)
    pu = formulas.projected_u(clip[0], clip[3])
    pv = formulas.projected_v(clip[1], clip[3])

    # 5: ripple perturbation with the v-edge modulation
    perturb = np.stack([formulas.perturbation_u(normal[0], u.ripple[0]),
                        formulas.perturbation_v(normal[2], u.ripple[1], formulas.v_perturb_mod(pv))])

    # 6: map lookups at the perturbed coordinates
    look = np.stack([pu + perturb[0], pv + perturb[1]], axis=1)
    map_kw = {}
    if u.map_trilinear:
        # The maps cover the screen: one output pixel steps 1/W in u and 1/H in v.
        map_kw["uv_dx"] = np.broadcast_to(np.array([u.map_du, 0.0], F), look.shape)
        map_kw["uv_dy"] = np.broadcast_to(np.array([0.0, u.map_dv], F), look.shape)
    reflect_col = channel_rows(use["reflection_map"].sample(reflection_map, look, **map_kw)[:, :3], F)
    refract_col = channel_rows(use["refraction_map"].sample(refraction_map, look, **map_kw)[:, :3], F)
    refract_col = murk_blend(refract_col, u)  # impurities: particles in the water tint what is seen through it

    # 7: Fresnel weight, with the optional per-pixel bias and falloffs
    refract_wt = refraction_weight(frag, w, u, use, _dot3(to_eye, normal), eye - position, terrain_height)

    # 8: lerp, material, lighting
    specular = formulas.specular(s, spec_t, c3(u.specular))
    color = water_color(reflect_col, refract_col, refract_wt, s, specular, u)

    return {
        "wave_normal": normal,
        "projected_uv": np.stack([pu, pv]),
        "perturbation": perturb,
        "fresnel": refract_wt.astype(F, copy=False),
        "specular": specular.astype(F, copy=False),
        "reflect_color": reflect_col,
        "refract_color": refract_col,
        "color": color.astype(F, copy=False),
    }
