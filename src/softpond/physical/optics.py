"""The optics of a water surface: Snell's law and the exact dielectric Fresnel reflectance
(docs/physics.md, "The physics").

Scalar numba functions (float64, no fastmath, only +, -, *, /, sqrt: the bits are machine
independent) that the ray kernel calls per pixel, and NumPy-facing wrappers for tests and the
study. Conventions: ``d`` is the unit direction the light travels *towards* the surface (from
the eye), ``n`` the unit surface normal on the side of ``d``'s origin (``dot(d, n) < 0``), ``n1``
the index of refraction on that side, ``n2`` the other.
"""

from __future__ import annotations

import math

import numpy as np
from ..jit import njit

WATER_IOR = 1.333
AIR_IOR = 1.000


@njit
def fresnel_s(cos_i, n1, n2):
    """Unpolarized reflectance R = (Rs + Rp) / 2 of a smooth dielectric boundary at incidence
    cosine ``cos_i`` (clamped to [0, 1]), light going from index ``n1`` into ``n2``; 1 beyond
    the critical angle (total internal reflection)."""
    c = min(max(cos_i, 0.0), 1.0)
    s = n1 / n2
    sin_t2 = s * s * (1.0 - c * c)
    if sin_t2 >= 1.0:
        return 1.0
    cos_t = math.sqrt(1.0 - sin_t2)
    rs = (n1 * c - n2 * cos_t) / (n1 * c + n2 * cos_t)
    rp = (n1 * cos_t - n2 * c) / (n1 * cos_t + n2 * c)
    return 0.5 * (rs * rs + rp * rp)


@njit
def refract_s(d, n, n1, n2, out):
    """Snell's law n1 sin θi = n2 sin θt: writes the unit refracted direction of ``d`` through
    ``n`` into ``out`` (3,) and returns True, or returns False on total internal reflection."""
    cos_i = -(d[0] * n[0] + d[1] * n[1] + d[2] * n[2])
    eta = n1 / n2
    k = 1.0 - eta * eta * (1.0 - cos_i * cos_i)
    if k < 0.0:
        return False
    a = eta * cos_i - math.sqrt(k)
    for j in range(3):
        out[j] = eta * d[j] + a * n[j]
    return True


@njit
def reflect_s(d, n, out):
    """The mirror direction d - 2 (d·n) n into ``out`` (3,)."""
    dn = d[0] * n[0] + d[1] * n[1] + d[2] * n[2]
    for j in range(3):
        out[j] = d[j] - 2.0 * dn * n[j]


@njit
def _fresnel_many(c, n1, n2, out):
    for i in range(c.shape[0]):
        out[i] = fresnel_s(c[i], n1, n2)


def fresnel(cos_i, n1: float = AIR_IOR, n2: float = WATER_IOR) -> np.ndarray:
    """The exact unpolarized Fresnel reflectance R = (Rs + Rp) / 2 at incidence cosines ``cos_i``
    (array or number, clamped to [0, 1]), light going from index ``n1`` into ``n2`` (from
    below the water: ``n1=WATER_IOR, n2=AIR_IOR``); 1 beyond the critical angle. float64, the
    kernel's own function (``fresnel_s``)."""
    c = np.asarray(cos_i, dtype=np.float64)
    out = np.empty(c.size, np.float64)
    _fresnel_many(np.ascontiguousarray(c.reshape(-1)), float(n1), float(n2), out)
    return out.reshape(c.shape)


def refract(d, n, n1: float = AIR_IOR, n2: float = WATER_IOR) -> np.ndarray | None:
    """The refracted unit direction of unit ``d`` (the way the light travels) through unit
    normal ``n`` on ``d``'s side (``dot(d, n) < 0``), from index ``n1`` into ``n2`` (3-vectors,
    Snell's law n1 sin θi = n2 sin θt), None on total internal reflection."""
    out = np.empty(3, np.float64)
    ok = refract_s(np.asarray(d, np.float64), np.asarray(n, np.float64), float(n1), float(n2), out)
    return out if ok else None


def transmitted_radiance_scale(n_eye: float, n_far: float) -> float:
    """(n_eye / n_far)²: what a renderer that keeps radiance over n² constant (Mitsuba 3 in
    its default radiance mode, PBRT) multiplies the refracted lobe by, and softpond does not
    (docs/physics.md, "Radiance convention"). The camera is in index ``n_eye``, the refracted
    ray goes on into ``n_far``: from above the water (1, 1.333) it is 1/n², about 0.563; from
    below (1.333, 1) n², about 1.777. Multiply softpond's refracted term, (1 - R) times the
    colour the refracted ray sees, by it to compare with such a renderer."""
    return (float(n_eye) / float(n_far)) ** 2


def critical_angle_deg(n1: float = WATER_IOR, n2: float = AIR_IOR) -> float:
    """asin(n2 / n1) in degrees (study and docs only, not on a bit path)."""
    return math.degrees(math.asin(n2 / n1))
