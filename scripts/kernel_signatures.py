#!/usr/bin/env python
"""Write src/softpond/data/kernels.json, the kernels ``softpond warmup`` compiles.

    python scripts/kernel_signatures.py            # rewrites the list (a few minutes: every kernel compiles)

Runs ``softpond.tools.warmup.workloads`` (every golden case, a stage folder, a port kit) in a
fresh process on an empty numba cache (``NUMBA_CACHE_DIR`` to a new temporary folder), then again
on the cache it filled, and keeps every kernel called from Python, with its argument types and
how long it compiled (the costliest are handed out first; the seconds are of this run, for the
order only). tests/test_warmup.py
checks the list against what the workloads call.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "src" / "softpond" / "data" / "kernels.json"  # the checkout's: this script writes it
CHILD = "import json, sys; from softpond.tools import warmup; json.dump(warmup.called_kernels(), sys.stdout)"


def main() -> int:
    sys.path.insert(0, str(ROOT / "src"))
    from softpond.outputs import write_file

    with tempfile.TemporaryDirectory() as cache:
        env = {**os.environ, "NUMBA_CACHE_DIR": cache, "PYTHONPATH": str(ROOT / "src")}
        # cold: every kernel compiles and is timed; warm, on the cache the first filled: the
        # kernels called from Python (a kernel compiled first as another's callee and then
        # called from Python shows only here)
        cold, warm = (json.loads(subprocess.run([sys.executable, "-c", CHILD], env=env, capture_output=True,
                                                text=True, check=True).stdout) for _ in range(2))
    cost = {(k["kernel"], k["args"]): k["cost_s"] for k in cold}
    kernels = [dict(k, cost_s=cost.get((k["kernel"], k["args"]), 0.0)) for k in warm]
    doc = {"made_by": "python scripts/kernel_signatures.py", "kernels": kernels}
    write_file(OUT, (json.dumps(doc, indent=1) + "\n").encode())
    print(f"wrote {OUT.relative_to(ROOT)}: {len(kernels)} kernels, {sum(k['cost_s'] for k in kernels):.0f} s of compiling")
    return 0


if __name__ == "__main__":
    sys.exit(main())
