"""The triangle rasterizer: clip-space triangles in, a visibility buffer out.

Pipeline for one draw (llvmpipe's split of setup and rasterization, nvdiffrast's arrays in and
out):

1. **Setup**, per vertex (``_vertex_kernel``) then per triangle (``_triangle_kernel``), both
   parallel: discard triangles with a non-finite position or clip distance (D3D11 discards
   them too), trivially reject those wholly outside one plane (outcodes), and for those inside
   the fixed planes project to the screen: viewport transform with pixel
   centres at +0.5 and y down (D3D: ``X = (x/w + 1)·W/2``, ``Y = (1 - y/w)·H/2``), then snap to
   exactly 8 fractional bits with round-half-to-even. Orientation, culling and zero-area
   rejection are decided on the snapped positions, in exact integers.
2. **Clip** the triangles that cross a plane, once each, in parallel (``_piece_kernel``, into
   ``Pieces``, which every band of the scan reads). Those that cross the near, far or guard-band
   planes are clipped against them in homogeneous clip space (``clip.clip_polygon``,
   Sutherland-Hodgman), then the polygon is fan-triangulated and each piece set up like 1.
   User clip planes never create vertices: a triangle (or a fan piece of a near/far-clipped
   polygon) is scanned whole, with each cutting plane's cut line as an extra edge
   (``_user_cuts``): the same polygon, but the original edges keep their snapped positions,
   which makes rendering with ``p`` and ``-p`` cover the unclipped pixels exactly once (the
   water plane's case, paper §2.2).
3. **Scan** (``_scan_triangle``): exact int64 edge functions evaluated at pixel centres, the
   top-left fill rule, a depth test, and a write of triangle id, perspective-correct
   barycentrics (relative to the *original* triangle) and depth.

Draw order: the scan runs triangles in index order; threads split the screen into interleaved
bands of 8 rows, each thread owning whole rows, so every pixel sees the triangles in draw order
whatever the thread count and the output is bit-identical for 1 or N threads. With ``less`` the
first triangle drawn wins a depth tie, as on a GPU.

Winding: a triangle is *clockwise* when its vertices turn clockwise on screen (y down), which
is a positive signed area ``(X1-X0)(Y2-Y0) - (X2-X0)(Y1-Y0)`` here. The paper's D3D9 default
``D3DCULL_CCW`` culls counter-clockwise triangles: clockwise is front. ``cull`` names the
winding that is removed: ``"ccw"`` (D3D9 default), ``"cw"`` (the paper's reflection pass) or
``"none"``.

Depth: the window depth is ``z/w`` ("d3d", 0 <= z <= w) or ``0.5·z/w + 0.5`` ("gl",
-w <= z <= w), interpolated linearly in screen space (as GPUs do), clamped to [0, 1] and stored
as float32; the depth test compares float32 values.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from functools import lru_cache
from typing import NamedTuple

import numba
import numpy as np
from ..jit import njit, prange, readonly

from .. import threads
from . import buffers
from .clip import MAX_POLY, MAX_USER_PLANES, N_FIXED_PLANES, clip_polygon, edge_plane_point, fixed_planes

SUBPIXEL_BITS = 8
SUBPIXEL = 1 << SUBPIXEL_BITS
BAND_SHIFT = 3  # threads own interleaved bands of 2**3 = 8 rows

CULL_MODES = {"none": 0, "cw": 1, "ccw": 2}
DEPTH_TESTS = {"less": 0, "less-equal": 1, "always": 2}

# setup status codes
_REJECTED, _READY, _NEEDS_CLIP, _NONFINITE, _DEGENERATE, _CULLED, _USER_CUT, _SCISSORED = 0, 1, 2, 3, 4, 5, 6, 7
_SWAP = 8  # status flag: scan with v1 and v2 swapped
_WEIGHT_SLACK = 0.01  # screen weights below -0.01 at a covered centre: the snapped ones; and the
# perspective weights' negative part at most 0.01 of their positive part (_scan_triangle)
# Every barycentric the scan writes, b0, b1 and b2 = 1 - b0 - b1, lies in [-BARY_EPS, 1 + BARY_EPS]:
# s / (1 - s) from the slack s (_scan_triangle), 2^-22 for the float64 rounding and the two float32
# roundings of the stored pair (docs/stability.md, "Bounded barycentrics").
BARY_EPS = _WEIGHT_SLACK / (1.0 - _WEIGHT_SLACK) + 2.0**-22
_NONFINITE_BIT = 1 << 31
_FIXED_MASK = (1 << N_FIXED_PLANES) - 1
# what setup did with a clipped triangle (Pieces.fate; 0: a user-cut one, no clipping)
_S_CLIP_GONE, _S_CLIP_CULLED, _S_CLIP_DEGENERATE, _S_CLIP_DRAWN = 1, 2, 3, 4
_N_SCAN_STATS = 5


@njit(parallel=True)
def _fill_kernel(rows, value):
    n, k = rows.shape
    step = 1 << 14
    for c in prange((n + step - 1) // step):
        _fill_rows(rows[c * step:min(n, c * step + step)], value)


@njit
def _fill_rows(rows, value):
    if value.shape[0] == 1:  # one value: a flat loop, which LLVM turns into wide stores
        flat = rows.reshape(-1)
        v = value[0]
        for i in range(flat.shape[0]):
            flat[i] = v
    else:
        for i in range(rows.shape[0]):
            for j in range(rows.shape[1]):
                rows[i, j] = value[j]


def filled(shape, value, dtype) -> np.ndarray:
    """``np.full(shape, value, dtype)`` (``value`` a scalar, or one per element of the last
    axis), written by all threads: a fresh frame-sized buffer's first touch is mostly page
    faults, which one thread alone takes serially (a pass's clears); on a block of an earlier
    frame where one is free (``buffers.empty``), whose pages are mapped already."""
    a = buffers.empty(shape, dtype)
    v = np.asarray(value, dtype=dtype).reshape(-1)
    k = a.shape[-1] if v.size > 1 else 1
    if v.size not in (1, k):
        raise ValueError(f"value must be a scalar or one per element of the last axis, got {value!r}")
    if v.size > 1 and np.all(v == v[0]) and np.all(np.signbit(v) == np.signbit(v[0])):
        v = v[:1]  # the same value in every channel (the clear colour): the scalar path
    with threads.sized("texels", a.size):
        _fill_kernel(a.reshape(-1, k), v)
    return a


@dataclass
class Visibility:
    """The visibility buffer of a render target (nvdiffrast's ``rast`` output, split by name).

    tri_id: (H, W) int32, the id of the triangle seen at each pixel (``id_offset`` + index), -1
        where nothing was drawn.
    bary: (H, W, 2) float32, perspective-correct barycentrics (b0, b1) of the pixel centre in
        that triangle; b2 = 1 - b0 - b1. All three lie in [-BARY_EPS, 1 + BARY_EPS] at every
        drawn pixel, and in [0, 1] (b2 within 2^-24) where the centre is inside the unsnapped
        triangle.
    depth: (H, W) float32 window depth in [0, 1], 1 where cleared.
    """

    tri_id: np.ndarray
    bary: np.ndarray
    depth: np.ndarray

    @classmethod
    def empty(cls, width: int, height: int, clear_depth: float = 1.0) -> Visibility:
        width, height = _check_size(width, height)
        return cls(
            tri_id=filled((height, width), -1, np.int32),
            bary=filled((height, width, 2), 0.0, np.float32),
            depth=filled((height, width), clear_depth, np.float32),
        )

    @property
    def width(self) -> int:
        return self.tri_id.shape[1]

    @property
    def height(self) -> int:
        return self.tri_id.shape[0]


@dataclass
class RasterStats:
    """What a draw did with its triangles (counts add up to ``triangles``; see module docs)."""

    triangles: int = 0
    drawn: int = 0  # reached the scan (unclipped, or clipped to a non-empty polygon)
    clipped: int = 0  # needed clipping (of these, some may be drawn)
    rejected: int = 0  # outside a plane (trivially, or clipped away entirely) or the scissor's pixel centres
    culled: int = 0
    degenerate: int = 0  # zero area after snapping
    discarded_nonfinite: int = 0  # NaN/Inf position or clip distance
    pixels_written: int = 0  # fragments that passed the depth test

    def __add__(self, other: RasterStats) -> RasterStats:
        return RasterStats(*[getattr(self, n) + getattr(other, n) for n in _STAT_NAMES])


_STAT_NAMES = tuple(f.name for f in fields(RasterStats))  # in field order (a pass adds one per draw)


def _check_size(width, height) -> tuple[int, int]:
    for name, v in (("width", width), ("height", height)):
        if isinstance(v, bool) or int(v) != v or not (1 <= int(v) <= 32768):
            raise ValueError(f"{name} must be an integer in 1..32768, got {v!r}")
    return int(width), int(height)


# ----------------------------------------------------------------------------------------------
# numba kernels


@njit
def _edge_is_top_left(xa, ya, xb, yb):
    """Top-left rule for an edge a->b of a positive-area (clockwise, y-down) triangle.

    A left edge goes up the screen (dy < 0); a top edge is horizontal and goes right.
    """
    dy = yb - ya
    return dy < 0 or (dy == 0 and (xb - xa) > 0)


@njit
def _project(x, y, z, w, width, height, depth_gl):
    """Viewport transform of one clip-space vertex -> (X, Y snapped 24.8, sx, sy, zwin, 1/w)."""
    iw = 1.0 / w
    sx = (x * iw + 1.0) * (0.5 * width)
    sy = (1.0 - y * iw) * (0.5 * height)
    zn = z * iw
    if depth_gl:
        zn = 0.5 * zn + 0.5
    return np.int64(np.rint(sx * SUBPIXEL)), np.int64(np.rint(sy * SUBPIXEL)), sx, sy, zn, iw


@njit
def _row_span(e, dx, px0, lo, hi):
    """Narrow [lo, hi] to the pixels where ``e + (px - px0)·dx > 0`` may hold.

    A float estimate widened by 2 pixels, so it never drops a covered pixel; the exact integer
    test still decides each pixel inside the span.
    """
    if dx == 0:
        return (lo, hi) if e > 0 else (lo, lo - 1)
    k = -np.float64(e) / np.float64(dx)  # e + k·dx = 0
    if dx > 0:
        return max(lo, px0 + np.int64(np.floor(k)) - 2), hi
    return lo, min(hi, px0 + np.int64(np.ceil(k)) + 2)


@njit
def _inside_extra(cuts, n_cuts, holes, n_holes, qx, qy):
    """Whether the sub-pixel point (qx, qy) passes the extra edges of ``_scan_triangle``: inside
    every cut edge (``_user_cuts``) and outside every hole triangle (``_fan_holes``).

    Its own function, behind one test in the scan loop, because it runs only for the few
    triangles a user plane cuts or whose clipped polygon has holes; written in the loop, each
    of its loops made LLVM version the whole pixel loop, doubling the kernel's compile time.
    """
    for q in range(n_cuts):
        ec = (cuts[q, 2] - cuts[q, 0]) * (qy - cuts[q, 1]) - (cuts[q, 3] - cuts[q, 1]) * (qx - cuts[q, 0])
        if ec + cuts[q, 4] <= 0:
            return False
    return not _in_holes(holes, n_holes, qx, qy)


@njit
def _in_holes(holes, n_holes, qx, qy):
    """Whether the sub-pixel point (qx, qy) is inside one of the hole triangles (``_fan_holes``)."""
    for q in range(n_holes):
        inside = True
        for r in range(3 * q, 3 * q + 3):  # its three edges, rows laid out as ``cuts``
            e = (holes[r, 2] - holes[r, 0]) * (qy - holes[r, 1]) - (holes[r, 3] - holes[r, 1]) * (qx - holes[r, 0])
            if e + holes[r, 4] <= 0:
                inside = False
                break
        if inside:
            return True
    return False


@njit
def _outside_original(q0, q1, q2, vb):
    """Whether the perspective weights ``q`` of a scanned piece, carried into the original
    triangle (``vb``: the piece's vertices' barycentrics in it), have a negative part above
    _WEIGHT_SLACK of their positive part: the centre is then outside the original triangle
    itself, not just across an inner edge of a clipped polygon's fan (``_scan_triangle``)."""
    neg = 0.0
    pos = 0.0
    for c in range(3):
        n = (q0 * vb[0, c] + q1 * vb[1, c]) + q2 * vb[2, c]
        if n < 0.0:
            neg -= n
        else:
            pos += n
    return not (neg <= _WEIGHT_SLACK * pos)


@njit(inline="always")
def _scan_triangle(xs, ys, f, zs, iws, vb, extra, out_id, rows, test, target):
    """Scan one snapped triangle of positive area over the rows this thread owns.

    The arguments, grouped as tuples (numba passes them unboxed, at no cost): ``xs``, ``ys`` the
    snapped vertices (X0, X1, X2), (Y0, Y1, Y2); ``zs`` their depths; ``iws`` their 1/w;
    ``extra`` = (cuts, n_cuts, holes, n_holes); ``rows`` = (scissor, band, n_bands): the pixels
    this thread may write; ``test`` = (depth_func, depth_write); ``target`` = (tri_id, bary,
    depth), the buffers written.

    Coverage comes from the snapped integer vertices (X, Y); the interpolation weights come
    from the unsnapped float64 screen positions ``f = (x0, y0, x1, y1, x2, y2)``, so attributes
    and depth are exact to float precision at the pixel centre rather than off by up to 1/256
    pixel of snapping (falling back to the snapped ones where the unsnapped triangle is
    degenerate or flipped). ``vb`` (3, 3): each vertex's barycentrics in the original
    triangle. ``cuts[:n_cuts]`` are extra edges (Xa, Ya, Xb, Yb, bias) a pixel must also be
    inside: the user clip planes' cut lines (see ``_user_cuts``). ``holes[:n_holes]`` are
    triangles (3 such edges each) a pixel must be outside: the flipped fan pieces of a clipped
    polygon (see ``_fan_holes``). Returns the pixels written.
    """
    X0, X1, X2 = xs
    Y0, Y1, Y2 = ys
    z0, z1, z2 = zs
    iw0, iw1, iw2 = iws
    cuts, n_cuts, holes, n_holes = extra
    scissor, band, n_bands = rows
    depth_func, depth_write = test
    tri_id, bary, depth = target
    area = (X1 - X0) * (Y2 - Y0) - (X2 - X0) * (Y1 - Y0)
    fx0, fy0, fx1, fy1, fx2, fy2 = f[0], f[1], f[2], f[3], f[4], f[5]
    farea = (fx1 - fx0) * (fy2 - fy0) - (fx2 - fx0) * (fy1 - fy0)
    if not (farea > 0.0):
        fx0, fy0, fx1, fy1, fx2, fy2 = X0 / SUBPIXEL, Y0 / SUBPIXEL, X1 / SUBPIXEL, Y1 / SUBPIXEL, X2 / SUBPIXEL, Y2 / SUBPIXEL
        farea = area / (SUBPIXEL * SUBPIXEL)
    inv_farea = 1.0 / farea
    inv_area = 1.0 / np.float64(area)
    half = SUBPIXEL // 2
    xmin = min(X0, min(X1, X2))
    xmax = max(X0, max(X1, X2))
    # Pixel i has its centre at i*256 + 128: candidates are the centres inside the bbox.
    px0 = max(scissor[0], (xmin - half + SUBPIXEL - 1) // SUBPIXEL)
    px1 = min(scissor[2] - 1, (xmax - half) // SUBPIXEL)
    py0, py1 = _rows_of(Y0, Y1, Y2, scissor)
    if px0 > px1 or py0 > py1:
        return 0
    # Edge e_k is opposite vertex k: e0 = E(v1->v2), e1 = E(v2->v0), e2 = E(v0->v1).
    # E(a->b)(p) = (Xb-Xa)(py-Ya) - (Yb-Ya)(px-Xa); > 0 inside for positive area.
    b0 = 1 if _edge_is_top_left(X1, Y1, X2, Y2) else 0
    b1 = 1 if _edge_is_top_left(X2, Y2, X0, Y0) else 0
    b2 = 1 if _edge_is_top_left(X0, Y0, X1, Y1) else 0
    dx0 = -(Y2 - Y1) * SUBPIXEL
    dx1 = -(Y0 - Y2) * SUBPIXEL
    dx2 = -(Y1 - Y0) * SUBPIXEL
    written = 0
    n_extra = n_cuts + n_holes
    sx = px0 * SUBPIXEL + half
    # The band's own blocks of rows, without a test per row: the first block at or after py0's
    # whose index is ``band`` modulo n_bands, then every n_bands-th.
    first = (py0 >> BAND_SHIFT) + (band - (py0 >> BAND_SHIFT)) % n_bands
    for blk in range(first, (py1 >> BAND_SHIFT) + 1, n_bands):
        for py in range(max(py0, blk << BAND_SHIFT), min(py1, ((blk + 1) << BAND_SHIFT) - 1) + 1):
            sy = py * SUBPIXEL + half
            cy = py + 0.5
            e0 = (X2 - X1) * (sy - Y1) - (Y2 - Y1) * (sx - X1) + b0
            e1 = (X0 - X2) * (sy - Y2) - (Y0 - Y2) * (sx - X2) + b1
            e2 = (X1 - X0) * (sy - Y0) - (Y1 - Y0) * (sx - X0) + b2
            lo, hi = px0, px1
            if px1 - px0 > 16:  # wide rows: jump to the span the edges allow (tests stay exact)
                lo, hi = _row_span(e0, dx0, px0, lo, hi)
                lo, hi = _row_span(e1, dx1, px0, lo, hi)
                lo, hi = _row_span(e2, dx2, px0, lo, hi)
                if lo > hi:
                    continue
                k = lo - px0
                e0 += k * dx0
                e1 += k * dx1
                e2 += k * dx2
            for px in range(lo, hi + 1):
                inside = e0 > 0 and e1 > 0 and e2 > 0
                if inside and n_extra > 0:
                    inside = _inside_extra(cuts, n_cuts, holes, n_holes, px * SUBPIXEL + half, sy)
                if inside:
                    cx = px + 0.5
                    l0 = ((fx2 - fx1) * (cy - fy1) - (fy2 - fy1) * (cx - fx1)) * inv_farea
                    l1 = ((fx0 - fx2) * (cy - fy2) - (fy0 - fy2) * (cx - fx2)) * inv_farea
                    l2 = ((fx1 - fx0) * (cy - fy0) - (fy1 - fy0) * (cx - fx0)) * inv_farea
                    if not (l0 > -_WEIGHT_SLACK and l1 > -_WEIGHT_SLACK and l2 > -_WEIGHT_SLACK):
                        # A sliver that snapping widened: the unsnapped triangle is far from this
                        # covered centre and would extrapolate; the snapped weights are in [0, 1].
                        l0 = (e0 - b0) * inv_area
                        l1 = (e1 - b1) * inv_area
                        l2 = (e2 - b2) * inv_area
                    z = (l0 * z0 + l1 * z1) + l2 * z2
                    z = min(max(z, 0.0), 1.0)
                    zf = np.float32(z)
                    d = depth[py, px]
                    if depth_func == 2 or (depth_func == 0 and zf < d) or (depth_func == 1 and zf <= d):
                        # Perspective weights b_i = q_i / sum q_j, q_i = l_i / w_i. A centre that
                        # only snapping covers has a small negative l_i, which a much larger 1/w_i
                        # can amplify until it cancels the sum (the weights then blow up). So the
                        # negative part may be at most _WEIGHT_SLACK of the positive part, in this
                        # piece's weights or else in the original triangle's (a fan piece of a
                        # clipped polygon extrapolates exactly across its inner edges); past both it
                        # is dropped (the centre clamped onto the piece's edge). Every weight is
                        # then in [-s/(1-s), 1 + s/(1-s)], s = _WEIGHT_SLACK, by construction, and
                        # in [0, 1] wherever the centre is inside (docs/stability.md, "Bounded
                        # barycentrics"). Pixels within the bound keep their operations and bits.
                        q0 = l0 * iw0
                        q1 = l1 * iw1
                        q2 = l2 * iw2
                        qs = (q0 + q1) + q2
                        qn = (min(q0, 0.0) + min(q1, 0.0)) + min(q2, 0.0)
                        if -qn > _WEIGHT_SLACK * (qs - qn) and _outside_original(q0, q1, q2, vb):
                            q0 = max(q0, 0.0)
                            q1 = max(q1, 0.0)
                            q2 = max(q2, 0.0)
                            qs = (q0 + q1) + q2
                        if not (qs > 0.0 and qs < np.inf):  # underflow, or an overflowing weight
                            # the snapped weights (e_i - bias_i) / area: >= 0 exactly (a covered
                            # centre), summing to 1
                            a0 = (e0 - b0) * inv_area
                            a1 = (e1 - b1) * inv_area
                            a2 = (e2 - b2) * inv_area
                            q0 = a0 * iw0
                            q1 = a1 * iw1
                            q2 = a2 * iw2
                            qs = (q0 + q1) + q2
                            if not (qs > 0.0 and qs < np.inf):  # a 1/w overflowed (w < 1e-308)
                                q0, q1, q2 = a0, a1, a2  # the snapped screen-space weights
                                qs = (q0 + q1) + q2
                        s = 1.0 / qs
                        q0 *= s
                        q1 *= s
                        q2 *= s
                        tri_id[py, px] = out_id
                        bary[py, px, 0] = np.float32((q0 * vb[0, 0] + q1 * vb[1, 0]) + q2 * vb[2, 0])
                        bary[py, px, 1] = np.float32((q0 * vb[0, 1] + q1 * vb[1, 1]) + q2 * vb[2, 1])
                        if depth_write:
                            depth[py, px] = zf
                        written += 1
                e0 += dx0
                e1 += dx1
                e2 += dx2
    return written


@njit
def _user_cuts(tv, planes, width, height, depth_gl, pt, cuts):
    """Cut lines of the user clip planes across a triangle ``tv`` (3 clip-space vertices, in
    scan order) that no fixed plane cuts: a triangle, or a piece of a near/far-clipped polygon.

    Instead of re-triangulating the clipped polygon, the triangle is scanned whole with one
    extra edge per cutting plane: from the point where its boundary, walked in scan order,
    leaves the plane's kept side to the point where it comes back. Both points are canonical
    edge intersections, snapped like vertices, so a pixel on the cut line goes to exactly one of
    the renders with ``p`` and ``-p`` (reversing an edge flips the top-left rule), and pixels
    along the original edges keep exactly their unclipped coverage: the Vulkan complementarity
    criterion holds exactly. A cut whose two points snap together (the plane shaves less than
    1/256 px off a corner) keeps the triangle whole if two vertices are kept and drops it if one
    is, which is again complementary. Returns the number of cuts, or -1: nothing is kept.
    """
    n = 0
    for p in range(N_FIXED_PLANES, planes.shape[0]):
        pl = planes[p]
        n_in = 0
        for k in range(3):
            d = ((pl[0] * tv[k, 0] + pl[1] * tv[k, 1]) + pl[2] * tv[k, 2]) + pl[3] * tv[k, 3]
            if d >= 0.0:
                n_in += 1
        if n_in == 3:
            continue
        if n_in == 0:
            return -1
        ex_x = ex_y = en_x = en_y = np.int64(0)
        for k in range(3):
            a = tv[k]
            b = tv[(k + 1) % 3]
            da = ((pl[0] * a[0] + pl[1] * a[1]) + pl[2] * a[2]) + pl[3] * a[3]
            db = ((pl[0] * b[0] + pl[1] * b[1]) + pl[2] * b[2]) + pl[3] * b[3]
            if (da >= 0.0) != (db >= 0.0):
                edge_plane_point(pl, a, b, pt)
                if not (pt[3] > 0.0):  # rounded onto the eye point: no screen position
                    return -1
                X, Y, _, _, _, _ = _project(pt[0], pt[1], pt[2], pt[3], width, height, depth_gl)
                if da >= 0.0:
                    ex_x, ex_y = X, Y
                else:
                    en_x, en_y = X, Y
        if ex_x == en_x and ex_y == en_y:
            if n_in == 1:
                return -1
            continue
        cuts[n, 0] = ex_x
        cuts[n, 1] = ex_y
        cuts[n, 2] = en_x
        cuts[n, 3] = en_y
        cuts[n, 4] = 1 if _edge_is_top_left(ex_x, ex_y, en_x, en_y) else 0
        n += 1
    return n


@njit(parallel=True)
def _vertex_kernel(pos, planes, width, height, depth_gl, outcode, vx, vy, vf, vz, viw):
    """Per vertex (done once, shared by every triangle using it, like a GPU's post-transform
    cache): a bit per plane the vertex is outside of (bit 31: non-finite position or
    distance), and for vertices inside all fixed planes the projected, snapped position."""
    n_planes = planes.shape[0]
    for i in prange(pos.shape[0]):
        x = np.float64(pos[i, 0])
        y = np.float64(pos[i, 1])
        z = np.float64(pos[i, 2])
        w = np.float64(pos[i, 3])
        code = 0
        if not (np.isfinite(x) and np.isfinite(y) and np.isfinite(z) and np.isfinite(w)):
            code = _NONFINITE_BIT
        else:
            for p in range(n_planes):
                d = ((planes[p, 0] * x + planes[p, 1] * y) + planes[p, 2] * z) + planes[p, 3] * w
                if not np.isfinite(d):
                    code |= _NONFINITE_BIT
                elif d < 0.0:
                    code |= 1 << p
            if not (w > 0.0):  # the eye point (w = 0 on every plane): no screen position
                code |= 1
        outcode[i] = code
        if code & _FIXED_MASK == 0:
            X, Y, fx, fy, zw, iw = _project(x, y, z, w, width, height, depth_gl)
            vx[i] = X
            vy[i] = Y
            vf[i, 0] = fx
            vf[i, 1] = fy
            vz[i] = zw
            viw[i] = iw


@njit
def _outside_scissor(X0, Y0, X1, Y1, X2, Y2, scissor):
    """Whether the snapped triangle's bounding box holds pixel centres, none of them inside
    ``scissor`` (the viewport, or less): ``_scan_triangle``'s candidate rows and columns,
    computed the same way, are then empty, so the scan would write nothing (user cuts and holes
    only remove pixels). A box between pixel centres is not "outside": it is drawn, covering none."""
    half = SUBPIXEL // 2
    px0 = (min(X0, min(X1, X2)) - half + SUBPIXEL - 1) // SUBPIXEL
    px1 = (max(X0, max(X1, X2)) - half) // SUBPIXEL
    py0 = (min(Y0, min(Y1, Y2)) - half + SUBPIXEL - 1) // SUBPIXEL
    py1 = (max(Y0, max(Y1, Y2)) - half) // SUBPIXEL
    if px0 > px1 or py0 > py1:
        return False
    return max(scissor[0], px0) > min(scissor[2] - 1, px1) or max(scissor[1], py0) > min(scissor[3] - 1, py1)


@njit
def _rows_of(Y0, Y1, Y2, scissor):
    """The first and last pixel row whose centre the snapped triangle's bounding box holds
    inside the scissor: the scan's candidate rows (``_scan_triangle``), and the rows setup
    stores for the bands (``_triangle_kernel``)."""
    half = SUBPIXEL // 2
    py0 = max(scissor[1], (min(Y0, min(Y1, Y2)) - half + SUBPIXEL - 1) // SUBPIXEL)
    py1 = min(scissor[3] - 1, (max(Y0, max(Y1, Y2)) - half) // SUBPIXEL)
    return py0, py1


@njit
def _set_rows(py0, py1, n_bands, out):
    """``out`` = (py0, py1, the band of py0's block): what ``_in_band`` reads. Setup stores it
    once per triangle, so that each band of the scan tests a triangle without a division."""
    out[0] = py0
    out[1] = py1
    out[2] = (py0 >> BAND_SHIFT) % n_bands


@njit
def _in_band(rows, band, n_bands):
    """Whether one of the rows ``rows[0]..rows[1]`` belongs to ``band`` (rows in interleaved
    bands of 2**BAND_SHIFT, band b owning the blocks with index % n_bands == b; ``rows[2]`` the
    band of the first block, ``_set_rows``): the blocks spanned reach ``band`` from the first's."""
    if rows[0] > rows[1]:
        return False
    spanned = (rows[1] >> BAND_SHIFT) - (rows[0] >> BAND_SHIFT)  # blocks after the first
    ahead = band - rows[2]
    if ahead < 0:
        ahead += n_bands
    return ahead <= spanned


@njit(parallel=True)
def _triangle_kernel(tris, outcode, vx, vy, cull, scissor, n_bands, status, rows):
    """Per triangle: discard, reject, send to clipping, cull, or mark ready (+ orientation).

    status: _READY / _USER_CUT with bit 3 set when v1 and v2 must be swapped for a positive
    area (the scan's orientation), or one of the other codes. A triangle no fixed plane cuts
    whose bounding box holds no pixel centre of the scissor is rejected here (``_SCISSORED``),
    before the scan: a map pass limited to the water's scissor then costs the triangles that
    reach it, not every band's setup of every triangle (issue 15). ``rows[t]``: the first and
    last pixel row a ready triangle may cover (``_rows_of``) and the band of the first
    (``_set_rows``), so that a band skips, before any
    setup, the triangles none of whose rows it owns: with small triangles most of them, and
    the scan's setup, done by every band, would otherwise not shrink with threads.

    Returns the triangles with a vertex index outside ``outcode`` (``draw`` refuses the draw
    then, before the scan): checked here, where the indices are read anyway, rather than by two
    NumPy passes over the index array per draw.
    """
    n = outcode.shape[0]
    out_of_range = 0
    for t in prange(tris.shape[0]):
        i0, i1, i2 = tris[t, 0], tris[t, 1], tris[t, 2]
        if not (0 <= i0 < n and 0 <= i1 < n and 0 <= i2 < n):
            status[t] = _REJECTED
            out_of_range += 1
            continue
        c0, c1, c2 = outcode[i0], outcode[i1], outcode[i2]
        if (c0 | c1 | c2) & _NONFINITE_BIT:
            status[t] = _NONFINITE
        elif c0 & c1 & c2:
            status[t] = _REJECTED
        elif (c0 | c1 | c2) & _FIXED_MASK:
            status[t] = _NEEDS_CLIP
        else:
            area = (vx[i1] - vx[i0]) * (vy[i2] - vy[i0]) - (vx[i2] - vx[i0]) * (vy[i1] - vy[i0])
            if area == 0:
                status[t] = _DEGENERATE
            elif (cull == 1 and area > 0) or (cull == 2 and area < 0):
                status[t] = _CULLED
            elif _outside_scissor(vx[i0], vy[i0], vx[i1], vy[i1], vx[i2], vy[i2], scissor):
                status[t] = _SCISSORED
            else:
                st = _USER_CUT if (c0 | c1 | c2) else _READY
                status[t] = st | (_SWAP if area < 0 else 0)
                py0, py1 = _rows_of(vy[i0], vy[i1], vy[i2], scissor)
                _set_rows(py0, py1, n_bands, rows[t])
    return out_of_range


@njit
def _fan_holes(PX, PY, n, total, holes):
    """The flipped pieces of a snapped polygon's fan from vertex 0, as holes; their count.

    A clipped polygon is convex, but snapping its vertices to 1/256 px can dent it or, for a
    sliver, cross two of its edges (a bow-tie). The fan from vertex 0 then has pieces whose
    orientation is opposite to the polygon's. The polygon is the signed sum of its fan pieces
    (the winding-number rule), so the region to cover is the pieces of the polygon's
    orientation minus the flipped ones: each flipped piece becomes a hole the others must not
    cover. Skipping it instead would leave the other pieces reaching across the polygon's own
    edge onto its neighbour's pixels. A hole's edges use the top-left rule of its positive
    orientation, which decides a pixel on a shared edge as the neighbour on that side does.
    """
    m = 0
    for k in range(1, n - 1):
        a = (PX[k] - PX[0]) * (PY[k + 1] - PY[0]) - (PX[k + 1] - PX[0]) * (PY[k] - PY[0])
        if a == 0 or (a > 0) == (total > 0):
            continue
        j1, j2 = (k, k + 1) if a > 0 else (k + 1, k)
        for e in range(3):  # edges 1->2, 2->0, 0->1, as _scan_triangle's e0, e1, e2
            ia = (0, j1, j2)[(e + 1) % 3]
            ib = (0, j1, j2)[(e + 2) % 3]
            r = 3 * m + e
            holes[r, 0] = PX[ia]
            holes[r, 1] = PY[ia]
            holes[r, 2] = PX[ib]
            holes[r, 3] = PY[ib]
            holes[r, 4] = 1 if _edge_is_top_left(PX[ia], PY[ia], PX[ib], PY[ib]) else 0
        m += 1
    return m


class Pieces(NamedTuple):
    """What setup leaves the scan of the draw's triangles that a plane cuts (``_piece_kernel``):
    each of them once, as the fan pieces the scan draws, instead of once per band.

    ``S`` such triangles (status ``_NEEDS_CLIP`` or ``_USER_CUT``), at most ``P = MAX_POLY - 2``
    pieces each; a piece's fields are what ``_scan_triangle`` takes.
    """

    of: np.ndarray  # (M,) int64: the draw's triangle t's row in the tables below, -1 for the others
    tri: np.ndarray  # (S,) int64: the triangle of each row, in draw order
    fate: np.ndarray  # (S,) int64: a clipped triangle's _S_CLIP_* count it adds to (0: a user cut one)
    count: np.ndarray  # (S,) int64: its pieces to scan (0: nothing to draw)
    rows: np.ndarray  # (S, 3) int64: the first and last pixel row its pieces may cover, and the
    # band of the first (``_set_rows``)
    xs: np.ndarray  # (S, P, 3) int64: the piece's snapped X, in scan order (positive area)
    ys: np.ndarray  # (S, P, 3) int64: and Y
    f: np.ndarray  # (S, P, 6) float64: the unsnapped screen positions (x0, y0, x1, y1, x2, y2)
    zs: np.ndarray  # (S, P, 3) float64: the window depths
    iws: np.ndarray  # (S, P, 3) float64: the 1/w
    vb: np.ndarray  # (S, P, 3, 3) float64: each vertex's barycentrics in the original triangle
    n_cuts: np.ndarray  # (S, P) int64: the user planes' cut edges of the piece (``_user_cuts``)
    cuts: np.ndarray  # (S, P, K, 5) int64: those edges (Xa, Ya, Xb, Yb, bias), K = max(1, user planes)
    n_holes: np.ndarray  # (S,) int64: the flipped fan pieces of a clipped polygon (``_fan_holes``)
    holes: np.ndarray  # (S, 3 * MAX_POLY, 5) int64: their edges, three per hole


_PIECE_CHUNK = 16  # cut triangles per parallel iteration: the scratch is allocated once per chunk


@njit
def _cut_triangles(status, of, tri, counts):
    """The draw's triangles that a plane cuts, in order: ``tri[:S]``, and ``of[t]`` each one's
    row (-1 for the others); returns S. Serial: the rows are a running count. ``counts[c]``:
    the triangles of each setup status code c (``RasterStats``)."""
    n = 0
    counts[:] = 0
    for t in range(status.shape[0]):
        st = status[t] & 7
        counts[st] += 1
        if st == _NEEDS_CLIP or st == _USER_CUT:
            of[t] = n
            tri[n] = t
            n += 1
        else:
            of[t] = -1
    return n


@njit(parallel=True)
def _piece_kernel(geometry, screen, view, scissor, n_bands, pieces):
    """Setup of the triangles a plane cuts (``_piece_chunk``), in chunks of _PIECE_CHUNK."""
    n = pieces.tri.shape[0]
    for c in prange((n + _PIECE_CHUNK - 1) // _PIECE_CHUNK):
        _piece_chunk(c * _PIECE_CHUNK, min(n, (c + 1) * _PIECE_CHUNK), geometry, screen, view, scissor, n_bands,
                     pieces)


@njit
def _piece_chunk(s0, s1, geometry, screen, view, scissor, n_bands, pieces):
    """Rows ``s0:s1`` of ``pieces``: each triangle becomes a polygon, and the polygon the fan
    pieces the scan draws (``_fan_pieces``).

    A user-cut triangle (``_USER_CUT``: inside the fixed planes) is itself, its vertices in the
    scan's orientation. One that crosses a fixed plane is clipped against the near, far and
    guard-band planes in clip space (``clip_polygon``), projected and snapped, oriented and
    culled as a whole (exact int64 fan areas); its flipped fan pieces become holes. The user
    planes never create vertices: each piece gets their cut edges (``_user_cuts``)."""
    pos, tris, status, tri_rows = geometry
    vx, vy, vf, vz, viw = screen
    planes, width, height, depth_gl, cull = view
    poly = np.empty((MAX_POLY, 4))
    pbary = np.empty((MAX_POLY, 3))
    tmp_poly = np.empty((MAX_POLY, 4))
    tmp_bary = np.empty((MAX_POLY, 3))
    PX = np.empty(MAX_POLY, dtype=np.int64)
    PY = np.empty(MAX_POLY, dtype=np.int64)
    PF = np.empty((MAX_POLY, 2))
    PZ = np.empty(MAX_POLY)
    PW = np.empty(MAX_POLY)
    scratch = (np.empty((3, 4)), np.empty(4))  # _fan_pieces': a piece's clip-space vertices, a cut point
    fixed = planes[:N_FIXED_PLANES]
    for s in range(s0, s1):
        t = pieces.tri[s]
        pieces.count[s] = 0
        pieces.n_holes[s] = 0
        pieces.fate[s] = 0
        if status[t] & 7 == _USER_CUT:
            swap = (status[t] & _SWAP) != 0
            for k in range(3):  # scan order: v1 and v2 swapped for a positive area
                kk = k if not swap or k == 0 else 3 - k
                i = tris[t, kk]
                for c in range(4):
                    poly[k, c] = pos[i, c]
                for c in range(3):
                    pbary[k, c] = 1.0 if c == kk else 0.0
                PX[k] = vx[i]
                PY[k] = vy[i]
                PF[k, 0] = vf[i, 0]
                PF[k, 1] = vf[i, 1]
                PZ[k] = vz[i]
                PW[k] = viw[i]
            _fan_pieces(s, 3, np.int64(1), (PX, PY, PF, PZ, PW, pbary, poly), scratch, view, scissor, n_bands, pieces)
            continue
        for k in range(3):
            i = tris[t, k]
            for c in range(4):
                poly[k, c] = pos[i, c]
            for c in range(3):
                pbary[k, c] = 1.0 if c == k else 0.0
        n = clip_polygon(fixed, 0, poly, pbary, 3, tmp_poly, tmp_bary)
        if n == 0:
            pieces.fate[s] = _S_CLIP_GONE
            continue
        degenerate_w = False
        for k in range(n):
            if not (poly[k, 3] > 0.0):
                degenerate_w = True  # a vertex at the eye point: no screen position
                break
            PX[k], PY[k], PF[k, 0], PF[k, 1], PZ[k], PW[k] = _project(
                poly[k, 0], poly[k, 1], poly[k, 2], poly[k, 3], width, height, depth_gl
            )
        if degenerate_w:
            pieces.fate[s] = _S_CLIP_DEGENERATE
            continue
        # Orientation of the whole polygon (exact: a sum of int64 fan areas).
        total = np.int64(0)
        for k in range(1, n - 1):
            total += (PX[k] - PX[0]) * (PY[k + 1] - PY[0]) - (PX[k + 1] - PX[0]) * (PY[k] - PY[0])
        if total == 0:
            pieces.fate[s] = _S_CLIP_DEGENERATE
            continue
        if (cull == 1 and total > 0) or (cull == 2 and total < 0):
            pieces.fate[s] = _S_CLIP_CULLED
            continue
        pieces.fate[s] = _S_CLIP_DRAWN
        pieces.n_holes[s] = _fan_holes(PX, PY, n, total, pieces.holes[s])
        _fan_pieces(s, n, total, (PX, PY, PF, PZ, PW, pbary, poly), scratch, view, scissor, n_bands, pieces)


@njit
def _fan_pieces(s, n, total, polygon, scratch, view, scissor, n_bands, pieces):
    """The fan pieces from vertex 0 of the snapped polygon ``polygon`` = (PX, PY, PF, PZ, PW,
    pbary, poly), ``n`` vertices of orientation ``total``, into row ``s`` of ``pieces``.

    Zero-area pieces cover nothing and flipped ones are holes (``_fan_holes``); each other one is
    stored oriented positive, with its vertices' barycentrics in the original triangle and the
    cut edges of the user planes across it, unless those keep nothing of it."""
    PX, PY, PF, PZ, PW, pbary, poly = polygon
    planes, width, height, depth_gl, cull = view
    tv, pt = scratch
    m = 0
    r0 = np.int64(1) << 62
    r1 = -r0
    for k in range(1, n - 1):
        a = (PX[k] - PX[0]) * (PY[k + 1] - PY[0]) - (PX[k + 1] - PX[0]) * (PY[k] - PY[0])
        if a == 0 or (a > 0) != (total > 0):
            continue
        j1, j2 = (k, k + 1) if a > 0 else (k + 1, k)
        for c in range(4):
            tv[0, c] = poly[0, c]
            tv[1, c] = poly[j1, c]
            tv[2, c] = poly[j2, c]
        n_cuts = _user_cuts(tv, planes, width, height, depth_gl, pt, pieces.cuts[s, m])
        if n_cuts < 0:
            continue
        pieces.n_cuts[s, m] = n_cuts
        for v, j in enumerate((0, j1, j2)):
            pieces.xs[s, m, v] = PX[j]
            pieces.ys[s, m, v] = PY[j]
            pieces.f[s, m, 2 * v] = PF[j, 0]
            pieces.f[s, m, 2 * v + 1] = PF[j, 1]
            pieces.zs[s, m, v] = PZ[j]
            pieces.iws[s, m, v] = PW[j]
            for c in range(3):
                pieces.vb[s, m, v, c] = pbary[j, c]
        y0, y1 = _rows_of(PY[0], PY[j1], PY[j2], scissor)
        r0 = min(r0, y0)
        r1 = max(r1, y1)
        m += 1
    pieces.count[s] = m
    _set_rows(r0, r1, n_bands, pieces.rows[s])


def _pieces(geometry, screen, view, scissor, n_bands, counts) -> Pieces:
    """``Pieces`` for a draw after setup (``_triangle_kernel``): the triangles a plane cuts,
    set up once for every band (``_piece_kernel``); ``counts``: the triangles of each setup
    status, filled on the way (``_cut_triangles``)."""
    global _NO_PIECES
    status = geometry[2]
    m = status.shape[0]
    of = np.empty(m, dtype=np.int64)
    tri = np.empty(m, dtype=np.int64)
    n = _cut_triangles(status, of, tri, counts)
    if n == 0:  # no plane cuts the draw: kept empty tables (the scan reads none of them)
        if _NO_PIECES is None:
            _NO_PIECES = _piece_tables(of, np.empty(0, np.int64), 0, 1)
        return _NO_PIECES._replace(of=of)
    pieces = _piece_tables(of, tri, n, max(1, view[0].shape[0] - N_FIXED_PLANES))
    with threads.sized("triangles", n * 16):  # a cut triangle's setup: some 16 others'
        _piece_kernel(geometry, screen, view, scissor, n_bands, pieces)
    return pieces


_NO_PIECES: Pieces | None = None


def _piece_tables(of, tri, n: int, k: int) -> Pieces:
    """``Pieces`` with ``n`` rows and room for ``k`` user planes' cuts, unset (``_piece_kernel``
    fills them). The tables are some kilobytes per row: kept between frames (``buffers.empty``),
    so that a frame does not fault their pages in again."""
    p = MAX_POLY - 2
    i64 = np.int64
    f64 = np.float64
    table = buffers.empty
    return Pieces(
        of=of, tri=tri[:n], fate=np.empty(n, i64), count=np.empty(n, i64), rows=np.empty((n, 3), i64),
        xs=table((n, p, 3), i64), ys=table((n, p, 3), i64), f=table((n, p, 6), f64),
        zs=table((n, p, 3), f64), iws=table((n, p, 3), f64), vb=table((n, p, 3, 3), f64),
        n_cuts=table((n, p), i64), cuts=table((n, p, k, 5), i64),
        n_holes=np.empty(n, i64), holes=table((n, 3 * MAX_POLY, 5), i64),
    )


@njit(parallel=True)
def _scan_kernel(geometry, screen, pieces, state, n_bands, target, pixels):
    """One band of rows per parallel iteration. The band's work is a serial function of its
    own (``_scan_band``), so numba's parfor passes see only this loop (it halves the cold
    compile time; the arithmetic is the same).

    The arguments, grouped as tuples: ``geometry`` = (pos, tris, status, tri_rows) the draw's
    clip-space vertices, triangles, their setup status (``_triangle_kernel``) and the rows each
    triangle may cover (``_rows_of``, which skips a band none of them is in); ``screen`` = (vx, vy, vf,
    vz, viw) the vertices' snapped and float screen positions, depths and 1/w
    (``_vertex_kernel``); ``pieces`` the triangles a plane cuts, set up (``Pieces``);
    ``state`` = (scissor, depth_func, depth_write, id_offset); ``target`` = (tri_id, bary,
    depth). ``pixels[band]``: the fragments the band wrote."""
    for band in prange(n_bands):
        pixels[band] = _scan_band(np.int64(band), geometry, screen, pieces, state, n_bands, target)


@njit
def _scan_band(band, geometry, screen, pieces, state, n_bands, target):
    """The triangles of one draw, in order, over the rows of ``band`` (``_scan_kernel``); the
    fragments written.

    A ready triangle is scanned from the vertex setup, its vertices in the scan's orientation;
    one that a plane cuts, as its pieces (``Pieces``). Each goes through the one call of
    ``_scan_triangle``, which numba inlines: a call would pass the target's arrays and count
    references to them per triangle, atomics that the threads contend for."""
    pos, tris, status, tri_rows = geometry
    vx, vy, vf, vz, viw = screen
    scissor, depth_func, depth_write, id_offset = state
    rows = (scissor, band, n_bands)
    test = (depth_func, depth_write)
    xs = np.empty(3, dtype=np.int64)
    ys = np.empty(3, dtype=np.int64)
    f = np.empty(6)
    zs = np.empty(3)
    iws = np.empty(3)
    vb = np.empty((3, 3))
    cuts = np.zeros((MAX_USER_PLANES, 5), dtype=np.int64)
    holes = np.zeros((3 * MAX_POLY, 5), dtype=np.int64)
    written = 0
    for t in range(tris.shape[0]):
        st = status[t] & 7
        s = np.int64(-1)
        n_holes = np.int64(0)
        if st == _READY:
            if not _in_band(tri_rows[t], band, n_bands):
                continue  # the scan would write none of this band's rows
            swap = (status[t] & _SWAP) != 0
            for k in range(3):  # scan order: v1 and v2 swapped for a positive area
                kk = k if not swap or k == 0 else 3 - k
                i = tris[t, kk]
                xs[k] = vx[i]
                ys[k] = vy[i]
                f[2 * k] = vf[i, 0]
                f[2 * k + 1] = vf[i, 1]
                zs[k] = vz[i]
                iws[k] = viw[i]
                for c in range(3):
                    vb[k, c] = 1.0 if c == kk else 0.0
            n_pieces = 1
        elif st == _NEEDS_CLIP or st == _USER_CUT:
            s = pieces.of[t]
            n_pieces = pieces.count[s]
            if n_pieces == 0 or not _in_band(pieces.rows[s], band, n_bands):
                continue
            n_holes = pieces.n_holes[s]
            for r in range(3 * n_holes):
                for c in range(5):
                    holes[r, c] = pieces.holes[s, r, c]
        else:
            continue
        out_id = np.int32(t + id_offset)
        for p in range(n_pieces):
            n_cuts = np.int64(0)
            if s >= 0:
                for k in range(3):
                    xs[k] = pieces.xs[s, p, k]
                    ys[k] = pieces.ys[s, p, k]
                    zs[k] = pieces.zs[s, p, k]
                    iws[k] = pieces.iws[s, p, k]
                    for c in range(3):
                        vb[k, c] = pieces.vb[s, p, k, c]
                for c in range(6):
                    f[c] = pieces.f[s, p, c]
                n_cuts = pieces.n_cuts[s, p]
                for q in range(n_cuts):
                    for c in range(5):
                        cuts[q, c] = pieces.cuts[s, p, q, c]
            written += _scan_triangle(
                (xs[0], xs[1], xs[2]), (ys[0], ys[1], ys[2]), f, (zs[0], zs[1], zs[2]),
                (iws[0], iws[1], iws[2]), vb, (cuts, n_cuts, holes, n_holes), out_id, rows, test, target,
            )
    return written


# ----------------------------------------------------------------------------------------------
# Python API


def _check_positions(positions) -> np.ndarray:
    if not isinstance(positions, np.ndarray) or positions.dtype != np.float32:
        raise ValueError(f"positions must be a float32 numpy array, got {getattr(positions, 'dtype', type(positions))}")
    if positions.ndim != 2 or positions.shape[1] != 4:
        raise ValueError(f"positions must have shape (N, 4), got {positions.shape}")
    return np.ascontiguousarray(positions)


def _check_triangles(triangles) -> np.ndarray:
    """The index array's type and shape; its range is checked in setup (``_triangle_kernel``)."""
    if not isinstance(triangles, np.ndarray) or triangles.dtype != np.int32:
        raise ValueError(f"triangles must be an int32 numpy array, got {getattr(triangles, 'dtype', type(triangles))}")
    if triangles.ndim != 2 or triangles.shape[1] != 3:
        raise ValueError(f"triangles must have shape (M, 3), got {triangles.shape}")
    return readonly(np.ascontiguousarray(triangles))  # one specialization of the kernels (jit.readonly)


@lru_cache(maxsize=16)
def _kept_planes(width: int, height: int, depth: str) -> np.ndarray:
    return readonly(fixed_planes(width, height, depth))


def _fixed_planes(width: int, height: int, depth: str) -> np.ndarray:
    """``clip.fixed_planes``, built once per target size and copied (a writeable array, as the
    kernels' one signature takes it; the copy is cheaper than building it again)."""
    return _kept_planes(width, height, depth).copy()


def _check_planes(clip_planes) -> np.ndarray:
    if clip_planes is None:
        return np.zeros((0, 4), dtype=np.float64)
    p = np.asarray(clip_planes, dtype=np.float64)
    if p.ndim == 1:
        p = p.reshape(1, -1)
    if p.ndim != 2 or p.shape[1] != 4:
        raise ValueError(f"clip_planes must have shape (K, 4), got {p.shape}")
    if p.shape[0] > MAX_USER_PLANES:
        raise ValueError(f"clip_planes: at most {MAX_USER_PLANES} user clip planes, got {p.shape[0]}")
    if not np.all(np.isfinite(p)):
        raise ValueError("clip_planes must be finite")
    return p


def _check_scissor(scissor, width: int, height: int) -> np.ndarray:
    if scissor is None:
        return np.array([0, 0, width, height], dtype=np.int64)
    s = np.asarray(scissor)
    if s.shape != (4,) or not np.issubdtype(s.dtype, np.integer):
        raise ValueError(f"scissor must be 4 integers (x0, y0, x1, y1), got {scissor!r}")
    x0, y0, x1, y1 = (int(v) for v in s)
    return np.array([max(0, x0), max(0, y0), min(width, x1), min(height, y1)], dtype=np.int64)


def draw(
    vis: Visibility,
    positions: np.ndarray,
    triangles: np.ndarray,
    *,
    cull: str = "none",
    clip_planes=None,
    depth: str = "d3d",
    depth_test: str = "less",
    depth_write: bool = True,
    scissor=None,
    id_offset: int = 0,
) -> RasterStats:
    """Draw triangles into ``vis`` (a draw call into an existing render target).

    positions: (N, 4) float32 clip-space positions. triangles: (M, 3) int32 vertex indices.
    cull: ``"none"``, ``"cw"`` or ``"ccw"`` — the winding that is removed (module docs).
    clip_planes: up to 8 planes (a, b, c, d) in clip space; ``a·x + b·y + c·z + d·w >= 0`` kept.
    depth: clip-space z convention ``"d3d"`` (0..w) or ``"gl"`` (-w..w).
    depth_test: ``"less"``, ``"less-equal"`` or ``"always"``. scissor: (x0, y0, x1, y1) pixels,
    end exclusive. id_offset: added to the triangle index written to ``vis.tri_id``.
    """
    if not isinstance(vis, Visibility):
        raise ValueError(f"vis must be a Visibility, got {type(vis).__name__}")
    positions = _check_positions(positions)
    triangles = _check_triangles(triangles)
    if cull not in CULL_MODES:
        raise ValueError(f"cull must be one of {sorted(CULL_MODES)}, got {cull!r}")
    if depth_test not in DEPTH_TESTS:
        raise ValueError(f"depth_test must be one of {sorted(DEPTH_TESTS)}, got {depth_test!r}")
    if depth not in ("d3d", "gl"):
        raise ValueError(f"depth must be 'd3d' or 'gl', got {depth!r}")
    if not (0 <= int(id_offset) and int(id_offset) + triangles.shape[0] < 2**31):
        raise ValueError(f"id_offset out of range: {id_offset}")
    width, height = vis.width, vis.height
    planes = _fixed_planes(width, height, depth)
    if clip_planes is not None:
        planes = np.concatenate([planes, _check_planes(clip_planes)])
    sc = _check_scissor(scissor, width, height)
    m = triangles.shape[0]
    if m == 0:
        return RasterStats()
    depth_gl = depth == "gl"
    n = positions.shape[0]
    outcode = np.zeros(n, dtype=np.int64)
    vx = np.zeros(n, dtype=np.int64)
    vy = np.zeros(n, dtype=np.int64)
    vf = np.zeros((n, 2), dtype=np.float64)
    vz = np.zeros(n, dtype=np.float64)
    viw = np.zeros(n, dtype=np.float64)
    with threads.sized("vertices", n):
        _vertex_kernel(positions, planes, width, height, depth_gl, outcode, vx, vy, vf, vz, viw)
    n_bands = max(1, numba.get_num_threads())
    status = np.zeros(m, dtype=np.int8)
    tri_rows = np.empty((m, 3), dtype=np.int64)  # set for the ready triangles only (_set_rows)
    with threads.sized("triangles", m):
        out_of_range = _triangle_kernel(triangles, outcode, vx, vy, CULL_MODES[cull], sc, n_bands, status, tri_rows)
    if out_of_range:
        raise ValueError(f"triangles index out of range 0..{n - 1}")
    geometry = (positions, triangles, status, tri_rows)
    screen = (vx, vy, vf, vz, viw)
    counts = np.empty(8, dtype=np.int64)
    pieces = _pieces(geometry, screen, (planes, width, height, depth_gl, CULL_MODES[cull]), sc, n_bands, counts)
    pixels = np.zeros(n_bands, dtype=np.int64)
    if sc[0] < sc[2] and sc[1] < sc[3]:
        _scan_kernel(geometry, screen, pieces, (sc, DEPTH_TESTS[depth_test], bool(depth_write), int(id_offset)),
                     n_bands, (vis.tri_id, vis.bary, vis.depth), pixels)
    counts = counts.tolist()
    # the clipped triangles' fates
    clip = np.bincount(pieces.fate, minlength=_N_SCAN_STATS).tolist() if pieces.fate.size else [0] * _N_SCAN_STATS
    return RasterStats(
        triangles=m,
        drawn=counts[_READY] + counts[_USER_CUT] + clip[_S_CLIP_DRAWN],
        clipped=counts[_NEEDS_CLIP] + counts[_USER_CUT],
        rejected=counts[_REJECTED] + counts[_SCISSORED] + clip[_S_CLIP_GONE],
        culled=counts[_CULLED] + clip[_S_CLIP_CULLED],
        degenerate=counts[_DEGENERATE] + clip[_S_CLIP_DEGENERATE],
        discarded_nonfinite=counts[_NONFINITE],
        pixels_written=sum(pixels.tolist()),
    )


def rasterize(positions, triangles, size, **kwargs) -> tuple[Visibility, RasterStats]:
    """Rasterize into a fresh target of ``size = (width, height)``; see ``draw`` for the options."""
    if not (isinstance(size, (tuple, list)) and len(size) == 2):
        raise ValueError(f"size must be (width, height), got {size!r}")
    vis = Visibility.empty(*size)
    return vis, draw(vis, positions, triangles, **kwargs)
