#!/usr/bin/env python
"""Where a frame's time goes: every parallel numba kernel of a default frame, timed.

Each parallel kernel of softpond (the scan, the shaders, the clears, ...) is wrapped with a
timer for the run; a plain default frame (``render(scene, stages=None)``, the compiled path) is
rendered ``--frames`` times after two warm-ups, with 1 and with 2 numba threads (``--threads``).
The thread counts take turns, ``--rounds`` times, so that all of them see the machine's drift
alike; the table gives each kernel's median time per frame over every round (all its calls in
the frame), the frame's median, and the rest: the time outside the parallel kernels (Python, NumPy, the serial
kernels), which no thread count shortens, as the median over the frames of each frame less its
own kernels.

With one thread the kernels run on the calling thread, so its CPU time (``time.thread_time``)
is given too: unlike wall time it does not count the moments this shared machine's
hypervisor lends the core to someone else, and moves by a few percent where wall time moves
by tens. Bits do not depend on the timers.

    python scripts/kernel_times.py [--size 512] [--frames 5] [--rounds 3] [--threads 1 2] [--write-doc docs/performance.md]
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from collections import defaultdict

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "src"))


def parallel_kernels():
    """(module, attribute name, dispatcher) of every parallel numba kernel in softpond's modules."""
    import numba

    import softpond  # noqa: F401 - imports every module a frame uses

    found = []
    for name, mod in sorted(sys.modules.items()):
        if not name.startswith("softpond") or mod is None:
            continue
        for attr, v in list(vars(mod).items()):
            if isinstance(v, numba.core.registry.CPUDispatcher) and v.targetoptions.get("parallel"):
                found.append((mod, attr, v))  # also where another module imported it
    return found


def measure(threads: int, size: int, frames: int) -> dict:
    """One round: ``frames`` timed frames with ``threads`` numba threads, after two warm-ups;
    per clock, each kernel's times per frame and the frames' totals (seconds)."""
    import numba

    from softpond import render
    from softpond.scene.default import default_scene

    numba.set_num_threads(threads)
    clocks = {"wall": time.perf_counter, "cpu": time.thread_time}
    acc = {c: defaultdict(float) for c in clocks}
    kernels = parallel_kernels()

    def timed(disp, key):
        def call(*a, **k):
            t = {c: f() for c, f in clocks.items()}
            try:
                return disp(*a, **k)
            finally:
                for c, f in clocks.items():
                    acc[c][key] += f() - t[c]
        return call

    scene = default_scene()
    for mod, attr, disp in kernels:  # every module that names the kernel calls the wrapper
        setattr(mod, attr, timed(disp, f"{disp.py_func.__module__}.{attr}"))
    try:
        for _ in range(2):
            render(scene, size=(size, size), stages=None)
        per = {c: defaultdict(list) for c in clocks}
        total = {c: [] for c in clocks}
        outside = {c: [] for c in clocks}
        for _ in range(frames):
            for c in clocks:
                acc[c].clear()
            t = {c: f() for c, f in clocks.items()}
            render(scene, size=(size, size), stages=None)
            for c, f in clocks.items():
                total[c].append(f() - t[c])
                outside[c].append(total[c][-1] - sum(acc[c].values()))
                for k, v in acc[c].items():
                    per[c][k].append(v)
    finally:
        for mod, attr, disp in kernels:
            setattr(mod, attr, disp)
    return {c: {"kernels": dict(per[c]), "frames": total[c], "outside": outside[c]} for c in clocks}


def summarize(rounds: list[dict]) -> dict:
    """Medians over every frame of every round, per clock: each kernel's, the frame's, and the
    frame less its own kernels (each frame's difference, then their median: the difference of
    two medians would mix frames and carry both one's noise)."""
    out = {}
    for c in rounds[0]:
        names = {k for r in rounds for k in r[c]["kernels"]}
        med = {k: statistics.median([v for r in rounds for v in r[c]["kernels"].get(k, [])]) * 1e3 for k in names}
        frame = statistics.median([v for r in rounds for v in r[c]["frames"]]) * 1e3
        outside = statistics.median([v for r in rounds for v in r[c]["outside"]]) * 1e3
        out[c] = {"kernels": med, "frame": frame, "outside": outside}
    return out


def write_doc(path, size, frames, results) -> None:
    from softpond.tools.docpage import replace_section

    threads = sorted(results)
    names = sorted({k for r in results.values() for k in r["wall"]["kernels"]},
                   key=lambda k: -results[threads[0]]["wall"]["kernels"].get(k, 0.0))
    head = " | ".join(f"{t} thread{'s' if t > 1 else ''} ms" for t in threads)
    lines = [
        "### Where the frame's time goes (`scripts/kernel_times.py`)",
        "",
        f"The default frame at {size}² (compiled path, `stages=None`), every parallel kernel timed: the median "
        f"over {frames} frames (the thread counts taking turns) of its time per frame (all its calls), wall clock; with one thread also the "
        "calling thread's CPU time (steadier on this shared machine). \"Outside the kernels\" is the median "
        "over the frames of each frame less its own kernels: Python, NumPy and the serial kernels.",
        "",
        f"| kernel | {head} | 1 thread, CPU ms |" if 1 in results else f"| kernel | {head} |",
        "| --- | " + " | ".join("---:" for _ in threads) + (" | ---: |" if 1 in results else " |"),
    ]

    def row(label, get):
        cells = [f"{get(results[t]['wall']):.1f}" for t in threads]
        if 1 in results:
            cells.append(f"{get(results[1]['cpu']):.1f}")
        lines.append(f"| {label} | " + " | ".join(cells) + " |")

    for k in names:
        row(f"`{k}`", lambda r, k=k: r["kernels"].get(k, 0.0))
    row("outside the kernels", lambda r: r["outside"])
    row("**frame**", lambda r: r["frame"])
    lines += ["", f"Rerun: `python scripts/kernel_times.py --write-doc {path}`."]
    replace_section(path, "kernel_times", "\n".join(lines), title="Performance")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--size", type=int, default=512)
    ap.add_argument("--frames", type=int, default=5, help="timed frames per round and thread count")
    ap.add_argument("--rounds", type=int, default=3,
                    help="rounds; each times every thread count in turn, so that all see the same drift")
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--write-doc", metavar="MD", help="also write the table into this page's kernel_times section")
    args = ap.parse_args(argv)
    if args.size < 16 or args.frames < 1 or args.rounds < 1 or any(t < 1 for t in args.threads):
        ap.error("--size must be at least 16, --frames, --rounds and --threads at least 1")
    import numba

    avail = numba.config.NUMBA_NUM_THREADS
    if any(t > avail for t in args.threads):
        ap.error(f"--threads: this machine's numba has {avail} threads")
    rounds = {t: [] for t in args.threads}
    for _ in range(args.rounds):
        for t in args.threads:
            rounds[t].append(measure(t, args.size, args.frames))
    results = {t: summarize(r) for t, r in rounds.items()}
    for t, r in results.items():
        print(f"numba threads {t}: frame {r['wall']['frame']:.1f} ms wall ({r['cpu']['frame']:.1f} ms CPU of the "
              f"calling thread), outside the kernels {r['wall']['outside']:.1f} ms wall "
              f"({r['cpu']['outside']:.1f} ms CPU)")
        for k, v in sorted(r["wall"]["kernels"].items(), key=lambda kv: -kv[1]):
            print(f"  {k:48s} {v:8.2f} ms")
    if args.write_doc:
        write_doc(args.write_doc, args.size, args.frames * args.rounds, results)
    return 0


if __name__ == "__main__":
    sys.exit(main())
