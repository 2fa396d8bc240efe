"""Build the kernels a release wheel ships: every kernel compiled once for the baseline CPU.

    python -m softpond.tools.shipkernels OUT [--source DIR]

runs ``softpond warmup`` (every kernel of ``data/kernels.json``, on all cores) in a process
whose numba compiles for ``kernelcache.BASELINE`` (``NUMBA_CPU_NAME`` and ``NUMBA_CPU_FEATURES``)
and writes its entries into a new folder (``kernelcache.BUILD_ENV``), laid out by module, then
writes ``MANIFEST.json``: what the entries depend on besides their sources (Python, numba,
llvmlite, platform; ``kernelcache.build_identity``), the baseline CPU and the magic tuple the
entries are keyed to. ``kernelcache.shipped`` reads it back in the user's process. OUT is
replaced whole at the end (a rename), so it never holds half a build.

``--source DIR`` imports softpond from DIR (the build's copy that goes into the wheel: setup.py
passes its build folder), so the entries are stamped with the sources that ship.
The wheel that holds them is a platform wheel (``setup.py``: ``SOFTPOND_SHIP_KERNELS=1``);
docs/performance.md, "The first run and the kernel cache".
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time

from .. import kernelcache

_MAGIC = ("from numba.core.registry import cpu_target; import json; "
          "print(json.dumps(cpu_target.target_context.codegen().magic_tuple()))")


def build(out: str, source: str | None = None, jobs: int | None = None, workload: list[str] | None = None) -> dict:
    """Compile every kernel for the baseline into ``out`` (replaced); returns the manifest.
    ``workload``: the command line that compiles them (default ``softpond warmup``; the tests
    ship a small package's kernels this way)."""
    machine = platform.machine()
    if machine not in kernelcache.BASELINE:
        raise SystemExit(f"shipkernels: no baseline CPU is defined for {machine} (kernelcache.BASELINE)")
    cpu_name, features = kernelcache.BASELINE[machine]
    out = os.path.abspath(out)
    parent = os.path.dirname(out)
    os.makedirs(parent, exist_ok=True)
    tmp = tempfile.mkdtemp(prefix=".kernels-", dir=parent)
    try:
        env = {**os.environ, kernelcache.BUILD_ENV: tmp, "NUMBA_CPU_NAME": cpu_name, "NUMBA_CPU_FEATURES": features}
        env.pop("NUMBA_DISABLE_JIT", None)
        if source:
            env["PYTHONPATH"] = os.pathsep.join(filter(None, [os.path.abspath(source), env.get("PYTHONPATH")]))
        t0 = time.perf_counter()
        cmd = workload or [sys.executable, "-m", "softpond", "warmup", "-q"] + (["--jobs", str(jobs)] if jobs else [])
        subprocess.run(cmd, env=env, check=True)
        magic = json.loads(subprocess.run([sys.executable, "-c", _MAGIC], env=env, check=True, text=True,
                                          capture_output=True).stdout)
        identity = json.loads(subprocess.run(
            [sys.executable, "-c", "import json; from softpond import kernelcache, _version; "
             "print(json.dumps({**kernelcache.build_identity(), 'softpond': _version.__version__}))"],
            env=env, check=True, text=True, capture_output=True).stdout)
        entries = sum(f.endswith(".nbc") for _, _, files in os.walk(tmp) for f in files)
        manifest = {**identity, "cpu_name": cpu_name, "cpu_features": features, "magic_tuple": magic,
                    "entries": entries, "build_seconds": round(time.perf_counter() - t0, 1)}
        with open(os.path.join(tmp, kernelcache.MANIFEST), "w", encoding="utf-8") as f:
            json.dump(manifest, f, indent=1)
        if os.path.exists(out):
            shutil.rmtree(out)
        os.replace(tmp, out)
        return manifest
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m softpond.tools.shipkernels", description=__doc__.split("\n\n")[0])
    ap.add_argument("out", help="the folder to write (replaced whole)")
    ap.add_argument("--source", help="import softpond from this folder (the copy that ships)")
    ap.add_argument("--jobs", type=int, help="processes compiling at once (default: every core)")
    a = ap.parse_args(argv)
    m = build(a.out, a.source, a.jobs)
    print(f"shipkernels: {m['entries']} entries for {m['cpu_name']} (numba {m['numba']}, Python {m['python']}) "
          f"in {m['build_seconds']} s -> {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
