#!/usr/bin/env python
"""Threads under load: the default frame with each numba threading layer and thread count,
on a quiet machine and beside busy processes that this script starts itself (issue 27).

Each configuration runs in a child process of its own (the threading layer and the OpenMP
wait policy are fixed when a process first runs a parallel kernel): two warm-up frames, then
``--frames`` frames, median wall time. The conditions take turns over ``--rounds`` rounds, so
that every configuration sees the machine's drift alike. "Loaded" starts ``--busy`` processes
that spin (``while True: pass``) on the same CPUs for at most ``--busy-seconds`` each (they
stop by themselves even if this script is killed) and are ended after each measurement.

``--cpus 0,1`` pins the children and the busy processes to those CPUs
(``os.sched_setaffinity``), to make a 2-core machine of a larger one.

    python scripts/thread_load.py [--size 512] [--frames 7] [--rounds 2] [--busy 2] [--cpus 0,1] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time

SRC = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "src")

# (label, numba threads, environment of the child)
CONFIGS = (
    ("1 thread", 1, {}),
    ("2 threads, softpond's default", 2, {}),  # softpond.threads: omp, a bounded spin set by softpond itself
    ("2 threads, omp (spinning)", 2, {"NUMBA_THREADING_LAYER": "omp"}),
    ("2 threads, omp PASSIVE", 2, {"NUMBA_THREADING_LAYER": "omp", "OMP_WAIT_POLICY": "PASSIVE"}),
    ("2 threads, omp spin 1k", 2, {"NUMBA_THREADING_LAYER": "omp", "GOMP_SPINCOUNT": "1000"}),
    ("2 threads, omp spin 3k", 2, {"NUMBA_THREADING_LAYER": "omp", "GOMP_SPINCOUNT": "3000"}),
    ("2 threads, omp spin 10k", 2, {"NUMBA_THREADING_LAYER": "omp", "GOMP_SPINCOUNT": "10000"}),
    ("2 threads, omp spin 30k", 2, {"NUMBA_THREADING_LAYER": "omp", "GOMP_SPINCOUNT": "30000"}),
    ("2 threads, omp spin 100k", 2, {"NUMBA_THREADING_LAYER": "omp", "GOMP_SPINCOUNT": "100000"}),
    ("2 threads, workqueue", 2, {"NUMBA_THREADING_LAYER": "workqueue"}),
)

CHILD = r"""
import json, os, statistics, sys, time
cpus = os.environ.get("SP_CPUS")
if cpus:
    os.sched_setaffinity(0, {int(c) for c in cpus.split(",")})
import numba
from softpond.pipeline import apply_overrides, render
from softpond.scene import default_scene
size, frames = int(sys.argv[1]), int(sys.argv[2])
scene = apply_overrides(default_scene(), size=(size, size))
for _ in range(2):
    render(scene, stages=None)
ts = []
for _ in range(frames):
    t = time.perf_counter()
    render(scene, stages=None)
    ts.append((time.perf_counter() - t) * 1e3)
print(json.dumps({"ms": statistics.median(ts), "layer": numba.threading_layer(),
                  "threads": numba.get_num_threads()}))
"""

BUSY = r"""
import os, sys, time
cpus = os.environ.get("SP_CPUS")
if cpus:
    os.sched_setaffinity(0, {int(c) for c in cpus.split(",")})
end = time.monotonic() + float(sys.argv[1])
while time.monotonic() < end:
    pass
"""


class Busy:
    """``n`` processes that spin on the machine's cores while the block runs (the loaded
    condition), in the environment ``env`` (``SP_CPUS`` pins them); each also stops by
    itself after ``seconds``, even if the script that started it is killed."""

    def __init__(self, n: int, seconds: float, env: dict | None = None):
        self.n, self.seconds, self.env, self.procs = n, seconds, env, []

    def __enter__(self):
        self.procs = [subprocess.Popen([sys.executable, "-c", BUSY, str(self.seconds)], env=self.env)
                      for _ in range(self.n)]
        return self

    def __exit__(self, *exc):
        for p in self.procs:
            p.kill()
            p.wait()


def measure(threads: int, env_extra: dict, size: int, frames: int, busy: int, busy_s: float, cpus: str) -> dict:
    env = {**os.environ, "PYTHONPATH": SRC, "NUMBA_NUM_THREADS": str(threads), **env_extra}
    for k in ("OMP_WAIT_POLICY", "GOMP_SPINCOUNT", "NUMBA_THREADING_LAYER"):
        if k not in env_extra:
            env.pop(k, None)
    if cpus:
        env["SP_CPUS"] = cpus
    with Busy(busy, busy_s, env):
        out = subprocess.run([sys.executable, "-c", CHILD, str(size), str(frames)], env=env,
                             capture_output=True, text=True, timeout=busy_s)
    if out.returncode != 0:
        raise SystemExit(f"thread_load: the child failed:\n{out.stderr[-2000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--size", type=int, default=512)
    ap.add_argument("--frames", type=int, default=7)
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--busy", type=int, default=2, help="busy processes in the loaded condition")
    ap.add_argument("--busy-seconds", type=float, default=300.0, help="each busy process stops by itself after this")
    ap.add_argument("--cpus", default="", help="pin everything to these CPUs, e.g. 0,1")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    # compile once, outside the timings
    measure(1, {}, 64, 1, 0, args.busy_seconds, args.cpus)
    rows = {(label, cond): [] for label, _, _ in CONFIGS for cond in ("quiet", "loaded")}
    layers = {}
    for _ in range(args.rounds):
        for cond, busy in (("quiet", 0), ("loaded", args.busy)):
            for label, threads, env in CONFIGS:
                r = measure(threads, env, args.size, args.frames, busy, args.busy_seconds, args.cpus)
                rows[(label, cond)].append(r["ms"])
                layers[label] = r["layer"]
    result = {"size": args.size, "cpus": args.cpus or f"all {os.cpu_count()}", "busy": args.busy,
              "rows": [{"config": label, "layer": layers[label],
                        "quiet_ms": statistics.median(rows[(label, "quiet")]),
                        "loaded_ms": statistics.median(rows[(label, "loaded")])} for label, _, _ in CONFIGS]}
    if args.json:
        print(json.dumps(result, indent=1))
        return 0
    base = result["rows"][0]
    print(f"default frame {args.size}², CPUs {result['cpus']}, loaded = {args.busy} busy processes; "
          f"median of {args.frames} frames, median over {args.rounds} rounds")
    print("| configuration | layer | quiet ms | vs 1 thread | loaded ms | vs 1 thread |")
    print("| --- | --- | ---: | ---: | ---: | ---: |")
    for r in result["rows"]:
        print(f"| {r['config']} | {r['layer']} | {r['quiet_ms']:.1f} | {base['quiet_ms'] / r['quiet_ms']:.2f}x "
              f"| {r['loaded_ms']:.1f} | {base['loaded_ms'] / r['loaded_ms']:.2f}x |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
