#!/usr/bin/env python
"""The compiled per-pixel path (issue 15) against the NumPy shaders and Mesa llvmpipe.

For each size, in one process and alternating frame by frame (absolute times on shared
machines drift): the default frame with ``shading="numpy"``, with ``shading="compiled"``, and
the same frame through the GL port on llvmpipe (``softpond.tools.glbench``, read-back off), median of
``--repeats`` after a warm-up, per stage. Then the compiled frame at 1 and 2 numba threads
(one subprocess each, ``NUMBA_NUM_THREADS``, softpond's own thread settings), whose stage hashes
must be equal. And the skip views of ``softpond bench`` with skipping on (issue 15's skipping target).

Both conditions of issue 27, in the same run: quiet, then "loaded" (``--busy`` processes,
2 by default, that spin on the same cores; the script starts them itself, each stops by
itself after ``--busy-seconds`` even if this script is killed, and they are ended after each
measurement). ``--busy 0`` measures the quiet condition only.

    python scripts/bench_compiled.py [--sizes 512 1024] [--repeats 7] [--busy 2] [--json]
    python scripts/bench_compiled.py --scaling 1 2 4 8 16 [--sizes 512 1024]   # thread scaling only

Exits 1 when a thread count changed a stage's bits.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "src"))

from softpond.pipeline import apply_overrides, render  # noqa: E402
from thread_load import Busy  # noqa: E402  (this folder's: the busy processes of the loaded condition)
from softpond.scene import default_scene  # noqa: E402

STAGES = (("refraction_map", "refraction map pass"), ("reflection_map", "reflection map pass"),
          ("main", "main pass + water"), ("total", "frame"))


def _stages(frame) -> dict:
    ms = frame.stats["ms_by_step"]
    return {"refraction_map": ms.get("refraction_map", 0.0), "reflection_map": ms.get("reflection_map", 0.0),
            "main": ms["main_raster"] + ms["main_shade"] + ms["water_shader"], "total": ms["total"]}


def compare(size: int, repeats: int) -> dict:
    from softpond.tools.export import write_kit
    from softpond.tools.glbench import load_port

    scene = apply_overrides(default_scene(), size=(size, size))
    rows = {"numpy": [], "compiled": [], "llvmpipe": []}
    port = load_port()
    ctx = port.create_context()
    with tempfile.TemporaryDirectory() as tmp:
        write_kit(scene, 0.0, Path(tmp) / "kit", label="bench")
        gl = port.Renderer(ctx, port.Kit(Path(tmp) / "kit"))
        gl.render(read_back=False)
        for mode in ("numpy", "compiled"):
            render(scene, shading=mode, stages=None)
        for _ in range(repeats):
            for mode in ("numpy", "compiled"):  # a plain render: what final needs
                rows[mode].append(_stages(render(scene, shading=mode, stages=None)))
            t0 = time.perf_counter()
            r = dict(gl.render(read_back=False))
            r = {k: v * 1e3 for k, v in r.items() if k in ("refraction_map", "reflection_map", "main")}
            r["total"] = (time.perf_counter() - t0) * 1e3
            rows["llvmpipe"].append(r)
    med = {m: {k: statistics.median(r[k] for r in rs) for k, _ in STAGES} for m, rs in rows.items()}
    return {"size": size, "repeats": repeats, "renderer": ctx.info.get("GL_RENDERER", "?"), "ms": med}


def skipping(size: int, repeats: int) -> dict:
    """``softpond bench``'s skip views (water off-screen, ~5 %, ~30 %, ~100 %) on the compiled
    path with skipping on, frames alternating view by view; and issue 15's target from them."""
    import dataclasses

    from softpond.tools.bench import SKIP_CAMERAS, skip_target

    base = default_scene()
    scenes = {k: dataclasses.replace(base, camera=c, render=dataclasses.replace(base.render, size=(size, size)))
              for k, c in SKIP_CAMERAS.items()}
    times: dict[str, list[float]] = {k: [] for k in scenes}
    fracs = {}
    for k, sc in scenes.items():  # warm-up
        fracs[k] = render(sc, stages=None).stats["water_pixels"] / (size * size)
    for _ in range(repeats):
        for k, sc in scenes.items():
            t0 = time.perf_counter()
            render(sc, stages=None)
            times[k].append((time.perf_counter() - t0) * 1e3)
    rows = [{"view": k, "water_fraction": round(fracs[k], 3), "ms_skip_on": round(statistics.median(v), 2)}
            for k, v in times.items()]
    return {"size": size, "rows": rows, "target": skip_target(rows)}


_CHILD = """
import json, statistics, sys, time
from softpond.tools import golden
from softpond.pipeline import render
size, repeats = int(sys.argv[1]), int(sys.argv[2])
frame = render(size=(size, size))
ts, cs = [], []
for _ in range(repeats):
    t0, c0 = time.perf_counter(), time.process_time()
    render(size=(size, size), stages=None)
    ts.append(time.perf_counter() - t0); cs.append(time.process_time() - c0)
print(json.dumps({"ms": statistics.median(ts) * 1e3, "cpu_ms": statistics.median(cs) * 1e3,
                  "hashes": {k: golden.stage_hash(v) for k, v in frame.stages.items()}}))
"""


def _thread_run(size: int, repeats: int, n: int, wait: str | None = None) -> dict:
    """The compiled frame in a subprocess with ``n`` numba threads: median ms, CPU ms, stage
    hashes. ``wait``: an ``OMP_WAIT_POLICY`` for the child, which softpond then leaves alone
    (``softpond.threads``); None: softpond's own setting (any inherited OpenMP variable removed)."""
    env = {k: v for k, v in os.environ.items() if k not in ("OMP_WAIT_POLICY", "GOMP_SPINCOUNT")}
    env["NUMBA_NUM_THREADS"] = str(n)
    if wait is not None:
        env["OMP_WAIT_POLICY"] = wait
    res = subprocess.run([sys.executable, "-c", _CHILD, str(size), str(repeats)], env=env, check=True,
                         capture_output=True, text=True).stdout
    return json.loads(res.strip().splitlines()[-1])


def threads(size: int, repeats: int) -> dict:
    """The compiled frame with 1 and 2 numba threads as softpond sets them up (a bounded spin
    at the barriers: ``softpond.threads``), and with 2 threads sleeping there
    (OMP_WAIT_POLICY=PASSIVE; docs/performance.md, "Threads under load")."""
    out = {key: _thread_run(size, repeats, n, wait)
           for key, n, wait in ((1, 1, None), (2, 2, None), ("2_passive", 2, "PASSIVE"))}
    return {"size": size, "ms_1": out[1]["ms"], "ms_2": out[2]["ms"], "ms_2_passive": out["2_passive"]["ms"],
            "cpu_ms_1": out[1]["cpu_ms"], "cpu_ms_2": out[2]["cpu_ms"], "cpu_ms_2_passive": out["2_passive"]["cpu_ms"],
            "speedup": out[1]["ms"] / out[2]["ms"],
            "same_bits": out[1]["hashes"] == out[2]["hashes"] == out["2_passive"]["hashes"]}


def scaling(sizes, repeats: int, counts) -> dict:
    """The compiled frame at each size with each numba thread count (``--scaling``, for a
    machine with more cores than this one): ms, speed-up over 1 thread, and whether every
    stage has the same bits as with 1 thread."""
    rows = []
    for size in sizes:
        runs = {n: _thread_run(size, repeats, n) for n in counts}
        base = runs[counts[0]]
        rows += [{"size": size, "threads": n, "ms": r["ms"], "cpu_ms": r["cpu_ms"], "speedup": base["ms"] / r["ms"],
                  "same_bits": r["hashes"] == base["hashes"]} for n, r in runs.items()]
    return {"cpus": os.cpu_count(), "repeats": repeats, "rows": rows}


def scaling_markdown(result: dict) -> str:
    lines = [f"{result['cpus']} cores; the default frame, a plain render, median of {result['repeats']} after a "
             "warm-up, one process per thread count.", "",
             "| size | numba threads | ms | speed-up | same bits as 1 thread |", "| ---: | ---: | ---: | ---: | --- |"]
    lines += [f"| {r['size']}² | {r['threads']} | {r['ms']:.1f} | {r['speedup']:.2f}x | {r['same_bits']} |"
              for r in result["rows"]]
    return "\n".join(lines)


def _compare_table(compares) -> list[str]:
    lines = ["| size | stage | numpy ms | compiled ms | llvmpipe ms | compiled / llvmpipe | numpy / compiled |",
             "| --- | --- | ---: | ---: | ---: | ---: | ---: |"]
    for c in compares:
        for key, label in STAGES:
            n, f, g = (c["ms"][m][key] for m in ("numpy", "compiled", "llvmpipe"))
            lines.append(f"| {c['size']}² | {label} | {n:.1f} | {f:.1f} | {g:.1f} | {f / g:.2f} | {n / f:.2f} |")
    return lines


def _threads_line(t: dict) -> str:
    nan = float("nan")
    return (f"Compiled frame at {t['size']}², numba threads 1 / 2: {t['ms_1']:.1f} / {t['ms_2']:.1f} ms "
            f"(CPU {t.get('cpu_ms_1', nan):.0f} / {t.get('cpu_ms_2', nan):.0f} ms), speed-up {t['speedup']:.2f}x; "
            f"2 threads sleeping at the barriers (OMP_WAIT_POLICY=PASSIVE): {t.get('ms_2_passive', nan):.1f} ms "
            f"(CPU {t.get('cpu_ms_2_passive', nan):.0f} ms); same stage bits: {t['same_bits']}.")


def markdown(result: dict) -> str:
    lines = ["Quiet:", ""] + _compare_table(result["compare"])
    sk = result.get("skip")
    if sk:
        lines += ["", f"Skipping on, compiled, {sk['size']}² (`softpond bench`'s views): "
                  + ", ".join(f"{r['view']} ({r['water_fraction']:.1%} water) {r['ms_skip_on']:.1f} ms" for r in sk["rows"])
                  + "."]
        tg = sk["target"]
        if tg:
            lines += [f"Issue 15's target, ~5 % <= off-screen + 25 % of (~100 % - off-screen): {tg['ms_5']:.1f} ms "
                      f"against {tg['bound_ms']:.1f} ms, {'met' if tg['met'] else 'not met'}."]
    lines += ["", _threads_line(result["threads"])]
    loaded = result.get("loaded")
    if loaded:
        lines += ["", f"Loaded ({loaded['busy']} busy processes on the same cores, started by the script):", ""]
        lines += _compare_table(loaded["compare"])
        lines += ["", _threads_line(loaded["threads"])]
    return "\n".join(lines)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[512, 1024])
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--write-doc", metavar="MD", help="write the tables into this page's generated section")
    ap.add_argument("--scaling", type=int, nargs="+", metavar="N",
                    help="only the thread scaling: the frame at each of --sizes with these numba thread counts "
                         "(the first is the baseline), e.g. --scaling 1 2 4 8 16 on a larger CPU")
    ap.add_argument("--busy", type=int, default=2, help="busy processes in the loaded condition (0: quiet only)")
    ap.add_argument("--busy-seconds", type=float, default=900.0, help="each busy process stops by itself after this")
    args = ap.parse_args()
    if args.scaling:
        result = scaling(args.sizes, args.repeats, args.scaling)
        print(json.dumps(result, indent=1) if args.json else scaling_markdown(result))
        return 0 if all(r["same_bits"] for r in result["rows"]) else 1
    result = {"compare": [compare(s, args.repeats) for s in args.sizes], "skip": skipping(args.sizes[0], args.repeats),
              "threads": threads(args.sizes[0], args.repeats), "cpus": os.cpu_count()}
    if args.busy > 0:
        with Busy(args.busy, args.busy_seconds):
            result["loaded"] = {"busy": args.busy, "compare": [compare(s, args.repeats) for s in args.sizes],
                                "threads": threads(args.sizes[0], args.repeats)}
    text = markdown(result)
    print(json.dumps(result, indent=1) if args.json else text)
    if args.write_doc:
        write_doc(Path(args.write_doc), result, text)
    same = result["threads"]["same_bits"] and (args.busy == 0 or result["loaded"]["threads"]["same_bits"])
    return 0 if same else 1


def write_doc(path: Path, result: dict, table: str) -> None:
    """Replace the page's ``bench_compiled`` section with this run's tables."""
    import platform

    import numba
    import numpy as np

    from softpond.tools.docpage import replace_section

    replace_section(path, "bench_compiled", "\n".join([
        "## The compiled path against the NumPy shaders and llvmpipe (`scripts/bench_compiled.py`)",
        "",
        f"Machine: {result['cpus']} cores, numba threads {numba.config.NUMBA_NUM_THREADS}; Python "
        f"{platform.python_version()}, numpy {np.__version__}, numba {numba.__version__}; "
        f"{result['compare'][0]['renderer']}. Default frame, a plain render (`stages=None`), median of "
        f"{result['compare'][0]['repeats']} alternating runs after a warm-up, all three in one process; "
        "quiet, then beside busy processes that the script starts (issue 27's loaded condition).",
        "",
        table,
        "",
        "Rerun: `python scripts/bench_compiled.py --write-doc docs/performance.md`.",
    ]))


if __name__ == "__main__":
    raise SystemExit(main())
