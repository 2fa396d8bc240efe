"""detmath: accuracy of the deterministic transcendentals, and that the NumPy wrappers are the
scalar kernels elementwise (same bits) with ufunc-like dtype, shape and broadcasting rules.

Also the gradient-noise kernel of ``scene.noise`` against the whole-array NumPy formula it
replaced (same float64 operations in the same order, so the same bits).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from softpond import detmath
from softpond.scene import noise

RNG = np.random.default_rng(20020)
SPECIAL = np.array([0.0, -0.0, 1.0, -1.0, 0.5, 2.0, np.inf, -np.inf, np.nan, 5e-324, -5e-324, 1e-310,
                    2.2250738585072014e-308, 1.7976931348623157e308, 1100.0, -1100.0, -1074.5, 1023.999,
                    0.7071067811865475, 0.7071067811865476, math.pi, -math.pi / 2, 1e6])
X = np.concatenate([SPECIAL, RNG.standard_normal(2000) * 20, np.exp(RNG.uniform(-700, 700, 2000)),
                    RNG.uniform(-1e3, 1e3, 2000)])

UNARY = [(detmath.log2, detmath.log2_s), (detmath.exp2, detmath.exp2_s), (detmath.sin, detmath.sin_s),
         (detmath.cos, detmath.cos_s)]


def _same_bits(a, b) -> bool:
    a, b = np.asarray(a), np.asarray(b)
    return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()


def _ulp_error(got, want) -> np.ndarray:
    ok = np.isfinite(want) & (want != 0)
    return np.abs(got[ok] - want[ok]) / np.spacing(np.abs(want[ok]))


@pytest.mark.parametrize("array_fn, scalar_fn", UNARY, ids=lambda f: getattr(f, "__name__", ""))
def test_wrapper_is_the_scalar_kernel_elementwise(array_fn, scalar_fn):
    with np.errstate(all="ignore"):
        got = array_fn(X)
    want = np.array([scalar_fn(float(v)) for v in X])
    assert _same_bits(got, want)


def test_pow_is_pow_s_elementwise_with_broadcasting():
    x = np.abs(X[:300]).reshape(30, 10)
    y = RNG.uniform(-8, 8, 10)
    want = np.array([[detmath.pow_s(float(a), float(b)) for a, b in zip(row, y)] for row in x])
    assert _same_bits(detmath.pow(x, y), want)
    assert _same_bits(detmath.pow(x, y[None, :]), want)
    assert _same_bits(detmath.pow(x[:, :1], y), np.array([[detmath.pow_s(float(a), float(b)) for b in y] for a in x[:, 0]]))
    assert _same_bits(detmath.pow(x, 2.5), np.vectorize(lambda a: detmath.pow_s(a, 2.5))(x))
    assert _same_bits(detmath.pow(3.0, y), np.array([detmath.pow_s(3.0, float(b)) for b in y]))
    with pytest.raises(ValueError):
        detmath.pow(np.ones(3), np.ones(4))


def test_special_values():
    with np.errstate(all="ignore"):
        assert detmath.log2(0.0) == -np.inf and np.isnan(detmath.log2(-1.0)) and detmath.log2(np.inf) == np.inf
        assert detmath.exp2(2000.0) == np.inf and detmath.exp2(-2000.0) == 0.0 and np.isnan(detmath.exp2(np.nan))
        assert detmath.pow(0.0, 2.0) == 0.0 and detmath.pow(0.0, -1.0) == np.inf and detmath.pow(5.0, 0.0) == 1.0
        assert detmath.pow(1.0, np.nan) == 1.0 and np.isnan(detmath.pow(-2.0, 0.5))
        assert np.isnan(detmath.sin(np.inf)) and np.isnan(detmath.cos(np.nan))
    assert detmath.exp2(10.0) == 1024.0 and detmath.log2(1024.0) == 10.0


def test_accuracy_against_numpy_float64():
    x = np.exp(RNG.uniform(-700, 700, 5000))
    assert _ulp_error(detmath.log2(x), np.log2(x)).max() <= 4
    e = RNG.uniform(-1000, 1000, 5000)
    assert _ulp_error(detmath.exp2(e), np.exp2(e)).max() <= 4
    t = RNG.uniform(-1e4, 1e4, 5000)
    eps = np.finfo(np.float64).eps  # sin/cos: absolute error (relative error grows near their zeros)
    assert np.abs(detmath.sin(t) - np.sin(t)).max() <= 4 * eps and np.abs(detmath.cos(t) - np.cos(t)).max() <= 4 * eps
    assert np.abs(detmath.tan(t[:100]) - np.tan(t[:100])).max() <= 1e-9 * np.abs(np.tan(t[:100])).max()


@pytest.mark.parametrize("fn", [detmath.log2, detmath.exp2, detmath.sin, detmath.cos, detmath.tan])
def test_dtypes_and_shapes_follow_the_input(fn):
    x32 = np.linspace(0.1, 3.0, 12, dtype=np.float32).reshape(3, 4)
    assert fn(x32).dtype == np.float32 and fn(x32).shape == (3, 4)
    assert _same_bits(fn(x32), fn(x32.astype(np.float64)).astype(np.float32))  # rounded once
    assert fn(np.arange(1, 5)).dtype == np.float64  # integers give float64
    assert fn([1.0, 2.0]).shape == (2,) and fn(np.zeros((0, 3))).shape == (0, 3)
    assert _same_bits(fn(x32.T), fn(x32).T) and _same_bits(fn(x32[:, ::2]), fn(x32)[:, ::2])  # any layout
    assert np.ndim(fn(1.5)) == 0 and np.asarray(fn(np.float32(1.5))).dtype == np.float32


def test_pow_dtype_promotion():
    a32 = np.array([0.5, 2.0], dtype=np.float32)
    assert detmath.pow(a32, np.float32(3.0)).dtype == np.float32
    assert detmath.pow(a32, 3.0).dtype == np.float64  # every argument counts as an array: pass F(3.0)
    assert detmath.pow(a32, np.array([3.0])).dtype == np.float64
    assert detmath.pow(2, 3).dtype == np.float64 and detmath.pow(2, 3) == 8.0


def test_ipow_is_exact_repeated_squaring():
    x = RNG.uniform(0, 1.2, 100).astype(np.float32)
    assert _same_bits(detmath.ipow(x, 5), x * ((x * x) * (x * x)))  # x^1 * x^4, squares in order
    assert _same_bits(detmath.ipow(x, 0), np.ones_like(x))
    with pytest.raises(ValueError):
        detmath.ipow(x, -1)


# ---------------------------------------------------------------------------- gradient noise


def _numpy_gradient_noise(x, y, grads):
    """The whole-array NumPy formula that ``noise._gradient_noise_kernel`` replaced."""
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    py, px = grads.shape[:2]
    xf, yf = np.floor(x), np.floor(y)
    fx, fy = x - xf, y - yf
    i0 = np.mod(xf.astype(np.int64), px)
    j0 = np.mod(yf.astype(np.int64), py)
    i1 = np.where(i0 + 1 == px, 0, i0 + 1)
    j1 = np.where(j0 + 1 == py, 0, j0 + 1)

    def corner(j, i, dx, dy):
        g = grads[j, i]
        return g[..., 0] * dx + g[..., 1] * dy

    def fade(t):
        return t * t * t * (t * (t * 6.0 - 15.0) + 10.0)

    n00 = corner(j0, i0, fx, fy)
    n10 = corner(j0, i1, fx - 1.0, fy)
    n01 = corner(j1, i0, fx, fy - 1.0)
    n11 = corner(j1, i1, fx - 1.0, fy - 1.0)
    u, v = fade(fx), fade(fy)
    a = n00 + (n10 - n00) * u
    b = n01 + (n11 - n01) * u
    return (a + (b - a) * v) * np.sqrt(2.0)


def test_gradient_noise_kernel_is_the_numpy_formula():
    assert noise._SQRT2 == np.sqrt(2.0)
    g = noise.lattice_gradients((7, 5), seed=3)
    pts = RNG.uniform(-40, 40, (2, 60, 50))
    for x, y in [(pts[0], pts[1]), (pts[0][:, :1], pts[1][0]), (pts[0], 2.5), (np.floor(pts[0]), pts[1]),
                 (pts[0][::2, ::3], pts[1][1::2, ::3]), (pts[0] + 1e15, pts[1])]:
        assert _same_bits(noise.gradient_noise(x, y, g), _numpy_gradient_noise(x, y, g))
    grid = np.arange(64) / 64 * 7
    assert _same_bits(noise.gradient_noise(grid[None, :], grid[:, None], g),
                      _numpy_gradient_noise(grid[None, :], grid[:, None], g))
    for x, y in [(0.3, 0.7), (3, 4)]:
        got = noise.gradient_noise(x, y, g)
        assert type(got) is np.float64 and _same_bits(got, _numpy_gradient_noise(x, y, g))
    with np.errstate(all="ignore"):
        big = np.array([np.nan, np.inf, -np.inf, 1e300, -1e300, 2.0**63, -2.0**63, 9.2e18, -0.0, 5e-324])
        got = noise.gradient_noise(big[:, None], big[None, :], g)
    assert got.shape == (10, 10) and np.isnan(got[:3]).all() and np.isnan(got[:, :3]).all()
    assert np.isfinite(got[3:, 3:]).all()  # far-away points still land on a lattice cell


def test_pow_s32_is_pow_s_rounded_to_float32():
    """The float32 pow of the compiled water shader skips the series where the float32 result
    is certainly 0; everywhere, including just around that threshold, it is the same bits as
    ``np.float32(pow_s(x, y))``."""
    rng = np.random.default_rng(5)
    xs = np.concatenate([
        rng.uniform(0.0, 1.0, 4000), 10.0 ** rng.uniform(-45, 0, 4000), rng.uniform(0.45, 0.55, 2000),
        [0.0, 1.0, 0.5, np.nextafter(0.5, 0), 2.0**-149, 2.0**-126, 3.0, np.inf, np.nan],
    ]).astype(np.float32)
    ys = [0.0, 1e-3, 1.0, 2.0, 7.5, 149.0, 150.0, 159.9, 160.0, 160.1, 200.0, 1e4, 1e7]
    for y in np.asarray(ys, np.float32):
        got = np.array([detmath.pow_s32(x, y) for x in xs], np.float32)
        with np.errstate(over="ignore"):  # 3 ** 1e7 is inf in both
            want = np.array([np.float32(detmath.pow_s(float(x), float(y))) for x in xs], np.float32)
        assert got.tobytes() == want.tobytes(), y


def test_pow_s32_block_is_pow_s32_elementwise():
    """The vectorized float32 pow of the compiled water shader (``pow_s32_block``) gives the bits
    of ``pow_s32`` for every input: the general case over its whole range (x in (0, 1) and
    above 1, down to the smallest normal; powers that under- and overflow float32), each input
    it hands back to ``pow_s32`` (0, 1, subnormals, inf, NaN, negative numbers, y <= 0, y not
    finite), and random float32 bit patterns."""
    rng = np.random.default_rng(11)
    xs = np.concatenate([
        rng.uniform(0.0, 1.0, 20000), rng.uniform(0.5, 1.0, 20000), 10.0 ** rng.uniform(-38, 38, 20000),
        rng.uniform(0.999, 1.001, 5000),
        [0.0, -0.0, 1.0, np.nextafter(1.0, 0.0), np.nextafter(1.0, 2.0), 0.5, 2.0**-126, 2.0**-126 * 0.5,
         2.0**-149, 3.4e38, np.inf, -np.inf, np.nan, -1.0, -1e-30],
    ]).astype(np.float32)
    xs = np.concatenate([xs, rng.integers(0, 2**32, 40000, dtype=np.uint64).astype(np.uint32).view(np.float32)])
    ys = [200.0, 20.0, 5.0, 1.0, 0.5, 1e-7, 1e-30, 0.0, -0.0, -2.0, 160.0, 1e4, 3e38, np.inf, np.nan]
    for y in np.asarray(ys, np.float32):
        got = np.empty_like(xs)
        for i in range(0, xs.size, 256):  # the shader's chunks
            detmath.pow_s32_block(xs[i:i + 256], y, got[i:i + 256])
        want = np.array([detmath.pow_s32(x, y) for x in xs], np.float32)
        assert got.view(np.uint32).tolist() == want.view(np.uint32).tolist(), y
