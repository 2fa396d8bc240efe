#!/usr/bin/env python
"""How far the default frame is from this machine's memory-bandwidth and arithmetic limits
(issue 15: "estimate them from the pixel and texel counts of a frame").

Renders the default frame (512², compiled path), counts what it does from the frame itself
(pixels written per pass, water pixels, pixels per material, bytes of the buffers it creates)
and multiplies the counts by per-pixel costs read off the kernels (``COSTS`` below: texel taps
and floating-point operations, counted in the source of ``shading/water_kernel.py``,
``shading/materials_kernel.py`` and ``raster/rasterize.py``). It measures two limits of this machine
on all its cores: the bandwidth of a large copy (``np.copyto``, 256 MiB) and the rate of float32
arithmetic in a numba loop that LLVM vectorizes (no fastmath, as softpond's kernels), and
prints the frame's time at those limits against its measured time.

    python scripts/frame_budget.py [--size 512] [--write-doc docs/performance.md]
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np
from numba import njit, prange

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "src"))

from softpond import render  # noqa: E402
from softpond.scene import default_scene  # noqa: E402

# Per-pixel costs, counted in the kernels' source: (texel taps x channels read, float ops).
# A trilinear lookup reads 8 texels (2 levels x 2 x 2) and does ~12 flops per channel plus ~40
# for the coordinates and the LOD; a bilinear one 4 texels, ~6 flops per channel plus ~20.
COSTS = {
    # water: 2 trilinear RGB wave lookups, 2 bilinear RGB map lookups, quad derivatives (~60),
    # normal, eye vector, specular and Fresnel pow (~80 each where taken), lerps and lighting (~60)
    "water": (2 * 8 * 3 + 2 * 4 * 3, 2 * (12 * 3 + 40) + 2 * (6 * 3 + 20) + 60 + 40 + 2 * 80 + 60),
    # terrain: one trilinear lookup of the stacked sand/grass/rock (9 channels), derivatives,
    # four smoothsteps, layer lerps and the lighting
    "terrain": (8 * 9, 12 * 9 + 40 + 60 + 4 * 8 + 30 + 25),
    "column": (8 * 3, 12 * 3 + 40 + 60 + 25),
    "textured": (8 * 3, 12 * 3 + 40 + 60 + 25),
    # sky: one bilinear lookup of the clouds (1 channel), normalization, three smoothsteps, lerps
    "sky": (4 * 1, 6 + 20 + 15 + 3 * 8 + 20),
    # rasterizer, per pixel written: edge steps, float64 weights, depth, perspective weights
    "raster": (0, 40),
}
BYTES_PER_TEXEL_CHANNEL = 4  # float32 texels


@njit(cache=True, parallel=True)
def _horner(a, out, reps):
    k = np.float32(0.999)
    for r in prange(reps):
        for i in range(a.shape[0]):
            x = a[i]
            p = x * k + k  # eight multiply-adds, 16 flops per element loaded
            p = p * x + k
            p = p * x + k
            p = p * x + k
            p = p * x + k
            p = p * x + k
            p = p * x + k
            p = p * x + k
            out[r, i] = p


FLOPS_PER_ELEMENT = 16


def flops_rate() -> float:
    """float32 operations per second of a Horner polynomial over L1-resident rows, all cores
    (numba without fastmath, as softpond's kernels: LLVM vectorizes it across elements)."""
    n, reps = 2048, 4096
    a = np.random.default_rng(0).random(n, dtype=np.float32)
    out = np.empty((reps, n), np.float32)
    _horner(a, out, 8)  # compile
    times = []
    for _ in range(5):
        t0 = time.perf_counter()
        _horner(a, out, reps)
        times.append(time.perf_counter() - t0)
    return FLOPS_PER_ELEMENT * n * reps / min(times)


def bandwidth() -> float:
    """Bytes per second moved by a 256 MiB copy (read + write)."""
    src = np.ones(1 << 26, np.float32)
    dst = np.empty_like(src)
    np.copyto(dst, src)
    times = []
    for _ in range(5):
        t0 = time.perf_counter()
        np.copyto(dst, src)
        times.append(time.perf_counter() - t0)
    return 2.0 * src.nbytes / min(times)


def frame_counts(size: int) -> dict:
    scene = default_scene()
    render(scene, size=(size, size), stages=None)
    ms = []
    for _ in range(7):
        t0 = time.perf_counter()
        frame = render(scene, size=(size, size), stages=None)
        ms.append((time.perf_counter() - t0) * 1e3)
    pixels = {k: 0 for k in COSTS}
    written = 0
    created = 0
    for p in frame.passes.values():
        written += p.stats.pixels_written
        created += sum(a.nbytes for a in (p.vis.tri_id, p.vis.bary, p.vis.depth))
        if p.color is not None:
            created += p.color.nbytes
        for mesh in scene.meshes:
            if mesh.name in p.offsets and mesh.material in pixels:
                pixels[mesh.material] += p.pixels(mesh.name).size
    pixels["raster"] = written
    created += frame.final.nbytes * 3  # the main pass's colour, the water's and the final colour
    return {"ms": statistics.median(ms), "pixels": pixels, "bytes_created": created}


def budget(size: int) -> dict:
    counts = frame_counts(size)
    taps = sum(counts["pixels"][k] * COSTS[k][0] for k in COSTS)
    flops = sum(counts["pixels"][k] * COSTS[k][1] for k in COSTS)
    bw, fr = bandwidth(), flops_rate()
    # buffers are written once and read about once more; texels mostly come from cache, so the
    # texel bytes bound the traffic from above
    traffic = 2 * counts["bytes_created"] + taps * BYTES_PER_TEXEL_CHANNEL
    return {**counts, "taps": taps, "flops": flops, "bandwidth": bw, "flops_rate": fr,
            "ms_memory": traffic / bw * 1e3, "ms_arith": flops / fr * 1e3, "traffic": traffic}


def markdown(r: dict, size: int) -> str:
    px = ", ".join(f"{k} {v:,}" for k, v in r["pixels"].items())
    return "\n".join([
        f"The default frame at {size}² (compiled path, {os.cpu_count()} cores): measured "
        f"{r['ms']:.1f} ms (median of 7).",
        "",
        f"- Pixels shaded or written, by kind: {px}; texel channel reads {r['taps']:,}; floating-point "
        f"operations about {r['flops'] / 1e6:.0f} M (the kernels' per-pixel counts in `scripts/frame_budget.py`).",
        f"- Memory: the frame creates {r['bytes_created'] / 2**20:.1f} MiB of buffers; written and read once more, "
        f"plus every texel read from memory, {r['traffic'] / 2**20:.1f} MiB at the measured "
        f"{r['bandwidth'] / 1e9:.1f} GB/s copy bandwidth: **{r['ms_memory']:.1f} ms**.",
        f"- Arithmetic: at the measured {r['flops_rate'] / 1e9:.1f} GFLOP/s of float32 arithmetic (a vectorized "
        f"polynomial loop in numba, all cores): "
        f"**{r['ms_arith']:.1f} ms**.",
        f"- The frame takes {r['ms'] / max(r['ms_memory'], r['ms_arith']):.0f}x the larger of the two: it is bound "
        "by neither, but by the latency of scalar, branchy per-pixel code (gathers, dependent chains, one pixel at a "
        "time), which SIMD across pixels would address.",
        "",
        "Rerun: `python scripts/frame_budget.py --write-doc docs/performance.md`.",
    ])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=512)
    ap.add_argument("--write-doc", metavar="MD", help="write the estimate into this page's generated section")
    args = ap.parse_args()
    text = markdown(budget(args.size), args.size)
    print(text)
    if args.write_doc:
        from softpond.tools.docpage import replace_section

        replace_section(Path(args.write_doc), "frame_budget",
                        "### How far from the machine's limits (`scripts/frame_budget.py`)\n\n" + text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
