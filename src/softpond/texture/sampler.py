"""Texture sampling: D3D11-style addressing, point/bilinear/trilinear filtering, projective uv.

Conventions (see ``softpond.texture.texture``): uv ``(0, 0)`` is the top-left corner of texel
``(0, 0)``; ``u`` runs along columns (width W), ``v`` along rows (height H, row 0 on top).
Texel centres sit at ``(i + 0.5) / W``. All filtering arithmetic is float32, as on a GPU; the
result is ``(P, C)`` float32.

Rules implemented (D3D11.3 functional spec, §7.18 "Texture Sampling"):

- point sampling ("Point Sample Addressing"): ``i = floor(u * W)``, then the address mode;
- linear sampling ("Linear Sample Addressing"): ``x = u * W - 0.5``, ``i0 = floor(x)``,
  ``a = x - i0``; texels ``i0`` and ``i0 + 1`` are addressed separately, then weighted
  ``(1 - a), a``; the same along v, and the two axes combine as
  ``(1 - b) * ((1 - a) t00 + a t10) + b * ((1 - a) t01 + a t11)``;
- address modes ("Texture Address Processing"): ``wrap`` = index mod size (always
  non-negative), ``clamp`` = clamp to ``[0, size - 1]``, ``mirror`` = reflect with period
  ``2 * size`` (D3D11 MIRROR, GL MIRRORED_REPEAT: ``..., 1, 0 | 0, 1, ..., n-1 | n-1, ...``),
  ``border`` = out-of-range texels read the border colour (still weighted by the filter);
- level of detail ("LOD Calculations", isotropic): with texel-space derivatives,
  ``rho = max(|(du/dx W, dv/dx H)|, |(du/dy W, dv/dy H)|)``, ``lambda = log2(rho) + bias``
  clamped to ``[0, nlevels - 1]`` (LOD <= 0 is magnification; all our filters are the same
  for min and mag). ``log2(rho)`` is taken as ``0.5 log2(rho^2)`` by ``_half_log2``, float32
  bit operations and a short series (no libm, so the bits do not depend on the CPU), accurate
  to 2e-6 (a few float32 ulp): far finer than the 8 fractional LOD bits the spec asks for;
- mip filter ("Mipmap Selection"): ``nearest``/``bilinear`` use level 0, or with an explicit
  ``lod`` the nearest level ``floor(lod + bias + 0.5)`` (D3D MIP_POINT; halves round up);
  ``trilinear`` blends the bilinear samples of levels ``floor(lambda)`` and
  ``floor(lambda) + 1`` by ``frac(lambda)`` (MIN_MAG_MIP_LINEAR). Each level uses its own size
  for addressing;
- precision (the spec's filtering-precision rules ask for at least 8 bits of sub-texel and of
  LOD fraction, i.e. 16.8 fixed point): ``quantize_weights=True`` rounds ``x`` (hence ``a``)
  and ``lambda`` to the 1/256 grid like fixed-point hardware; a weight that rounds up to 1
  moves to the next texel pair (rounding ``x`` rather than ``a`` does that by construction).
  The default keeps full float32 weights, which is the better reference.

Kernels are softpond's ``@njit`` (``softpond.jit``), never fastmath, so LLVM may not reorder or contract the
float32 arithmetic; the per-pixel loop uses ``prange`` and is deterministic because each output
pixel is written by one iteration from its own inputs (no reductions).

Coordinates must be finite; beyond +-2^40 texels they are clamped before the integer conversion
(float32 has no sub-texel resolution there anyway).
"""

from __future__ import annotations

import numbers
from dataclasses import dataclass

import numpy as np
from ..jit import njit, prange

from softpond.detmath import _INV_LN2

from .texture import Texture

_F0 = np.float32(0.0)
_F1 = np.float32(1.0)
_HALF = np.float32(0.5)
_F256 = np.float32(256.0)
_INV256 = np.float32(1.0 / 256.0)
_XMAX = np.float32(2.0**40)

FILTERS = {"nearest": 0, "bilinear": 1, "trilinear": 2}
ADDRESS_MODES = {"wrap": 0, "clamp": 1, "mirror": 2, "border": 3}



# --------------------------------------------------------------------------- numba kernels


@njit
def _mod(i, n):
    """i mod n in [0, n) without a 64-bit integer division (tens of cycles each, and wrapped
    lookups of tiled textures need four per bilinear tap): a float64 quotient estimate, exact
    to +-1 for |i| <= 2^40, then one correction step."""
    q = np.int64(np.floor(np.float64(i) / np.float64(n)))
    r = i - q * n
    if r < 0:
        r += n
    elif r >= n:
        r -= n
    return r


@njit
def _address(i, n, mode):
    """Texel index after the address mode; -1 means "border colour" (mode border only)."""
    if i >= 0 and i < n:  # the common case: nothing to do
        return i
    if mode == 0:
        return _mod(i, n)
    if mode == 1:
        return 0 if i < 0 else n - 1
    if mode == 2:
        m = _mod(i, 2 * n)
        if m >= n:
            return 2 * n - 1 - m
        return m
    return -1


@njit
def _to_index(x):
    """floor of a float32 coordinate as int64, clamped so the conversion is always defined."""
    f = np.floor(x)
    if f > _XMAX:
        f = _XMAX
    elif f < -_XMAX:
        f = -_XMAX
    return np.int64(f)


@njit(inline="always")
def _axis_x(t, n, mode, quant):
    """Linear Sample Addressing's texel-space coordinate along one axis: ``x = t n - 0.5``
    (wrap: whole repeats of ``t`` dropped first, exact in float32, which keeps the weight's
    precision for tiled coordinates; ``quant``: rounded to 1/256, so that a weight that rounds
    to 1 moves to the next texel pair), clamped to +-2^40 so that its floor converts.
    Branch-free (selects), so that ``linear_block``'s loops over pixels run in SIMD."""
    wrap = mode == 0 and (t < _F0 or t >= _F1) and t > -_XMAX and t < _XMAX
    tw = t - np.floor(t)
    t = tw if wrap else t
    x = t * np.float32(n) - _HALF
    if quant:
        x = np.floor(x * _F256 + _HALF) * _INV256
    far = not (x < _XMAX and x > -_XMAX)
    return (_XMAX if x > _F0 else -_XMAX) if far else x


@njit(inline="always")
def _axis_taps(t, n, mode, quant):
    """The first tap along one axis before addressing, ``i0 = floor(x)`` of ``_axis_x``'s x,
    the weight of the second ``a = x - i0`` (exact in float32), and whether both taps lie in
    [0, n) (branch-free, for ``linear_block``'s loops)."""
    x = _axis_x(t, n, mode, quant)
    f = np.floor(x)
    i0 = np.int64(f)
    return i0, x - f, i0 >= 0 and i0 + 1 < n


@njit
def _linear_axis(t, n, mode, quant):
    """Linear Sample Addressing along one axis: (index0, index1, weight of index1), the
    indices of ``_axis_taps`` addressed where they leave [0, n)."""
    i0, a, inside = _axis_taps(t, n, mode, quant)
    if inside:  # the common case, no addressing
        return i0, i0 + 1, a
    return _address(i0, n, mode), _address(i0 + 1, n, mode), a


@njit
def _taps(u, v, base, w, h, nc, au, av, quant):
    """Flat offsets of the 2x2 bilinear footprint (-1: border colour) and the weights a, b."""
    x0, x1, a = _linear_axis(u, w, au, quant)
    y0, y1, b = _linear_axis(v, h, av, quant)
    if x0 >= 0 and x1 >= 0 and y0 >= 0 and y1 >= 0:
        r0 = base + y0 * w * nc
        r1 = base + y1 * w * nc
        return r0 + x0 * nc, r0 + x1 * nc, r1 + x0 * nc, r1 + x1 * nc, a, b
    o00 = -1 if (x0 < 0 or y0 < 0) else base + (y0 * w + x0) * nc
    o10 = -1 if (x1 < 0 or y0 < 0) else base + (y0 * w + x1) * nc
    o01 = -1 if (x0 < 0 or y1 < 0) else base + (y1 * w + x0) * nc
    o11 = -1 if (x1 < 0 or y1 < 0) else base + (y1 * w + x1) * nc
    return o00, o10, o01, o11, a, b


@njit
def _tap(packed, o, c, border):
    """Texel channel c at flat offset o, or the border colour for o < 0 (slow path only)."""
    if o < 0:
        return border[c]
    return packed[o + c]


_LN2_INV2 = np.float32(0.5 * _INV_LN2)  # log2(r) = 0.5 log2(r^2) = ln(r^2) / (2 ln 2)
_SQRT2 = np.float32(np.sqrt(2.0))
_TWO24 = np.float32(2.0**24)


@njit
def _f32_bits(x):
    """The IEEE bits of a float32 as int32 (its own function: numba reinterprets only a
    variable with a single definition)."""
    return np.float32(x).view(np.int32)


@njit
def _f32_from_bits(i):
    return np.int32(i).view(np.float32)


@njit(inline="always")
def _half_log2(x):
    """0.5 * log2(x) of a float32 x >= 0, in float32 (-inf at 0), to 2e-6 absolute.

    The LOD needs log2 of the footprint length; taking it of the squared length saves the two
    square roots. Bit tricks and a short odd series in float32 — the precision GPUs spend on
    LOD (the D3D11 spec asks for 8 fractional bits) — instead of the float64 ``detmath.log2_s``,
    which is exact to float64 and three times the cost per pixel. Only +, -, *, / and integer
    bit operations, in a fixed order: the same bits on every CPU.
    """
    if not (x > _F0):
        return np.float32(-np.inf)
    if x == np.inf:
        return x
    tiny = x < np.float32(1.1754944e-38)  # subnormal: scale into the normal range first
    xn = np.float32(x * _TWO24) if tiny else np.float32(x)
    i = _f32_bits(xn)
    e = ((i >> 23) & 0xFF) - (151 if tiny else 127)
    m = _f32_from_bits((i & 0x7FFFFF) | 0x3F800000)  # the mantissa, in [1, 2)
    if m > _SQRT2:
        m = m * _HALF
        e += 1
    # ln(m) = 2 atanh(s), s = (m - 1) / (m + 1), |s| <= 0.1716: s (1 + z/3 + z^2/5 + ...)
    s = (m - _F1) / (m + _F1)
    z = s * s
    p = np.float32(1.0 / 11.0)
    p = p * z + np.float32(1.0 / 9.0)
    p = p * z + np.float32(1.0 / 7.0)
    p = p * z + np.float32(1.0 / 5.0)
    p = p * z + np.float32(1.0 / 3.0)
    p = p * z + _F1
    ln_m = np.float32(2.0) * s * p
    return np.float32(e) * _HALF + ln_m * _LN2_INV2


@njit
def _lambda(dudx, dvdx, dudy, dvdy, wf, hf, bias):
    """Unclamped isotropic LOD, float32: log2(max(|d/dx|, |d/dy|) in texels) + bias."""
    ax = dudx * wf
    bx = dvdx * hf
    ay = dudy * wf
    by = dvdy * hf
    lx = ax * ax + bx * bx
    ly = ay * ay + by * by
    rho2 = lx if lx >= ly else ly
    return _half_log2(rho2) + bias


@njit
def _clamp_lod(lam, lmax):
    if not (lam > _F0):  # also -inf (rho == 0)
        return _F0
    if lam > lmax:
        return lmax
    return lam


@njit(inline="always")
def _pixel_lod(p, lod, lod_stride, bias, lmax):
    """Pixel p's clamped LOD ``lod[p] + bias`` (``lod_stride`` 0: one LOD for all pixels)."""
    return _clamp_lod(lod[np.int64(p) * lod_stride] + bias, lmax)


@njit
def _mip_point(lam, nmax):
    """MIP_POINT level of a clamped LOD: nearest integer, halves up."""
    k = np.int64(np.floor(lam + _HALF))
    return nmax if k > nmax else k


@njit(parallel=True)
def _lod_kernel(uv_dx, uv_dy, wf, hf, bias, lmax, clamp):
    n = uv_dx.shape[0]
    out = np.empty(n, dtype=np.float32)
    for p in prange(n):
        lam = _lambda(uv_dx[p, 0], uv_dx[p, 1], uv_dy[p, 0], uv_dy[p, 1], wf, hf, bias)
        if clamp:
            lam = _clamp_lod(lam, lmax)
        out[p] = lam
    return out


@njit(parallel=True)
def _point_kernel(packed, offsets, widths, heights, nc, uv, lod, bias, au, av, border):
    """Nearest filter; level 0, or per pixel the MIP_POINT level of ``lod + bias``."""
    n = uv.shape[0]
    out = np.empty((nc, n), dtype=np.float32)  # channels first, see sample()
    nmax = offsets.shape[0] - 1
    lmax = np.float32(nmax)
    lod_stride = np.int64(1) if lod.shape[0] > 1 else np.int64(0)  # scalar lod: stride 0
    for p in prange(n):
        k = _mip_point(_pixel_lod(p, lod, lod_stride, bias, lmax), nmax)
        w = widths[k]
        h = heights[k]
        x = _address(_to_index(uv[p, 0] * np.float32(w)), w, au)
        y = _address(_to_index(uv[p, 1] * np.float32(h)), h, av)
        if x >= 0 and y >= 0:
            o = offsets[k] + (y * w + x) * nc
            for c in range(nc):
                out[c, p] = packed[o + c]
        else:
            for c in range(nc):
                out[c, p] = border[c]
    return out


@njit(parallel=True)
def _linear_kernel(
    packed, offsets, widths, heights, nc, uv, lod, bias, trilinear, au, av, quant, border,
):
    """Bilinear (MIP_POINT level) or trilinear filter; one pass over the P pixels.

    The LOD is ``lod`` (length 1 or P) + bias; ``sample`` makes derivatives such an array.
    The channel loops are written out (fast path: all taps inside; slow path: border taps)
    because a per-load border branch halves the speed.
    """
    n = uv.shape[0]
    out = np.empty((nc, n), dtype=np.float32)  # channels first, see sample()
    nmax = offsets.shape[0] - 1
    lmax = np.float32(nmax)
    lod_stride = np.int64(1) if lod.shape[0] > 1 else np.int64(0)  # scalar lod: stride 0
    for p in prange(n):
        u = uv[p, 0]
        v = uv[p, 1]
        lam = _pixel_lod(p, lod, lod_stride, bias, lmax)
        f = _F0
        if trilinear:
            if quant:
                lam = np.floor(lam * _F256 + _HALF) * _INV256
            fl = np.floor(lam)
            f = lam - fl
            k = np.int64(fl)
        else:
            k = _mip_point(lam, nmax)
        o00, o10, o01, o11, a, b = _taps(
            u, v, offsets[k], widths[k], heights[k], nc, au, av, quant
        )
        ia = _F1 - a
        ib = _F1 - b
        inside = o00 >= 0 and o10 >= 0 and o01 >= 0 and o11 >= 0
        if f > _F0:  # blend with level k + 1 (exists: lam <= nmax)
            q00, q10, q01, q11, a1, b1 = _taps(
                u, v, offsets[k + 1], widths[k + 1], heights[k + 1], nc, au, av, quant
            )
            ja = _F1 - a1
            jb = _F1 - b1
            g = _F1 - f
            if inside and q00 >= 0 and q10 >= 0 and q01 >= 0 and q11 >= 0:
                for c in range(nc):
                    s0 = ib * (ia * packed[o00 + c] + a * packed[o10 + c]) + b * (
                        ia * packed[o01 + c] + a * packed[o11 + c]
                    )
                    s1 = jb * (ja * packed[q00 + c] + a1 * packed[q10 + c]) + b1 * (
                        ja * packed[q01 + c] + a1 * packed[q11 + c]
                    )
                    out[c, p] = g * s0 + f * s1
            else:
                for c in range(nc):
                    s0 = ib * (
                        ia * _tap(packed, o00, c, border) + a * _tap(packed, o10, c, border)
                    ) + b * (ia * _tap(packed, o01, c, border) + a * _tap(packed, o11, c, border))
                    s1 = jb * (
                        ja * _tap(packed, q00, c, border) + a1 * _tap(packed, q10, c, border)
                    ) + b1 * (
                        ja * _tap(packed, q01, c, border) + a1 * _tap(packed, q11, c, border)
                    )
                    out[c, p] = g * s0 + f * s1
        elif inside:
            for c in range(nc):
                out[c, p] = ib * (ia * packed[o00 + c] + a * packed[o10 + c]) + b * (
                    ia * packed[o01 + c] + a * packed[o11 + c]
                )
        else:
            for c in range(nc):
                out[c, p] = ib * (
                    ia * _tap(packed, o00, c, border) + a * _tap(packed, o10, c, border)
                ) + b * (ia * _tap(packed, o01, c, border) + a * _tap(packed, o11, c, border))
    return out


@njit(inline="always")
def _bilerp_taps(base, w, h, nc, u, v, au, av):
    """Flat offsets (o00, o10, o01, o11) of one level's 2x2 footprint and the weights (a, b):
    the unbordered, unquantized taps of ``_bilerp_into`` and ``linear_block``."""
    x0, x1, a = _linear_axis(u, w, au, False)
    y0, y1, b = _linear_axis(v, h, av, False)
    r0 = base + y0 * w * nc
    r1 = base + y1 * w * nc
    return r0 + x0 * nc, r0 + x1 * nc, r1 + x0 * nc, r1 + x1 * nc, a, b


@njit(inline="always")
def _blend(a, b, t00, t10, t01, t11):
    """The bilinear blend of four texels: ``(1-b) ((1-a) t00 + a t10) + b ((1-a) t01 + a t11)``."""
    ia = _F1 - a
    ib = _F1 - b
    return ib * (ia * t00 + a * t10) + b * (ia * t01 + a * t11)


@njit(inline="always")
def _levels(lam, trilinear, nmax):
    """The level(s) of a linear lookup at the clamped LOD ``lam``: (k, f, g), the sample being
    ``g s_k`` then ``+ f s_k+1`` where f > 0. Trilinear: k = floor(lam), f = lam - k, g = 1 - f
    (g = 1 at f = 0, one level); bilinear: the MIP_POINT level, g = 1, f = 0."""
    if trilinear:
        fl = np.floor(lam)
        f = lam - fl
        return np.int64(fl), f, _F1 - f if f > _F0 else _F1
    return _mip_point(lam, nmax), _F0, _F1


@njit(inline="always")
def _bilerp_into(packed, base, w, h, nc, u, v, au, av, out, p, g, first):
    """out[p] (+)= g * bilinear sample of one level (no border taps, weights unquantized)."""
    o00, o10, o01, o11, a, b = _bilerp_taps(base, w, h, nc, u, v, au, av)
    for c in range(nc):
        s = _blend(a, b, packed[o00 + c], packed[o10 + c], packed[o01 + c], packed[o11 + c])
        if first:
            out[c, p] = g * s
        else:
            out[c, p] = out[c, p] + g * s


@njit(inline="always")
def linear_px(packed, offsets, widths, heights, nc, u, v, lam, trilinear, au, av, out, p):
    """One pixel of ``_linear_fast_kernel``: ``out[:, p]`` = the bilinear (MIP_POINT level of
    ``lam``) or trilinear sample at (u, v), ``lam`` the clamped LOD (``_pixel_lod``).

    The one definition of the unbordered, unquantized linear filter: the sampler's kernel
    calls it, and ``linear_block`` (the compiled shaders' form) is held to its bits. The one or
    two levels (``_levels``) go through one loop, so that inlining the filter copies one
    bilinear body, not three.
    """
    k, f, g = _levels(lam, trilinear, offsets.shape[0] - 1)
    last = k + 1 if f > _F0 else k
    for lev in range(k, last + 1):
        first = lev == k
        _bilerp_into(packed, offsets[lev], widths[lev], heights[lev], nc, u, v, au, av, out, p, g if first else f, first)


LINEAR_BLOCK = 64  # pixels per pass of linear_block: its rows stay in L1
# Rows of linear_block's scratch (_block_scratch): the weights (g, f) of levels k and k + 1; a
# level's width, height and first texel; the weights (a, b) along u and v; the taps 00, 10, 01,
# 11 (column, row); whether both taps along u, along v are inside the texture.
_G, _F = 0, 1
_WIDTH, _HEIGHT, _FIRST = 0, 1, 2
_A, _B = 0, 1
_T00, _T10, _T01, _T11 = 0, 1, 2, 3
_ALONG_U, _ALONG_V = 0, 1


@njit
def linear_block(packed, offsets, widths, heights, nc, u, v, lam, trilinear, au, av, out):
    """``linear_px`` at pixels 0..n-1 of ``u``, ``v``, ``lam`` (n = len(u)) into ``out[:, :n]``,
    the same bits: the compiled shaders' lookups, a chunk of pixels at a time.

    Per block of LINEAR_BLOCK pixels, in branch-free loops over the pixels (which LLVM may run
    in SIMD: scripts/vector_loops.py counts what it does): the taps (``_block_taps``: each pixel's levels, per level the texel coordinate along u, then
    along v, then the four taps' flat offsets; the few pixels whose taps leave the texture
    addressed one at a time), then the blends (``_block_blend``), reading their texels straight
    from the texture (gathers). No loop writes more than four rows (past that LLVM gives up on
    the checks that rows do not overlap). ``linear_px`` is the definition; tests/test_compiled.py
    holds this to its bits.
    """
    scratch = _block_scratch()
    for s0 in range(0, u.shape[0], LINEAR_BLOCK):
        m, two = _block_taps(offsets, widths, heights, nc, u, v, lam, trilinear, au, av, s0, scratch)
        _block_blend(packed, nc, scratch, s0, m, two, out)


@njit
def linear_block_pair(packed_a, packed_b, offsets, widths, heights, nc, u, v, lam, trilinear, au, av, out_a, out_b):
    """``linear_block`` of two textures of the same levels, sizes and channels at the same
    coordinates and LODs (the water's reflection and refraction maps): the taps are found once
    and blended from each (the same bits as two ``linear_block`` calls)."""
    scratch = _block_scratch()
    for s0 in range(0, u.shape[0], LINEAR_BLOCK):
        m, two = _block_taps(offsets, widths, heights, nc, u, v, lam, trilinear, au, av, s0, scratch)
        _block_blend(packed_a, nc, scratch, s0, m, two, out_a)
        _block_blend(packed_b, nc, scratch, s0, m, two, out_b)


@njit(inline="always")
def _block_scratch():
    """The rows ``_block_taps`` fills for one block: (g, f) per pixel; per level its width,
    height and first texel; a level's first tap column and row; whether both taps along u, along
    v are inside; per level the weights (a, b) and the taps' flat offsets (00, 10, 01, 11)."""
    return (np.empty((2, LINEAR_BLOCK), dtype=np.float32), np.empty((3, 2, LINEAR_BLOCK), dtype=np.int64),
            np.empty(LINEAR_BLOCK, dtype=np.int64), np.empty(LINEAR_BLOCK, dtype=np.int64),
            np.empty((2, LINEAR_BLOCK), dtype=np.bool_), np.empty((2, 2, LINEAR_BLOCK), dtype=np.float32),
            np.empty((2, 4, LINEAR_BLOCK), dtype=np.int64))


@njit(inline="always")
def _block_taps(offsets, widths, heights, nc, u, v, lam, trilinear, au, av, s0, scratch):
    """The taps and weights of pixels s0.. (at most LINEAR_BLOCK) into ``scratch``; returns
    (m, two): the block's pixels, and whether some pixel blends two levels. A pixel with one
    level (f = 0) has its level's taps in both rows."""
    gf, size, ix, iy, inside, wts, offs = scratch
    nmax = offsets.shape[0] - 1
    m = min(LINEAR_BLOCK, u.shape[0] - s0)
    for j in range(m):
        k, f, g = _levels(lam[s0 + j], trilinear, nmax)
        gf[_G, j] = g
        gf[_F, j] = f
        k1 = k + 1 if f > _F0 else k
        size[_WIDTH, 0, j], size[_HEIGHT, 0, j], size[_FIRST, 0, j] = widths[k], heights[k], offsets[k]
        size[_WIDTH, 1, j], size[_HEIGHT, 1, j], size[_FIRST, 1, j] = widths[k1], heights[k1], offsets[k1]
    two = False
    for j in range(m):
        two = two or gf[_F, j] > _F0
    for lv in range(2 if two else 1):
        for j in range(m):
            ix[j], wts[lv, _A, j], inside[_ALONG_U, j] = _axis_taps(u[s0 + j], size[_WIDTH, lv, j], au, False)
        for j in range(m):
            iy[j], wts[lv, _B, j], inside[_ALONG_V, j] = _axis_taps(v[s0 + j], size[_HEIGHT, lv, j], av, False)
        for j in range(m):
            row = size[_WIDTH, lv, j] * nc
            r0 = size[_FIRST, lv, j] + iy[j] * row
            offs[lv, _T00, j] = r0 + ix[j] * nc
            offs[lv, _T10, j] = r0 + ix[j] * nc + nc
            offs[lv, _T01, j] = r0 + row + ix[j] * nc
            offs[lv, _T11, j] = r0 + row + ix[j] * nc + nc
        for j in range(m):
            if not (inside[_ALONG_U, j] and inside[_ALONG_V, j]):
                (offs[lv, _T00, j], offs[lv, _T10, j], offs[lv, _T01, j], offs[lv, _T11, j],
                 _, _) = _bilerp_taps(size[_FIRST, lv, j], size[_WIDTH, lv, j], size[_HEIGHT, lv, j], nc, u[s0 + j], v[s0 + j],
                                      au, av)
    return m, two


@njit(inline="always")
def _block_blend(packed, nc, scratch, s0, m, two, out):
    """``g s_k`` (+ ``f s_k+1`` where f > 0, in that order) of the block's taps (``_block_taps``)
    into ``out[:, s0:s0 + m]``, channel by channel; a block whose pixels all have one level (a
    bilinear lookup: the sky's clouds, the water's maps; a magnified trilinear one) neither
    reads nor blends a second."""
    gf, _, _, _, _, wts, offs = scratch
    if not two:
        for c in range(nc):
            for j in range(m):
                out[c, s0 + j] = gf[_G, j] * _blend(wts[0, _A, j], wts[0, _B, j], packed[offs[0, _T00, j] + c],
                                                    packed[offs[0, _T10, j] + c], packed[offs[0, _T01, j] + c],
                                                    packed[offs[0, _T11, j] + c])
        return
    for c in range(nc):
        for j in range(m):
            r = gf[_G, j] * _blend(wts[0, _A, j], wts[0, _B, j], packed[offs[0, _T00, j] + c], packed[offs[0, _T10, j] + c],
                                   packed[offs[0, _T01, j] + c], packed[offs[0, _T11, j] + c])
            s1 = _blend(wts[1, _A, j], wts[1, _B, j], packed[offs[1, _T00, j] + c], packed[offs[1, _T10, j] + c],
                        packed[offs[1, _T01, j] + c], packed[offs[1, _T11, j] + c])
            out[c, s0 + j] = r + gf[_F, j] * s1 if gf[_F, j] > _F0 else r


@njit(parallel=True)
def _linear_fast_kernel(packed, offsets, widths, heights, nc, uv, lod, bias, trilinear, au, av):
    """``_linear_kernel`` for the common case — no border addressing, unquantized weights —
    with the same arithmetic in the same order (so the same bits), minus the per-tap checks."""
    n = uv.shape[0]
    out = np.empty((nc, n), dtype=np.float32)  # channels first, see sample()
    nmax = offsets.shape[0] - 1
    lmax = np.float32(nmax)
    lod_stride = np.int64(1) if lod.shape[0] > 1 else np.int64(0)
    if not trilinear and lod.shape[0] == 1:  # bilinear of one level for all: no per-pixel LOD
        k = _mip_point(_pixel_lod(0, lod, lod_stride, bias, lmax), nmax)
        base, w, h = offsets[k], widths[k], heights[k]
        for p in prange(n):
            _bilerp_into(packed, base, w, h, nc, uv[p, 0], uv[p, 1], au, av, out, p, _F1, True)
        return out
    for p in prange(n):
        lam = _pixel_lod(p, lod, lod_stride, bias, lmax)
        linear_px(packed, offsets, widths, heights, nc, uv[p, 0], uv[p, 1], lam, trilinear, au, av, out, p)
    return out


# --------------------------------------------------------------------------- validation


def _check_tex(tex) -> Texture:
    if not isinstance(tex, Texture):
        raise ValueError(f"tex must be a softpond.texture.Texture, got {type(tex).__name__}")
    return tex


def _as_float_array(a, name: str, shape_desc: str, ndim: int, last: int | None) -> np.ndarray:
    arr = np.asarray(a)
    if arr.ndim != ndim or (last is not None and arr.shape[-1] != last):
        raise ValueError(f"{name} must have shape {shape_desc}, got {arr.shape}")
    if arr.dtype.kind != "f":
        raise ValueError(f"{name} must be a float array, got dtype {arr.dtype}")
    arr = np.ascontiguousarray(arr, dtype=np.float32)
    if not np.isfinite(arr).all():
        raise ValueError(f"{name} must be finite")
    return arr


def _as_uv(uv, name: str = "uv") -> np.ndarray:
    return _as_float_array(uv, name, "(P, 2)", 2, 2)


def _as_scalar(x, name: str) -> np.float32:
    if isinstance(x, (bool, np.bool_)) or not isinstance(x, numbers.Real):
        raise ValueError(f"{name} must be a real number, got {x!r}")
    v = np.float32(x)
    if not np.isfinite(v):
        raise ValueError(f"{name} must be finite, got {x!r}")
    return v


def _address_pair(address) -> tuple[int, int]:
    if isinstance(address, str):
        pair = (address, address)
    elif isinstance(address, (tuple, list)) and len(address) == 2:
        pair = tuple(address)
    else:
        raise ValueError(
            f"address must be one of {sorted(ADDRESS_MODES)} or a pair (address_u, address_v), "
            f"got {address!r}"
        )
    modes = []
    for axis, mode in zip(("address_u", "address_v"), pair):
        if not isinstance(mode, str) or mode not in ADDRESS_MODES:
            raise ValueError(
                f"address ({axis}) must be one of {sorted(ADDRESS_MODES)}, got {mode!r}"
            )
        modes.append(ADDRESS_MODES[mode])
    return modes[0], modes[1]


def _border(border_color, nc: int) -> np.ndarray:
    if border_color is None:
        return np.zeros(nc, dtype=np.float32)
    b = np.asarray(border_color)
    if b.ndim != 1 or b.shape[0] not in (nc, 4) or b.dtype.kind not in "fiu":
        raise ValueError(
            f"border_color must be a sequence of {nc} (or 4) numbers, got {border_color!r}"
        )
    b = b[:nc].astype(np.float32)
    if not np.isfinite(b).all():
        raise ValueError(f"border_color must be finite, got {border_color!r}")
    return np.ascontiguousarray(b)


def _as_derivs(tex: Texture, uv_dx, uv_dy, n: int | None):
    dx = _as_float_array(uv_dx, "uv_dx", "(P, 2)", 2, 2)
    dy = _as_float_array(uv_dy, "uv_dy", "(P, 2)", 2, 2)
    if n is not None and dx.shape[0] != n:
        raise ValueError(f"uv_dx must have shape ({n}, 2) like uv, got {dx.shape}")
    if dy.shape[0] != dx.shape[0]:
        raise ValueError(f"uv_dy must have shape {dx.shape} like uv_dx, got {dy.shape}")
    return dx, dy


# --------------------------------------------------------------------------- public API


def compute_lod(tex, uv_dx, uv_dy, lod_bias: float = 0.0, *, clamp: bool = True) -> np.ndarray:
    """Per-pixel isotropic LOD ``log2(rho) + lod_bias`` (D3D11 "LOD Calculations") -> (P,) float32.

    ``uv_dx``/``uv_dy`` are (P, 2) derivatives of uv w.r.t. screen x and y; ``rho`` is the longer
    of the two footprint axes measured in level-0 texels. With ``clamp`` (default, like HLSL
    ``CalculateLevelOfDetail``) the result is clamped to ``[0, nlevels - 1]``; without it
    (``CalculateLevelOfDetailUnclamped``) zero derivatives give ``-inf``.
    """
    tex = _check_tex(tex)
    dx, dy = _as_derivs(tex, uv_dx, uv_dy, None)
    bias = _as_scalar(lod_bias, "lod_bias")
    if not isinstance(clamp, (bool, np.bool_)):
        raise ValueError(f"clamp must be a bool, got {clamp!r}")
    return _lod_kernel(
        dx, dy, np.float32(tex.width), np.float32(tex.height), bias,
        np.float32(tex.nlevels - 1), bool(clamp),
    )


def sample(
    tex,
    uv,
    *,
    filter: str = "bilinear",  # noqa: A002 - the sampler-state name
    address="wrap",
    border_color=None,
    uv_dx=None,
    uv_dy=None,
    lod=None,
    lod_bias: float = 0.0,
    quantize_weights: bool = False,
) -> np.ndarray:
    """Sample ``tex`` at ``uv`` (P, 2) -> (P, C) float32 (rules in the module docstring).

    The result is the transpose of a C-contiguous (C, P) array: each channel ``out[:, c]`` is
    one contiguous row, as the vectorized shaders want it.

    filter: "nearest", "bilinear" or "trilinear". address: "wrap", "clamp", "mirror",
    "border", or a pair (address_u, address_v). border_color: C (or 4) numbers, default 0.
    lod: scalar or (P,) explicit LOD (HLSL SampleLevel); nearest/bilinear then use the nearest
    level, trilinear blends two. Without ``lod``, trilinear needs both ``uv_dx`` and ``uv_dy``
    (HLSL SampleGrad) and nearest/bilinear use level 0: they accept (and validate) derivatives
    but do not use them, so one set of keyword arguments serves every filter setting; pass
    ``lod=compute_lod(tex, uv_dx, uv_dy)`` for a mip-point lookup.
    lod_bias: added to any LOD (D3D MipLODBias; ignored when no LOD is involved).
    quantize_weights: round filter weights to 8 fractional bits like GPU hardware.
    """
    tex = _check_tex(tex)
    if not isinstance(filter, str) or filter not in FILTERS:
        raise ValueError(f"filter must be one of {list(FILTERS)}, got {filter!r}")
    filt = FILTERS[filter]
    au, av = _address_pair(address)
    uv = _as_uv(uv)
    n = uv.shape[0]
    border = _border(border_color, tex.channels)
    bias = _as_scalar(lod_bias, "lod_bias")
    if not isinstance(quantize_weights, (bool, np.bool_)):
        raise ValueError(f"quantize_weights must be a bool, got {quantize_weights!r}")

    lod_arr = np.zeros(1, dtype=np.float32)
    if lod is not None:
        if uv_dx is not None or uv_dy is not None:
            raise ValueError("lod and uv_dx/uv_dy are exclusive: give one way to pick the LOD")
        if np.ndim(lod) == 0:
            lod_arr[0] = _as_scalar(lod.item() if isinstance(lod, np.ndarray) else lod, "lod")
        else:
            lod_arr = _as_float_array(lod, "lod", f"() or ({n},)", 1, None)
            if lod_arr.shape[0] != n:
                raise ValueError(f"lod must have shape () or ({n},), got {lod_arr.shape}")
    elif uv_dx is not None or uv_dy is not None:
        if uv_dx is None or uv_dy is None:
            missing = "uv_dx" if uv_dx is None else "uv_dy"
            raise ValueError(f"{missing} is required: uv_dx and uv_dy go together")
        dx, dy = _as_derivs(tex, uv_dx, uv_dy, n)  # validated for every filter
        if filt == FILTERS["trilinear"]:
            # The LOD in a pass of its own, then sampled as a given LOD (bias included): the
            # same bits, in about two thirds of the time, because the LOD loop has no
            # gathers and runs in SIMD, which it cannot inside the filtering loop.
            lod_arr = _lod_kernel(dx, dy, np.float32(tex.width), np.float32(tex.height), bias,
                                  np.float32(tex.nlevels - 1), True)
        # nearest/bilinear: level 0, LOD 0 (mip-point lookups take lod=compute_lod(...))
        bias = np.float32(0.0)
    else:
        if filt == FILTERS["trilinear"]:
            raise ValueError("filter='trilinear' needs lod or both uv_dx and uv_dy")
        bias = np.float32(0.0)  # level 0: LOD 0

    # The kernels store channels first, (C, P): shaders work on whole channel rows, which
    # ``out[:, c]`` of the returned (P, C) view (its transpose) gives without a copy.
    if filt == FILTERS["nearest"]:
        return _point_kernel(
            tex.packed, tex.offsets, tex.widths, tex.heights, tex.channels, uv, lod_arr, bias,
            au, av, border,
        ).T
    if not quantize_weights and au != ADDRESS_MODES["border"] and av != ADDRESS_MODES["border"]:
        return _linear_fast_kernel(
            tex.packed, tex.offsets, tex.widths, tex.heights, tex.channels, uv, lod_arr, bias,
            filt == FILTERS["trilinear"], au, av,
        ).T
    return _linear_kernel(
        tex.packed, tex.offsets, tex.widths, tex.heights, tex.channels, uv, lod_arr, bias,
        filt == FILTERS["trilinear"], au, av, bool(quantize_weights), border,
    ).T


@dataclass(frozen=True)
class Sampler:
    """A sampler's state, as data: filter, address mode per axis, LOD bias, border colour.

    What a GPU sampler object holds (D3D11_SAMPLER_DESC, VkSamplerCreateInfo): the scene holds
    one per texture use (``scene.samplers``), the shaders sample through it, and the port kit
    exports the same values, so a port reads the sampler softpond used. ``address`` may be
    given as one mode for both axes; it is stored as the pair (u, v). Validated on creation.
    """

    filter: str = "bilinear"  # noqa: A003 - the sampler-state name
    address: tuple[str, str] = ("wrap", "wrap")
    lod_bias: float = 0.0
    border_color: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)

    def __post_init__(self):
        if not isinstance(self.filter, str) or self.filter not in FILTERS:
            raise ValueError(f"Sampler filter must be one of {list(FILTERS)}, got {self.filter!r}")
        address = (self.address, self.address) if isinstance(self.address, str) else tuple(self.address)
        _address_pair(address)  # raises naming the bad mode
        object.__setattr__(self, "address", address)
        object.__setattr__(self, "lod_bias", float(_as_scalar(self.lod_bias, "Sampler lod_bias")))
        border = tuple(float(c) for c in self.border_color)
        if len(border) != 4 or not all(np.isfinite(border)):
            raise ValueError(f"Sampler border_color must be 4 finite numbers, got {self.border_color!r}")
        object.__setattr__(self, "border_color", border)

    def sample(self, tex, uv, *, uv_dx=None, uv_dy=None, lod=None) -> np.ndarray:
        """``sample(tex, uv, ...)`` with this sampler's state -> (P, C) float32."""
        return sample(tex, uv, filter=self.filter, address=self.address, border_color=self.border_color,
                      uv_dx=uv_dx, uv_dy=uv_dy, lod=lod, lod_bias=self.lod_bias)

    def describe(self) -> dict:
        """The state as plain data (the port kit's ``sampler`` entries)."""
        return {"filter": self.filter, "address_u": self.address[0], "address_v": self.address[1],
                "lod_bias": self.lod_bias, "border_color": list(self.border_color)}


def projective_uv(clip) -> np.ndarray:
    """Projective texture coordinates of clip positions (P, 4) -> (P, 2) float32.

    Paper §3: divide by w, then map NDC to texture space with ``u = 0.5 x/w + 0.5``,
    ``v = -0.5 y/w + 0.5`` (y flips because v grows downward, NDC y upward). Computed in
    float64 (elementwise IEEE ops, reproducible) and rounded to float32 once.
    """
    c = np.asarray(clip)
    if c.ndim != 2 or c.shape[1] != 4:
        raise ValueError(f"clip must have shape (P, 4), got {c.shape}")
    if c.dtype.kind != "f":
        raise ValueError(f"clip must be a float array, got dtype {c.dtype}")
    w = c[:, 3].astype(np.float64)  # x / w with x widened exactly to float64 by the division
    if not np.isfinite(c).all() or np.any(w == 0.0):
        raise ValueError("clip must be finite with w != 0")
    out = np.empty((c.shape[0], 2), dtype=np.float32)  # each value rounded once, on assignment
    out[:, 0] = 0.5 * (c[:, 0] / w) + 0.5
    out[:, 1] = -0.5 * (c[:, 1] / w) + 0.5
    return out


@njit
def _projective_bounds_kernel(clip, out):
    """The per-column minimum and maximum of ``projective_uv(clip)`` (the same float64
    operations, each value rounded to float32 as there), in one pass without the (P, 2) array;
    False where ``projective_uv`` would refuse the input."""
    for c in range(2):
        out[0, c] = np.float32(np.inf)
        out[1, c] = np.float32(-np.inf)
    for p in range(clip.shape[0]):
        x = np.float64(clip[p, 0])
        y = np.float64(clip[p, 1])
        z = np.float64(clip[p, 2])
        w = np.float64(clip[p, 3])
        if not (np.isfinite(x) and np.isfinite(y) and np.isfinite(z) and np.isfinite(w)) or w == 0.0:
            return False
        u = np.float32(0.5 * (x / w) + 0.5)
        v = np.float32(-0.5 * (y / w) + 0.5)
        out[0, 0] = min(out[0, 0], u)
        out[0, 1] = min(out[0, 1], v)
        out[1, 0] = max(out[1, 0], u)
        out[1, 1] = max(out[1, 1], v)
    return True


def projective_uv_bounds(clip) -> np.ndarray:
    """(2, 2) float32: the minimum (row 0) and maximum (row 1) of ``projective_uv(clip)``'s u
    and v columns, without making that array (the maps' scissor needs only the bounds); the
    same checks. (+inf, -inf) rows for no points."""
    c = np.asarray(clip)
    if c.ndim != 2 or c.shape[1] != 4:
        raise ValueError(f"clip must have shape (P, 4), got {c.shape}")
    if c.dtype.kind != "f":
        raise ValueError(f"clip must be a float array, got dtype {c.dtype}")
    if c.dtype not in (np.float32, np.float64):  # float16, longdouble: the reference itself
        uv = projective_uv(c)
        return np.stack([uv.min(axis=0), uv.max(axis=0)]) if uv.shape[0] else np.array(
            [[np.inf, np.inf], [-np.inf, -np.inf]], np.float32)
    out = np.empty((2, 2), dtype=np.float32)
    if not _projective_bounds_kernel(np.ascontiguousarray(c), out):
        raise ValueError("clip must be finite with w != 0")
    return out


def sample_projective(tex, clip, **kw) -> np.ndarray:
    """``sample(tex, projective_uv(clip), **kw)``: the paper's reflection/refraction lookup."""
    return sample(tex, projective_uv(clip), **kw)
