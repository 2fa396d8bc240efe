"""softpond.jit: the one definition of the numba options every kernel shares."""

from __future__ import annotations

import importlib
import pkgutil

import numba
import numpy as np
import pytest

import softpond
from softpond import jit


def _dispatchers():
    for info in pkgutil.walk_packages(softpond.__path__, "softpond."):
        mod = importlib.import_module(info.name)
        for name, v in vars(mod).items():
            if isinstance(v, numba.core.registry.CPUDispatcher) and v.py_func.__module__ == info.name:
                yield f"{info.name}.{name}", v


def test_every_kernel_takes_softpond_options():
    """A kernel made with numba's own ``njit`` would miss the error model (and so never
    vectorize a loop with a division) or the cache; none is."""
    found = dict(_dispatchers())
    assert len(found) > 50  # the scan, the shaders, the sampler, detmath, ...
    wrong = {name: d.targetoptions for name, d in found.items()
             if d.targetoptions.get("error_model") != "numpy" or d.targetoptions.get("fastmath")
             or d._cache.__class__.__name__ == "NullCache"}
    assert not wrong, wrong


def test_fastmath_is_refused_and_division_by_zero_is_ieee():
    with pytest.raises(ValueError, match="fastmath"):
        jit.njit(fastmath=True)
    with pytest.raises(ValueError, match="fastmath"):
        jit.njit(lambda x: x, fastmath={"contract"})

    def div(a, b):
        return a / b

    kernel = numba.njit(**{k: v for k, v in jit.OPTIONS.items() if k != "cache"})(div)
    assert kernel(1.0, 0.0) == np.inf and np.isnan(kernel(0.0, 0.0))
    with pytest.raises(ZeroDivisionError):  # numba's default model, which softpond does not use
        numba.njit(div)(1.0, 0.0)
