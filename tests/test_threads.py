"""softpond.threads: numba's pool started once, with a bounded spin, leaving the environment as
it was and a program's own choice alone (docs/performance.md, "Threads under load"). The pool is
one per process, so every case runs in a process of its own."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

SRC = str(Path(__file__).resolve().parents[1] / "src")

CHILD = r"""
import json, os
before = dict(os.environ)
import numba
from softpond import render, threads
frame = render(size=(16, 16), stages=None)
print(json.dumps({"how": threads.start_pool(), "env_same": dict(os.environ) == before,
                  "layer": numba.threading_layer(), "spin_set": "GOMP_SPINCOUNT" in os.environ}))
"""


def run_child(**env):
    base = {k: v for k, v in os.environ.items()
            if k not in ("OMP_WAIT_POLICY", "GOMP_SPINCOUNT", "NUMBA_THREADING_LAYER", "SOFTPOND_THREADS")}
    proc = subprocess.run([sys.executable, "-c", CHILD], env={**base, "PYTHONPATH": SRC, **env},
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


def test_softpond_starts_the_pool_with_a_bounded_spin_and_restores_the_environment():
    out = run_child()
    assert out["how"] == "bounded spin", out
    assert out["env_same"] and not out["spin_set"], out  # the program's environment, unchanged


@pytest.mark.parametrize("env, why", [({"OMP_WAIT_POLICY": "ACTIVE"}, "OMP_WAIT_POLICY is set"),
                                      ({"GOMP_SPINCOUNT": "5"}, "GOMP_SPINCOUNT is set"),
                                      ({"NUMBA_THREADING_LAYER": "workqueue"}, "NUMBA_THREADING_LAYER is set"),
                                      ({"SOFTPOND_THREADS": "leave"}, "SOFTPOND_THREADS=leave")])
def test_a_program_that_chose_for_itself_is_left_alone(env, why):
    out = run_child(**env)
    assert why in out["how"], out
    assert out["env_same"], out
    if env.get("NUMBA_THREADING_LAYER"):
        assert out["layer"] == "workqueue"


def test_a_pool_already_running_is_left_as_it_is():
    code = ("import numba, numpy as np\n"
            "@numba.njit(parallel=True)\n"
            "def f(a):\n"
            "    for i in numba.prange(a.size): a[i] += 1\n"
            "f(np.zeros(8))\n"
            "from softpond import threads\n"
            "print(threads.start_pool())\n")
    proc = subprocess.run([sys.executable, "-c", code], env={**os.environ, "PYTHONPATH": SRC},
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "already running" in proc.stdout
