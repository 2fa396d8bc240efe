"""What the compiled shaders share (issue 15): the texture and fragment records they take
(``Tex``, ``Frags``), the lookup through the sampler, and scalar building blocks with NumPy's
float32 semantics, one value at a time.

The compiled path (``shading.materials_kernel``, ``shading.water_kernel``) runs each material's
pixel shader as one numba loop over its pixels. To give the bits of the NumPy reference
(``shading.materials``, ``shading.water``) it calls the same scalar kernels for the shared steps (``raster.interpolate.bary_db``,
``texture.sampler.linear_px``, ``detmath.pow_s``) and writes the rest with the helpers below,
which reproduce NumPy's elementwise rules exactly:

- ``fmax``/``fmin``: ``np.maximum``/``np.minimum`` (NaN propagates; on a tie, including
  -0 against +0, the second operand);
- ``fclip``: ``np.clip`` (a tie keeps the value, so ``clip(-0, 0, 1)`` is -0);
- ``interp``: ``raster.interpolate``'s ``(b0 f0 + b1 f1) + b2 f2``;

All arithmetic is float32 (every constant is cast: a Python float would promote to float64),
no fastmath, so LLVM neither contracts ``a * b + c`` into a fused multiply-add nor reorders.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from ..jit import njit, readonly

from ..raster.interpolate import attr_db, bary_db, pixel_xy
from ..texture.sampler import _clamp_lod, _lambda, linear_block, linear_block_pair

F32 = np.float32
_F0 = np.float32(0.0)
_F1 = np.float32(1.0)
_F2 = np.float32(2.0)
_F3 = np.float32(3.0)


@njit
def fmax(a, b):
    """``np.maximum(a, b)`` of two float32 values."""
    return a if (a > b or a != a) else b


@njit
def fmin(a, b):
    """``np.minimum(a, b)`` of two float32 values."""
    return a if (a < b or a != a) else b


@njit
def fclip(x, lo, hi):
    """``np.clip(x, lo, hi)`` of a float32 value."""
    if x < lo:
        return lo
    if x > hi:
        return hi
    return x


@njit
def corner(q, tri_id, bary, off, tris):
    """Pixel ``q``'s triangle vertices (i0, i1, i2) in a mesh whose triangle ids start at
    ``off``, and its barycentrics (b0, b1, b2 = 1 - b0 - b1) as ``raster.interpolate`` takes them."""
    t = tri_id[q] - off
    b0 = bary[q, 0]
    b1 = bary[q, 1]
    b2 = _F1 - b0 - b1
    return tris[t, 0], tris[t, 1], tris[t, 2], b0, b1, b2


@njit
def interp(table, i0, i1, i2, b0, b1, b2, c):
    """Column ``c`` of ``table`` at the pixel, as ``raster.interpolate`` computes it."""
    return (b0 * table[i0, c] + b1 * table[i1, c]) + b2 * table[i2, c]


# A chunk's uv footprints (``uv_footprint_block``), one row per value, float32: the uv, the uv
# scaled, its scaled screen derivatives.
(FP_U, FP_V, FP_US, FP_VS, FP_DUDX, FP_DVDX, FP_DUDY, FP_DVDY) = range(8)
FP_ROWS = 8
# What ``uv_footprint_block`` gathers per pixel before its arithmetic, float32 rows (pixel
# coordinates are exact in float32): the pixel and its quad's top-left, the barycentrics, the
# triangle's clip x, y, w and uv per vertex.
(_GX, _GY, _GQX, _GQY, _GB0, _GB1, _GB2, _GCX0, _GCY0, _GCW0, _GCX1, _GCY1, _GCW1, _GCX2, _GCY2, _GCW2,
 _GU0, _GV0, _GU1, _GV1, _GU2, _GV2) = range(22)
GATHER_ROWS = 22
# A chunk's lookups for ``lookup``: the coordinates and the LOD, one row each.
(LOOK_U, LOOK_V, LOOK_LOD) = range(3)
LOOK_ROWS = 3


@njit
def uv_footprint_block(frags, start, n, col, scale, gathered, fp):
    """A 2-component attribute (table columns ``col``, ``col + 1``) and its screen derivatives
    (``passes.fragments``' ``dx``, ``dy``) at pixels ``pixels[start:start + n]`` into the rows of
    ``fp`` (``FP_*``): the uv, the uv times ``scale``, the derivatives times ``scale`` (each
    product rounded once, as the NumPy shaders' ``uv * tile`` and ``dx * tile``).

    Two loops: the first gathers each pixel's triangle into ``gathered`` (``GATHER_ROWS`` x n
    float32 scratch), the second is arithmetic only (``interp``, ``raster.interpolate.bary_db``,
    ``attr_db``), which LLVM runs in SIMD. A pixel's values depend on its own
    gathers alone, so the bits are those of one pixel at a time."""
    pixels, tri_id, bary, off, tris, table, clip = (frags.pixels, frags.tri_id, frags.bary, frags.off, frags.tris,
                                                    frags.table, frags.clip)
    width = frags.width
    inv_width = 1.0 / width
    g = gathered
    for j in range(n):
        q = pixels[start + j]
        i0, i1, i2, b0, b1, b2 = corner(q, tri_id, bary, off, tris)
        x, y = pixel_xy(q, width, inv_width)
        g[_GX, j] = x
        g[_GY, j] = y
        g[_GQX, j] = x - (x & 1)
        g[_GQY, j] = y - (y & 1)
        g[_GB0, j] = b0
        g[_GB1, j] = b1
        g[_GB2, j] = b2
        g[_GCX0, j], g[_GCY0, j], g[_GCW0, j] = clip[i0, 0], clip[i0, 1], clip[i0, 3]
        g[_GCX1, j], g[_GCY1, j], g[_GCW1, j] = clip[i1, 0], clip[i1, 1], clip[i1, 3]
        g[_GCX2, j], g[_GCY2, j], g[_GCW2, j] = clip[i2, 0], clip[i2, 1], clip[i2, 3]
        g[_GU0, j], g[_GV0, j] = table[i0, col], table[i0, col + 1]
        g[_GU1, j], g[_GV1, j] = table[i1, col], table[i1, col + 1]
        g[_GU2, j], g[_GV2, j] = table[i2, col], table[i2, col + 1]
    w, h, quad = frags.width, frags.height, frags.quad
    # Three arithmetic loops of at most four rows written each: LLVM gives up on a loop that
    # writes more (the runtime checks that its rows do not overlap grow past its limit).
    for j in range(n):  # the barycentric derivatives, parked in the derivative rows
        (fp[FP_DUDX, j], fp[FP_DUDY, j], fp[FP_DVDX, j],
         fp[FP_DVDY, j]) = bary_db(np.float64(g[_GX, j]), np.float64(g[_GY, j]), np.float64(g[_GQX, j]),
                                   np.float64(g[_GQY, j]), w, h, g[_GCX0, j], g[_GCY0, j], g[_GCW0, j],
                                   g[_GCX1, j], g[_GCY1, j], g[_GCW1, j], g[_GCX2, j], g[_GCY2, j], g[_GCW2, j], quad)
    for j in range(n):  # the uv
        b0, b1, b2 = g[_GB0, j], g[_GB1, j], g[_GB2, j]
        u = (b0 * g[_GU0, j] + b1 * g[_GU1, j]) + b2 * g[_GU2, j]  # interp's order
        v = (b0 * g[_GV0, j] + b1 * g[_GV1, j]) + b2 * g[_GV2, j]
        fp[FP_U, j] = u
        fp[FP_V, j] = v
        fp[FP_US, j] = u * scale
        fp[FP_VS, j] = v * scale
    for j in range(n):  # its derivatives: d b0/dx, d b0/dy, d b1/dx, d b1/dy in, du/dx, du/dy, dv/dx, dv/dy out
        db0, db1, db2, db3 = fp[FP_DUDX, j], fp[FP_DUDY, j], fp[FP_DVDX, j], fp[FP_DVDY, j]
        dudx, dudy = attr_db(g[_GU0, j], g[_GU1, j], g[_GU2, j], db0, db1, db2, db3)
        dvdx, dvdy = attr_db(g[_GV0, j], g[_GV1, j], g[_GV2, j], db0, db1, db2, db3)
        fp[FP_DUDX, j] = dudx * scale
        fp[FP_DUDY, j] = dudy * scale
        fp[FP_DVDX, j] = dvdx * scale
        fp[FP_DVDY, j] = dvdy * scale


@njit
def clip_at_pixels(gathered, n, out, rx, ry, rw):
    """The clip position at the chunk's pixels (``interp``'s order) into rows ``rx``, ``ry``,
    ``rw`` of ``out``, from the triangles ``uv_footprint_block`` gathered: no gathers of its
    own, so the loop runs in SIMD."""
    g = gathered
    for j in range(n):
        b0, b1, b2 = g[_GB0, j], g[_GB1, j], g[_GB2, j]
        out[rx, j] = (b0 * g[_GCX0, j] + b1 * g[_GCX1, j]) + b2 * g[_GCX2, j]
        out[ry, j] = (b0 * g[_GCY0, j] + b1 * g[_GCY1, j]) + b2 * g[_GCY2, j]
        out[rw, j] = (b0 * g[_GCW0, j] + b1 * g[_GCW1, j]) + b2 * g[_GCW2, j]


@njit
def normalize(x, y, z, eps):
    """``v / max(sqrt((x x + y y) + z z), eps)`` (the shaders' ``_normalize``)."""
    n = np.sqrt((x * x + y * y) + z * z)
    n = fmax(n, eps)
    return x / n, y / n, z / n


@njit
def lod(dudx, dvdx, dudy, dvdy, wf, hf, bias, lmax):
    """The clamped LOD ``sample`` uses for a trilinear lookup with derivatives: the LOD pass
    (``_lod_kernel``: ``_lambda`` + bias, clamped), then the filter's ``_pixel_lod`` (+ 0, clamped)."""
    lam = _clamp_lod(_lambda(dudx, dvdx, dudy, dvdy, wf, hf, bias), lmax)
    return _clamp_lod(lam + _F0, lmax)


class Tex(NamedTuple):
    """A ``Texture`` as the kernels take it (``texture.Texture``'s packed mip chain)."""

    packed: np.ndarray  # every level's texels, one after another
    offsets: np.ndarray  # where each level starts in ``packed``
    widths: np.ndarray  # each level's size
    heights: np.ndarray
    channels: int
    lmax: np.float32  # the last level (nlevels - 1), the LOD clamp


def tex_args(tex) -> Tex:
    """A ``Texture`` as the kernels take it (``Tex``)."""
    return Tex(tex.packed, tex.offsets, tex.widths, tex.heights, tex.channels, F32(tex.nlevels - 1))


@njit
def lookup(tex, look, n, trilinear, au, av, out):
    """``sampler.linear_block`` on a ``Tex``: the lookups of a chunk's first ``n`` pixels at the
    coordinates and LODs of ``look`` (rows ``LOOK_U``, ``LOOK_V``, ``LOOK_LOD``) into ``out``."""
    linear_block(tex.packed, tex.offsets, tex.widths, tex.heights, tex.channels, look[LOOK_U, :n], look[LOOK_V, :n],
                 look[LOOK_LOD, :n], trilinear, au, av, out)


@njit
def lookup_pair(tex_a, tex_b, look, n, trilinear, au, av, out_a, out_b):
    """``lookup`` of two textures with the same levels, sizes and channels (``same_layout``) at
    the same coordinates and LODs: ``sampler.linear_block_pair``, the taps found once."""
    linear_block_pair(tex_a.packed, tex_b.packed, tex_a.offsets, tex_a.widths, tex_a.heights, tex_a.channels,
                      look[LOOK_U, :n], look[LOOK_V, :n], look[LOOK_LOD, :n], trilinear, au, av, out_a, out_b)


@njit
def same_layout(tex_a, tex_b):
    """Whether two ``Tex`` have the same channels and levels of the same sizes."""
    if tex_a.channels != tex_b.channels or tex_a.offsets.shape[0] != tex_b.offsets.shape[0]:
        return False
    for k in range(tex_a.offsets.shape[0]):
        if (tex_a.widths[k] != tex_b.widths[k] or tex_a.heights[k] != tex_b.heights[k]
                or tex_a.offsets[k] != tex_b.offsets[k]):
            return False
    return True


def columns(mesh) -> dict[str, int]:
    """The column of each attribute in ``passes.fragments``' table (positions first)."""
    out, col = {}, 3
    for name, a in mesh.attributes.items():
        out[name] = col
        col += int(np.prod(a.shape[1:], dtype=np.int64)) if a.ndim > 1 else 1
    return out


class Frags(NamedTuple):
    """A mesh's fragments in a pass as the kernels take them (``frag_args``)."""

    pixels: np.ndarray  # (P,) the flat pixel indices to shade
    tri_id: np.ndarray  # the pass's triangle-id buffer, flat
    bary: np.ndarray  # (H*W, 2) its barycentrics b0, b1
    off: np.int32  # the mesh's first triangle id
    tris: np.ndarray  # (M, 3) int32 its triangles
    table: np.ndarray  # (N, K) its attribute table (``passes.attribute_table``)
    clip: np.ndarray  # (N, 4) its clip positions as drawn
    width: np.int64  # the target
    height: np.int64
    quad: bool  # derivatives "quad" (else per pixel)
    cols: object  # the table column(s) the kernel reads (an int64, or an array of them)


def frag_args(result, mesh, table, pixels, quad: bool, cols) -> Frags:
    """A mesh's fragments in a pass as the kernels take them. ``result`` the
    ``passes.PassResult``, ``table`` the mesh's attribute table (``passes.attribute_table``),
    ``pixels`` the flat indices to shade, ``cols`` the table column(s) the kernel reads."""
    vis = result.vis
    h, w = vis.tri_id.shape
    return Frags(pixels, vis.tri_id.reshape(-1), vis.bary.reshape(-1, 2), np.int32(result.offsets[mesh.name]),
                 readonly(np.ascontiguousarray(mesh.indices, dtype=np.int32)), table, result.clip[mesh.name], np.int64(w),
                 np.int64(h), bool(quad), cols)
