#!/usr/bin/env python
"""What splitting the scan into bands costs: the default frame's scan at 1 band and at N bands.

The scan gives each thread interleaved bands of rows (``raster.rasterize``); whatever a band
does for a triangle that another band does again (the test whether it touches the band, the
setup of one that spans two bands, the clipping that once ran in every band) is work that more
threads do not share. This script measures it without needing the cores: with one numba
thread it forces the scan into 1 band and into ``--bands`` bands (the same single thread runs
them one after another) and times each draw's scan and its setup of the cut triangles
(``_piece_kernel`` where the checkout has it) by the thread's CPU time, the minimum over
``--repeats`` frames. The difference, divided by the extra bands, is what each band adds: at N
threads, the part of the scan that does not shrink.

    python scripts/scan_bands.py [--bands 16] [--repeats 7] [--size 512] [--src OTHER/src]

``--src`` measures another checkout's softpond (an earlier commit's ``src`` folder) instead.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
import time
import types

SRC = os.path.join(os.path.dirname(__file__), "..", "src")


def measure(bands: int, repeats: int, size: int) -> list[float]:
    """Per draw of the default frame, the minimum CPU seconds of its scan with ``bands`` bands."""
    import numba

    from softpond import render
    from softpond.scene.default import default_scene

    R = importlib.import_module("softpond.raster.rasterize")
    numba.set_num_threads(1)
    times: list[float] = []
    timed = {name: getattr(R, name) for name in ("_piece_kernel", "_scan_kernel") if hasattr(R, name)}

    def wrap(kernel):
        def run(*args):
            t0 = time.thread_time()
            out = kernel(*args)
            times.append(time.thread_time() - t0)
            return out
        return run

    saved = R.numba
    for name, kernel in timed.items():
        setattr(R, name, wrap(kernel))
    R.numba = types.SimpleNamespace(get_num_threads=lambda: bands)
    try:
        scene = default_scene()
        best = None
        for r in range(repeats + 1):  # the first frame warms up
            times.clear()
            render(scene, stages=None, size=(size, size))
            if r:
                best = list(times) if best is None else [min(a, b) for a, b in zip(best, times)]
    finally:
        R.numba = saved
        for name, kernel in timed.items():
            setattr(R, name, kernel)
    return best


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--bands", type=int, default=16)
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--size", type=int, default=512)
    ap.add_argument("--src", default=SRC, help="the src folder of the checkout to measure (default: this one's)")
    args = ap.parse_args(argv)
    if not os.path.isdir(os.path.join(args.src, "softpond")):
        ap.error(f"--src: {args.src} has no softpond package")
    sys.path.insert(0, args.src)
    if args.bands < 2 or args.repeats < 1:
        ap.error("--bands must be at least 2 and --repeats at least 1")
    one = sum(measure(1, args.repeats, args.size))
    many = sum(measure(args.bands, args.repeats, args.size))
    per_band = (many - one) / (args.bands - 1)
    print(f"scan of the default frame at {args.size}², one thread, CPU time, minimum of {args.repeats}:")
    print(f"  1 band: {one * 1e3:.2f} ms; {args.bands} bands: {many * 1e3:.2f} ms; "
          f"each band adds {per_band * 1e3:.3f} ms")
    return 0


if __name__ == "__main__":
    sys.exit(main())
