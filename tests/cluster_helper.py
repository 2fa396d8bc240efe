"""A Dask LocalCluster in a process of its own, for the cluster fault tests (tests/test_hostile_cluster.py).

``python tests/cluster_helper.py`` starts a LocalCluster's scheduler on the loopback interface
and one worker process without a nanny (``dask worker --no-nanny``, one thread,
``NUMBA_NUM_THREADS=1``: a killed worker stays dead, no nanny restarts it), prints one JSON line
(the scheduler's address, this process's PID, which is the scheduler's, and the worker's PID)
once the worker has joined, and waits until it is killed. Killing this process kills the
scheduler; killing the worker leaves a scheduler with no worker. It exits when its parent does.
"""

import json
import os
import subprocess
import sys
import time

if __name__ == "__main__":
    import distributed

    parent = os.getppid()
    with distributed.LocalCluster(n_workers=0, host="127.0.0.1", dashboard_address=None) as cluster:
        worker = subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_worker", cluster.scheduler_address,
                                   "--no-nanny", "--nthreads", "1", "--no-dashboard"],
                                  env={**os.environ, "NUMBA_NUM_THREADS": "1"}, stdout=subprocess.DEVNULL)
        try:
            with distributed.Client(cluster) as client:
                client.wait_for_workers(1, timeout=120)
            print(json.dumps({"address": cluster.scheduler_address, "scheduler": os.getpid(),
                              "worker": worker.pid}), flush=True)
            while os.getppid() == parent:  # the test died: do not outlive it
                time.sleep(0.5)
        finally:
            worker.kill()
