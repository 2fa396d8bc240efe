"""How softpond's threads wait: numba's thread pool, started once per process, with a bounded spin.

A frame runs dozens of parallel kernels, each ending at a barrier where the threads wait for the
slowest. GNU OpenMP (numba's ``omp`` layer, the one its Linux wheels load) lets a waiting thread
spin for about 300,000 iterations before it sleeps. On a machine to itself that is the fastest
choice. But where other processes share the cores, the thread that the barrier waits for is
often the one the kernel scheduler has put aside. The spinning thread then holds the core it
would run on, and a frame with 2 threads ran 2-4 times slower than with 1 (docs/performance.md,
"Threads under load").

``start_pool`` launches numba's pool before softpond's first parallel kernel, with
``GOMP_SPINCOUNT`` set to ``SPIN_COUNT`` for the moment libgomp reads its settings (when it is
loaded). The environment is then restored exactly as it was: the program that imports softpond
keeps its own environment, and the processes it starts inherit nothing from softpond.

softpond leaves everything as it is when the program has chosen for itself: when
``OMP_WAIT_POLICY``, ``GOMP_SPINCOUNT`` or ``NUMBA_THREADING_LAYER`` is set, when
``numba.config.THREADING_LAYER`` was changed from its default, when numba's pool is already
running (something else ran a parallel kernel first), or when ``SOFTPOND_THREADS=leave``.
libgomp is loaded once per process, so another OpenMP user in the same process sees the same
spin count.

No bit depends on any of this: softpond's kernels have no reduction whose order depends on the
threads (docs/reproducibility.md).
"""

from __future__ import annotations

import os
import threading

# libgomp's spin iterations before a waiting thread sleeps; measured by scripts/thread_load.py
# (docs/performance.md, "Threads under load")
SPIN_COUNT = "1000"
# the variables by which a program chooses for itself; any of them set: softpond leaves the pool alone
USER_CHOICES = ("OMP_WAIT_POLICY", "GOMP_SPINCOUNT", "NUMBA_THREADING_LAYER")
OPT_OUT = "SOFTPOND_THREADS"  # =leave: start numba's pool as numba would

_lock = threading.Lock()
_state = {"started": False, "how": None}


def pool_choice() -> str:
    """What ``start_pool`` did or would do: ``"bounded spin"`` or why it leaves the pool as it is."""
    import numba
    from numba.np.ufunc import parallel

    if _state["how"] is not None:
        return _state["how"]
    if os.environ.get(OPT_OUT, "").strip().lower() == "leave":
        return f"left as numba starts it ({OPT_OUT}=leave)"
    for name in USER_CHOICES:
        if name in os.environ:
            return f"left as numba starts it ({name} is set)"
    if numba.config.THREADING_LAYER != "default":
        return "left as numba starts it (numba.config.THREADING_LAYER is set)"
    if parallel._is_initialized:
        return "left as it is (numba's pool was already running)"
    return "bounded spin"


def start_pool() -> str:
    """Start numba's thread pool the way the module docstring says, once; returns ``pool_choice``."""
    if _state["started"]:
        return _state["how"]
    with _lock:
        if _state["started"]:
            return _state["how"]
        from numba.np.ufunc import parallel

        how = pool_choice()
        if how == "bounded spin":
            os.environ["GOMP_SPINCOUNT"] = SPIN_COUNT  # read by libgomp when the pool loads it
            try:
                parallel._launch_threads()
            finally:
                del os.environ["GOMP_SPINCOUNT"]  # not set before (pool_choice): as it was
        else:
            parallel._launch_threads()
        _state.update(started=True, how=how)
        return how


# -- small kernels on the calling thread -----------------------------------------------------------

# Items below which a parallel kernel runs on the calling thread alone, per kind of work, for a
# pool of 2 threads; a pool of n threads shares work n/2 times as large as well, so its limit is
# 2/n of these. About 50-100 us of serial work on this machine type (scripts/kernel_times.py):
# waking the pool for less costs more than it saves where the machine is quiet, and where other
# processes share the cores each parallel kernel ends at a barrier that may wait a whole
# timeslice (milliseconds) for a thread the kernel scheduler set aside; a frame runs some forty
# kernels, most of them this small (docs/performance.md, "Small kernels on the calling thread").
SERIAL_BELOW = {
    "texels": 1 << 18,  # filling a target: a store per item (a fresh buffer's first touch faults its pages)
    "points": 1 << 14,  # transforming a position
    "vertices": 4096,  # a vertex's clip codes and screen position
    "triangles": 8192,  # a triangle's setup
    "pixels": 1024,  # shading a pixel
}


def serial_below(kind: str, threads: int) -> int:
    """``SERIAL_BELOW[kind]`` for a pool of ``threads`` (2/n of the 2-thread limit)."""
    return SERIAL_BELOW[kind] * 2 // max(threads, 2)


class sized:
    """``with sized(kind, items):`` runs the parallel kernels called in the block on the calling
    thread alone when ``items`` of work of this ``kind`` are too few to share among the pool's
    threads (``serial_below``). numba's parallel loop then runs its one chunk on the caller and
    no other thread wakes. The bits do not depend on it (no kernel's result depends on the
    threads: module docstring). A class, not a generator: a frame enters it some forty times,
    and work at or above the 2-thread limit is shared without asking numba for the pool's size."""

    __slots__ = ("kind", "items", "restore")

    def __init__(self, kind: str, items: int):
        self.kind, self.items, self.restore = kind, items, 0

    def __enter__(self):
        if self.items >= SERIAL_BELOW[self.kind]:  # shared by any pool (its limit is at most this)
            return self
        from numba.np.ufunc.parallel import get_num_threads, set_num_threads  # numba's own (``numba.*`` re-exports)

        n = get_num_threads()
        if n > 1 and self.items < serial_below(self.kind, n):
            set_num_threads(1)
            self.restore = n
        return self

    def __exit__(self, *exc):
        if self.restore:
            from numba.np.ufunc.parallel import set_num_threads

            set_num_threads(self.restore)
            self.restore = 0
        return False
