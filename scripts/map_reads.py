#!/usr/bin/env python
"""How much of each map the water reads (issue 27's "map texels drawn only where the water reads
them"): the map pixels that limiting a map to its read tiles would leave undrawn, per view.

For the default view and ``softpond bench``'s skip views, at ``--size``: the map scissor that
softpond draws today (``stats["map_scissor"]``, the rectangle around the water's projected uv
widened by ``ripple_scale`` and a texel); the part of it that a bound with no wave map could
leave out (per map row, the span of the water's projected uv, widened by the ripple bound and
the bilinear footprint: what a mask computed before the water shader, without its wave-map
lookups, could use); and the exact reads (the two bilinear taps per axis at every water
pixel's perturbed coordinate, ``projected_uv + perturbation``), gathered into square tiles of
8, 16 and 32 texels, the least a tile mask could draw. Bilinear maps (the default) only: a
trilinear map's mips read every texel.

    python scripts/map_reads.py [--size 512] [--write-doc docs/performance.md]
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import sys

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "src"))

from softpond.pipeline import render  # noqa: E402
from softpond.scene import default_scene  # noqa: E402
from softpond.tools.bench import SKIP_CAMERAS  # noqa: E402

TILES = (8, 16, 32)


def bound_spans(uv: np.ndarray, ripple, size, scissor) -> int:
    """Map pixels inside ``scissor`` within the per-row spans of the projected ``uv`` (P, 2),
    widened by ``|ripple|`` (|perturbation| <= ripple_scale) and two texels either way."""
    w, h = size
    r = np.abs(np.asarray(ripple, np.float64))
    dx, dy = math.ceil(r[0] * w) + 2, math.ceil(r[1] * h) + 2
    x = np.floor(uv[:, 0].astype(np.float64) * w - 0.5).astype(np.int64)
    y = np.clip(np.floor(uv[:, 1].astype(np.float64) * h - 0.5).astype(np.int64), -1, h)
    lo = np.full(h + 2, np.iinfo(np.int64).max)
    hi = np.full(h + 2, np.iinfo(np.int64).min)
    np.minimum.at(lo, y + 1, x)
    np.maximum.at(hi, y + 1, x)
    x0, y0, x1, y1 = scissor
    total = 0
    for row in range(y0, y1):  # rows whose reads come from pixels within dy rows
        a, b = max(0, row - dy + 1), min(h + 2, row + dy + 2)
        left, right = lo[a:b].min() - dx, hi[a:b].max() + dx + 1
        total += max(0, min(right + 1, x1) - max(left, x0))
    return int(total)


def exact_tiles(coords: np.ndarray, size, tile: int) -> int:
    """Map pixels in the ``tile``-square tiles that hold a bilinear tap of some coordinate."""
    w, h = size
    x = np.floor(coords[:, 0].astype(np.float64) * w - 0.5).astype(np.int64)
    y = np.floor(coords[:, 1].astype(np.float64) * h - 0.5).astype(np.int64)
    marked = np.zeros(((h + tile - 1) // tile, (w + tile - 1) // tile), bool)
    for ox in (0, 1):
        for oy in (0, 1):
            marked[np.clip(y + oy, 0, h - 1) // tile, np.clip(x + ox, 0, w - 1) // tile] = True
    return int(sum(min(tile, w - i * tile) * min(tile, h - j * tile) for j, i in zip(*np.nonzero(marked))))


def measure(size: int) -> list[dict]:
    base = default_scene()
    rows = []
    for view, camera in [("default", base.camera), *SKIP_CAMERAS.items()]:
        scene = dataclasses.replace(base, camera=camera, render=dataclasses.replace(base.render, size=(size, size)))
        frame = render(scene, stages=["projected_uv", "perturbation", "water_mask"])
        if frame.stats["map_scissor"] is None or frame.stats["water_pixels"] == 0:
            rows.append({"view": view, "water_pixels": 0})
            continue
        x0, y0, x1, y1 = frame.stats["map_scissor"]
        on = frame.stages["water_mask"] > 0
        uv = frame.stages["projected_uv"][on]
        reads = uv + frame.stages["perturbation"][on]
        maps = frame.stats["map_size"]
        rows.append({"view": view, "water_pixels": int(on.sum()), "map": maps[0] * maps[1],
                     "scissor": (x1 - x0) * (y1 - y0),
                     "bound": bound_spans(uv, scene.water.ripple_scale, maps, frame.stats["map_scissor"]),
                     "tiles": {t: exact_tiles(reads, maps, t) for t in TILES}})
    return rows


def markdown(rows, size: int) -> str:
    lines = [f"Each map at {size}², bilinear; map pixels drawn, and the share of the scissor each way would draw.", "",
             "| view | water pixels | scissor (drawn today) | bound without the wave maps | "
             + " | ".join(f"exact reads, {t}² tiles" for t in TILES) + " |",
             "| --- | ---: | ---: | ---: | " + " | ".join("---:" for _ in TILES) + " |"]
    for r in rows:
        if not r["water_pixels"]:
            lines.append(f"| {r['view']} | 0 | not drawn | | " + " | ".join("" for _ in TILES) + " |")
            continue
        s = r["scissor"]
        lines.append(f"| {r['view']} | {r['water_pixels']} | {s} ({s / r['map']:.0%} of the map) | "
                     f"{r['bound']} ({r['bound'] / s:.0%}) | "
                     + " | ".join(f"{r['tiles'][t]} ({r['tiles'][t] / s:.0%})" for t in TILES) + " |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--size", type=int, default=512)
    ap.add_argument("--write-doc", metavar="MD", help="write the table into this page's generated section")
    args = ap.parse_args(argv)
    rows = measure(args.size)
    text = markdown(rows, args.size)
    print(text)
    if args.write_doc:
        from softpond.tools.docpage import replace_script_section

        replace_script_section(
            args.write_doc, "map_reads", "## How much of each map the water reads (`scripts/map_reads.py`)",
            "What drawing a map only where the water reads it would leave out. A mask computed before the water "
            "shader, with no wave-map lookup, can only bound the reads by the ripple scale; the exact reads need the "
            "wave normals first, which is the water shader's first half run before the maps.",
            text, "python scripts/map_reads.py --write-doc docs/performance.md")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
