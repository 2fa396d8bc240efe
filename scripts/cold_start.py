#!/usr/bin/env python
"""The first ``softpond render`` on an empty numba cache, as a new user's first commands are.

Each run makes a new empty cache (``NUMBA_CACHE_DIR`` a new temporary folder) and times, as
whole processes (``python -m softpond render``): the default scene (every kernel it needs
compiles), then a mesh scene (``example:gltf_scene``: what it needs beyond the default scene),
then the default scene again (warm: everything from the cache). Median of ``--runs`` runs, each
on its own empty cache; also ``softpond warmup`` on an empty cache (``--warmup``), all cores.

    python scripts/cold_start.py [--runs 3] [--warmup] [--json] [--write-doc docs/performance.md]

The figures depend on the CPU and on what else runs: quote them with the machine and its load.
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

SRC = str(Path(__file__).resolve().parents[1] / "src")
STEPS = (("default_cold_s", ["render", "-q"]), ("mesh_after_default_s", ["render", "example:gltf_scene", "-q"]),
         ("default_warm_s", ["render", "-q"]))


def _softpond(args, env, cwd) -> float:
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-m", "softpond", *args], env=env, cwd=cwd, check=True, capture_output=True)
    return time.perf_counter() - t0


def one_run(warmup: bool) -> dict:
    with tempfile.TemporaryDirectory() as tmp:
        env = {**os.environ, "NUMBA_CACHE_DIR": os.path.join(tmp, "cache"),
               "PYTHONPATH": os.pathsep.join(filter(None, [SRC, os.environ.get("PYTHONPATH")]))}
        out = {label: _softpond([*args, "-o", os.path.join(tmp, "pond.png")], env, tmp) for label, args in STEPS}
        out["both_cold_s"] = out["default_cold_s"] + out["mesh_after_default_s"]
        if warmup:
            env["NUMBA_CACHE_DIR"] = os.path.join(tmp, "cache2")
            out["warmup_cold_s"] = _softpond(["warmup", "-q"], env, tmp)
    return {k: round(v, 2) for k, v in out.items()}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=3, help="runs, each on an empty cache (default 3)")
    ap.add_argument("--warmup", action="store_true", help="also time softpond warmup on an empty cache")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--write-doc", metavar="PAGE", help="replace the page's cold_start section with the table")
    ap.add_argument("--note", default="", help="a line under the table (the machine's load when it ran)")
    args = ap.parse_args()
    if args.runs < 1:
        ap.error("--runs: at least 1")
    runs = [one_run(args.warmup) for _ in range(args.runs)]
    med = {k: round(statistics.median(r[k] for r in runs), 2) for k in runs[0]}
    result = {"runs": args.runs, "cpus": os.cpu_count(), "median": med, "each": runs}
    if args.json:
        print(json.dumps(result))
        return 0
    table = markdown(result, args.note)
    print(table)
    if args.write_doc:
        sys.path.insert(0, SRC)
        from softpond.tools.docpage import replace_section

        replace_section(args.write_doc, "cold_start", table)
    return 0


LABELS = {"default_cold_s": "`softpond render`, default scene, empty cache",
          "mesh_after_default_s": "then `softpond render example:gltf_scene` (the kernels a mesh scene adds)",
          "both_cold_s": "the two together",
          "default_warm_s": "then `softpond render` again (every kernel from the cache)",
          "warmup_cold_s": "`softpond warmup`, empty cache, every kernel of every command, all cores"}


def markdown(result: dict, note: str = "") -> str:
    rows = [f"| process (`python scripts/cold_start.py --runs {result['runs']}`, {result['cpus']} CPUs) | wall s |",
            "| --- | ---: |"]
    rows += [f"| {LABELS[k]} | {v:.2f} |" for k, v in result["median"].items()]
    return "\n".join(rows) + (f"\n\n{note}" if note else "")


if __name__ == "__main__":
    sys.exit(main())
