#!/usr/bin/env python
"""What numba compiles at a cold start, and for how long (issue 15: a cold process under 20 s).

Runs ``softpond.render(size=(64, 64))`` in a fresh process with an empty numba cache
(``NUMBA_CACHE_DIR`` a new temporary folder) and records, for every kernel the frame calls from
Python, the CPU time of its first call (compiling it and the functions it calls that are not
compiled yet) and the wall time; then the process's total CPU and wall time, and each kernel's
type signatures (more than one means the same code compiled twice for different argument types).
CPU time is this thread's (compiling is single-threaded), so it is steadier than wall time on a
shared machine.

    python scripts/compile_times.py [--top 15] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile

_CHILD = r"""
import json, sys, time
import numba
from numba.core import dispatcher

orig = dispatcher.Dispatcher._compile_for_args
rows = []

def timed(self, *args, **kws):
    c, w = time.thread_time(), time.perf_counter()
    try:
        return orig(self, *args, **kws)
    finally:
        rows.append({"kernel": self.py_func.__module__ + "." + self.py_func.__qualname__,
                     "cpu_s": time.thread_time() - c, "wall_s": time.perf_counter() - w})

dispatcher.Dispatcher._compile_for_args = timed
c0, w0 = time.process_time(), time.perf_counter()
import softpond
softpond.render(size=(64, 64))
total = {"cpu_s": time.process_time() - c0, "wall_s": time.perf_counter() - w0}
sigs = {}
for mod in [m for name, m in sys.modules.items() if name.startswith("softpond")]:
    for obj in vars(mod).values():
        if isinstance(obj, dispatcher.Dispatcher) and len(obj.signatures) > 0:
            sigs[obj.py_func.__module__ + "." + obj.py_func.__qualname__] = len(obj.signatures)
print(json.dumps({"rows": rows, "total": total, "signatures": sigs}))
"""


def measure() -> dict:
    src = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "src")
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache,
                   PYTHONPATH=os.pathsep.join(filter(None, [src, os.environ.get("PYTHONPATH")])))
        out = subprocess.run([sys.executable, "-c", _CHILD], env=env, check=True, capture_output=True, text=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--top", type=int, default=15, help="kernels to list, slowest first")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    res = measure()
    if args.json:
        print(json.dumps(res, indent=1))
        return 0
    rows = sorted(res["rows"], key=lambda r: -r["cpu_s"])
    print("| kernel (first call from Python) | CPU s | wall s |")
    print("| --- | ---: | ---: |")
    for r in rows[:args.top]:
        print(f"| `{r['kernel']}` | {r['cpu_s']:.2f} | {r['wall_s']:.2f} |")
    t = res["total"]
    print(f"\nCold `render(size=(64, 64))` after import: {t['cpu_s']:.1f} s CPU, {t['wall_s']:.1f} s wall.")
    multi = {k: n for k, n in res["signatures"].items() if n > 1}
    print("Kernels compiled for more than one signature: " + (", ".join(f"{k} ({n})" for k, n in multi.items()) or "none") + ".")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
