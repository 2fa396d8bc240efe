"""Homogeneous clip-space clipping (Sutherland-Hodgman), as numba kernels.

A triangle is clipped in 4D clip space, before the divide by w, against a list of planes
``(a, b, c, d)`` that keep ``a·x + b·y + c·z + d·w >= 0``: the near and far planes of the depth
convention, a guard band in x and y, and up to 8 user clip planes (the paper's water plane,
§2.2). Clipping before the divide is what makes triangles that cross w = 0 or lie behind the eye
come out right: a point behind the eye has w < 0 and fails the near plane, so it never reaches
the perspective divide.

Guard band instead of exact ±x/±y clipping: the x/y planes sit at ``|x| <= G·w`` with G chosen
so that screen coordinates stay within ±2^20 pixels of the viewport (``guard_band_scale``). That
bounds the 24.8 fixed-point vertices to 29 bits, so the int64 edge functions (products of two
differences) cannot overflow, while triangles that merely poke out of the viewport are not cut
(the scan is limited to the viewport/scissor rectangle instead), so they keep their exact shape.

Watertightness across a shared clipped edge: each intersection is computed from the
lexicographically smaller endpoint of the edge towards the other, whatever the traversal
direction and whichever side is inside. The two triangles that share an edge (traversing it in
opposite directions) then produce the same new vertex bit for bit, and so do the renders with a
plane ``p`` and with ``-p`` (t = d_a/(d_a - d_b) is invariant under negating both distances):
that is what makes clipping complementary (the Vulkan criterion) and crack-free.

Each clipped vertex also carries its barycentric coordinates with respect to the original
triangle (interpolated with the same t), so attributes are interpolated from the original
vertices and a clipped triangle shades exactly like the unclipped one.
"""

from __future__ import annotations

import numpy as np
from ..jit import njit

GUARD_BAND_PIXELS = float(1 << 20)
MAX_USER_PLANES = 8
N_FIXED_PLANES = 6  # near, far, -x, +x, -y, +y
MAX_POLY = 3 + N_FIXED_PLANES + MAX_USER_PLANES + 1


def guard_band_scale(width: int, height: int) -> tuple[float, float]:
    """G in |x| <= G·w (and for y) keeping screen coordinates within ±2^20 px of the viewport."""
    return GUARD_BAND_PIXELS / (0.5 * width), GUARD_BAND_PIXELS / (0.5 * height)


def fixed_planes(width: int, height: int, depth: str) -> np.ndarray:
    """The near, far and guard-band planes for a viewport and depth convention, (6, 4) float64."""
    gx, gy = guard_band_scale(width, height)
    if depth == "d3d":
        near = (0.0, 0.0, 1.0, 0.0)  # z >= 0
    elif depth == "gl":
        near = (0.0, 0.0, 1.0, 1.0)  # z >= -w
    else:
        raise ValueError(f"depth must be 'd3d' or 'gl', got {depth!r}")
    return np.array(
        [
            near,
            (0.0, 0.0, -1.0, 1.0),  # z <= w
            (1.0, 0.0, 0.0, gx),  # x >= -G w
            (-1.0, 0.0, 0.0, gx),  # x <= G w
            (0.0, 1.0, 0.0, gy),
            (0.0, -1.0, 0.0, gy),
        ],
        dtype=np.float64,
    )


@njit
def plane_distance(plane, x, y, z, w):
    return ((plane[0] * x + plane[1] * y) + plane[2] * z) + plane[3] * w


@njit
def _less(poly, i, j):
    for c in range(4):
        if poly[i, c] != poly[j, c]:
            return poly[i, c] < poly[j, c]
    return False


@njit
def edge_plane_point(pl, a, b, out):
    """The point where the edge of clip-space vertices ``a``, ``b`` meets plane ``pl``.

    Canonical like ``clip_polygon``'s intersections: stepped from the lexicographically smaller
    endpoint, so the two triangles sharing the edge, and the renders with ``pl`` and ``-pl``,
    get the same bits.
    """
    swap = False
    for c in range(4):
        if a[c] != b[c]:
            swap = b[c] < a[c]
            break
    if swap:
        a, b = b, a
    da = ((pl[0] * a[0] + pl[1] * a[1]) + pl[2] * a[2]) + pl[3] * a[3]
    db = ((pl[0] * b[0] + pl[1] * b[1]) + pl[2] * b[2]) + pl[3] * b[3]
    t = da / (da - db)
    for c in range(4):
        out[c] = a[c] + t * (b[c] - a[c])


@njit
def clip_polygon(planes, first_plane, poly, bary, n, tmp_poly, tmp_bary):
    """Clip the convex polygon ``poly[:n]`` (clip-space xyzw) against ``planes[first_plane:]``.

    ``bary[:n]`` are the vertices' barycentrics in the original triangle. Works in place on
    ``poly``/``bary`` (using ``tmp_*`` as scratch); returns the new vertex count (0 if gone).
    """
    for p in range(first_plane, planes.shape[0]):
        pl = planes[p]
        m = 0
        for i in range(n):
            j = i + 1 if i + 1 < n else 0
            di = plane_distance(pl, poly[i, 0], poly[i, 1], poly[i, 2], poly[i, 3])
            dj = plane_distance(pl, poly[j, 0], poly[j, 1], poly[j, 2], poly[j, 3])
            in_i = di >= 0.0
            in_j = dj >= 0.0
            if in_i:
                for c in range(4):
                    tmp_poly[m, c] = poly[i, c]
                for c in range(3):
                    tmp_bary[m, c] = bary[i, c]
                m += 1
            if in_i != in_j:
                # The new vertex depends only on the unordered edge and the plane up to sign:
                # always step from the lexicographically smaller endpoint a to the other.
                if _less(poly, i, j):
                    a, b, da, db = i, j, di, dj
                else:
                    a, b, da, db = j, i, dj, di
                t = da / (da - db)
                for c in range(4):
                    tmp_poly[m, c] = poly[a, c] + t * (poly[b, c] - poly[a, c])
                for c in range(3):
                    tmp_bary[m, c] = bary[a, c] + t * (bary[b, c] - bary[a, c])
                m += 1
        n = m
        for i in range(n):
            for c in range(4):
                poly[i, c] = tmp_poly[i, c]
            for c in range(3):
                bary[i, c] = tmp_bary[i, c]
        if n < 3:
            return 0
    return n
