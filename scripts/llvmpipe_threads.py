#!/usr/bin/env python
"""softpond's frame against Mesa llvmpipe (the reference GL port) at several thread counts.

For each thread count, a process of its own (numba's pool and llvmpipe's are sized when they
start: ``NUMBA_NUM_THREADS`` and ``LP_NUM_THREADS`` both set to the count) renders the default
scene at each size through ``softpond.tools.glbench.compare_frame``, what ``softpond bench``'s
llvmpipe table uses: the kit's frame on the GL port and softpond's own frame, alternating,
median of ``--repeats`` after a warm-up, per pass. The GL side is whatever context ports/gl gets:
run it where EGL finds llvmpipe alone (surfaceless Mesa, as CI has it; on the device machine the
recipe in docs/performance.md points glvnd at a private Mesa). The CPU is named in the table.

    python scripts/llvmpipe_threads.py [--threads 16 8 2] [--sizes 512 1024] [--repeats 5] [--json OUT]
    python scripts/llvmpipe_threads.py --from-json OUT --write-doc docs/performance.md

Exits 1 when the GL renderer is not llvmpipe (the table would compare with something else).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys

SRC = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "src")
CHILD = r"""
import json, sys
from softpond.tools.glbench import compare_frame
from softpond.scene import default_scene
sizes, repeats = json.loads(sys.argv[1]), int(sys.argv[2])
json.dump([compare_frame(default_scene(), s, repeats) for s in sizes], sys.stdout)
"""


def cpu_name() -> str:
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "?"


def measure(threads: list[int], sizes: list[int], repeats: int) -> dict:
    out = {"cpu": cpu_name(), "cores": os.cpu_count(), "runs": []}
    for n in threads:
        env = {**os.environ, "NUMBA_NUM_THREADS": str(n), "LP_NUM_THREADS": str(n),
               "PYTHONPATH": os.pathsep.join(p for p in (SRC, os.environ.get("PYTHONPATH")) if p)}
        proc = subprocess.run([sys.executable, "-c", CHILD, json.dumps(sizes), str(repeats)], env=env,
                              capture_output=True, text=True, check=False)
        if proc.returncode != 0:
            sys.stderr.write(proc.stderr)
            raise SystemExit(proc.returncode)
        for r in json.loads(proc.stdout):
            out["runs"].append({"threads": n, **r})
            print(f"threads {n}, {r['size']}²: softpond {r['softpond_ms']:.1f} ms, {r['renderer']} "
                  f"{r['llvmpipe_ms']:.1f} ms, ratio {r['frame_ratio']:.2f}", flush=True)
    return out


def table(result: dict) -> str:
    lines = [f"CPU: {result['cpu']} ({result['cores']} cores); GL: {result['runs'][0]['renderer']}.", "",
             "| threads | size | softpond ms | llvmpipe ms | frame ratio | refraction map | reflection map | main + water |",
             "| ---: | --- | ---: | ---: | ---: | ---: | ---: | ---: |"]
    for r in result["runs"]:
        passes = {s["stage"]: s for s in r["stages"]}
        cells = [f"{passes[k]['softpond_ms'] / passes[k]['llvmpipe_ms']:.2f}x" if passes[k]["llvmpipe_ms"] else "-"
                 for k in ("refraction map pass", "reflection map pass", "main pass + water")]
        lines.append(f"| {r['threads']} | {r['size']}² | {r['softpond_ms']:.1f} | {r['llvmpipe_ms']:.1f} | "
                     f"{r['frame_ratio']:.2f}x | " + " | ".join(cells) + " |")
    n = {r["threads"] for r in result["runs"]}
    if len(n) > 1:
        lo, hi = min(n), max(n)
        for size in sorted({r["size"] for r in result["runs"]}):
            by = {r["threads"]: r for r in result["runs"] if r["size"] == size}
            if lo in by and hi in by:
                lines.append("")
                lines.append(f"{size}², {hi} threads over {lo}: softpond {by[lo]['softpond_ms'] / by[hi]['softpond_ms']:.2f}x, "
                             f"llvmpipe {by[lo]['llvmpipe_ms'] / by[hi]['llvmpipe_ms']:.2f}x faster.")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, nargs="+", default=[16, 8, 2])
    ap.add_argument("--sizes", type=int, nargs="+", default=[512, 1024])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--json", metavar="OUT", help="also write the results here")
    ap.add_argument("--from-json", metavar="IN", help="read the results of an earlier run (another machine's)")
    ap.add_argument("--write-doc", metavar="MD")
    args = ap.parse_args(argv)
    if args.from_json:
        with open(args.from_json, encoding="utf-8") as f:
            result = json.load(f)
    else:
        result = measure(args.threads, args.sizes, args.repeats)
    if any("llvmpipe" not in r["renderer"].lower() for r in result["runs"]):
        print(f"llvmpipe_threads: the GL renderer is {result['runs'][0]['renderer']}, not llvmpipe", file=sys.stderr)
        return 1
    if args.json:
        with open(args.json, "w", encoding="utf-8") as f:
            json.dump(result, f, indent=1)
    print(table(result))
    if args.write_doc:
        from softpond.tools.docpage import replace_script_section

        replace_script_section(
            args.write_doc, "llvmpipe_threads", "### Against llvmpipe by thread count (`scripts/llvmpipe_threads.py`)",
            "The default frame, softpond against the GL port on Mesa llvmpipe in the same process, alternating, "
            "median of the repeats; both sized to the same thread count, one process per count. Ratios are "
            "softpond / llvmpipe (below 1: softpond is faster).",
            table(result), f"python scripts/llvmpipe_threads.py --from-json RESULTS.json --write-doc {args.write_doc}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
