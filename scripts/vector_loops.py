#!/usr/bin/env python
"""Which of the compiled shaders' functions LLVM turns into SIMD code, read from the machine code.

Renders one small default frame in a fresh process on an empty kernel cache (numba shows the
machine code only of what it compiled in the process: ``inspect_asm`` of a cached kernel is
empty), then counts, in the machine code of each function below, the instructions that work on
whole vector registers (``ymm``/``zmm``: packed float arithmetic, conversions, rounding) against
their scalar forms (``...ss``/``...sd`` on one lane), and the gathers (``vgather``/``vpgather``:
one instruction loading a vector from as many addresses). A function whose packed count is 0
runs one pixel at a time; one with packed instructions has at least one loop in SIMD (LLVM also
keeps a scalar copy of each vectorized loop for the last few iterations, so scalar instructions
remain there too). The counts depend on the CPU numba compiles for (named in the output).

    python scripts/vector_loops.py [--json] [--write-doc docs/performance.md]
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "src"))

# (module, function): the compiled shaders' building blocks, in pipeline order.
FUNCTIONS = (
    ("softpond.shading.kernel_common", "uv_footprint_block"),
    ("softpond.shading.kernel_common", "clip_at_pixels"),
    ("softpond.texture.sampler", "linear_block"),
    ("softpond.texture.sampler", "linear_block_pair"),
    ("softpond.detmath", "pow_s32_block"),
    ("softpond.shading.water_kernel", "_water_chunk"),
    ("softpond.shading.materials_kernel", "_textured_chunk"),
    ("softpond.shading.materials_kernel", "_sky_chunk"),
    ("softpond.raster.rasterize", "_scan_band"),
)

PACKED = re.compile(r"\bv(?:add|sub|mul|div|sqrt|min|max|cmp|round|rndscale|cvt\w*|blend\w*|and|or|xor)p[sd]\b[^\n]*%[yz]mm")
SCALAR = re.compile(r"\bv(?:add|sub|mul|div|sqrt|min|max|cmp\w*|round|rndscale|cvt\w*)s[sd]\b")
GATHER = re.compile(r"\bv(?:p)?gather\w+")

CHILD = r"""
import importlib, json, sys
import llvmlite.binding as ll
from softpond import render
from softpond.scene.default import default_scene
render(default_scene(), size=(64, 64), stages=None)
out = {"cpu": ll.get_host_cpu_name(), "functions": {}}
for mod, name in json.loads(sys.argv[1]):
    d = getattr(importlib.import_module(mod), name)
    out["functions"][f"{mod}.{name}"] = [d.inspect_asm(sig) for sig in d.signatures]
json.dump(out, sys.stdout)
"""


def counts(asm: str) -> dict:
    return {"packed": len(PACKED.findall(asm)), "scalar": len(SCALAR.findall(asm)), "gathers": len(GATHER.findall(asm))}


def measure() -> dict:
    with tempfile.TemporaryDirectory() as cache:
        env = {**os.environ, "NUMBA_CACHE_DIR": cache, "SOFTPOND_KERNELS": "native",
               "PYTHONPATH": os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "src")}
        proc = subprocess.run([sys.executable, "-c", CHILD, json.dumps(FUNCTIONS)], env=env, capture_output=True,
                              text=True, check=False)
    if proc.returncode != 0:
        sys.stderr.write(proc.stderr)
        raise SystemExit(proc.returncode)
    data = json.loads(proc.stdout)
    rows = {}
    for name, asms in data["functions"].items():
        if not asms or not any(asms):
            raise SystemExit(f"vector_loops: no machine code for {name} (not compiled in the child)")
        rows[name] = counts(max(asms, key=len))  # its largest specialization
    return {"cpu": data["cpu"], "rows": rows}


def table(result: dict) -> str:
    lines = [f"LLVM's target: `{result['cpu']}`.", "",
             "| function | packed (ymm/zmm) | scalar | gathers |", "| --- | ---: | ---: | ---: |"]
    for name, c in result["rows"].items():
        lines.append(f"| `{name}` | {c['packed']} | {c['scalar']} | {c['gathers']} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--write-doc", metavar="MD")
    args = ap.parse_args(argv)
    result = measure()
    if args.json:
        print(json.dumps(result, indent=1))
    else:
        print(table(result))
    if args.write_doc:
        from softpond.tools.docpage import replace_script_section

        replace_script_section(
            args.write_doc, "vector_loops", "### Which functions run in SIMD (`scripts/vector_loops.py`)",
            "Instructions in each function's machine code, compiled for this machine's CPU: packed ones work "
            "on a whole ymm/zmm register (8 or 16 float32 lanes), scalar ones on one lane; a gather loads one "
            "vector from as many addresses. A function with no packed instruction runs one pixel at a time.",
            table(result), f"python scripts/vector_loops.py --write-doc {args.write_doc}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
