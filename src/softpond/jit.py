"""How softpond compiles its kernels: the numba options every kernel shares, defined once.

Every ``@njit`` in softpond is this one, which fixes:

- ``cache=True``: compiled code is kept beside the source, so a process after the first loads
  it instead of compiling (docs/performance.md, "Cold compile");
- no ``fastmath``, ever: LLVM may then neither reorder nor contract ``a * b + c`` into a fused
  multiply-add, so every operation rounds where the source says and the bits are the same on
  every CPU;
- softpond's kernel cache in place of numba's (``kernelcache.KernelCache``): entries keyed to
  every source the kernel can see, checked against their index before they are read, a cache
  that cannot be read or written never failing a render, and the kernels a release wheel ships
  compiled for a baseline CPU;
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

from . import kernelcache

__all__ = ["njit", "prange", "OPTIONS", "readonly"]

OPTIONS = {"cache": True, "error_model": "numpy"}


def njit(func=None, **options):
    """``numba.njit`` with softpond's options (``OPTIONS``); usable as ``@njit`` or ``@njit(...)``."""
    if "fastmath" in options:
        raise ValueError("softpond kernels never use fastmath: it lets LLVM change the bits")
    opts = {**OPTIONS, **options}
    cache = opts.pop("cache")  # numba's own cache is replaced by softpond's (kernelcache)

    def make(f):
        d = _njit(**opts)(f)
        return kernelcache.install(d) if cache else d

    return make if func is None else make(func)


def readonly(a):
    """``a`` as a read-only view (no copy): numba specializes a kernel on each argument's
    writeable flag, so an input that arrives writeable from one scene (a mesh file's indices) and
    read-only from another (the default scene's frozen meshes) would compile the kernel twice.
    Inputs pass through this and every kernel compiles once."""
    if a.flags.writeable:
        a = a.view()
        a.flags.writeable = False
    return a
