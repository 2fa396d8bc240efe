"""A reference port's ``main`` on many kits in one process of its own, for the tests that judge it
on every golden case. A process per case paid the interpreter's start, the port's imports and
its context or device for each of 40 cases (about 2 s a case for ports/wgpu on lavapipe, 0.6 s
for ports/gl on llvmpipe) around a render of 0.2 s. Each case still gets its own call of the
port's ``main`` with its command line (KIT OUT), its exit code and what it printed; the tests of
the port's command itself (its options, its refusals) run it whole, a process each."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

_CHILD = r"""
import contextlib, importlib.util, io, json, sys, traceback
spec = importlib.util.spec_from_file_location("port_under_test", sys.argv[1])
port = importlib.util.module_from_spec(spec)
spec.loader.exec_module(port)
results = {}
for kit, out in json.loads(sys.argv[2]):
    said = io.StringIO()
    with contextlib.redirect_stderr(said), contextlib.redirect_stdout(said):
        try:
            code = port.main([kit, out])
        except SystemExit as e:
            code = e.code
        except Exception:  # one case's crash is that case's failure, not the others'
            traceback.print_exc()
            code = "raised"
    results[out] = [code, said.getvalue()]
print(json.dumps(results))
"""


def run_port_batch(script: Path, jobs: list[tuple[Path, Path]], env: dict | None = None) -> dict[Path, tuple]:
    """OUT -> (exit code, stdout and stderr) of ``script``'s ``main([KIT, OUT])`` for each job,
    in order, in one new process."""
    proc = subprocess.run([sys.executable, "-c", _CHILD, str(script), json.dumps([[str(k), str(o)] for k, o in jobs])],
                          capture_output=True, text=True, env=env, timeout=1800)
    assert proc.returncode == 0 and proc.stdout.strip(), proc.stderr[-3000:]
    return {Path(out): tuple(v) for out, v in json.loads(proc.stdout.strip().splitlines()[-1]).items()}
