#!/usr/bin/env python
"""Two (or more) versions of softpond, frame against frame: the way to measure a change on a
shared machine whose speed drifts by tens of percent between runs.

Each version is a ``src`` folder (this checkout's, or another commit's made with
``git worktree add /tmp/base <commit>``). Every round starts one process per version, in turn,
so drift hits all of them alike; each process renders the default scene twice to warm up, then
``--frames`` plain frames (``render(stages=None)``) with ``--threads`` numba threads, and reports
their median wall and CPU time and the minor page faults per frame. The table gives each
version's median over the rounds, and whether every version's ``final`` has the same bits.

    git worktree add /tmp/base HEAD~3
    python scripts/ab_frames.py base=/tmp/base/src new=src [--rounds 4] [--threads 1 2] [--size 512]
        [--write-doc docs/performance.md]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys

_CHILD = r"""
import hashlib, json, resource, sys, time
import numba
numba.set_num_threads(int(sys.argv[2]))
from softpond import render
size, frames = int(sys.argv[1]), int(sys.argv[3])
first = render(size=(size, size), stages=None).final
render(size=(size, size), stages=None)
wall, cpu, faults = [], [], []
for _ in range(frames):
    f0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    t0, c0 = time.perf_counter(), time.process_time()
    render(size=(size, size), stages=None)
    wall.append(time.perf_counter() - t0)
    cpu.append(time.process_time() - c0)
    faults.append(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - f0)
print(json.dumps({"wall": sorted(wall)[frames // 2] * 1e3, "cpu": sorted(cpu)[frames // 2] * 1e3,
                  "faults": sorted(faults)[frames // 2], "final": hashlib.sha256(first.tobytes()).hexdigest()}))
"""


def run(src: str, size: int, threads: int, frames: int) -> dict:
    env = dict(os.environ, PYTHONPATH=os.path.abspath(src))
    out = subprocess.run([sys.executable, "-c", _CHILD, str(size), str(threads), str(frames)], env=env,
                         capture_output=True, text=True, check=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def table(runs: dict, size: int, threads: int, frames: int, rounds: int) -> str:
    lines = [f"{size}², {threads} numba thread{'s' if threads != 1 else ''}, median of {frames} frames per "
             f"process, {rounds} rounds:", "",
             "| version | frame ms | CPU ms | page faults per frame | each round's frame ms |",
             "| --- | ---: | ---: | ---: | --- |"]
    for name, rs in runs.items():
        each = ", ".join(f"{r['wall']:.1f}" for r in rs)
        lines.append(f"| {name} | {statistics.median(r['wall'] for r in rs):.1f} | "
                     f"{statistics.median(r['cpu'] for r in rs):.1f} | {statistics.median(r['faults'] for r in rs):.0f} "
                     f"| {each} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("versions", nargs="+", metavar="NAME=SRC", help="a name and a softpond src folder")
    ap.add_argument("--rounds", type=int, default=4)
    ap.add_argument("--frames", type=int, default=9)
    ap.add_argument("--threads", type=int, nargs="+", default=[1], help="numba thread counts, a table each")
    ap.add_argument("--size", type=int, default=512)
    ap.add_argument("--write-doc", metavar="MD", help="write the tables into this page's ab_frames section")
    args = ap.parse_args(argv)
    versions = []
    for v in args.versions:
        name, sep, src = v.partition("=")
        if not sep or not os.path.isfile(os.path.join(src, "softpond", "__init__.py")):
            ap.error(f"{v!r}: expected NAME=SRC, SRC a folder holding softpond/")
        versions.append((name, src))
    tables, finals = [], set()
    for threads in args.threads:
        runs = {name: [] for name, _ in versions}
        for _ in range(args.rounds):
            for name, src in versions:
                runs[name].append(run(src, args.size, threads, args.frames))
        finals |= {r["final"] for rs in runs.values() for r in rs}
        tables.append(table(runs, args.size, threads, args.frames, args.rounds))
    same = len(finals) == 1
    text = "\n\n".join(tables) + f"\n\n`final` has the same bits in every version and run: {same}."
    print(text)
    if args.write_doc:
        sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "src"))
        from softpond.tools.docpage import replace_section

        replace_section(args.write_doc, "ab_frames", text)
    return 0 if same else 1


if __name__ == "__main__":
    raise SystemExit(main())
