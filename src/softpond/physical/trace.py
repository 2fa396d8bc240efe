"""The per-pixel ray kernel of the physical water (docs/physics.md, "The physical frame").

For every water pixel: the surface point and normal the technique used, the reflected ray and
the Snell-refracted ray, the exact Fresnel reflectance, the closest hit of each ray in the BVH,
and ray differentials: the rays of the points half a pixel left, right, up and down (the
primary ray offset on the screen, met with the water's mean plane, bent by the same normal)
met with the plane of the hit triangle, whose barycentrics give the texture footprint.

float64, no fastmath; ``prange`` over pixels, each pixel writing only its own rows, so the
result does not depend on the thread count.
"""

from __future__ import annotations

import math

import numpy as np
from ..jit import njit, prange

from .bvh import closest_hit, plane_bary
from .optics import fresnel_s, reflect_s, refract_s

T_MIN = 1e-5  # world units: a secondary ray starts just off the water surface
OFFSETS = ((0.5, 0.0), (-0.5, 0.0), (0.0, 0.5), (0.0, -0.5))  # +x, -x, +y, -y half pixels


@njit
def _unit(v):
    n = math.sqrt(v[0] * v[0] + v[1] * v[1] + v[2] * v[2])
    if n > 0.0:
        for j in range(3):
            v[j] = v[j] / n


@njit
def _bend(kind, d, n, n1, n2, side, out):
    """The secondary direction of ``kind`` (0 reflect, 1 refract) into ``out``; False on total
    internal reflection. A direction that the perturbed normal sends to the wrong side of the
    mean water plane is mirrored back about it (the surface is flat at the scale of the scene)."""
    if kind == 0:
        reflect_s(d, n, out)
        if side * out[1] < 0.0:
            out[1] = -out[1]
        return True
    if not refract_s(d, n, n1, n2, out):
        return False
    if side * out[1] > 0.0:
        out[1] = -out[1]
    return True


@njit(parallel=True)
def trace_water(rays, optics, tree, out):
    """The arguments, grouped as tuples: ``rays`` = (points, eye, centre_dirs, step_x, step_y,
    normals): per pixel the water point, its view ray and the ray's steps to the next pixel,
    and the surface normal; ``optics`` = (n1, n2, plane_y, side); ``tree`` the scene's BVH
    (``BVH.arrays()``); ``out`` = (hit, hit_tb, dirs, refl, flags, diff_b, diff_ok).

    Fill, per pixel p: ``refl[p]`` the Fresnel reflectance; for kind j (0 reflect, 1 refract)
    ``hit[p, j]`` the BVH triangle index (-1: missed, -2: no ray, total internal reflection),
    ``hit_tb[p, j]`` (t, b1, b2), ``dirs[p, j]`` the direction, ``diff_b[p, j, k]`` the
    barycentrics of offset k of ``OFFSETS`` on the hit triangle's plane (``diff_ok``).
    ``flags[p]``: 1 where the normal faced away from the eye and the mean plane's was used."""
    n_px = rays[0].shape[0]
    for p in prange(n_px):
        _trace_pixel(p, rays, optics, tree, out)


@njit
def _trace_pixel(p, rays, optics, tree, out):
    """Pixel ``p`` of ``trace_water``. The tuples reach it whole: numba loses the writes to an
    array unpacked from a tuple inside a parfor (numba 0.68), so only this serial function
    unpacks them."""
    points, eye, centre_dirs, step_x, step_y, normals = rays
    n1, n2, plane_y, side = optics
    tris = tree[5]
    hit, hit_tb, dirs, refl, flags, diff_b, diff_ok = out
    d = np.empty(3)
    n = np.empty(3)
    for j in range(3):
        d[j] = centre_dirs[p, j]
        n[j] = side * normals[p, j]
    _unit(d)
    _unit(n)
    flags[p] = 0
    if d[0] * n[0] + d[1] * n[1] + d[2] * n[2] >= 0.0:
        n[0] = 0.0
        n[1] = side
        n[2] = 0.0
        flags[p] = 1
    cos_i = -(d[0] * n[0] + d[1] * n[1] + d[2] * n[2])
    refl[p] = fresnel_s(cos_i, n1, n2)
    o = np.empty(3)
    for j in range(3):
        o[j] = points[p, j]
    r = np.empty(3)
    res = np.empty(3)
    # the mean-plane point of the centre ray, from which the offset points are measured
    dy0 = centre_dirs[p, 1]
    for kind in range(2):
        if not _bend(kind, d, n, n1, n2, side, r):
            hit[p, kind] = -2
            for j in range(3):
                dirs[p, kind, j] = 0.0
                hit_tb[p, kind, j] = 0.0
            for k in range(4):
                diff_ok[p, kind, k] = False
            continue
        for j in range(3):
            dirs[p, kind, j] = r[j]
        res[0] = 0.0
        res[1] = 0.0
        res[2] = 0.0
        kk = closest_hit(tree, o, r, T_MIN, res)
        hit[p, kind] = kk
        for j in range(3):
            hit_tb[p, kind, j] = res[j]
        for k in range(4):
            diff_ok[p, kind, k] = False
            diff_b[p, kind, k, 0] = 0.0
            diff_b[p, kind, k, 1] = 0.0
        if kk < 0 or dy0 == 0.0:
            continue
        d2 = np.empty(3)
        o2 = np.empty(3)
        r2 = np.empty(3)
        b = np.empty(2)
        for k in range(4):
            sx = 0.5 if k == 0 else (-0.5 if k == 1 else 0.0)
            sy = 0.5 if k == 2 else (-0.5 if k == 3 else 0.0)
            for j in range(3):
                d2[j] = centre_dirs[p, j] + sx * step_x[j] + sy * step_y[j]
            if d2[1] == 0.0:
                continue
            t2 = (plane_y - eye[1]) / d2[1]
            t0 = (plane_y - eye[1]) / dy0
            for j in range(3):  # the offset point on the mean plane, relative to the centre
                o2[j] = points[p, j] + (d2[j] * t2 - centre_dirs[p, j] * t0)
            _unit(d2)
            if not _bend(kind, d2, n, n1, n2, side, r2):
                continue
            if plane_bary(tris, kk, o2, r2, b):
                diff_ok[p, kind, k] = True
                diff_b[p, kind, k, 0] = b[0]
                diff_b[p, kind, k, 1] = b[1]
