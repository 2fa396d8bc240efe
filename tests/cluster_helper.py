"""A Dask LocalCluster in a process of its own, for the cluster fault tests (tests/test_hostile_cluster.py).

``python tests/cluster_helper.py [N]`` starts a LocalCluster's scheduler on the loopback
interface and N worker processes (default 1) without a nanny (``dask worker --no-nanny``, one
thread, ``NUMBA_NUM_THREADS=1``: a killed worker stays dead, no nanny restarts it), prints one
JSON line (the scheduler's address, this process's PID, which is the scheduler's, the first
worker's PID and every worker's) once the workers have joined, and waits until it is killed.
Killing this process kills the scheduler; killing a worker leaves a scheduler with one worker
fewer. It exits when its parent does.

With ``SOFTPOND_TEST_WARM_MARKS=DIR`` in the environment each worker loads this file as a Dask
preload (``dask_setup``): its softpond warm-up first creates ``DIR/PID`` (the worker's PID), then
sleeps ``SOFTPOND_TEST_WARM_SLEEP`` seconds (default 3) before warming up, so a test can kill a
worker while it warms up.
"""

import json
import os
import subprocess
import sys
import time
from pathlib import Path


def dask_setup(worker) -> None:
    """Dask's preload hook, in each worker process: mark and slow its softpond warm-up."""
    marks = os.environ.get("SOFTPOND_TEST_WARM_MARKS")
    if not marks:
        return
    from softpond.tools import batch

    real = batch.warm_up

    def slow_warm_up(spec=None):
        (Path(marks) / str(os.getpid())).touch()
        time.sleep(float(os.environ.get("SOFTPOND_TEST_WARM_SLEEP", "3")))
        return real(spec)

    batch.warm_up = slow_warm_up


if __name__ == "__main__":
    import distributed

    n = int(sys.argv[1]) if len(sys.argv) > 1 else 1
    parent = os.getppid()
    preload = ["--preload", str(Path(__file__).resolve())] if os.environ.get("SOFTPOND_TEST_WARM_MARKS") else []
    with distributed.LocalCluster(n_workers=0, host="127.0.0.1", dashboard_address=None) as cluster:
        workers = [subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_worker", cluster.scheduler_address,
                                     "--no-nanny", "--nthreads", "1", "--no-dashboard", *preload],
                                    env={**os.environ, "NUMBA_NUM_THREADS": "1"}, stdout=subprocess.DEVNULL)
                   for _ in range(n)]
        try:
            with distributed.Client(cluster) as client:
                client.wait_for_workers(n, timeout=120)
            print(json.dumps({"address": cluster.scheduler_address, "scheduler": os.getpid(),
                              "worker": workers[0].pid, "workers": [w.pid for w in workers]}), flush=True)
            while os.getppid() == parent:  # the test died: do not outlive it
                time.sleep(0.5)
        finally:
            for w in workers:
                w.kill()
