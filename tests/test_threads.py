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


SIZED_CHILD = r"""
import json, time
import numba
from softpond import threads
from softpond.jit import njit, prange

@njit(parallel=True)
def who(out):
    for i in prange(out.shape[0]):
        out[i] = numba.get_thread_id()

import numpy as np
numba.set_num_threads(2)
seen = {}
for kind in threads.SERIAL_BELOW:
    limit = threads.serial_below(kind, 2)
    with threads.sized(kind, limit - 1):
        inside_small = numba.get_num_threads()
        ids = np.zeros(4096, np.int64)
        who(ids)
        small_ids = sorted(set(ids.tolist()))
    with threads.sized(kind, limit):
        inside_large = numba.get_num_threads()
    seen[kind] = [inside_small, small_ids, inside_large, numba.get_num_threads()]
try:
    with threads.sized("pixels", 1):
        raise KeyError("inside")
except KeyError:
    pass
seen["after_error"] = numba.get_num_threads()
seen["limits"] = [threads.SERIAL_BELOW["pixels"]] + [threads.serial_below("pixels", n) for n in (1, 2, 4, 16)]
print(json.dumps(seen))
"""


@pytest.mark.skipif((os.cpu_count() or 1) < 2, reason="needs two cores for a pool of two threads")
def test_a_small_kernel_runs_on_the_calling_thread_and_the_pool_comes_back():
    """``threads.sized``: below its kind's limit for the pool (``serial_below``) the block's parallel kernels run on the calling
    thread alone (numba's thread id 0 for every iteration), at the limit the pool is used; the
    thread count is restored after the block, also when the block raises."""
    base = {k: v for k, v in os.environ.items() if k != "NUMBA_NUM_THREADS"}
    proc = subprocess.run([sys.executable, "-c", SIZED_CHILD], env={**base, "PYTHONPATH": SRC, "NUMBA_NUM_THREADS": "2"},
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    seen = json.loads(proc.stdout.strip().splitlines()[-1])
    assert seen.pop("after_error") == 2
    base, *limits = seen.pop("limits")
    assert limits == [base, base, base // 2, base // 8]  # a larger pool shares smaller work
    for kind, (inside_small, small_ids, inside_large, after) in seen.items():
        assert inside_small == 1 and small_ids == [0], (kind, seen[kind])
        assert inside_large == 2 and after == 2, (kind, seen[kind])
