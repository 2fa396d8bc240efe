#!/usr/bin/env python
"""What numba compiles at a cold start, where that time goes, and what a warm process spends.

Runs ``softpond.render(size=(64, 64))`` in a fresh process with an empty numba cache
(``NUMBA_CACHE_DIR`` a new temporary folder) and records, for every kernel the frame calls from
Python, the CPU time of its first call (compiling it and the functions it calls that are not
compiled yet) and the wall time; then the process's total CPU and wall time, and each kernel's
type signatures (more than one means the same code compiled twice for different argument types).
CPU time is this thread's (compiling is single-threaded), so it is steadier than wall time on a
shared machine. Each kernel's time is split into LLVM's (the time under numba's LLVM lock,
``numba:llvm_lock`` events: optimisation and machine code) and numba's own passes (the rest:
type inference, parfor passes, lowering), with the parfor passes' share from numba's pipeline
timings. Then a second process, on the now warm cache, times each step before and around its
first frame. Kernels are compiled here (``SOFTPOND_KERNELS=native``), not loaded from a
release wheel's shipped ones.

With ``--write-estimates`` it writes each kernel's compile time (the CPU time of its first
calls, summed over its signatures) into ``src/softpond/data/compile_estimates.json``, with the
CPU it was measured on: what a first run's progress line and bar expect (``softpond.firstrun``).

    python scripts/compile_times.py [--top 15] [--json] [--write-estimates]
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
from numba.core import dispatcher, event

orig = dispatcher.Dispatcher._compile_for_args
rows = []
llvm = {"s": 0.0, "depth": 0, "t0": 0.0}

class LLVMTime(event.Listener):  # CPU time under numba's LLVM lock: LLVM's optimisation and code generation
    def on_start(self, ev):
        if llvm["depth"] == 0:
            llvm["t0"] = time.thread_time()
        llvm["depth"] += 1
    def on_end(self, ev):
        llvm["depth"] -= 1
        if llvm["depth"] == 0:
            llvm["s"] += time.thread_time() - llvm["t0"]

event.register("numba:llvm_lock", LLVMTime())

def timed(self, *args, **kws):
    c, w, l0 = time.thread_time(), time.perf_counter(), llvm["s"]
    try:
        return orig(self, *args, **kws)
    finally:
        rows.append({"kernel": self.py_func.__module__ + "." + self.py_func.__qualname__,
                     "cpu_s": time.thread_time() - c, "wall_s": time.perf_counter() - w, "llvm_s": llvm["s"] - l0,
                     "parallel": bool(self.targetoptions.get("parallel"))})

dispatcher.Dispatcher._compile_for_args = timed
c0, w0 = time.thread_time(), time.perf_counter()
import softpond
softpond.render(size=(64, 64))
total = {"cpu_s": time.thread_time() - c0, "wall_s": time.perf_counter() - w0, "llvm_s": llvm["s"]}
sigs = {}
for mod in [m for name, m in sys.modules.items() if name.startswith("softpond")]:
    for obj in vars(mod).values():
        if isinstance(obj, dispatcher.Dispatcher) and len(obj.signatures) > 0:
            sigs[obj.py_func.__module__ + "." + obj.py_func.__qualname__] = len(obj.signatures)
print(json.dumps({"rows": rows, "total": total, "signatures": sigs}))
"""

# A warm process, step by step, in the order ``softpond render -o OUT.png`` takes them: what it
# spends before and around its first frame (scripts/cold_start.py runs it too, in an installed wheel).
WARM = r"""
import json, os, sys, tempfile, time
t = time.perf_counter
steps = {}
t0 = t(); import numpy; steps["import numpy"] = t() - t0
t0 = t(); import numba; steps["import numba"] = t() - t0
t0 = t(); from softpond import cli; cli.build_parser("render"); steps["import softpond.cli, the render command's parser"] = t() - t0
t0 = t(); from softpond import pipeline; from softpond.image import FAST_PNG, write_png; steps["import the pipeline"] = t() - t0
t0 = t(); from softpond.scene import default; default.default_scene(); steps["the default scene (terrain, textures; their kernels loaded)"] = t() - t0
t0 = t(); frame = pipeline.render(); steps["first frame (its kernels loaded from the cache)"] = t() - t0
with tempfile.TemporaryDirectory() as d:
    t0 = t(); write_png(os.path.join(d, "pond.png"), frame.final, FAST_PNG); steps["write the PNG"] = t() - t0
t0 = t(); pipeline.render(); steps["a second frame (nothing left to load)"] = t() - t0
print(json.dumps(steps))
"""


def measure() -> dict:
    src = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "src")
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache, SOFTPOND_KERNELS="native",  # compiled here, not shipped
                   PYTHONPATH=os.pathsep.join(filter(None, [src, os.environ.get("PYTHONPATH")])))
        out = subprocess.run([sys.executable, "-c", _CHILD], env=env, check=True, capture_output=True, text=True)
        res = json.loads(out.stdout.strip().splitlines()[-1])
        warm = subprocess.run([sys.executable, "-c", WARM], env=env, check=True, capture_output=True, text=True)
        res["warm"] = json.loads(warm.stdout.strip().splitlines()[-1])
    return res


ESTIMATES = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "src", "softpond", "data",
                         "compile_estimates.json")


def write_estimates(res: dict, path: str = ESTIMATES) -> None:
    """Each kernel's summed first-call CPU time, through a temporary file and a rename."""
    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    from cold_start import cpu_name

    kernels: dict[str, float] = {}
    for r in res["rows"]:
        kernels[r["kernel"]] = kernels.get(r["kernel"], 0.0) + r["cpu_s"]
    data = {"made_by": "python scripts/compile_times.py --write-estimates", "cpu": cpu_name(),
            "what": "CPU seconds to compile each kernel a default render calls from Python (its first calls)",
            "kernels": {k: round(v, 2) for k, v in sorted(kernels.items())}}
    tmp = f"{path}.tmp.{os.getpid()}"
    with open(tmp, "w", encoding="utf-8") as f:
        f.write(json.dumps(data, indent=1) + "\n")
    os.replace(tmp, path)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--top", type=int, default=15, help="kernels to list, slowest first")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--write-estimates", action="store_true",
                    help="also write each kernel's compile time into src/softpond/data/compile_estimates.json")
    args = ap.parse_args()
    res = measure()
    if args.write_estimates:
        write_estimates(res)
    if args.json:
        print(json.dumps(res, indent=1))
        return 0
    rows = sorted(res["rows"], key=lambda r: -r["cpu_s"])
    print("| kernel (first call from Python) | CPU s | wall s | LLVM CPU s | numba's passes CPU s |")
    print("| --- | ---: | ---: | ---: | ---: |")
    for r in rows[:args.top]:
        print(f"| `{r['kernel']}`{' (parallel)' if r['parallel'] else ''} | {r['cpu_s']:.2f} | {r['wall_s']:.2f} | "
              f"{r['llvm_s']:.2f} | {r['cpu_s'] - r['llvm_s']:.2f} |")
    t = res["total"]
    print(f"\nCold `render(size=(64, 64))` after import: {t['cpu_s']:.1f} s CPU, {t['wall_s']:.1f} s wall; of the CPU "
          f"time {t['llvm_s']:.1f} s under LLVM's lock (optimisation and machine code), the rest numba's own passes "
          "(bytecode analysis, type inference, the parfor passes, lowering to LLVM IR).")
    print("\n| a warm process (every kernel in the cache) | s |\n| --- | ---: |")
    for k, v in res["warm"].items():
        print(f"| {k} | {v:.3f} |")
    multi = {k: n for k, n in res["signatures"].items() if n > 1}
    print("Kernels compiled for more than one signature: " + (", ".join(f"{k} ({n})" for k, n in multi.items()) or "none") + ".")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
