"""softpond.jit: the one definition of the numba options every kernel shares."""

from __future__ import annotations

import importlib
import os
import pkgutil
import subprocess
import sys

import numba
import numpy as np
import pytest

import softpond
from softpond import jit, kernelcache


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


def _run(pkg_parent, cache, code: str) -> str:
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache), "PYTHONDONTWRITEBYTECODE": "1",  # no .pyc: an edit of
           # the same size within the same second would keep Python's own cached bytecode
           "PYTHONPATH": os.pathsep.join([str(pkg_parent), os.path.dirname(os.path.dirname(softpond.__file__))])}
    return subprocess.run([sys.executable, "-c", code], env=env, check=True, capture_output=True, text=True).stdout.strip()


def test_a_kernel_compiles_again_when_a_module_it_imports_changes(tmp_path):
    """numba keys a cache entry to the kernel's own file: a kernel whose callee (or constant)
    lives in another module loaded code compiled from that module's old text once it changed
    (an edit, an upgrade in place that kept ``__pycache__``). softpond's cache stamp covers
    the imported modules too: real processes, the callee edited between them."""
    pkg = tmp_path / "pkg"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "const.py").write_text("K = 10\n")
    (pkg / "callee.py").write_text("from softpond.jit import njit\n\n\n@njit\ndef g(x):\n    return x + 1\n")
    (pkg / "kernel.py").write_text("from softpond.jit import njit\nfrom .callee import g\nfrom .const import K\n\n\n"
                                   "@njit\ndef f(x):\n    return g(x) * K\n")
    code = "from pkg.kernel import f; r = f(1); print(r, sum(f._cache_hits.values()))"
    cache = tmp_path / "cache"
    assert _run(tmp_path, cache, code) == "20 0"  # compiled
    assert _run(tmp_path, cache, code) == "20 1"  # loaded from the cache
    (pkg / "callee.py").write_text("from softpond.jit import njit\n\n\n@njit\ndef g(x):\n    return x + 2\n")
    assert _run(tmp_path, cache, code) == "30 0"  # the callee changed: compiled again, not the stale 20
    (pkg / "const.py").write_text("K = 100\n")
    assert _run(tmp_path, cache, code) == "300 0"  # a constant of an imported module changed
    assert _run(tmp_path, cache, code) == "300 1"


def test_the_cache_stamp_covers_what_the_shaders_import():
    """The water kernel's stamp covers the sampler, the kernels' shared helpers, the formulas
    and detmath (the callees it compiles in), and no module that only the command line imports."""
    root = os.path.dirname(softpond.__file__)
    seen = {os.path.relpath(f, root) for f in kernelcache.sources(os.path.join(root, "shading", "water_kernel.py"))}
    assert {"texture/sampler.py", "shading/kernel_common.py", "detmath.py", "shading/formulas.py", "jit.py", "kernelcache.py"} <= seen
    assert "cli.py" not in seen and "tools/bench.py" not in seen


def test_a_source_that_cannot_be_read_leaves_the_stamp_as_numbas(tmp_path):
    """A module path that is no readable file (softpond imported from a zip archive) gives a
    stamp all the same, from the names alone, instead of failing the kernel's first call."""
    missing = tmp_path / "pkg.zip" / "pkg" / "kernel.py"
    assert kernelcache.sources(str(missing)) == [str(missing)]
    assert kernelcache.sources_stamp(str(missing)) == kernelcache.sources_stamp(str(missing))


def test_kernels_run_as_python_under_numba_disable_jit():
    """``NUMBA_DISABLE_JIT=1`` runs every kernel as plain Python (to step through one in a
    debugger): softpond imports and renders, with the compiled frame's bits."""
    code = ("import hashlib; from softpond import render; "
            "print(hashlib.sha256(render(size=(16, 16), stages=None).final.tobytes()).hexdigest())")
    src = os.path.dirname(os.path.dirname(softpond.__file__))
    plain = subprocess.run([sys.executable, "-c", code], env={**os.environ, "NUMBA_DISABLE_JIT": "1", "PYTHONPATH": src},
                           capture_output=True, text=True, timeout=600)
    assert plain.returncode == 0, plain.stderr[-2000:]
    compiled = subprocess.run([sys.executable, "-c", code], env={**os.environ, "PYTHONPATH": src}, capture_output=True,
                              text=True, check=True).stdout
    assert plain.stdout.strip() == compiled.strip()
