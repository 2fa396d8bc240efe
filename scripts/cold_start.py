#!/usr/bin/env python
"""The first ``softpond render`` as a new user meets it: an installed release wheel, an empty cache.

Builds the release wheel (``SOFTPOND_SHIP_KERNELS=1``: its kernels compiled once for the
baseline CPU, ``softpond.tools.shipkernels``; or ``--wheel PATH``), installs it with the
``gltf`` extra into a new virtual environment, and times whole processes (``softpond ...`` from
an empty folder), each run on a new empty kernel cache (``NUMBA_CACHE_DIR`` a new folder, the
install's own ``__pycache__`` entries removed):

- ``softpond render`` of the default scene (the first picture);
- then ``softpond render example:gltf_scene`` (what a mesh scene adds);
- then ``softpond render`` again (a warm process: every kernel from the cache), and the same
  process's parts, step by step in the installed Python (``compile_times.WARM``: the imports,
  the render command's parser, the default scene, the first frame's kernel loads, the PNG),
  with the interpreter's own start (``python -c pass``);
- ``softpond warmup`` on another empty cache (``--warmup``);
- with ``--native``, the first render again with ``SOFTPOND_KERNELS=native`` (the shipped
  kernels refused: every kernel compiled for this CPU, what a source install's first run costs).

Quiet, then beside ``--busy N`` processes that spin on the cores (``thread_load.Busy``), in the
same run; the median of ``--runs`` runs each. The table names the CPU.

    python scripts/cold_start.py [--runs 3] [--busy 2] [--warmup] [--native] [--wheel W]
                                 [--json] [--write-doc docs/performance.md] [--from-json RUN.json]
"""

from __future__ import annotations

import argparse
import glob
import json
import os
import platform
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))
from compile_times import WARM  # noqa: E402
from thread_load import Busy  # noqa: E402

STEPS = (("default_cold_s", ["render", "-q"]), ("mesh_after_default_s", ["render", "example:gltf_scene", "-q"]),
         ("default_warm_s", ["render", "-q"]))
LABELS = {"default_cold_s": "`softpond render`, default scene, empty cache (the first picture)",
          "mesh_after_default_s": "then `softpond render example:gltf_scene` (the kernels a mesh scene adds)",
          "default_warm_s": "then `softpond render` again (a warm process)",
          "warmup_cold_s": "`softpond warmup`, empty cache, all cores",
          "native_cold_s": "`softpond render`, empty cache, `SOFTPOND_KERNELS=native` (every kernel compiled here)"}
TARGETS = {"default_cold_s": ("≤ 10 s", "≤ 30 s"), "default_warm_s": ("≤ 1.0 s", ""), "warmup_cold_s": ("≤ 15 s", "")}


def cpu_name() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def build_wheel(out: str) -> str:
    env = {**os.environ, "SOFTPOND_SHIP_KERNELS": "1"}
    subprocess.run([sys.executable, "-m", "pip", "wheel", str(ROOT), "--no-build-isolation", "--no-deps", "-q",
                    "-w", out], env=env, check=True)
    return glob.glob(os.path.join(out, "softpond-*.whl"))[0]


def make_venv(folder: str, wheel: str) -> str:
    subprocess.run([sys.executable, "-m", "venv", folder], check=True)
    py = os.path.join(folder, "bin", "python")
    subprocess.run([py, "-m", "pip", "install", "-q", f"{wheel}[gltf]"], check=True)
    return os.path.join(folder, "bin", "softpond")


def _empty_install_cache(softpond_bin: str) -> None:
    """Remove the install's own kernel entries (numba's __pycache__ beside the modules)."""
    py = os.path.join(os.path.dirname(softpond_bin), "python")
    pkg = subprocess.run([py, "-c", "import os, softpond; print(os.path.dirname(softpond.__file__))"],
                         check=True, capture_output=True, text=True).stdout.strip()
    for f in glob.glob(os.path.join(pkg, "**", "__pycache__", "*.nb[ic]"), recursive=True):
        os.unlink(f)


def _timed(softpond_bin: str, args: list[str], env: dict, cwd: str) -> float:
    t0 = time.perf_counter()
    p = subprocess.run([softpond_bin, *args], env=env, cwd=cwd, capture_output=True, text=True)
    if p.returncode != 0:
        raise SystemExit(f"cold_start: softpond {' '.join(args)} failed:\n{p.stderr[-3000:]}")
    return time.perf_counter() - t0


INTERPRETER = "the interpreter's start (`python -c pass`)"


def warm_parts(softpond_bin: str, env: dict, cwd: str) -> dict:
    """A warm process's parts (``compile_times.WARM``), and the interpreter's own start."""
    py = os.path.join(os.path.dirname(softpond_bin), "python")
    t0 = time.perf_counter()
    subprocess.run([py, "-c", "pass"], env=env, cwd=cwd, check=True)
    parts = {INTERPRETER: time.perf_counter() - t0}
    p = subprocess.run([py, "-c", WARM], env=env, cwd=cwd, capture_output=True, text=True)
    if p.returncode != 0:
        raise SystemExit(f"cold_start: the warm process's steps failed:\n{p.stderr[-3000:]}")
    return {**parts, **json.loads(p.stdout.strip().splitlines()[-1])}


def one_run(softpond_bin: str, warmup: bool, native: bool) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        _empty_install_cache(softpond_bin)
        env = {k: v for k, v in os.environ.items() if not k.startswith(("NUMBA_", "SOFTPOND_", "PYTHONPATH"))}
        env["NUMBA_CACHE_DIR"] = os.path.join(tmp, "cache")
        out = {label: _timed(softpond_bin, [*args, "-o", os.path.join(tmp, "pond.png")], env, tmp)
               for label, args in STEPS}
        out.update({f"warm part: {k}": v for k, v in warm_parts(softpond_bin, env, tmp).items()})
        if warmup:
            env["NUMBA_CACHE_DIR"] = os.path.join(tmp, "cache2")
            out["warmup_cold_s"] = _timed(softpond_bin, ["warmup", "-q"], env, tmp)
        if native:
            env.update(NUMBA_CACHE_DIR=os.path.join(tmp, "cache3"), SOFTPOND_KERNELS="native")
            out["native_cold_s"] = _timed(softpond_bin, ["render", "-q", "-o", os.path.join(tmp, "n.png")], env, tmp)
    return {k: round(v, 3) for k, v in out.items()}


def measure(softpond_bin: str, runs: int, busy: int, warmup: bool, native: bool) -> dict:
    result = {"cpu": cpu_name(), "cpus": os.cpu_count(), "runs": runs, "busy": busy}
    for condition, n in (("quiet", 0), ("loaded", busy)):
        if condition == "loaded" and not busy:
            continue
        load = os.getloadavg()[0]  # the machine's own load besides ours: the table says it
        with Busy(n, 3600):
            each = [one_run(softpond_bin, warmup, native) for _ in range(runs)]
        result[condition] = {"median": {k: round(statistics.median(r[k] for r in each), 3) for k in each[0]},
                             "each": each, "load_before": round(load, 2)}
    return result


def markdown(result: dict, note: str = "") -> str:
    loaded = "loaded" in result
    head = f"| process (`python scripts/cold_start.py --runs {result['runs']}`) | quiet s |"
    head += f" beside {result['busy']} busy processes s |" if loaded else ""
    rows = [head + " target (quiet / loaded) |", "| --- | ---: |" + (" ---: |" if loaded else "") + " --- |"]
    for k, v in result["quiet"]["median"].items():
        t = TARGETS.get(k)
        label = LABELS.get(k) or f"· {k.split(': ', 1)[1]}"  # a warm part, under the warm row
        row = f"| {label} | {v:.2f} |" + (f" {result['loaded']['median'][k]:.2f} |" if loaded else "")
        rows.append(row + (f" {t[0]}{' / ' + t[1] if t[1] else ''} |" if t else " |"))
    rows.append("")
    rows.append(f"{result['cpu']}, {result['cpus']} CPUs; median of {result['runs']} runs, each on a new empty "
                "kernel cache, from an installed release wheel in a new virtual environment.")
    if any(k.startswith("warm part: ") for k in result["quiet"]["median"]):
        rows[-1] += (" The rows marked · are the warm process's parts, timed step by step in another process of "
                     "the same install (`compile_times.WARM`): they need not add up to the warm row.")
    loads = [f"{c} {result[c]['load_before']:.2f}" for c in ("quiet", "loaded") if "load_before" in result.get(c, {})]
    if loads:
        rows[-1] += f" The machine's 1-minute load average before the runs (other work on it): {', '.join(loads)}."
    return "\n".join(rows) + (f" {note}" if note else "")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=3, help="runs per condition, each on an empty cache (default 3)")
    ap.add_argument("--busy", type=int, default=0, help="also beside this many busy processes (default 0: quiet only)")
    ap.add_argument("--warmup", action="store_true", help="also time softpond warmup on an empty cache")
    ap.add_argument("--native", action="store_true", help="also the first render with every kernel compiled here")
    ap.add_argument("--wheel", help="a release wheel to install (default: build one from this checkout)")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--write-doc", metavar="PAGE", help="replace the page's cold_start section with the table")
    ap.add_argument("--note", default="", help="words after the table's machine line")
    ap.add_argument("--from-json", metavar="FILE", help="write the table of a run saved with --json (no new run)")
    args = ap.parse_args()
    if args.runs < 1:
        ap.error("--runs: at least 1")
    if args.from_json:
        result = json.loads(Path(args.from_json).read_text())
    else:
        with tempfile.TemporaryDirectory() as work:
            wheel = args.wheel or build_wheel(os.path.join(work, "wheel"))
            softpond_bin = make_venv(os.path.join(work, "venv"), wheel)
            result = measure(softpond_bin, args.runs, args.busy, args.warmup, args.native)
        result["wheel"] = os.path.basename(wheel)
    if args.json:
        print(json.dumps(result))
        return 0
    table = markdown(result, args.note)
    print(table)
    if args.write_doc:
        sys.path.insert(0, str(ROOT / "src"))
        from softpond.tools.docpage import replace_section

        replace_section(args.write_doc, "cold_start", table)
    return 0


if __name__ == "__main__":
    sys.exit(main())
