"""What the compiled shaders share (issue 15): the texture and fragment records they take
(``Tex``, ``Frags``), the lookup through the sampler, and scalar building blocks with NumPy's
float32 semantics, one value at a time.

The compiled path (``shading.materials_kernel``, ``shading.water_kernel``) runs each material's
pixel shader as one numba loop over its pixels. To give the bits of the NumPy reference
(``shading.materials``, ``shading.water``) it calls the same scalar kernels for the shared steps (``raster.interpolate.bary_db_px``,
``texture.sampler.linear_px``, ``detmath.pow_s``) and writes the rest with the helpers below,
which reproduce NumPy's elementwise rules exactly:

- ``fmax``/``fmin``: ``np.maximum``/``np.minimum`` (NaN propagates; on a tie, including
  -0 against +0, the second operand);
- ``fclip``: ``np.clip`` (a tie keeps the value, so ``clip(-0, 0, 1)`` is -0);
- ``interp``: ``raster.interpolate``'s ``(b0 f0 + b1 f1) + b2 f2``;
- ``smoothstep``: ``materials._smoothstep`` with a record's edge (``uniforms.edge``).

All arithmetic is float32 (every constant is cast: a Python float would promote to float64),
no fastmath, so LLVM neither contracts ``a * b + c`` into a fused multiply-add nor reorders.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from ..jit import njit, readonly

from ..raster.interpolate import bary_db_px, pixel_xy
from ..texture.sampler import _clamp_lod, _lambda, linear_block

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


@njit
def interp_d(table, i0, i1, i2, db0, db1, db2, db3, c):
    """(d/dx, d/dy) of column ``c``, as ``raster.interpolate_derivatives`` computes them."""
    d0 = table[i0, c] - table[i2, c]
    d1 = table[i1, c] - table[i2, c]
    return db0 * d0 + db2 * d1, db1 * d0 + db3 * d1


MEMO_SIZE = 7  # uv_footprint's memo: the triangle id, quad column and row, four scaled derivatives


@njit
def footprint_memo():
    """A fresh ``uv_footprint`` memo (a chunk's: one per serial loop over its pixels)."""
    memo = np.empty(MEMO_SIZE, dtype=np.float64)
    memo[0] = -1.0  # no pixel yet
    return memo


@njit
def uv_footprint(frags, q, i0, i1, i2, b0, b1, b2, inv_width, col, scale, memo):
    """A 2-component attribute (table columns ``col``, ``col + 1``) at pixel ``q`` of the
    triangle ``corner`` found, and its screen derivatives (``passes.fragments``' ``dx``,
    ``dy``): ``(u, v, u s, v s, du/dx s, dv/dx s, du/dy s, dv/dy s)``, ``s`` = ``scale``, the
    scaled ones a lookup's coordinates and footprint (each product rounded once, as the
    NumPy shaders' ``uv * tile`` and ``dx * tile``).

    ``memo`` (``footprint_memo``, float64, ``MEMO_SIZE``): the pixel before's triangle, quad
    and scaled derivatives. With quad derivatives, the two pixels of a row in one 2x2 quad of
    one triangle have the same derivatives (``bary_db_px`` reads only the quad's corner and
    the triangle), so the second takes the first's from the memo: the same values (float32
    values keep their bits in float64), without the second's ``bary_db_px``."""
    table = frags.table
    u = interp(table, i0, i1, i2, b0, b1, b2, col)
    v = interp(table, i0, i1, i2, b0, b1, b2, col + 1)
    x, y = pixel_xy(q, frags.width, inv_width)
    t = np.float64(frags.tri_id[q])
    qx = np.float64(x >> 1)
    if frags.quad and memo[0] == t and memo[1] == qx and memo[2] == np.float64(y):
        return (u, v, u * scale, v * scale, np.float32(memo[3]), np.float32(memo[4]), np.float32(memo[5]),
                np.float32(memo[6]))
    db0, db1, db2, db3 = bary_db_px(x, y, frags.width, frags.height, frags.clip, i0, i1, i2, frags.quad)
    dudx, dudy = interp_d(table, i0, i1, i2, db0, db1, db2, db3, col)
    dvdx, dvdy = interp_d(table, i0, i1, i2, db0, db1, db2, db3, col + 1)
    dudx, dvdx, dudy, dvdy = dudx * scale, dvdx * scale, dudy * scale, dvdy * scale
    memo[0] = t
    memo[1] = qx
    memo[2] = np.float64(y)
    memo[3] = dudx
    memo[4] = dvdx
    memo[5] = dudy
    memo[6] = dvdy
    return u, v, u * scale, v * scale, dudx, dvdx, dudy, dvdy


@njit
def normalize(x, y, z, eps):
    """``v / max(sqrt((x x + y y) + z z), eps)`` (the shaders' ``_normalize``)."""
    n = np.sqrt((x * x + y * y) + z * z)
    n = fmax(n, eps)
    return x / n, y / n, z / n


@njit
def smoothstep(x, e0, width, step):
    """``materials._smoothstep``: ``t = clip((x - e0) / width, 0, 1)``, ``(t t) (3 - 2 t)``;
    ``step`` (edges float32 cannot tell apart): ``x >= e0`` as 0 or 1."""
    if step:
        return _F1 if x >= e0 else _F0
    t = (x - e0) / width
    t = fclip(t, _F0, _F1)
    s = _F3 - _F2 * t
    return (t * t) * s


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
def lookup(tex, u, v, lam, trilinear, au, av, out):
    """``sampler.linear_block`` on a ``Tex``: the chunk's lookups at (u, v, LOD) into ``out``."""
    linear_block(tex.packed, tex.offsets, tex.widths, tex.heights, tex.channels, u, v, lam, trilinear, au, av, out)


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
