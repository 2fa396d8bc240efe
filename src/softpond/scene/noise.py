"""Tileable 2D gradient noise and fBm, bit-reproducible.

Everything procedural in the default scene (terrain relief, wave height fields for the wave
normal maps of paper §2.3, layer textures, clouds) is built from this noise. Requirements:

- periodic: the lattice repeats every ``period`` cells, so a texture covering exactly one
  period tiles without a seam under WRAP addressing (the wave maps scroll and repeat
  ``tex_scale`` times over the water grid);
- deterministic: lattice gradients come from the raw output of ``np.random.PCG64(...)``
  (uniform doubles, pure integer arithmetic), angles are turned into unit vectors with
  ``detmath.cos/sin``; the rest is +, -, *, floor in float64 in a fixed order
  (docs/reference.md, "CPU reproducibility hazards"), per
  point in a numba kernel (no fastmath);
- smooth: Perlin's quintic fade 6t^5 - 15t^4 + 10t^3 (C2 continuous, so normals computed from
  the height field are continuous too).

Octave ``o`` of the fBm has ``2**o`` times the period and frequency, so every octave tiles on
the same domain.
"""

from __future__ import annotations

import numpy as np
from ..jit import njit

from .. import detmath


def lattice_gradients(period: tuple[int, int], seed: int, octave: int = 0) -> np.ndarray:
    """(py, px, 2) float64 unit gradients of one lattice, a pure function of its arguments."""
    px, py = int(period[0]), int(period[1])
    # Uniform [0, 1) doubles straight from PCG64's 64-bit outputs: numpy guarantees the bit
    # stream of a seeded BitGenerator across releases (NEP 19), not Generator.random()'s algorithm.
    raw = np.random.PCG64([int(seed), int(octave)]).random_raw(py * px).reshape(py, px)
    angle = (raw >> np.uint64(11)).astype(np.float64) * (2.0**-53) * (2.0 * np.pi)
    return np.stack([detmath.cos(angle), detmath.sin(angle)], axis=-1)


_SQRT2 = 1.4142135623730951  # np.sqrt(2.0), correctly rounded
_INT64_MIN = -9223372036854775808


@njit
def _fade(t: float) -> float:
    return t * t * t * (t * (t * 6.0 - 15.0) + 10.0)


@njit
def _cell(f: float, n: int) -> int:
    """The lattice column (or row) of the floored coordinate ``f``, wrapped into [0, n).

    Coordinates that are not finite or beyond the int64 range get the index x86 NumPy's
    ``astype(int64)`` gives them (INT64_MIN, then wrapped): their noise is NaN, or that of a
    fixed cell, as it always was; and no index can leave the lattice.
    """
    k = int(f) if -9.223372036854775808e18 <= f < 9.223372036854775808e18 else _INT64_MIN
    # Python's (floored) modulo, in [0, n) like np.mod; an integer division, so skipped when
    # k is already in range (points inside one period, e.g. all of ``fbm_image``'s).
    return k if 0 <= k < n else k % n


@njit
def _gradient_noise_kernel(x, y, gx, gy, px, py, out):
    """Gradient noise at the points (x[p], y[p]) of the (py, px) lattice with gradient
    components gx, gy (flat, row j at j * px), into out[p]; see ``gradient_noise``."""
    for p in range(out.shape[0]):
        xf, yf = np.floor(x[p]), np.floor(y[p])  # float64 (math.floor would give an int64)
        fx, fy = x[p] - xf, y[p] - yf
        i0, j0 = _cell(xf, px), _cell(yf, py)
        i1 = 0 if i0 + 1 == px else i0 + 1
        j1 = 0 if j0 + 1 == py else j0 + 1
        k00, k10, k01, k11 = j0 * px + i0, j0 * px + i1, j1 * px + i0, j1 * px + i1
        n00 = gx[k00] * fx + gy[k00] * fy
        n10 = gx[k10] * (fx - 1.0) + gy[k10] * fy
        n01 = gx[k01] * fx + gy[k01] * (fy - 1.0)
        n11 = gx[k11] * (fx - 1.0) + gy[k11] * (fy - 1.0)
        u, v = _fade(fx), _fade(fy)
        a = n00 + (n10 - n00) * u
        b = n01 + (n11 - n01) * u
        out[p] = (a + (b - a) * v) * _SQRT2


def gradient_noise(x, y, grads: np.ndarray) -> np.ndarray:
    """Perlin gradient noise at lattice coordinates (x, y), periodic in the lattice's shape.

    ``grads`` is a (py, px, 2) lattice (``lattice_gradients``): the result at (x + px, y) and at
    (x, y + py) is the same as at (x, y) (bit-exact when the coordinates are exactly
    representable). Range about [-1, 1] (scaled by sqrt 2). float64, of the broadcast shape of
    x and y.

    Per point: ``(i, j)`` the cell of ``floor(x, y)`` (wrapped), ``(fx, fy)`` the position in
    it, ``n_ab`` the dot product of the gradient at corner (i+a, j+b) with the offset from it
    (``gx * dx + gy * dy``), blended by the quintic fade of fx, then of fy, times sqrt 2. The
    kernel evaluates exactly these float64 operations in this order (no fastmath, no
    contraction), one point at a time: it used to be the same formula on whole arrays in NumPy,
    which made some 30 passes over memory per octave (about half the default scene's build).
    """
    x, y = np.broadcast_arrays(np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64))
    py, px = grads.shape[:2]
    gx = np.ascontiguousarray(grads[..., 0], dtype=np.float64).reshape(-1)
    gy = np.ascontiguousarray(grads[..., 1], dtype=np.float64).reshape(-1)
    out = np.empty(x.shape)
    flat = [np.ascontiguousarray(a).reshape(-1) for a in (x, y)]
    _gradient_noise_kernel(flat[0], flat[1], gx, gy, int(px), int(py), out.reshape(-1))
    return out if out.ndim else out[()]  # a NumPy scalar for scalar input, as array arithmetic gives


def fbm(x, y, period: tuple[int, int], seed: int, octaves: int = 5, gain: float = 0.5) -> np.ndarray:
    """Fractal sum of ``octaves`` gradient-noise octaves (lacunarity 2), normalized to ~[-1, 1].

    (x, y) are in cells of the base lattice, which repeats every ``period`` cells; octave o uses
    a ``2**o`` times finer lattice with ``2**o`` times the period, so the sum has the base period.
    """
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    total = np.zeros(np.broadcast(x, y).shape, dtype=np.float64)
    amp, norm = 1.0, 0.0
    for o in range(octaves):
        f = float(2**o)
        grads = lattice_gradients((period[0] * 2**o, period[1] * 2**o), seed, o)
        total = total + amp * gradient_noise(x * f, y * f, grads)
        norm += amp
        amp *= gain
    return total / norm


def fbm_image(width: int, height: int, cells: int, seed: int, octaves: int = 5, gain: float = 0.5) -> np.ndarray:
    """(height, width) float64 fBm image covering exactly one period of ``cells`` x ``cells``
    lattice cells (cells scaled by the aspect in y): it tiles seamlessly under WRAP addressing."""
    cy = max(1, round(cells * height / width))
    xs = np.arange(width, dtype=np.float64) * (cells / width)
    ys = np.arange(height, dtype=np.float64) * (cy / height)
    return fbm(xs[None, :], ys[:, None], (cells, cy), seed, octaves, gain)
