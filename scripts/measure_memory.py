#!/usr/bin/env python
"""Peak memory of a render per pixel, measured: what ``scene.config``'s buffer budget is set from.

    python scripts/measure_memory.py [--sizes 512 1024] [--json OUT.json]

Each measurement is its own process (``softpond render`` through ``cli.main``): it first renders
a 32 x 32 frame with the same settings (numba's compiled code, the scene's caches and NumPy's
import are then resident), resets the process's peak resident set (Linux ``/proc/self/clear_refs``;
a compilation's peak would otherwise hide the render's), renders the measured frame and reads
the peak (``VmHWM``). The growth between two sizes, divided by the growth in
pixels, is the memory one more pixel costs; fixed costs cancel. Configurations:

- ``plain``: ``softpond render -o OUT.png`` (maps at the output size);
- ``stages``: the same with ``--stages DIR`` (every stage kept, previewed and written);
- ``small maps``: maps fixed at 16 x 16, so the growth is the main pass alone;
- ``supersample 2``: the main pass at 2x2 samples per output pixel (maps at the output size).

From ``plain`` and ``small maps``: the bytes per main-pass pixel and per map pixel, which the
budget (``BYTES_PER_MAIN_PIXEL``, ``BYTES_PER_MAP_PIXEL``, ``BYTES_PER_STAGES_PIXEL`` in
scene/config.py) must cover with a margin; the script prints both and whether they do.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

CHILD = r"""
import json, sys, tempfile
from pathlib import Path
from softpond.cli import main
size, scene, stages = int(sys.argv[1]), sys.argv[2], sys.argv[3] == "1"
tmp = Path(tempfile.mkdtemp())
def run(n):
    argv = ["render", "-q", "--size", f"{n}x{n}", "-o", str(tmp / f"o{n}.png")] + ([scene] if scene else [])
    if stages:
        argv += ["--stages", str(tmp / f"s{n}")]
    assert main(argv) == 0
def peak():
    for line in open("/proc/self/status"):
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) * 1024
run(32)
# Reset the peak resident set (Linux: write 5 to clear_refs), so that the peak measured next is
# the render's own, not that of the warm-up's compilation (numba's LLVM can need more).
with open("/proc/self/clear_refs", "w") as f:
    f.write("5")
before = peak()
run(size)
print(json.dumps({"before": before, "after": peak()}))
"""

CONFIGS = {
    "plain": ("", False, 1, True),
    "stages": ("", True, 1, True),
    "small maps": ("[render]\nmap_size = [16, 16]\n", False, 1, False),
    "supersample 2": ("[render]\nsupersample = 2\n", False, 2, True),
}


def peak(size: int, scene_text: str, stages: bool) -> int:
    with tempfile.TemporaryDirectory() as d:
        scene = ""
        if scene_text:
            scene = str(Path(d) / "scene.toml")
            Path(scene).write_text(scene_text)
        p = subprocess.run([sys.executable, "-c", CHILD, str(size), scene, "1" if stages else "0"],
                           capture_output=True, text=True, check=True)
        return json.loads(p.stdout.strip().splitlines()[-1])["after"]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs=2, default=(512, 1024), help="two square output sizes")
    ap.add_argument("--json", help="write the measurements here")
    args = ap.parse_args(argv)
    from softpond.scene import validate as config

    a, b = args.sizes
    rows = {}
    for name, (scene_text, stages, ss, maps_follow) in CONFIGS.items():
        pa, pb = peak(a, scene_text, stages), peak(b, scene_text, stages)
        main_px = (b * b - a * a) * ss * ss
        map_px = 2 * (b * b - a * a) if maps_follow else 0
        rows[name] = {"peak_a": pa, "peak_b": pb, "main_px": main_px, "map_px": map_px,
                      "bytes_per_pixel": (pb - pa) / (main_px + map_px)}
        print(f"{name:14s} peak {pa / 2**20:7.1f} MiB at {a}², {pb / 2**20:7.1f} MiB at {b}²: "
              f"{rows[name]['bytes_per_pixel']:6.1f} bytes per pixel (main + 2 maps)", flush=True)
    per_main = (rows["small maps"]["peak_b"] - rows["small maps"]["peak_a"]) / rows["small maps"]["main_px"]
    per_map = ((rows["plain"]["peak_b"] - rows["plain"]["peak_a"]) - per_main * rows["plain"]["main_px"]) / rows["plain"]["map_px"]
    per_stages = (rows["stages"]["peak_b"] - rows["stages"]["peak_a"] - (rows["plain"]["peak_b"] - rows["plain"]["peak_a"])) / rows["plain"]["main_px"]
    print(f"measured: {per_main:.0f} bytes per main-pass pixel, {per_map:.0f} per map pixel, "
          f"{per_stages:.0f} more per output pixel with --stages")
    budget = (config.BYTES_PER_MAIN_PIXEL, config.BYTES_PER_MAP_PIXEL, config.BYTES_PER_STAGES_PIXEL)
    ok = [budget[0] >= per_main, budget[1] >= per_map, budget[2] >= per_stages]
    ss = rows["supersample 2"]
    predicted = budget[0] * ss["main_px"] + budget[1] * ss["map_px"]
    ok.append(predicted >= ss["peak_b"] - ss["peak_a"])
    print(f"budget: {budget[0]} / {budget[1]} / {budget[2]} bytes; covers the measurement: "
          f"{'yes' if all(ok) else 'NO'} (supersample 2: predicted {predicted / 2**20:.0f} MiB, "
          f"measured {(ss['peak_b'] - ss['peak_a']) / 2**20:.0f} MiB)")
    if args.json:
        Path(args.json).write_text(json.dumps({"rows": rows, "per_main": per_main, "per_map": per_map,
                                               "per_stages": per_stages, "budget": budget}, indent=1))
    return 0 if all(ok) else 1


if __name__ == "__main__":
    sys.exit(main())
