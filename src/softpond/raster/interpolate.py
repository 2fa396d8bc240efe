"""Per-pixel attributes from the visibility buffer, and their screen-space derivatives.

``interpolate`` applies the perspective-correct barycentrics the rasterizer stored,
``f = b0·f0 + b1·f1 + (1 - b0 - b1)·f2``, to any per-vertex attribute (nvdiffrast's
``interpolate``). It works on a list of pixels (flat indices), so each material shades only its
own pixels.

Derivatives for mip selection come from the 2D homogeneous form of the triangle (Olano &
Greer 1997): the perspective-correct barycentrics of the original, unclipped triangle are
ratios of linear functions of the pixel's NDC position, ``b_i = L_i(x, y) / (L_0 + L_1 + L_2)``
with ``L_i`` the rows of the adjugate of ``[[x0 x1 x2], [y0 y1 y2], [w0 w1 w2]]`` applied to
``(x, y, 1)``, valid for any w including triangles that cross w = 0. By default they are
differences across the pixel's aligned 2x2 quad (``mode="quad"``, coarse, what GPUs do for
implicit texture LOD; the barycentrics of helper pixels outside the triangle are extrapolated
exactly); ``mode="analytic"`` differentiates the ratio at the pixel centre instead, the exact
derivative. The two agree to first order; docs/porting.md shows where GPUs and the analytic
choice part (grazing angles).
"""

from __future__ import annotations

import numpy as np
from ..jit import njit, prange, readonly

from . import buffers
from .rasterize import Visibility

_F0 = np.float32(0.0)


@njit(parallel=True)
def _interp_kernel(flat, tri_id, bary, id_offset, tris, attr, out, bad):
    """``tri_id`` (H*W,) and ``bary`` (H*W, 2) are flat views: no index arithmetic per pixel.

    A pixel that does not show a triangle of ``tris`` sets ``bad[0]`` (the caller raises) and is
    skipped: checking here costs nothing, a gather of the ids beforehand a pass over memory.
    """
    k = attr.shape[1]
    n_tris = tris.shape[0]
    for p in prange(flat.shape[0]):
        q = flat[p]
        t = tri_id[q] - id_offset
        if t < 0 or t >= n_tris:
            bad[0] = 1
            continue
        b0 = bary[q, 0]
        b1 = bary[q, 1]
        b2 = np.float32(1.0) - b0 - b1
        i0, i1, i2 = tris[t, 0], tris[t, 1], tris[t, 2]
        for c in range(k):
            out[p, c] = (b0 * attr[i0, c] + b1 * attr[i1, c]) + b2 * attr[i2, c]


# A barycentric derivative beyond this selects the coarsest mip level of any texture as surely
# as infinity does (2^64 texels per pixel); clamping there keeps every result finite.
DB_LIMIT = 18446744073709551616.0  # 2^64


@njit(inline="always")
def _bounded(v):
    """``v`` rounded to float32, NaN as 0 and magnitudes beyond ``DB_LIMIT`` clamped to it.

    Where a triangle's plane has its horizon across the pixel, the analytic derivative's S²
    underflows (0 · inf is NaN) or a quotient overflows; every finite value within the limit
    keeps its bits (docs/stability.md, "Non-finite barycentric derivatives")."""
    if v != v:
        return np.float32(0.0)
    if v > DB_LIMIT:
        v = DB_LIMIT
    elif v < -DB_LIMIT:
        v = -DB_LIMIT
    return np.float32(v)


@njit(inline="always")
def bary_db_px(x, y, width, height, pos, i0, i1, i2, quad):
    """(d b0/dx, d b0/dy, d b1/dx, d b1/dy) as float32 at pixel (x, y) of a width x height
    target, for the triangle (i0, i1, i2) of clip positions ``pos`` (see the module docstring):
    the clip positions gathered, then ``bary_db``."""
    return bary_db(np.float64(x), np.float64(y), np.float64(x - (x & 1)), np.float64(y - (y & 1)), width, height,
                   pos[i0, 0], pos[i0, 1], pos[i0, 3], pos[i1, 0], pos[i1, 1], pos[i1, 3],
                   pos[i2, 0], pos[i2, 1], pos[i2, 3], quad)


@njit(inline="always")
def bary_db(x, y, qx, qy, width, height, cx0, cy0, cw0, cx1, cy1, cw1, cx2, cy2, cw2, quad):
    """The one definition of the derivatives: ``bary_db_px``'s arithmetic on values already
    gathered (pixel (x, y) and its quad's top-left (qx, qy), as float64; the triangle's clip
    x, y, w), so that a loop of the compiled shaders can gather first and run this in SIMD.
    ``bary_derivatives`` and the compiled shaders (``shading.materials_kernel``,
    ``shading.water_kernel``) all come here, so their bits are the same.

    Branch-free: both the quad difference and the analytic derivative are computed and one is
    selected (both are pure, so the bits are those of taking the branch), which lets LLVM
    vectorize the loop that calls it."""
    sxn = 2.0 / width  # d(ndc x)/d(pixel x)
    syn = -2.0 / height  # d(ndc y)/d(pixel y), y down
    x0, y0, w0 = np.float64(cx0), np.float64(cy0), np.float64(cw0)
    x1, y1, w1 = np.float64(cx1), np.float64(cy1), np.float64(cw1)
    x2, y2, w2 = np.float64(cx2), np.float64(cy2), np.float64(cw2)
    # Rows of adj(M), M = [[x0 x1 x2], [y0 y1 y2], [w0 w1 w2]]: L_i = A_i x + B_i y + C_i.
    A0, B0, C0 = y1 * w2 - y2 * w1, x2 * w1 - x1 * w2, x1 * y2 - x2 * y1
    A1, B1, C1 = y2 * w0 - y0 * w2, x0 * w2 - x2 * w0, x2 * y0 - x0 * y2
    A2, B2, C2 = y0 * w1 - y1 * w0, x1 * w0 - x0 * w1, x0 * y1 - x1 * y0
    # The analytic derivative at the pixel centre (mode "analytic", and the quad's fallback).
    xn = (x + 0.5) * sxn - 1.0
    yn = 1.0 - (y + 0.5) * (2.0 / height)
    L0 = (A0 * xn + B0 * yn) + C0
    L1 = (A1 * xn + B1 * yn) + C1
    L2 = (A2 * xn + B2 * yn) + C2
    S = (L0 + L1) + L2
    SA = (A0 + A1) + A2
    SB = (B0 + B1) + B2
    inv2 = 1.0 / (S * S)
    flat = S == 0.0 or not np.isfinite(S)  # no derivative: 0
    a0 = _F0 if flat else _bounded((A0 * S - L0 * SA) * inv2 * sxn)
    a1 = _F0 if flat else _bounded((B0 * S - L0 * SB) * inv2 * syn)
    a2 = _F0 if flat else _bounded((A1 * S - L1 * SA) * inv2 * sxn)
    a3 = _F0 if flat else _bounded((B1 * S - L1 * SB) * inv2 * syn)
    if not quad:
        return a0, a1, a2, a3
    # Coarse 2x2-quad differences, as GPUs take them: the triangle's barycentrics at the
    # quad's top-left, top-right and bottom-left centres (helper pixels outside the triangle
    # extrapolate its plane, as a GPU's helper lanes do).
    xa = (qx + 0.5) * sxn - 1.0
    xb = (qx + 1.5) * sxn - 1.0
    ya = 1.0 - (qy + 0.5) * (2.0 / height)
    yb = 1.0 - (qy + 1.5) * (2.0 / height)
    Sa = ((A0 + A1) + A2) * xa + ((B0 + B1) + B2) * ya + ((C0 + C1) + C2)
    Sx = ((A0 + A1) + A2) * xb + ((B0 + B1) + B2) * ya + ((C0 + C1) + C2)
    Sy = ((A0 + A1) + A2) * xa + ((B0 + B1) + B2) * yb + ((C0 + C1) + C2)
    # the quad straddles the triangle plane's horizon: no finite difference; analytic
    straddles = not (np.isfinite(Sa) and np.isfinite(Sx) and np.isfinite(Sy) and Sa * Sx > 0.0 and Sa * Sy > 0.0)
    b0a = ((A0 * xa + B0 * ya) + C0) / Sa
    b1a = ((A1 * xa + B1 * ya) + C1) / Sa
    q0 = _bounded(((A0 * xb + B0 * ya) + C0) / Sx - b0a)
    q1 = _bounded(((A0 * xa + B0 * yb) + C0) / Sy - b0a)
    q2 = _bounded(((A1 * xb + B1 * ya) + C1) / Sx - b1a)
    q3 = _bounded(((A1 * xa + B1 * yb) + C1) / Sy - b1a)
    if straddles:
        return a0, a1, a2, a3
    return q0, q1, q2, q3


@njit(inline="always")
def pixel_xy(q, width, inv_width):
    """(x, y) of flat pixel index q, without an integer division (``inv_width`` = 1.0 / width)."""
    y = np.int64(np.float64(q) * inv_width)  # q // width without an integer division
    if y * width > q:
        y -= 1
    elif (y + 1) * width <= q:
        y += 1
    return q - y * width, y


@njit(parallel=True)
def _bary_db_kernel(flat, tri_id, id_offset, tris, pos, quad, out, bad):
    height, width = tri_id.shape
    inv_width = 1.0 / width
    for p in prange(flat.shape[0]):
        x, y = pixel_xy(flat[p], width, inv_width)
        t = tri_id[y, x] - id_offset
        if t < 0 or t >= tris.shape[0]:
            bad[0] = 1
            continue
        d0, d1, d2, d3 = bary_db_px(x, y, width, height, pos, tris[t, 0], tris[t, 1], tris[t, 2], quad)
        out[p, 0] = d0
        out[p, 1] = d1
        out[p, 2] = d2
        out[p, 3] = d3


@njit(parallel=True)
def _attr_db_kernel(flat, tri_id, id_offset, tris, attr, bary_db, out_dx, out_dy, bad):
    k = attr.shape[1]
    for p in prange(flat.shape[0]):
        t = tri_id[flat[p]] - id_offset
        if t < 0 or t >= tris.shape[0]:
            bad[0] = 1
            continue
        i0, i1, i2 = tris[t, 0], tris[t, 1], tris[t, 2]
        for c in range(k):
            out_dx[p, c], out_dy[p, c] = attr_db(attr[i0, c], attr[i1, c], attr[i2, c], bary_db[p, 0], bary_db[p, 1],
                                                 bary_db[p, 2], bary_db[p, 3])


@njit(inline="always")
def attr_db(f0, f1, f2, db0, db1, db2, db3):
    """(d f/dx, d f/dy) of a vertex attribute with values f0, f1, f2 from the barycentric
    derivatives (``bary_db``; b2 = 1 - b0 - b1): the one definition, which the compiled
    shaders' footprints call too."""
    d0 = f0 - f2
    d1 = f1 - f2
    return db0 * d0 + db2 * d1, db1 * d0 + db3 * d1


@njit
def _pixels_kernel(ids, lo, hi):
    """Flat indices of ids in [lo, hi), in order: a counting pass, then a filling pass."""
    n = 0
    for q in range(ids.shape[0]):
        if ids[q] >= lo and ids[q] < hi:
            n += 1
    out = np.empty(n, dtype=np.int64)
    j = 0
    for q in range(ids.shape[0]):
        if ids[q] >= lo and ids[q] < hi:
            out[j] = q
            j += 1
    return out


_BUCKET_CHUNKS = 64  # parallel chunks of the buffer in pixels_by_range


@njit
def _bucket_chunk(ids, lo, range_of, c, size, counts, slot, out, fill):
    """Chunk c of the buffer: count its ids per range, or (``fill``) write their flat indices
    at the chunk's own slots, in row-major order."""
    hi = lo + range_of.shape[0]
    for q in range(c * size, min(ids.shape[0], c * size + size)):
        t = ids[q]
        if t >= lo and t < hi:
            r = range_of[t - lo]
            if r >= 0:
                if fill:
                    out[slot[c, r]] = q
                    slot[c, r] += 1
                else:
                    counts[c, r] += 1


@njit(parallel=True)
def _bucket_kernel(ids, lo, range_of, counts, slot, out, fill):
    """Every chunk of ``_bucket_chunk`` in parallel (one loop, compiled once for both phases;
    each chunk writes only its own counts, slots and output range, so any thread count gives
    the same result)."""
    size = (ids.shape[0] + _BUCKET_CHUNKS - 1) // _BUCKET_CHUNKS
    for c in prange(_BUCKET_CHUNKS):
        _bucket_chunk(ids, lo, range_of, c, size, counts, slot, out, fill)


def pixels_by_range(vis: Visibility, bounds) -> list[np.ndarray]:
    """``[pixels_of(vis, bounds[r], bounds[r + 1] - bounds[r]) for each r]`` in one pass over
    the buffer: the pixels of each of a pass's meshes, whose id ranges follow one another
    (``bounds`` ascending)."""
    b = np.asarray(bounds, dtype=np.int64)
    if b.ndim != 1 or b.size < 1 or np.any(b[1:] < b[:-1]) or b[0] < 0:
        raise ValueError(f"bounds must be an ascending 1-D sequence of ids >= 0, got {bounds!r}")
    nr = b.size - 1
    range_of = np.repeat(np.arange(nr, dtype=np.int32), np.diff(b))  # id -> its range, from b[0]
    ids, lo = vis.tri_id.reshape(-1), np.int64(b[0])
    counts = np.zeros((_BUCKET_CHUNKS, nr), dtype=np.int64)
    out = np.empty(0, dtype=np.int64)
    _bucket_kernel(ids, lo, range_of, counts, counts, out, False)  # count per chunk and range
    # range by range, chunk by chunk: where each chunk's pixels of each range go
    slot = (np.cumsum(counts.T.reshape(-1)) - counts.T.reshape(-1)).reshape(nr, _BUCKET_CHUNKS).T.copy()
    out = buffers.empty((int(counts.sum()),), np.int64)  # a frame-sized list: an earlier frame's block
    starts = np.concatenate([slot[0], [out.size]]) if nr else np.zeros(1, np.int64)
    _bucket_kernel(ids, lo, range_of, counts, slot, out, True)  # fill
    return [out[starts[r]:starts[r + 1]] for r in range(nr)]


def channel_rows(values, dtype=np.float32) -> np.ndarray:
    """(P, k) per-pixel values as (k, P) C-contiguous rows in ``dtype``: one row per channel.

    Vectorized shaders work on rows because NumPy runs several times faster over contiguous
    1-D rows than over the strided columns of (P, k) arrays; elementwise IEEE operations give
    the same bits in either layout. No copy when the transpose already is such rows (as the
    sampler's results are); ``scatter_rows`` is the way back into an image.
    """
    return np.ascontiguousarray(np.asarray(values).T, dtype=dtype)


@njit(parallel=True)
def _scatter_kernel(dst, pixels, rows):
    k = rows.shape[0]
    for i in prange(pixels.shape[0]):
        q = pixels[i]
        for j in range(k):
            dst[q, j] = rows[j, i]


def scatter_rows(dst: np.ndarray, pixels: np.ndarray, rows: np.ndarray) -> None:
    """``dst[pixels[i], j] = rows[j, i]``: channels-first per-pixel values (k, P) into a
    (H*W, k) image at flat pixel indices (distinct, in range: ``pixels_of`` gives such).

    The inverse of reading fragments: how shaders' rows become full-frame stages. Each pixel
    is written once, so the parallel loop is deterministic.
    """
    rows = np.asarray(rows, dtype=dst.dtype).reshape(-1, pixels.shape[0])  # any strides: no copy
    if dst.ndim != 2 or dst.shape[1] != rows.shape[0]:
        raise ValueError(f"dst must have shape (N, {rows.shape[0]}), got {dst.shape}")
    if pixels.size and (pixels.min() < 0 or pixels.max() >= dst.shape[0]):
        raise ValueError("pixels index out of range of dst")
    _scatter_kernel(dst, np.ascontiguousarray(pixels, dtype=np.int64), rows)


def pixels_of(vis: Visibility, id_offset: int = 0, count: int | None = None) -> np.ndarray:
    """Flat indices (int64, row-major) of the pixels whose triangle id is in
    ``[id_offset, id_offset + count)`` (any drawn pixel when ``count`` is None)."""
    if count is None:
        return _pixels_kernel(vis.tri_id.reshape(-1), 0, np.iinfo(np.int32).max)
    return _pixels_kernel(vis.tri_id.reshape(-1), int(id_offset), int(id_offset) + int(count))


def _check(vis, attributes, triangles, pixels, id_offset):
    if not isinstance(vis, Visibility):
        raise ValueError(f"vis must be a Visibility, got {type(vis).__name__}")
    a = np.asarray(attributes)
    if a.dtype != np.float32:
        raise ValueError(f"attributes must be float32, got {a.dtype}")
    if a.ndim == 1:
        a = a[:, None]
    if a.ndim != 2:
        raise ValueError(f"attributes must have shape (N, k), got {a.shape}")
    t = np.asarray(triangles)
    if t.dtype != np.int32 or t.ndim != 2 or t.shape[1] != 3:
        raise ValueError(f"triangles must be (M, 3) int32, got {t.shape} {t.dtype}")
    if t.size and (t.min() < 0 or t.max() >= a.shape[0]):
        raise ValueError(f"triangles index out of range 0..{a.shape[0] - 1}")
    if pixels is None:
        pixels = pixels_of(vis, id_offset, t.shape[0])
    else:
        pixels = np.asarray(pixels, dtype=np.int64)
        if pixels.ndim != 1:
            raise ValueError(f"pixels must be a 1-D array of flat pixel indices, got {pixels.shape}")
        if pixels.size and (pixels.min() < 0 or pixels.max() >= vis.tri_id.size):
            raise ValueError("pixels index out of range of the visibility buffer")
    return readonly(np.ascontiguousarray(a)), readonly(np.ascontiguousarray(t)), pixels  # jit.readonly


def _raise_if_bad(bad: np.ndarray) -> None:
    """The kernels flag pixels whose triangle id is not in the mesh's range (see _interp_kernel)."""
    if bad[0]:
        raise ValueError("pixels must all show a triangle of this mesh (tri_id in its id range)")


def interpolate(vis: Visibility, attributes, triangles, pixels=None, *, id_offset: int = 0) -> np.ndarray:
    """Perspective-correct per-pixel attribute values, (P, k) float32 for the given pixels.

    pixels: flat pixel indices that show a triangle of this mesh; None = all of them
    (``pixels_of(vis, id_offset, len(triangles))``, in row-major order).
    """
    a, t, pixels = _check(vis, attributes, triangles, pixels, id_offset)
    out = buffers.empty((pixels.shape[0], a.shape[1]), np.float32)
    if pixels.size:
        bad = np.zeros(1, np.uint8)
        _interp_kernel(pixels, vis.tri_id.reshape(-1), vis.bary.reshape(-1, 2), np.int32(id_offset), t, a, out, bad)
        _raise_if_bad(bad)
    return out


DERIVATIVES = ("quad", "analytic")


def bary_derivatives(vis: Visibility, positions, triangles, pixels, *, id_offset: int = 0,
                     mode: str = "quad") -> np.ndarray:
    """(P, 4) float32: d b0/dx, d b0/dy, d b1/dx, d b1/dy per pixel (pixel units, y down).

    mode ``"quad"`` (default, as GPUs): differences across the pixel's aligned 2x2 quad, the
    same for its four pixels; ``"analytic"``: the exact derivative at the pixel centre.
    """
    if mode not in DERIVATIVES:
        raise ValueError(f"mode must be one of {DERIVATIVES}, got {mode!r}")
    pos = np.asarray(positions)
    if pos.dtype != np.float32 or pos.ndim != 2 or pos.shape[1] != 4:
        raise ValueError(f"positions must be (N, 4) float32, got {pos.shape} {pos.dtype}")
    _, t, pixels = _check(vis, np.zeros((pos.shape[0], 1), np.float32), triangles, pixels, id_offset)
    out = np.empty((pixels.shape[0], 4), dtype=np.float32)
    if pixels.size:
        bad = np.zeros(1, np.uint8)
        _bary_db_kernel(pixels, vis.tri_id, np.int32(id_offset), t, np.ascontiguousarray(pos), mode == "quad", out, bad)
        _raise_if_bad(bad)
    return out


def interpolate_derivatives(vis: Visibility, attributes, triangles, pixels, bary_db, *, id_offset: int = 0):
    """Screen-space derivatives (dx, dy), each (P, k) float32, of an interpolated attribute."""
    a, t, pixels = _check(vis, attributes, triangles, pixels, id_offset)
    bary_db = np.asarray(bary_db, dtype=np.float32)
    if bary_db.shape != (pixels.shape[0], 4):
        raise ValueError(f"bary_db must have shape ({pixels.shape[0]}, 4), got {bary_db.shape}")
    dx = np.empty((pixels.shape[0], a.shape[1]), dtype=np.float32)
    dy = np.empty_like(dx)
    if pixels.size:
        bad = np.zeros(1, np.uint8)
        _attr_db_kernel(pixels, vis.tri_id.reshape(-1), np.int32(id_offset), t, a, bary_db, dx, dy, bad)
        _raise_if_bad(bad)
    return dx, dy
