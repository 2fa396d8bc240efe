"""Deterministic transcendental functions: the same bits on every CPU.

numpy's ``power``/``exp``/``log``/``sin``/``cos`` dispatch on CPU features and differ by a few
ulp between AVX-512 and baseline code paths, and libm may pick CPU-specific variants
(docs/reference.md, "CPU reproducibility hazards").
Everything whose bits can reach a golden stage uses these instead. They are built from +, -, *,
/, ``frexp`` and ``ldexp`` only (all exact or correctly rounded under IEEE 754), evaluated in
float64 in a fixed order, so they are bit-reproducible; numba compiles them without fastmath, so
LLVM may not contract or reorder them.

Each function exists once, as a scalar ``@njit`` kernel (``log2_s``, ``exp2_s``, ``pow_s``,
``sin_s``, ``cos_s``) that numba kernels call directly, and is mapped over float64 arrays for
NumPy callers (``log2``, ``exp2``, ``pow``, ``sin``, ``cos``, ``tan``) by a small cached
``@njit`` loop; the shader-rate ones (log2, exp2, pow) loop with ``prange``, which is
deterministic because each element is computed on its own. The NumPy wrappers broadcast like
ufuncs and return the dtype of their (promoted) input, so float32 shading stays float32: the
float64 result is rounded once to float32, which keeps the error within 1 float32 ulp of the
true value.

Accuracy against numpy's float64 functions is tested in ``tests/test_detmath.py`` (a few float64
ulp, i.e. far below float32 resolution).
"""

from __future__ import annotations

import math

import numpy as np
from .jit import njit, prange

_LN2 = 0.6931471805599453094
_INV_LN2 = 1.4426950408889634074
_SQRT_HALF = 0.70710678118654752440
# pi/2 split in three parts (Cody-Waite) so that k*pio2 is exact for moderate k.
_PIO2_1 = 1.57079632673412561417e00
_PIO2_2 = 6.07710050650619224932e-11
_PIO2_3 = 2.02226624879595063154e-21


@njit(inline="always")
def _ln_mantissa(m):
    """ln(m) for m in [sqrt(1/2), sqrt(2)): 2 atanh(s), s = (m-1)/(m+1), |s| <= 0.1716, by its odd
    series in Horner form (``log2_s`` and ``pow_s32_block``)."""
    s = (m - 1.0) / (m + 1.0)
    z = s * s
    p = 1.0 / 25.0
    p = p * z + 1.0 / 23.0
    p = p * z + 1.0 / 21.0
    p = p * z + 1.0 / 19.0
    p = p * z + 1.0 / 17.0
    p = p * z + 1.0 / 15.0
    p = p * z + 1.0 / 13.0
    p = p * z + 1.0 / 11.0
    p = p * z + 1.0 / 9.0
    p = p * z + 1.0 / 7.0
    p = p * z + 1.0 / 5.0
    p = p * z + 1.0 / 3.0
    p = p * z + 1.0
    ln_m = 2.0 * s * p
    return ln_m


@njit(inline="always")
def _exp_series(g):
    """e**g for |g| <= ln(2)/2 by its Taylor series to degree 17 (remainder < 1e-24), Horner form
    (``exp2_s`` and ``pow_s32_block``)."""
    p = 1.0 / 355687428096000.0  # 1/17!
    p = p * g + 1.0 / 20922789888000.0
    p = p * g + 1.0 / 1307674368000.0
    p = p * g + 1.0 / 87178291200.0
    p = p * g + 1.0 / 6227020800.0
    p = p * g + 1.0 / 479001600.0
    p = p * g + 1.0 / 39916800.0
    p = p * g + 1.0 / 3628800.0
    p = p * g + 1.0 / 362880.0
    p = p * g + 1.0 / 40320.0
    p = p * g + 1.0 / 5040.0
    p = p * g + 1.0 / 720.0
    p = p * g + 1.0 / 120.0
    p = p * g + 1.0 / 24.0
    p = p * g + 1.0 / 6.0
    p = p * g + 0.5
    p = p * g + 1.0
    p = p * g + 1.0
    return p


@njit
def log2_s(x: float) -> float:
    """log2 of a float64 scalar; -inf at 0, NaN below 0 or at NaN, +inf at +inf."""
    if not (x > 0.0):
        if x == 0.0:
            return -math.inf
        return math.nan
    if x == math.inf:
        return math.inf
    m, e = math.frexp(x)  # x = m * 2**e, m in [0.5, 1): exact
    if m < _SQRT_HALF:
        m = m * 2.0
        e = e - 1
    ln_m = _ln_mantissa(m)
    return float(e) + ln_m * _INV_LN2


@njit
def exp2_s(x: float) -> float:
    """2**x of a float64 scalar; overflows to inf, underflows to 0."""
    if x != x:
        return math.nan
    if x > 1100.0:
        return math.inf
    if x < -1100.0:
        return 0.0
    n = math.floor(x + 0.5)
    g = (x - n) * _LN2  # |g| <= ln2/2
    p = _exp_series(g)
    return math.ldexp(p, int(n))


@njit
def pow_s(x: float, y: float) -> float:
    """x**y for x >= 0 (HLSL ``pow`` domain): 0**y = 0 for y > 0, x**0 = 1; NaN for x < 0."""
    if y == 0.0:
        return 1.0
    if x == 0.0:
        return 0.0 if y > 0.0 else math.inf
    if x == 1.0:
        return 1.0
    return exp2_s(y * log2_s(x))


@njit
def pow_s32(x, y):
    """``np.float32(pow_s(x, y))`` for float32 ``x`` and ``y >= 0`` (a shader's float32 pow),
    without the series where that result is certainly 0. With x = m 2^e (``frexp``, m in
    [0.5, 1)) x < 2^e, so x^y < 2^(e y); at e y <= -160 the true value is below 2^-160, and
    pow_s (within a few float64 ulp of it) is far below 2^-150, under which float32 rounds to
    +0. A Phong highlight of power 200 is 0 this way wherever cos < 0.5: most of the water."""
    xd = np.float64(x)
    yd = np.float64(y)
    if xd > 0.0 and yd > 0.0:
        e = math.frexp(xd)[1]
        if e * yd <= -160.0:
            return np.float32(0.0)
    return np.float32(pow_s(xd, yd))


_F32_MIN_NORMAL = np.float32(1.1754944e-38)
_ROUND_MAGIC = 6755399441055744.0  # 1.5 * 2**52: n + this holds the integer n in its low mantissa bits


@njit
def pow_s32_block(x, y, out):
    """``out[i] = pow_s32(x[i], y)`` for a float32 array ``x`` and a float32 ``y``: the same bits,
    computed so that LLVM can vectorize it (4 float64 lanes with AVX2, about 4x the scalar rate).

    ``pow_s32`` branches on its input and calls ``frexp`` and ``ldexp``, which keeps a loop over
    it scalar. Here, for the general case (x a normal float32 other than 1, y > 0 finite), the
    same operations run branch-free over the array, in four simple loops: ``frexp`` from the
    float32 bits (exact: a normal float32's exponent and mantissa are those of its float64),
    ``log2_s`` and ``exp2_s``'s series (``_ln_mantissa``, ``_exp_series``) with their steps as
    selects, and ``ldexp`` as a product by 2^n built from its bits. Two clamps make the loops
    total without changing a float32 result: y log2(x) into [-1100, 1100] (exp2_s's own
    limits: 0 or inf), and n into [-200, 200] (beyond, the float32 result is 0 or inf either
    way). Every other input (0, 1, subnormal, inf, NaN, and y not positive and finite) is then
    redone by ``pow_s32`` itself. ``tests/test_detmath.py`` holds the two to the same bits.
    """
    n = x.shape[0]
    xi = x.view(np.int32)
    yd = np.float64(y)
    mant = np.empty(n, dtype=np.int32)
    expo = np.empty(n)
    p = np.empty(n)
    scale = np.empty(n)
    for i in range(n):  # frexp: x = m 2^e, m in [0.5, 1)
        b = xi[i]
        expo[i] = np.float64(((b >> 23) & 0xFF) - 126)
        mant[i] = (b & 0x7FFFFF) | (126 << 23)
    mf = mant.view(np.float32)
    for i in range(n):
        m = np.float64(mf[i])
        lt = m < _SQRT_HALF
        m = m * (2.0 if lt else 1.0)
        e = expo[i] - (1.0 if lt else 0.0)
        t = yd * (e + _ln_mantissa(m) * _INV_LN2)
        t = t if t > -1100.0 else -1100.0
        t = t if t < 1100.0 else 1100.0
        k = np.floor(t + 0.5)
        p[i] = _exp_series((t - k) * _LN2)
        k = k if k > -200.0 else -200.0
        k = k if k < 200.0 else 200.0
        scale[i] = k + (_ROUND_MAGIC + 1023.0)  # its low bits: the biased exponent k + 1023
    bits = scale.view(np.int64)
    for i in range(n):
        bits[i] = bits[i] << 52  # 2^k: the exponent field alone
    for i in range(n):
        out[i] = np.float32(p[i] * scale[i])
    general = y > np.float32(0.0) and y < np.float32(np.inf)
    for i in range(n):
        v = x[i]
        if not (general and v >= _F32_MIN_NORMAL and v < np.float32(np.inf) and v != np.float32(1.0)):
            out[i] = pow_s32(v, y)


@njit
def _reduce_quadrant(x: float):
    k = math.floor(x * (2.0 / math.pi) + 0.5)
    r = ((x - k * _PIO2_1) - k * _PIO2_2) - k * _PIO2_3
    return r, int(k) & 3


@njit
def _sin_poly(r: float) -> float:
    z = r * r
    p = -1.0 / 1307674368000.0  # -1/15!
    p = p * z + 1.0 / 6227020800.0
    p = p * z - 1.0 / 39916800.0
    p = p * z + 1.0 / 362880.0
    p = p * z - 1.0 / 5040.0
    p = p * z + 1.0 / 120.0
    p = p * z - 1.0 / 6.0
    return r + r * z * p


@njit
def _cos_poly(r: float) -> float:
    z = r * r
    p = 1.0 / 20922789888000.0  # 1/16!
    p = p * z - 1.0 / 87178291200.0
    p = p * z + 1.0 / 479001600.0
    p = p * z - 1.0 / 3628800.0
    p = p * z + 1.0 / 40320.0
    p = p * z - 1.0 / 720.0
    p = p * z + 1.0 / 24.0
    return 1.0 - 0.5 * z + z * z * p


@njit
def sin_s(x: float) -> float:
    """sin of a float64 scalar (meant for |x| < 1e6: scene generation and cameras)."""
    if not math.isfinite(x):
        return math.nan
    r, q = _reduce_quadrant(x)
    if q == 0:
        return _sin_poly(r)
    if q == 1:
        return _cos_poly(r)
    if q == 2:
        return -_sin_poly(r)
    return -_cos_poly(r)


@njit
def cos_s(x: float) -> float:
    """cos of a float64 scalar (meant for |x| < 1e6)."""
    if not math.isfinite(x):
        return math.nan
    r, q = _reduce_quadrant(x)
    if q == 0:
        return _cos_poly(r)
    if q == 1:
        return -_sin_poly(r)
    if q == 2:
        return -_cos_poly(r)
    return _sin_poly(r)


# --- NumPy wrappers -----------------------------------------------------------------------------
#
# The NumPy-facing functions run the scalar kernels above over flattened float64 arrays with
# small cached ``@njit`` loops. (They used to be ``@vectorize`` ufuncs: numba caches only the
# element kernel of a ufunc, not the ufunc wrapper around it, so building five of them cost
# ~0.4 s of LLVM work at every import, while a cached ``@njit`` loop loads in milliseconds, on
# first use.) Every element is computed on its own by the same scalar kernel, so the bits are
# those of the scalar functions whatever the thread count; the shader-rate ones (log2, exp2,
# pow) run their loop with ``prange``, sin/cos (scene generation, cameras) are sequential.
# A length-1 operand of ``_pow_k`` stands for a broadcast scalar, so ``pow(array, scalar)``
# needs no broadcast copy.


@njit(parallel=True)
def _log2_k(x, out):
    for i in prange(out.shape[0]):
        out[i] = log2_s(x[i])


@njit(parallel=True)
def _exp2_k(x, out):
    for i in prange(out.shape[0]):
        out[i] = exp2_s(x[i])


@njit(parallel=True)
def _pow_k(x, y, out):
    sx = 0 if x.shape[0] == 1 else 1  # stride 0: a broadcast scalar
    sy = 0 if y.shape[0] == 1 else 1
    for i in prange(out.shape[0]):
        out[i] = pow_s(x[i * sx], y[i * sy])


@njit
def _sin_k(x, out):
    for i in range(out.shape[0]):
        out[i] = sin_s(x[i])


@njit
def _cos_k(x, out):
    for i in range(out.shape[0]):
        out[i] = cos_s(x[i])


def _result_dtype(*args) -> np.dtype:
    dt = np.result_type(*[np.asarray(a) for a in args])
    return dt if dt in (np.float32, np.float64) else np.dtype(np.float64)


def _flat(a: np.ndarray) -> np.ndarray:
    """The C-order elements of ``a`` as a contiguous 1-D array (a view when ``a`` is C-contiguous)."""
    return np.ascontiguousarray(a).reshape(-1)


def _map1(kernel, x) -> np.ndarray:
    """float64 ``kernel`` applied elementwise to ``x``, laid out as a ufunc would (order K)."""
    x = np.asarray(x, dtype=np.float64)
    if x.flags.c_contiguous:
        out = np.empty(x.shape)
        kernel(x.reshape(-1), out.reshape(-1))
        return out
    out = np.empty_like(x)  # order K, as a ufunc allocates its output
    flat = np.empty(x.size)
    kernel(_flat(x), flat)
    out[...] = flat.reshape(x.shape)
    return out


def _map2(kernel, x, y) -> np.ndarray:
    """float64 ``kernel`` applied elementwise to ``x`` and ``y`` broadcast against each other."""
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    shape = np.broadcast_shapes(x.shape, y.shape)
    n = math.prod(shape)
    full = [a for a in (x, y) if a.shape == shape]
    out = np.empty_like(full[0]) if full else np.empty(shape)  # order K, as a ufunc's output

    def operand(a):
        # same size as the result: broadcasting only adds unit dimensions, the C order is the same
        if a.size == n or a.size == 1:
            return _flat(a)
        return _flat(np.broadcast_to(a, shape))

    if n == 0:
        return out
    if out.flags.c_contiguous:
        kernel(operand(x), operand(y), out.reshape(-1))
    else:
        flat = np.empty(n)
        kernel(operand(x), operand(y), flat)
        out[...] = flat.reshape(shape)
    return out


def _as_result(out: np.ndarray, dt: np.dtype):
    return out.astype(dt, copy=False)


def log2(x):
    """Deterministic log2 (dtype of ``x``; float64 for integers)."""
    return _as_result(_map1(_log2_k, x), _result_dtype(x))


def exp2(x):
    """Deterministic 2**x."""
    return _as_result(_map1(_exp2_k, x), _result_dtype(x))


def pow(x, y):  # noqa: A001 - the shader's name
    """Deterministic x**y for x >= 0, HLSL semantics (see ``pow_s``); x and y broadcast."""
    return _as_result(_map2(_pow_k, x, y), _result_dtype(x, y))


def sin(x):
    """Deterministic sine."""
    return _as_result(_map1(_sin_k, x), _result_dtype(x))


def cos(x):
    """Deterministic cosine."""
    return _as_result(_map1(_cos_k, x), _result_dtype(x))


def tan(x):
    """Deterministic tangent, sin/cos rounded once per call."""
    dt = _result_dtype(x)
    return (_map1(_sin_k, x) / _map1(_cos_k, x)).astype(dt, copy=False)


def ipow(x, n: int):
    """x**n for a non-negative integer n by repeated squaring, in a fixed order.

    Exact-order products only (no exp/log): used where the paper's exponent is a constant
    integer, e.g. ``pow(v, 10)`` of the v-edge modulation.
    """
    if n < 0 or int(n) != n:
        raise ValueError(f"ipow: n must be a non-negative integer, got {n!r}")
    x = np.asarray(x)
    result = np.ones_like(x)
    base = x
    n = int(n)
    while n:
        if n & 1:
            result = result * base
        n >>= 1
        if n:
            base = base * base
    return result
