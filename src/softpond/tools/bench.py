"""``softpond bench``: run time against error, what skipping saves, scaling, and llvmpipe.

What it measures (all on one frame of the default scene, in one process, so the comparisons
are side by side; times are medians of ``repeats`` runs after a warm-up run, and numba's
compile or cache load is timed apart as ``first_frame_s``):

- **quality sweep**: map resolution (1/8 to 2x the output), map filter (nearest, bilinear,
  trilinear over the maps' mips), supersampling (1 to 4 per axis), terrain mesh resolution,
  float32 or float64 shading, the texture LOD bias; each configuration's time and its error
  against the reference,
  the highest setting of the same frame (maps 2x, 4x4 supersampling, float64): RMSE, max abs,
  PSNR, and FLIP mean where ``flip-evaluator`` is installed. The Pareto front (no other
  configuration both faster and more accurate) is marked.
- **skip savings**: frames with the water off-screen and filling about 5 %, 30 % and 100 % of
  the view, each timed with skipping on and off, frames alternating (the images are
  identical; tests check it).
- **scaling**: time against output resolution and against terrain triangle count, with the
  exponent of a least-squares fit of log time on log size.
- **llvmpipe**: the same frame through the reference GL port (``ports/gl``) on Mesa llvmpipe,
  per stage and for the whole frame (when moderngl and the port are available).

Outputs in ``--out DIR``: ``bench.json``, ``quality.csv``, ``bench.md`` (tables) and, with
matplotlib installed, ``pareto.png``. ``--json`` prints the JSON object; ``--write-doc MD``
writes the tables into that page's generated section (docs/performance.md).
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import math
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np

from ..image import atomic_write_bytes
from ..scene import default_scene
from ..scene.model import Camera


def _cpu_name() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


class Progress:
    """The sweep's progress bar: tqdm on stderr, silent when stderr is not a terminal or
    ``enabled`` is false (``--json``, ``-q``)."""

    def __init__(self, total: int, enabled: bool):
        from tqdm import tqdm

        self.bar = tqdm(total=total, desc="bench", unit="step", file=sys.stderr, leave=False,
                        disable=not enabled or not sys.stderr.isatty())

    def step(self, label: str) -> None:
        self.bar.set_postfix_str(label[:40], refresh=False)
        self.bar.update(1)

    def close(self) -> None:
        self.bar.close()


def _time_frames(scene, repeats: int, **overrides) -> tuple[float, object]:
    """Median ms of ``repeats`` frames after a warm-up, and the last frame. A plain render
    (``stages=None``, what ``final`` needs) unless ``overrides`` ask for stages: the sweep
    reads only ``final`` and the stats, and timing stage copies nobody reads would inflate it."""
    from ..pipeline import render

    overrides.setdefault("stages", None)
    frame = render(scene, **overrides)  # warm-up
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        frame = render(scene, **overrides)
        times.append(time.perf_counter() - t0)
    return statistics.median(times) * 1e3, frame


def _time_alternating(scene, repeats: int, *variants: dict) -> list[tuple[float, object]]:
    """``_time_frames`` of several override sets, their frames interleaved (a, b, a, b, ...):
    on a shared machine the load drifts over seconds, and timing one variant after the other
    would hand that drift to the comparison."""
    from ..pipeline import render

    variants = tuple({"stages": None, **v} for v in variants)  # plain renders, as _time_frames
    frames = [render(scene, **v) for v in variants]  # warm-up
    times: list[list[float]] = [[] for _ in variants]
    for _ in range(repeats):
        for k, v in enumerate(variants):
            t0 = time.perf_counter()
            frames[k] = render(scene, **v)
            times[k].append(time.perf_counter() - t0)
    return [(statistics.median(t) * 1e3, f) for t, f in zip(times, frames)]


FLIP_MISSING = "FLIP is not installed (pip install 'softpond[flip]'), so its columns show -"


def flip_missing() -> str | None:
    """``FLIP_MISSING`` when this Python cannot import ``flip-evaluator`` (the optional extra),
    else None: the report then says why its FLIP values are "-" rather than leaving a reader
    to guess."""
    try:
        import flip_evaluator  # noqa: F401
    except ImportError:
        return FLIP_MISSING
    return None


def _errors(ref: np.ndarray, img: np.ndarray) -> dict:
    """RMSE, max abs, PSNR and FLIP mean (None without ``flip-evaluator``, ``flip_missing``)."""
    d = img.astype(np.float64) - ref.astype(np.float64)
    mse = float(np.mean(d * d))
    out = {
        "rmse": math.sqrt(mse),
        "max_abs": float(np.max(np.abs(d))),
        "psnr": float("inf") if mse == 0 else 10.0 * math.log10(1.0 / mse),
        "flip_mean": None,
    }
    if flip_missing() is None:
        import flip_evaluator as flip

        _, mean, _ = flip.evaluate(np.ascontiguousarray(ref, np.float32), np.ascontiguousarray(img, np.float32), "LDR")
        out["flip_mean"] = float(mean)
    return out


def resampled_heights(n: int) -> np.ndarray:
    """The default terrain's height field resampled to n x n vertices (bilinear)."""
    from ..scene.terrain import TERRAIN_EXTENT, height_at, procedural_heights

    x0, z0, x1, z1 = TERRAIN_EXTENT
    xs = np.linspace(x0, x1, n)
    zs = np.linspace(z0, z1, n)
    gx, gz = np.meshgrid(xs, zs)
    return height_at(procedural_heights(), TERRAIN_EXTENT, gx, gz).astype(np.float32)


def quality_configs(quick: bool, size: int) -> list[dict]:
    """One-knob-at-a-time variations of the base setting, plus a few combinations."""
    base = {"map_scale": 1.0, "map_filter": "bilinear", "supersample": 1, "terrain": 129, "precision": "float32",
            "lod_bias": 0.0}
    scales = [0.125, 0.25, 0.5, 1.0, 2.0] if not quick else [0.125, 0.5, 1.0, 2.0]
    out = [dict(base, map_scale=s) for s in scales]
    out += [dict(base, map_filter=f) for f in ("nearest", "trilinear")]
    out += [dict(base, supersample=s) for s in ((2, 3, 4) if not quick else (2, 3))]
    out += [dict(base, terrain=t) for t in ((65, 257, 513) if not quick else (65, 257))]
    out += [dict(base, precision="float64")]
    out += [dict(base, map_scale=0.5, supersample=2), dict(base, map_scale=2.0, supersample=2)]
    # A negative texture LOD bias: the isotropic LOD (the longer footprint axis) blurs the wave
    # normals of the obliquely seen pond more than the 4x4 reference's samples average them.
    out += [dict(base, lod_bias=-1.0), dict(base, supersample=2, lod_bias=-1.0)]
    out += [] if quick else [dict(base, supersample=2, lod_bias=-0.5)]
    seen, uniq = set(), []
    for c in out:
        key = tuple(sorted(c.items()))
        if key not in seen:
            seen.add(key)
            uniq.append(c)
    return uniq


REFERENCE = {"map_scale": 2.0, "map_filter": "bilinear", "supersample": 4, "terrain": 129, "precision": "float64",
             "lod_bias": 0.0}


def _scene_for(cfg: dict, size: int):
    terrain = None if cfg["terrain"] == 129 else resampled_heights(cfg["terrain"])
    scene = default_scene(terrain_heights=terrain)
    m = max(1, int(round(size * cfg["map_scale"])))
    render = dataclasses.replace(scene.render, size=(size, size), map_size=(m, m), map_filter=cfg["map_filter"],
                                 supersample=cfg["supersample"], precision=cfg["precision"],
                                 lod_bias=cfg.get("lod_bias", 0.0))
    return dataclasses.replace(scene, render=render)


def pareto_front(rows: list[dict], key: str = "rmse") -> None:
    """Mark rows (in place) that no other row beats in both time and error."""
    for r in rows:
        r["pareto"] = not any(
            (o["ms"] <= r["ms"] and o[key] <= r[key]) and (o["ms"] < r["ms"] or o[key] < r[key]) for o in rows
        )


# Cameras for the skip measurements: the water off-screen, and filling ~5 %, ~30 %, ~100 %.
SKIP_CAMERAS = {
    "off-screen": Camera(eye=(0.0, 30.0, 0.0), target=(0.0, 200.0, 1.0)),
    "~5%": Camera(eye=(-46.0, 21.0, -52.0), target=(8.0, 36.0, 10.0)),
    "~30%": Camera(eye=(-46.0, 21.0, -52.0), target=(8.0, 19.0, 10.0)),
    "~100%": Camera(eye=(0.0, 40.0, -1.0), target=(0.0, 0.0, 0.0)),
}


def fit_exponent(xs, ys) -> float:
    """Slope of log(y) against log(x) by least squares (a report number, not a golden)."""
    lx = np.log(np.asarray(xs, dtype=np.float64))
    ly = np.log(np.asarray(ys, dtype=np.float64))
    lx -= lx.mean()
    return float((lx * (ly - ly.mean())).sum() / (lx * lx).sum())


def cli_times() -> dict:
    """Wall time of a whole ``softpond render`` process at 512²: cold (an empty numba cache, so
    every kernel compiles) and warm (the cache that run filled)."""
    import subprocess
    import tempfile

    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        src = str(Path(__file__).resolve().parents[2])  # this softpond, installed or not
        env = dict(os.environ, NUMBA_CACHE_DIR=tmp, PYTHONPATH=os.pathsep.join(filter(None, [src, os.environ.get("PYTHONPATH")])))
        cmd = [sys.executable, "-m", "softpond.cli", "render", "-q", "-o", os.path.join(tmp, "pond.png")]
        for label in ("cold_s", "warm_s"):
            t0 = time.perf_counter()
            subprocess.run(cmd, env=env, check=True, capture_output=True)
            out[label] = round(time.perf_counter() - t0, 2)
    return out


# output size and timed frames per configuration: (full sweep, --quick)
SIZES = (512, 256)
REPEATS = (7, 3)


def run(quick: bool = False, repeats: int | None = None, progress: bool = True, llvmpipe: bool = True) -> dict:
    from ..pipeline import render

    size = SIZES[quick]
    repeats = repeats or REPEATS[quick]
    configs = quality_configs(quick, size)
    res_sizes = [256, 512, 1024] if quick else [256, 512, 1024, 2048]
    terrains = [65, 129, 257] if quick else [65, 129, 257, 513]
    steps = 2 + len(configs) + len(SKIP_CAMERAS) + len(res_sizes) + len(terrains) + (1 if llvmpipe else 0)
    bar = Progress(steps, progress)

    t0 = time.perf_counter()
    render(size=(64, 64))
    first_frame_s = time.perf_counter() - t0
    ref_ms, ref_frame = _time_frames(_scene_for(REFERENCE, size), 1 if quick else 3)
    ref = ref_frame.final
    bar.step("reference")

    rows = []
    for cfg in configs:
        ms, frame = _time_frames(_scene_for(cfg, size), repeats)
        rows.append({**cfg, "ms": round(ms, 2), **_errors(ref, frame.final)})
        bar.step(f"quality {cfg}")
    pareto_front(rows)

    skip = []
    base = default_scene()
    for label, cam in SKIP_CAMERAS.items():
        scene = dataclasses.replace(base, camera=cam, render=dataclasses.replace(base.render, size=(size, size)))
        (on, frame), (off, _) = _time_alternating(scene, repeats, {"skip": True}, {"skip": False})
        frac = frame.stats["water_pixels"] / (size * size)
        skip.append({"view": label, "water_fraction": round(frac, 3), "ms_skip_on": round(on, 2), "ms_skip_off": round(off, 2),
                     "shading": scene.render.shading})
        bar.step(f"skip {label}")

    by_res = []
    for s in res_sizes:
        ms, _ = _time_frames(base, max(1, repeats // 2) if s >= 1024 else repeats, size=(s, s))
        by_res.append({"size": s, "pixels": s * s, "ms": round(ms, 2)})
        bar.step(f"resolution {s}")
    by_tris = []
    for n in terrains:
        scene = _scene_for(dict(REFERENCE, supersample=1, precision="float32", map_scale=1.0, terrain=n), size)
        ms, _ = _time_frames(scene, repeats)
        by_tris.append({"terrain": n, "triangles": 2 * (n - 1) ** 2, "ms": round(ms, 2)})
        bar.step(f"terrain {n}")

    process = cli_times()
    bar.step("softpond render process")

    llvm = None
    if llvmpipe:  # the default frame at the sweep's size and at twice it (512² and 1024²)
        llvm = [llvmpipe_comparison(base, s, repeats) for s in ((size,) if quick else (size, 2 * size))]
        bar.step("llvmpipe")
    bar.close()

    import numba

    full = next(r for r in rows if r["map_scale"] == 1.0 and r["supersample"] == 1 and r["terrain"] == 129
                and r["map_filter"] == "bilinear" and r["precision"] == "float32" and r["lod_bias"] == 0.0)
    result = {
        "machine": {"cpu": _cpu_name(), "cores": os.cpu_count(), "numba_threads": numba.get_num_threads(),
                    "python": platform.python_version(), "numpy": np.__version__, "numba": numba.__version__},
        "quick": quick, "size": size, "repeats": repeats, "first_frame_s": round(first_frame_s, 2),
        "reference": {**REFERENCE, "ms": round(ref_ms, 2)},
        "quality": rows,
        "pareto": [r for r in rows if r["pareto"]],
        "skip": skip,
        "skip_target": skip_target(skip),
        "scaling": {
            "by_resolution": by_res, "by_triangles": by_tris,
            "pixels_exponent": round(fit_exponent([r["pixels"] for r in by_res], [r["ms"] for r in by_res]), 3),
            "triangles_exponent": round(fit_exponent([r["triangles"] for r in by_tris], [r["ms"] for r in by_tris]), 3),
        },
        "default_frame_ms": full["ms"],
        "render_process": process,
        "llvmpipe": llvm,
        "frame_ratio_vs_llvmpipe": None if not llvm else llvm[0].get("frame_ratio"),
        "flip_missing": flip_missing(),
    }
    result["physics"] = physics_error(size, full)  # the technique's own error against physics
    return result


def skip_target(skip: list[dict]) -> dict | None:
    """The skipping target (docs/performance.md) from the skip rows: the ~5 % frame (skip on) should cost at
    most the off-screen frame plus 25 % of (the ~100 % frame - the off-screen frame), i.e. the
    map passes' cost follows the water on screen. None when a row is missing."""
    by = {r["view"]: r["ms_skip_on"] for r in skip}
    if not all(k in by for k in ("off-screen", "~5%", "~100%")):
        return None
    bound = by["off-screen"] + 0.25 * (by["~100%"] - by["off-screen"])
    return {"ms_5": by["~5%"], "bound_ms": round(bound, 2), "met": by["~5%"] <= bound}


def physics_error(size: int, default_row: dict | None = None) -> dict:
    """The technique's own error (default settings) against the physical reference of the same
    frame (``softpond.physical``, docs/physics.md), whole and with each approximation replaced
    alone, beside the default settings' error against the high-quality reference (``default_row``),
    so a user sees which error dominates."""
    from ..physical import COMPONENTS, render_physical

    scene = default_scene()
    t0 = time.perf_counter()
    phys = render_physical(scene, 0.0, size=(size, size))
    ms = (time.perf_counter() - t0) * 1e3
    out = {"size": size, "physical_frame_ms": round(ms, 2), **_errors(phys.final, phys.technique.final),
           "components": {}}
    for c in COMPONENTS:
        part = render_physical(scene, 0.0, size=(size, size), components=(c,))
        out["components"][c] = _errors(phys.final, part.final).get("flip_mean")
    if default_row is not None:
        out["settings_vs_reference"] = {k: default_row.get(k) for k in ("rmse", "flip_mean")}
    return out


def _flip_note(result: dict, values) -> list[str]:
    """The line that says why FLIP values are "-": FLIP is not installed (the run's
    ``flip_missing``, or this Python's for an older bench.json without it); no line when
    every value is there."""
    if all(v is not None for v in values):
        return []
    return ["", (result.get("flip_missing") or flip_missing() or "FLIP values missing") + "."]


def _physics_markdown(ph: dict | None, result: dict | None = None) -> list[str]:
    """The physics section of the report (``result``: the whole run, for why FLIP is missing)."""
    result = result or {}
    if not ph:
        return []
    f = lambda x: "-" if x is None else f"{x:.4f}"  # noqa: E731
    sv = ph.get("settings_vs_reference") or {}
    comps = ph["components"]
    remains = ("What remains (FLIP against the physical frame) when one approximation alone is replaced by physics, "
               "the others as the technique has them; the lower, the more of the error that one carries: "
               + ", ".join(f"{k} {f(v)}" for k, v in comps.items()) + ".")
    if all(v is None for v in comps.values()):
        remains = ("What remains when one approximation alone is replaced by physics is measured in FLIP: "
                   + (result.get("flip_missing") or flip_missing() or "FLIP values missing") + ".")
    return ["", f"### The technique against physics, {ph['size']}²", "",
            "The default frame against its physical reference (`softpond render --physical`, docs/physics.md; "
            f"{ph['physical_frame_ms']} ms), beside the default settings against the high-quality reference above.", "",
            "| error of the default frame | RMSE | FLIP mean |", "| --- | ---: | ---: |",
            f"| settings: against the high-quality technique | {f(sv.get('rmse'))} | {f(sv.get('flip_mean'))} |",
            f"| technique: against the physical reference | {f(ph['rmse'])} | {f(ph['flip_mean'])} |", "",
            remains]


def llvmpipe_comparison(scene, size: int, repeats: int) -> dict:
    """The same frame through ports/gl on llvmpipe, per stage ({"error": ...} when unavailable)."""
    try:
        from .glbench import compare_frame
    except ImportError as e:
        return {"error": f"GL comparison unavailable: {e}", "size": size}
    try:
        return compare_frame(scene, size, repeats)
    except Exception as e:  # no EGL / moderngl on this machine: report, don't fail the sweep
        return {"error": f"{type(e).__name__}: {e}", "size": size}


def markdown(result: dict) -> str:
    m = result["machine"]
    lines = [
        f"## Frame benchmark (`softpond bench{' --quick' if result['quick'] else ''}`)",
        "",
        f"Machine: {m['cpu']}, {m['cores']} cores (numba threads {m['numba_threads']}); Python {m['python']}, "
        f"numpy {m['numpy']}, numba {m['numba']}. Output {result['size']}², median of {result['repeats']} frames "
        f"after a warm-up; first frame in a fresh process (numba cache load or compile): {result['first_frame_s']} s.",
        "",
        f"Reference: maps 2x, 4x4 supersampling, float64 shading: {result['reference']['ms']} ms.",
        "",
        "### Run time against error (* = Pareto front)",
        "",
        "| maps | filter | supersample | terrain | precision | LOD bias | ms | RMSE | max abs | PSNR dB | FLIP mean |",
        "| ---: | --- | ---: | ---: | --- | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for r in sorted(result["quality"], key=lambda r: r["ms"]):
        flip = "-" if r.get("flip_mean") is None else f"{r['flip_mean']:.4f}"
        star = " *" if r["pareto"] else ""
        lines.append(f"| {r['map_scale']}x | {r['map_filter']} | {r['supersample']} | {r['terrain']}² | {r['precision']} | "
                     f"{r.get('lod_bias', 0.0):g} | {r['ms']}{star} | {r['rmse']:.4f} | {r['max_abs']:.3f} | {r['psnr']:.1f} | {flip} |")
    lines += _flip_note(result, [r.get("flip_mean") for r in result["quality"]])
    lines += ["", "### What skipping saves", "", "| view | water share | skip on ms | skip off ms | on/off |",
              "| --- | ---: | ---: | ---: | ---: |"]
    for s in result["skip"]:
        lines.append(f"| {s['view']} | {s['water_fraction']:.1%} | {s['ms_skip_on']} | {s['ms_skip_off']} | "
                     f"{s['ms_skip_on'] / s['ms_skip_off']:.2f} |")
    tgt = result.get("skip_target")
    if tgt:
        lines += ["", f"Skipping target (the map passes' cost follows the water on screen): the ~5 % frame "
                  f"<= off-screen + 25 % of (~100 % - off-screen), skip on, "
                  f"{result['skip'][0].get('shading', '?')} shading: {tgt['ms_5']} ms against {tgt['bound_ms']} ms, "
                  f"{'met' if tgt['met'] else 'not met'}."]
    sc = result["scaling"]
    lines += ["", "### Scaling", "", "| output | ms |", "| ---: | ---: |"]
    lines += [f"| {r['size']}² | {r['ms']} |" for r in sc["by_resolution"]]
    lines += ["", f"Fitted exponent in pixels: {sc['pixels_exponent']}.", "", "| terrain | triangles | ms |", "| ---: | ---: | ---: |"]
    lines += [f"| {r['terrain']}² | {r['triangles']} | {r['ms']} |" for r in sc["by_triangles"]]
    lines += ["", f"Fitted exponent in terrain triangles: {sc['triangles_exponent']}."]
    pr = result["render_process"]
    lines += ["", f"A whole `softpond render` process at 512²: {pr['warm_s']} s with numba's cache filled, "
              f"{pr['cold_s']} s from an empty cache (every kernel compiled)."]
    for llvm in result.get("llvmpipe") or []:
        if "error" in llvm:
            lines += ["", f"llvmpipe comparison: {llvm['error']}"]
            continue
        label = llvm.get("gl_label") or ("llvmpipe" if "llvmpipe" in llvm["renderer"].lower() else llvm["renderer"])
        title = "Mesa llvmpipe" if label == "llvmpipe" else label
        gl_ms = lambda r: r.get("gl_ms", r.get("llvmpipe_ms"))  # noqa: E731 - older bench.json files
        lines += ["", f"### Against {title} (the reference GL port), {llvm['size']}²", "",
                  f"{llvm['renderer']}; the default frame, median of {llvm['repeats']}.", "",
                  f"| stage | softpond ms | {label} ms | ratio |", "| --- | ---: | ---: | ---: |"]
        for s in llvm["stages"]:
            lines.append(f"| {s['stage']} | {s['softpond_ms']} | {gl_ms(s)} | {s['ratio']} |")
        lines.append(f"| **frame** | {llvm['softpond_ms']} | {gl_ms(llvm)} | {llvm['frame_ratio']} |")
    lines += _physics_markdown(result.get("physics"), result)
    return "\n".join(lines)


def write_outputs(result: dict, out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_bytes(out / "bench.json", json.dumps(result, indent=1).encode())
    buf = io.StringIO()
    fields = ["map_scale", "map_filter", "supersample", "terrain", "precision", "lod_bias", "ms", "rmse", "max_abs", "psnr", "flip_mean", "pareto"]
    w = csv.DictWriter(buf, fieldnames=fields, extrasaction="ignore")
    w.writeheader()
    w.writerows(result["quality"])
    atomic_write_bytes(out / "quality.csv", buf.getvalue().encode())
    atomic_write_bytes(out / "bench.md", (markdown(result) + "\n").encode())
    data = pareto_png(result)
    if data is not None:
        atomic_write_bytes(out / "pareto.png", data)


def pareto_png(result: dict) -> bytes | None:
    """The Pareto plot (run time against error) as PNG bytes; None without matplotlib."""
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        return None
    fig, ax = plt.subplots(figsize=(6, 4), dpi=100)
    rows = result["quality"]
    ax.scatter([r["ms"] for r in rows], [r["rmse"] for r in rows], c=["C3" if r["pareto"] else "C0" for r in rows])
    front = sorted((r for r in rows if r["pareto"]), key=lambda r: r["ms"])
    ax.plot([r["ms"] for r in front], [r["rmse"] for r in front], "C3--", lw=1)
    ax.set_xlabel("ms per frame")
    ax.set_ylabel("RMSE against the reference")
    ax.set_yscale("log")
    ax.set_title("softpond: run time against error (red: Pareto front)")
    buf = io.BytesIO()
    fig.tight_layout()
    fig.savefig(buf, format="png")
    plt.close(fig)
    return buf.getvalue()


def cmd_bench(args) -> int:
    html = None
    if args.html:  # checked before the sweep
        from . import report

        html = report.check_html_target(args.html)
    result = run(quick=args.quick, repeats=args.repeats, progress=not (args.json or args.quiet),
                 llvmpipe=not args.no_llvmpipe)
    if args.out:
        write_outputs(result, Path(args.out))
    if html:
        report.write_report(html, report.bench_html(result, pareto_png(result)))
    if args.write_doc:
        from .docpage import replace_section

        replace_section(args.write_doc, "bench", markdown(result) + f"\n\nRerun: `softpond bench{' --quick' if args.quick else ''} --write-doc {args.write_doc}`.", title="Performance")
    if args.json:
        print(json.dumps(result))
    else:
        print(markdown(result))
    return 0


def register(sub) -> None:
    p = sub.add_parser("bench", help="benchmark run time against error, skipping, scaling, llvmpipe")
    p.add_argument("--quick", action="store_true",
                   help=f"a smaller sweep: {SIZES[1]}² instead of {SIZES[0]}², fewer configurations, "
                        f"{REPEATS[1]} timed frames each instead of {REPEATS[0]}")
    p.add_argument("--repeats", type=int, default=None,
                   help=f"timed frames per configuration (median; default {REPEATS[0]}, {REPEATS[1]} with --quick)")
    p.add_argument("--out", help="write bench.json, quality.csv, bench.md (and pareto.png) here")
    p.add_argument("--json", action="store_true", help="print the results as one JSON object")
    p.add_argument("--write-doc", metavar="MD", help="write the tables into this page's generated section")
    p.add_argument("--no-llvmpipe", action="store_true", help="skip the llvmpipe comparison")
    p.add_argument("--html", default=None, metavar="REPORT.html",
                   help="also write a self-contained HTML report: the Pareto plot and every table")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_bench)
