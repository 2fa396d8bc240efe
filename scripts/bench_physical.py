#!/usr/bin/env python
"""The physical water reference's run time (issue 18, docs/physics.md, "Run time").

In one process: a warm-up frame (numba's compile or cache load, timed apart), then for each
size the default frame through ``softpond.physical.render_physical``, median of ``--repeats``;
beside it the technique's own frame (``softpond.render``, which ``render_physical`` renders
first) and the physical part alone (rays + shading of the hits). The scaling exponent is the
least-squares slope of log time against log pixels (1 = linear).

    python scripts/bench_physical.py [--sizes 128 256 512 1024] [--repeats 3] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "src"))

from softpond.tools.bench import fit_exponent  # noqa: E402
from softpond.physical import render_physical  # noqa: E402
from softpond.scene import default_scene  # noqa: E402

TARGET_S = 10.0  # the budget for the 512² physical frame


def measure(sizes, repeats: int) -> dict:
    scene = default_scene()
    t0 = time.perf_counter()
    render_physical(scene, 0.0, size=(64, 64))
    warm = time.perf_counter() - t0
    rows = []
    for n in sizes:
        total, tech, phys = [], [], []
        for _ in range(repeats):
            t0 = time.perf_counter()
            f = render_physical(scene, 0.0, size=(n, n))
            total.append(time.perf_counter() - t0)
            tech.append(f.technique.stats["ms"]["total"] / 1e3)
            ms = f.stats["physical"]["ms"]
            phys.append((ms["trace"] + ms["shade"]) / 1e3)
        rows.append({"size": n, "pixels": n * n, "water_pixels": f.stats["physical"]["water_pixels"],
                     "physical_frame_s": statistics.median(total), "technique_s": statistics.median(tech),
                     "rays_and_shading_s": statistics.median(phys)})
    px = [r["pixels"] for r in rows]
    out = {"first_frame_s": warm, "cpu_count": os.cpu_count(), "rows": rows}
    if len(rows) >= 2:
        out["exponent_frame"] = fit_exponent(px, [r["physical_frame_s"] for r in rows])
        out["exponent_rays"] = fit_exponent(px, [r["rays_and_shading_s"] for r in rows])
    at512 = [r for r in rows if r["size"] == 512]
    if at512:
        out["512_under_target"] = at512[0]["physical_frame_s"] < TARGET_S
    return out


def markdown(res: dict) -> str:
    lines = ["| size | water pixels | physical frame s | technique s | rays + shading s |", "| --- | --- | --- | --- | --- |"]
    for r in res["rows"]:
        lines.append(f"| {r['size']}² | {r['water_pixels']} | {r['physical_frame_s']:.2f} | {r['technique_s']:.2f} | "
                     f"{r['rays_and_shading_s']:.2f} |")
    if "exponent_frame" in res:
        lines.append("")
        lines.append(f"Scaling exponent in pixels: {res['exponent_frame']:.2f} (frame), {res['exponent_rays']:.2f} "
                     f"(rays + shading); first frame (compile or cache load) {res['first_frame_s']:.1f} s; "
                     f"{res['cpu_count']} cores.")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[128, 256, 512, 1024])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", action="store_true", help="print the JSON object instead of the table")
    args = ap.parse_args(argv)
    if any(s < 16 or s > 4096 for s in args.sizes):
        ap.error("--sizes: each size must be in 16..4096")
    if args.repeats < 1:
        ap.error("--repeats: must be at least 1")
    res = measure(args.sizes, args.repeats)
    print(json.dumps(res, indent=1) if args.json else markdown(res))
    return 0 if res.get("512_under_target", True) else 1


if __name__ == "__main__":
    sys.exit(main())
