"""softpond.kernelcache: the kernel cache is an optimisation, never a point of failure, and the
shipped kernels load where they fit and are refused, with one line, where they do not.

Every test runs real processes on a small package of kernels made with ``softpond.jit.njit``
(the same cache every softpond kernel has), a few on softpond's own ``detmath`` kernels; what a
damaged or foreign cache must give is the right result, at most one line on stderr and no
traceback."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

import softpond
from softpond import kernelcache
from softpond.tools import shipkernels

SRC = os.path.dirname(os.path.dirname(softpond.__file__))
KERNELS = ("from softpond.jit import njit\n\n\n"
           "@njit\ndef s(x):\n    return x * 3 + 1\n\n\n"
           "@njit\ndef c(x):\n    return x * 5 - 2\n")
# the two kernels' results and whether each came from a cache (numba's hit counter)
PROBE = "from pkg.kernels import s, c; print(s(7), c(7), sum(s._cache_hits.values()), sum(c._cache_hits.values()))"
RIGHT = "22 33"


def _package(root: Path) -> Path:
    pkg = root / "pkg"
    pkg.mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "kernels.py").write_text(KERNELS)
    return pkg


def _run(root: Path, env_extra: dict, code: str = PROBE, softpond_src: str = SRC, preexec=None):
    env = {k: v for k, v in os.environ.items() if not k.startswith(("NUMBA_", "SOFTPOND_"))}
    env.update({"PYTHONDONTWRITEBYTECODE": "1", "PYTHONPATH": os.pathsep.join([str(root), softpond_src])})
    env.update(env_extra)
    return subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=300,
                          preexec_fn=preexec)


def _ok(p, hits: str | None = None) -> None:
    """The right results, no traceback, at most one line on stderr."""
    assert p.returncode == 0, p.stderr[-3000:]
    assert "Traceback" not in p.stderr, p.stderr
    assert len(p.stderr.strip().splitlines()) <= 1, p.stderr
    out = p.stdout.strip()
    assert out.startswith(RIGHT), out
    if hits is not None:
        assert out.endswith(hits), out


def _entries(cache: Path, name: str) -> tuple[Path, Path]:
    nbi = sorted(cache.rglob(f"kernels.{name}-*.nbi"))
    nbc = sorted(cache.rglob(f"kernels.{name}-*.nbc"))
    assert len(nbi) == 1 and len(nbc) == 1, (nbi, nbc)
    return nbi[0], nbc[0]


@pytest.fixture
def filled(tmp_path):
    """A package whose two kernels were compiled into an empty cache by a first process. That
    the entries load is shown by each test's own runs (its last loads both), so no second
    process here."""
    _package(tmp_path)
    cache = tmp_path / "cache"
    env = {"NUMBA_CACHE_DIR": str(cache)}
    _ok(_run(tmp_path, env), "0 0")
    return tmp_path, cache, env


def test_a_swapped_entry_is_refused_and_compiled_again(filled):
    """Copying one kernel's entry over another's (the issue's ``_cos_k`` over ``_sin_k``) made
    numba load the other kernel's code: the index records each entry's digest, so it is a miss."""
    root, cache, env = filled
    shutil.copyfile(_entries(cache, "c")[1], _entries(cache, "s")[1])
    _ok(_run(root, env), "0 1")  # s compiled again, with its own result; c still loads
    _ok(_run(root, env), "1 1")  # and the new entry is kept


@pytest.mark.parametrize("damage", ["truncate", "garbage", "flip", "empty"])
@pytest.mark.parametrize("which", ["nbc", "nbi"])
def test_a_damaged_cache_file_gives_the_right_result(filled, damage, which):
    root, cache, env = filled
    target = _entries(cache, "s")[0 if which == "nbi" else 1]
    data = target.read_bytes()
    target.write_bytes({"truncate": data[: len(data) // 2], "garbage": os.urandom(len(data)),
                        "flip": data[:40] + bytes(b ^ 0xFF for b in data[40:80]) + data[80:], "empty": b""}[damage])
    _ok(_run(root, env), "0 1")
    _ok(_run(root, env), "1 1")


def test_softponds_own_cos_over_sin(tmp_path):
    """The attack of the issue on softpond's own kernels: detmath's ``_cos_k`` entry copied
    over ``_sin_k``'s; sin still gives sin."""
    code = ("import numpy as np; from softpond import detmath; x = np.linspace(0, 3, 7, dtype=np.float32); "
            "print(detmath.sin(x).tobytes().hex(), detmath.cos(x).tobytes().hex())")
    env = {"NUMBA_CACHE_DIR": str(tmp_path / "cache"), "SOFTPOND_KERNELS": "native"}  # not the shipped ones
    first = _run(tmp_path, env, code)
    assert first.returncode == 0, first.stderr
    cos_entry = sorted((tmp_path / "cache").rglob("detmath._cos_k-*.nbc"))
    sin_entry = sorted((tmp_path / "cache").rglob("detmath._sin_k-*.nbc"))
    assert len(cos_entry) == 1 and len(sin_entry) == 1
    shutil.copyfile(cos_entry[0], sin_entry[0])
    again = _run(tmp_path, env, code)
    assert again.returncode == 0 and "Traceback" not in again.stderr, again.stderr
    assert again.stdout == first.stdout
    assert len(again.stderr.strip().splitlines()) <= 1, again.stderr


def test_an_entry_of_another_numba_version_or_cpu_is_a_miss(filled):
    root, cache, env = filled
    nbi = _entries(cache, "s")[0]
    import pickle

    fmt, version, stamp, overloads = pickle.loads(nbi.read_bytes())
    nbi.write_bytes(pickle.dumps((fmt, "0.1.0", stamp, overloads)))  # another numba's index
    _ok(_run(root, env), "0 1")
    # compiled for another CPU (numba's generic one): this CPU's entries are other keys
    _ok(_run(root, {**env, "NUMBA_CPU_NAME": "generic"}), "0 0")
    _ok(_run(root, env), "1 1")


def test_no_writable_cache_folder_anywhere(tmp_path):
    """NUMBA_CACHE_DIR, the package's ``__pycache__`` and the user cache folder all unusable
    (each under a plain file, which no one, root included, can make a folder in): import and
    run work, with one line saying that kernels compile in every process."""
    pkg = _package(tmp_path)
    (pkg / "__pycache__").write_text("a file, not a folder")
    blocker = tmp_path / "blocker"
    blocker.write_text("")
    env = {"NUMBA_CACHE_DIR": str(blocker / "cache"), "HOME": str(blocker / "home"),
           "XDG_CACHE_HOME": str(blocker / "xdg")}
    p = _run(tmp_path, env)
    _ok(p, "0 0")
    assert "no writable folder for the kernel cache" in p.stderr


def test_a_full_cache_folder_never_fails_the_run(tmp_path):
    """Writes to the cache fail (the file size limit stands in for a full disk: EFBIG where
    ENOSPC would be): the results are right and one line says the cache could not be written."""
    import resource
    import signal

    _package(tmp_path)

    def limit():
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a failed write, not a killed process
        resource.setrlimit(resource.RLIMIT_FSIZE, (64, 64))

    p = _run(tmp_path, {"NUMBA_CACHE_DIR": str(tmp_path / "cache")}, preexec=limit)
    _ok(p, "0 0")
    assert "cannot write the kernel cache" in p.stderr
    assert not list((tmp_path / "cache").rglob("*.tmp.*")), "a temporary was left behind"


# -- the shipped kernels -----------------------------------------------------------------------------


@pytest.fixture(scope="module")
def shipped_install(tmp_path_factory):
    """softpond's Python files copied to a new install path, and the small package's kernels
    shipped into that copy's ``_kernels`` for the baseline CPU by ``shipkernels.build``."""
    import platform

    if platform.machine() not in kernelcache.BASELINE:
        pytest.skip(f"no baseline CPU for {platform.machine()}")
    root = tmp_path_factory.mktemp("ship")
    site = root / "site"
    shutil.copytree(os.path.join(SRC, "softpond"), site / "softpond",
                    ignore=shutil.ignore_patterns("__pycache__", "_kernels", "golden", "ports", "examples"))
    _package(root)
    env = {k: v for k, v in os.environ.items() if not k.startswith(("NUMBA_", "SOFTPOND_"))}
    env["PYTHONPATH"] = os.pathsep.join([str(root), str(site)])
    old = os.environ.copy()
    os.environ.clear()
    os.environ.update(env)
    try:
        manifest = shipkernels.build(str(site / "softpond" / kernelcache.SHIPPED_DIR), source=str(site),
                                     workload=[sys.executable, "-c", PROBE])
    finally:
        os.environ.clear()
        os.environ.update(old)
    assert manifest["entries"] == 2 and manifest["cpu_name"] == kernelcache.BASELINE[platform.machine()][0]
    return root, site


def _shipped_run(install, tmp_path, extra=None):
    root, site = install
    return _run(root, {"NUMBA_CACHE_DIR": str(tmp_path / "user-cache"), **(extra or {})}, softpond_src=str(site))


def test_shipped_kernels_load_on_an_empty_cache(shipped_install, tmp_path):
    """A new install path, an empty user cache: both kernels load from the shipped entries
    (numba counts a cache hit; nothing compiles), silently."""
    p = _shipped_run(shipped_install, tmp_path)
    _ok(p, "1 1")
    assert p.stderr.strip() == ""


@pytest.mark.parametrize("choice", [{"SOFTPOND_KERNELS": "native"}, {"NUMBA_CPU_NAME": "generic"}])
def test_a_chosen_cpu_or_native_kernels_are_compiled(shipped_install, tmp_path, choice):
    _ok(_shipped_run(shipped_install, tmp_path, choice), "0 0")


def _edit_manifest(site: Path, **change) -> dict:
    path = site / "softpond" / kernelcache.SHIPPED_DIR / kernelcache.MANIFEST
    old = json.loads(path.read_text())
    path.write_text(json.dumps({**old, **change}))
    return old


@pytest.mark.parametrize("change, said", [
    ({"numba": "0.1.0"}, "the shipped kernels are for numba 0.1.0"),
    ({"python": "2.7"}, "the shipped kernels are for python 2.7"),
    ({"cpu_features": "+avx2,+amx-tile"}, "this CPU lacks amx-tile"),
])
def test_shipped_kernels_that_do_not_fit_are_refused_with_one_line(shipped_install, tmp_path, change, said):
    site = shipped_install[1]
    old = _edit_manifest(site, **change)
    try:
        p = _shipped_run(shipped_install, tmp_path)
    finally:
        _edit_manifest(site, **old)
    _ok(p, "0 0")
    assert said in p.stderr


def test_a_damaged_shipped_entry_is_compiled_instead(shipped_install, tmp_path):
    site = shipped_install[1]
    entry = sorted((site / "softpond" / kernelcache.SHIPPED_DIR).rglob("kernels.s-*.nbc"))[0]
    good = entry.read_bytes()
    entry.write_bytes(good[: len(good) // 3])
    try:
        p = _shipped_run(shipped_install, tmp_path)
    finally:
        entry.write_bytes(good)
    _ok(p, "0 1")
