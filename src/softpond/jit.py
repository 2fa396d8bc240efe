"""How softpond compiles its kernels: the numba options every kernel shares, defined once.

Every ``@njit`` in softpond is this one, which fixes:

- ``cache=True``: compiled code is kept beside the source, so a process after the first loads
  it instead of compiling (docs/performance.md, "Cold compile");
- no ``fastmath``, ever: LLVM may then neither reorder nor contract ``a * b + c`` into a fused
  multiply-add, so every operation rounds where the source says and the bits are the same on
  every CPU;
- ``error_model="numpy"``: a division by zero gives the IEEE result (inf or NaN), as NumPy's
  division does, instead of numba's default Python model, which tests every divisor and raises
  ``ZeroDivisionError``. That test is a branch before every division, and a loop with a branch
  that may raise cannot be vectorized, so the default model kept every kernel scalar. No
  quotient changes: IEEE division is correctly rounded either way. (Integer ``//`` and ``%`` by
  zero give 0 under this model; softpond divides integers only by sizes it has checked.)

Pass numba's other options as usual (``parallel=True``, ``inline="always"``).
"""

from __future__ import annotations

from numba import njit as _njit
from numba import prange

__all__ = ["njit", "prange", "OPTIONS"]

OPTIONS = {"cache": True, "error_model": "numpy"}


def njit(func=None, **options):
    """``numba.njit`` with softpond's options (``OPTIONS``); usable as ``@njit`` or ``@njit(...)``."""
    if "fastmath" in options:
        raise ValueError("softpond kernels never use fastmath: it lets LLVM change the bits")
    opts = {**OPTIONS, **options}
    if func is None:
        return _njit(**opts)
    return _njit(**opts)(func)
