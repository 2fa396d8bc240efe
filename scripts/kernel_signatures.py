#!/usr/bin/env python
"""Write src/softpond/data/kernels.json, the kernels ``softpond warmup`` compiles.

    python scripts/kernel_signatures.py            # rewrites the list (a few minutes: every kernel compiles)
    python scripts/kernel_signatures.py --check    # exit 1 if a record the list spells has other fields now
    python scripts/kernel_signatures.py --check --full   # ... or the workloads call other kernels or types

Runs ``softpond.tools.warmup.workloads`` (every golden case, a stage folder, a port kit) in a
fresh process on an empty numba cache (``NUMBA_CACHE_DIR`` to a new temporary folder), then again
on the cache it filled, and keeps every kernel called from Python with its argument types (a
kernel compiled first as another's callee and then called from Python shows only in the second).
The list holds no timings: it is the same on every machine. A child that fails shows its own
error (its stderr is this script's) and leaves the list as it was; this script then exits with
the child's code.

``--check`` reads the list back as ``softpond warmup`` does (``warmup.kernel_list``), which
compares every record it spells with its class; ``--full`` also runs the workloads and compares
what they call (tests/test_warmup.py does that too). ``scripts/regenerate.py`` runs this script
with the other generators.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "src" / "softpond" / "data" / "kernels.json"  # the checkout's: this script writes it
CHILD = "import json, sys; from softpond.tools import warmup; json.dump(warmup.called_kernels(), sys.stdout)"


class ChildFailed(Exception):
    """The workloads' process exited non-zero (its stderr went to this script's)."""


def called() -> list[dict]:
    """What the workloads call from Python, from two fresh processes on a new cache (the first
    fills it; the second, whose kernels all load from it, names every kernel called from Python)."""
    with tempfile.TemporaryDirectory() as cache:
        pythonpath = os.pathsep.join(filter(None, [str(ROOT / "src"), os.environ.get("PYTHONPATH")]))
        env = {**os.environ, "NUMBA_CACHE_DIR": cache, "PYTHONPATH": pythonpath}
        for _ in range(2):
            proc = subprocess.run([sys.executable, "-c", CHILD], env=env, stdout=subprocess.PIPE, text=True)
            if proc.returncode:
                raise ChildFailed(proc.returncode)
    return json.loads(proc.stdout)  # the second's: the cache the first filled


def check(full: bool) -> list[str]:
    """The list's problems: a record it spells that its class no longer matches, and with
    ``full`` every kernel called and not listed, or listed and not called."""
    from softpond.tools import warmup

    try:
        listed = warmup.kernel_list()
    except warmup.StaleKernelList as e:
        return [str(e)]
    if not full:
        return []
    now = {(k["kernel"], k["args"]) for k in called()}
    was = {(k["kernel"], k["args"]) for k in listed}
    return ([f"{OUT.name} is stale: {k} {a} is called and not listed: run python scripts/kernel_signatures.py"
             for k, a in sorted(now - was)]
            + [f"{OUT.name} is stale: {k} {a} is listed and not called: run python scripts/kernel_signatures.py"
               for k, a in sorted(was - now)])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true", help="exit 1 if the list is stale (writes nothing)")
    ap.add_argument("--full", action="store_true", help="with --check: also run the workloads (minutes)")
    args = ap.parse_args(argv)
    sys.path.insert(0, str(ROOT / "src"))
    from softpond.outputs import write_file

    try:
        if args.check:
            problems = check(args.full)
            for p in problems:
                print(f"kernel_signatures: {p}", file=sys.stderr)
            return 1 if problems else 0
        kernels = called()
    except ChildFailed as e:
        print(f"kernel_signatures: the workloads' process failed (exit {e.args[0]}, its error is above); "
              f"{OUT.relative_to(ROOT)} is unchanged", file=sys.stderr)
        return e.args[0]
    doc = {"made_by": "python scripts/kernel_signatures.py", "kernels": kernels}
    write_file(OUT, (json.dumps(doc, indent=1) + "\n").encode())
    print(f"wrote {OUT.relative_to(ROOT)}: {len(kernels)} kernels")
    return 0


if __name__ == "__main__":
    sys.exit(main())
