"""Every per-pixel formula of the shaders, written once (issue 38).

Each function here is plain elementwise arithmetic that works on NumPy rows and columns (the
NumPy reference: ``shading.water``, ``shading.materials``, the physical reference and the probe
call it with (3, P) rows, (P,) weights and (3, 1) or scalar record values) and on float32
scalars: a kernel compiles it with ``njit(formula)`` and calls it per pixel and channel. Both
paths then round the same operations in the same order, so the NumPy reference and the
kernels give the same bits by construction, not by a second transcription.

Rules that keep both paths one formula (tests/test_formulas.py holds each):

- only ``+``, ``-``, ``*``, ``/``, ``np.sqrt``, ``np.abs`` and the four elementwise helpers below
  (``maximum``, ``minimum``, ``clip``, ``select``), whose NumPy meaning they keep on scalars:
  NaN propagates through ``maximum``/``minimum``, a tie (-0 against +0) gives the second
  operand, ``clip`` keeps a NaN and a -0;
- every constant is a float32 (a Python float would make numba's float32 scalars float64);
- a branch only on a uniform (``step``, ``luna_demo``), never on a pixel's value;
- augmented assignments only on a temporary the function made itself: on arrays they update it
  in place (no extra full-size array), on scalars they rebind; the same operations either way.

Each formula is also ``numba.extending.register_jitable``: a kernel, or another formula, calls
it by name and numba compiles it in place (``njit(formula)`` compiles it alone).

The powers (``detmath.pow``: the specular's and the Fresnel term's) are computed by the caller,
over a whole row or a kernel's chunk at once, and passed in as their results.
"""

from __future__ import annotations

import numpy as np
from numba.core import types
from numba.extending import overload, register_jitable

from .kernel_common import fclip, fmax, fmin

_ZERO = np.float32(0.0)
_ONE = np.float32(1.0)
_TWO = np.float32(2.0)
_THREE = np.float32(3.0)
_HALF = np.float32(0.5)
_MINUS_HALF = np.float32(-0.5)
CLOUD_WEIGHT = np.float32(0.85)  # the clouds' largest cover
CLOUD_MIN_UP = np.float32(0.02)  # the cloud plane's lowest d.y (its projection grows as 1 / d.y)
V_EDGE_EXPONENT = 10  # vPerturbMod's power of |v|, which ``v_perturb_mod`` writes out as x^2 x^8


# -- elementwise helpers: NumPy's ufuncs on arrays, kernel_common's scalar twins in a kernel --

def maximum(a, b):
    """``np.maximum(a, b)`` (in a kernel: ``kernel_common.fmax``, the same NaN and tie rules)."""
    return np.maximum(a, b)


def minimum(a, b):
    """``np.minimum(a, b)`` (in a kernel: ``kernel_common.fmin``)."""
    return np.minimum(a, b)


def clip(x, lo, hi):
    """``np.clip(x, lo, hi)`` (in a kernel: ``kernel_common.fclip``)."""
    return np.clip(x, lo, hi)


def select(cond, a, b):
    """``np.where(cond, a, b)`` (in a kernel: ``a if cond else b``)."""
    return np.where(cond, a, b)


# numba's own np.maximum on scalars takes the first operand on a tie (-0 against +0), not
# NumPy's second, and it has no np.clip or scalar np.where: a kernel gets the scalar twins.
def _scalars(*args) -> bool:
    return all(isinstance(a, (types.Float, types.Integer, types.Boolean)) for a in args)


@overload(maximum)
def _maximum_scalar(a, b):
    if _scalars(a, b):
        return lambda a, b: fmax(a, b)


@overload(minimum)
def _minimum_scalar(a, b):
    if _scalars(a, b):
        return lambda a, b: fmin(a, b)


@overload(clip)
def _clip_scalar(x, lo, hi):
    if _scalars(x, lo, hi):
        return lambda x, lo, hi: fclip(x, lo, hi)


@overload(select)
def _select_scalar(cond, a, b):
    if _scalars(cond, a, b):
        return lambda cond, a, b: a if cond else b


@register_jitable
def saturate(x):
    """HLSL ``saturate``: ``x`` clamped to [0, 1], a NaN kept (the frame's final colour)."""
    return minimum(maximum(x, _ZERO), _ONE)


# -- vectors -----------------------------------------------------------------------------------

@register_jitable
def dot3(ax, ay, az, bx, by, bz):
    """``(ax bx + ay by) + az bz``: the shaders' dot product, in its one order."""
    d = ax * bx
    d += ay * by
    d += az * bz
    return d


@register_jitable
def lerp(a, b, t):
    """``a + (b - a) t`` (the materials' blends; the water's step 8 has its own, ``final_mix``)."""
    return a + (b - a) * t


# -- the lit materials (terrain, column, textured) ---------------------------------------------

@register_jitable
def smoothstep(x, e0, width, step):
    """smoothstep of ``x`` between a record's edge ``(e0, width, step)`` (``uniforms.edge``):
    ``t = clip((x - e0) / width, 0, 1)``, ``(t t) (3 - 2 t)``; ``step`` (edges float32 cannot
    tell apart, such as at a water height of 1e15): ``x >= e0`` as 0 or 1."""
    if step:
        return select(x >= e0, _ONE, _ZERO)
    t = clip((x - e0) / width, _ZERO, _ONE)
    s = _THREE - _TWO * t
    t *= t
    t *= s
    return t


@register_jitable
def lit(color, n_dot_l, ambient, k_a, diffuse):
    """Per-pixel diffuse lighting of the directional light ([Luna06]): ``color (ambient k_a +
    diffuse max(n . L, 0))``, ``n_dot_l`` the renormalized normal's dot with the ``Light``
    record's ``to_light``, ``ambient`` and ``diffuse`` the record's, ``k_a`` the material's."""
    return color * (ambient * k_a + diffuse * maximum(n_dot_l, _ZERO))


@register_jitable
def mud_tinted(sand, mud_tint, mud):
    """The underwater floor: the sand darkened towards mud, ``sand lerp(1, mud_tint, mud)``."""
    return sand * lerp(_ONE, mud_tint, mud)


@register_jitable
def rock_weight(by_height, by_slope, mud):
    """The rock layer's weight: by height, or by slope where the floor is not mud."""
    return maximum(by_height, by_slope * (_ONE - mud))


@register_jitable
def terrain_color(sand, grass, rock, grass_w, rock_w):
    """The terrain's layers blended: ``lerp(lerp(sand, grass, grass_w), rock, rock_w)``."""
    return lerp(lerp(sand, grass, grass_w), rock, rock_w)


# -- the sky -----------------------------------------------------------------------------------

@register_jitable
def sky_rise(up):
    """The gradient's weight at ``up`` = d.y: a quick rise above the horizon, then slowly to
    the zenith, ``1 - (1 - clip(up, 0, 1))^3``."""
    t = _ONE - clip(up, _ZERO, _ONE)
    return _ONE - (t * t) * t


@register_jitable
def cloud_coord(d, up, cloud_scale):
    """A cloud-plane coordinate of the direction component ``d`` (d.x or d.z):
    ``(d / max(up, 0.02)) cloud_scale``."""
    return (d * (_ONE / maximum(up, CLOUD_MIN_UP))) * cloud_scale


@register_jitable
def cloud_cover(by_density, by_fade):
    """The clouds' weight: the cover's smoothstep of the fBm density times their fade-in above
    the horizon, at most 0.85."""
    return (by_density * by_fade) * CLOUD_WEIGHT


@register_jitable
def sky_color(horizon, zenith, cloud_color, haze, rise, cover, below):
    """The sky: the horizon-zenith gradient by ``rise``, clouds over it by ``cover``, the haze
    below the horizon by ``below``."""
    return lerp(lerp(lerp(horizon, zenith, rise), cloud_color, cover), haze, below)


# -- the water (paper §2.3-§4) -----------------------------------------------------------------

@register_jitable
def reflect(n_dot_l, n, to_light):
    """Step 3: a component of ``reflect(-L, n) = 2 (L.n) n - L``."""
    r = (_TWO * n_dot_l) * n
    r -= to_light
    return r


@register_jitable
def specular(s, powered, color):
    """Step 3's specular term: ``t color``, ``t`` = ``powered`` (pow(max(r.toEye, 0),
    spec_power)) cut to 0 where the light is behind the surface (``s`` = max(L.n, 0) <= 0; a
    NaN ``s`` keeps the pow)."""
    return select(s <= _ZERO, _ZERO, powered) * color


@register_jitable
def projected_u(cx, cw):
    """Step 4: ``u = 0.5 x/w + 0.5`` of the clip position."""
    return _HALF * (cx * (_ONE / cw)) + _HALF


@register_jitable
def projected_v(cy, cw):
    """Step 4: ``v = -0.5 y/w + 0.5`` of the clip position."""
    return _MINUS_HALF * (cy * (_ONE / cw)) + _HALF


@register_jitable
def v_perturb_mod(v):
    """Step 5's v-edge modulation ``vPerturbMod = 1 - |v|^V_EDGE_EXPONENT`` (``detmath.ipow``'s
    order for 10: x^2 times x^8, x^8 by squaring x^4), so lookups near the bottom edge are not
    clamped."""
    a = np.abs(v)
    a2 = a * a
    a8 = a2 * a2
    a8 *= a8
    return _ONE - (_ONE * a2) * a8


@register_jitable
def perturbation_u(nx, ripple_u):
    """Step 5: the map u's perturbation, ``normal.x ripple.x``."""
    return nx * ripple_u


@register_jitable
def perturbation_v(nz, ripple_v, vmod):
    """Step 5: the map v's perturbation, ``(normal.z ripple.y) vPerturbMod``."""
    return (nz * ripple_v) * vmod


@register_jitable
def fresnel_bias(refract_bias, bias_map_scale, texel):
    """Step 7's bias with a bias map: ``refract_bias + bias_map_scale texel``."""
    return refract_bias + bias_map_scale * texel


@register_jitable
def refract_weight(bias, powered):
    """Step 7, the paper's ``refractWt = saturate(bias + pow(max(toEye.n, 0), refract_power))``,
    ``powered`` the pow's result."""
    return saturate(bias + powered)


@register_jitable
def water_depth(height, ground):
    """Step 7's depth under the water plane: ``max(height - ground, 0)``."""
    return maximum(height - ground, _ZERO)


@register_jitable
def eye_distance(dx, dy, dz):
    """Step 7's distance to the eye of the world vector (dx, dy, dz) = eye - position."""
    return np.sqrt(dot3(dx, dy, dz, dx, dy, dz))


@register_jitable
def falloff(wt, rate, amount):
    """Step 7's fall-offs: the weight ``wt / (1 + rate amount)`` by depth or by distance."""
    return wt / (_ONE + rate * amount)


@register_jitable
def murk_mix(c, murk, murk_color):
    """The impurity layer (paper §2.3: particles in the water tint what is seen through it):
    ``(1 - murk) c + murk_color`` of a refracted colour ``c``, ``murk_color`` = murk *
    impurity_color (with a float64 record, float64: the float32 one is exact)."""
    return (_ONE - murk) * c + murk_color


@register_jitable
def final_mix(reflect, refract, wt, s, specular, diffuse, ambient, light_diffuse, light_ambient, luna_demo):
    """Step 8 (paper §4 and the demo's final colour, docs/reference.md): ``lerp(reflect,
    refract, wt)`` modulated by the material's ambient and diffuse terms, plus the specular
    term: ``((ambient col) light_ambient + (diffuse col s) light_diffuse) + specular``, or with
    ``luna_demo`` the original demo's ``(diffuse col) light_diffuse + specular`` (no ambient
    term, the diffuse term not scaled by ``s`` = max(L.n, 0))."""
    # lerp(reflect, refract, w) as (1 - w)·a + w·b: exact at w = 0 and w = 1, so the Fresnel
    # extremes show one map bit for bit (a + w·(b - a) can miss b by an ulp at w = 1).
    col = (_ONE - wt) * reflect
    col += wt * refract
    diffuse_mtrl = diffuse * col
    if luna_demo:
        diffuse_mtrl *= light_diffuse  # diffuse_mtrl * diffuse + specular
        diffuse_mtrl += specular
        return diffuse_mtrl
    color = ambient * col  # (ambient + s * diffuse_mtrl * diffuse) + specular
    color *= light_ambient
    diffuse_mtrl *= s
    diffuse_mtrl *= light_diffuse
    color += diffuse_mtrl
    color += specular
    return color
