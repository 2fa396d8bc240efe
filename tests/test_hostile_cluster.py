"""A dying cluster under a sweep (issue 24, finding 4): every fault ends the run by itself, in
the time docs/scale.md ("When the cluster fails") states, with one line, a non-zero exit code,
the data set consistent (every item complete or absent) and the manifest written.

Real processes: a LocalCluster's scheduler and one worker in processes of their own
(tests/cluster_helper.py), a real ``softpond sweep`` subprocess, SIGKILL for the worker and for the
scheduler once a few items are in. Small: one worker thread, 16 x 16 items.
"""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

import softpond
from softpond.tools import batch

distributed = pytest.importorskip("distributed")

HERE = Path(__file__).resolve().parent
ENV = {**os.environ, "PYTHONPATH": str(Path(softpond.__file__).resolve().parents[1]), "NUMBA_NUM_THREADS": "1"}
for _k in ("SOFTPOND_FAULT_AT", "SOFTPOND_FAULT_TRACE", "SOFTPOND_NO_EXCHANGE"):
    ENV.pop(_k, None)

SWEEP = """
output = "ds"
[sweep]
mode = "product"
[sweep.params]
time = [0.0, 0.25, 0.5, 0.75, 1.0, 1.25, 1.5, 1.75, 2.0, 2.25, 2.5, 2.75]
size = ["16x16", "16x12", "12x16", "12x12"]
"""


@contextlib.contextmanager
def _cluster(n: int = 1, env=None):
    """The cluster helper's line (address, scheduler PID, worker PIDs) of a fresh cluster of
    ``n`` workers; every process gone afterwards."""
    p = subprocess.Popen([sys.executable, str(HERE / "cluster_helper.py"), str(n)], env=env or ENV,
                         stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    line = ""
    try:
        line = p.stdout.readline()
        assert line, "the cluster helper did not start"
        yield json.loads(line)
    finally:
        for pid in [p.pid, *(json.loads(line)["workers"] if line else [])]:
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        p.wait(timeout=30)


@pytest.fixture
def cluster():
    """(address, scheduler PID, worker PID) of a fresh cluster of one worker."""
    with _cluster() as info:
        yield info["address"], info["scheduler"], info["worker"]


def _sweep_until(tmp_path, address, items: int):
    """A sweep subprocess on the cluster, once ``items`` items of it are complete."""
    (tmp_path / "sweep.toml").write_text(SWEEP)
    p = subprocess.Popen([sys.executable, "-m", "softpond", "sweep", str(tmp_path / "sweep.toml"), "--scheduler",
                          address], env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 240
    while time.monotonic() < deadline and p.poll() is None:
        d = tmp_path / "ds" / "items"
        if d.is_dir() and len([e for e in os.listdir(d) if e.endswith(".json")]) >= items:
            return p
        time.sleep(0.2)
    p.kill()
    pytest.fail(f"the sweep did not reach {items} items: {p.communicate()[1][-2000:]}")


def _assert_ended_cleanly(p, tmp_path, bound_s: float, needle):
    t0 = time.monotonic()
    try:
        _, err = p.communicate(timeout=bound_s)
    except subprocess.TimeoutExpired:
        p.kill()
        pytest.fail(f"the sweep did not end within {bound_s:g} s of the fault")
    took = time.monotonic() - t0
    assert p.returncode == 1, err
    errors = [ln for ln in err.splitlines() if ln.startswith("softpond: error:")]
    needles = (needle,) if isinstance(needle, str) else needle
    assert len(errors) == 1 and any(n in errors[0] for n in needles), err
    assert "Traceback" not in err and "Exception" not in err, err
    ds = tmp_path / "ds"
    status, rows = batch.read_manifest(ds / "manifest.csv")
    assert status["state"] == "ended" and status["of"] == 48
    names = sorted(e[:-5] for e in os.listdir(ds / "items") if e.endswith(".json"))
    assert status["items"] == len(rows) == len(names) < 48  # every record listed, and the run did not finish
    assert [r["name"] for r in rows] == names
    for r in rows:  # each listed item complete: its PNG decodes to its record's hash
        assert batch.png_sha256(ds / r["image"]) == r["sha256"]
    assert not [e for e in os.listdir(ds / "images") if e.startswith(".")]  # no temporaries
    return took, err


def test_a_sweep_whose_only_worker_is_killed_ends_within_the_bound(cluster, tmp_path):
    address, _, worker = cluster
    p = _sweep_until(tmp_path, address, 3)
    os.kill(worker, signal.SIGKILL)
    bound = batch.NO_WORKER_S + 1.0 + batch.CLOSE_S + 10.0  # docs/scale.md, + slack for a loaded machine
    # two clean endings, by which the client sees the worker go first: the item it was rendering
    # reported lost, or no worker left after waiting NO_WORKER_S for one to come back
    took, err = _assert_ended_cleanly(p, tmp_path, bound, ("the cluster lost an item",
                                                           f"no worker left for {batch.NO_WORKER_S:g} s"))
    if "no worker left" in err:
        assert took >= batch.NO_WORKER_S - 1.0  # it waited for a worker to come back before giving up


def test_a_sweep_whose_scheduler_is_killed_ends_within_the_bound(cluster, tmp_path):
    address, scheduler, _ = cluster
    p = _sweep_until(tmp_path, address, 3)
    os.kill(scheduler, signal.SIGKILL)
    bound = 1.0 + batch.SCHEDULER_CALL_S + batch.CLOSE_S + 10.0
    _assert_ended_cleanly(p, tmp_path, bound, "lost the scheduler")


def test_a_worker_killed_while_it_warms_up_leaves_the_sweep_to_the_other(tmp_path):
    """One of two workers killed during the warm-up: the sweep waited with 0 records past 240 s
    (its warm-up task was pinned to the dead worker, and the scheduler kept it for a worker that
    never came). Now the survivor takes it, and the sweep finishes there, every item complete."""
    marks = tmp_path / "marks"
    marks.mkdir()
    env = {**ENV, "SOFTPOND_TEST_WARM_MARKS": str(marks), "SOFTPOND_TEST_WARM_SLEEP": "3"}
    with _cluster(2, env) as info:
        (tmp_path / "sweep.toml").write_text(SWEEP)
        p = subprocess.Popen([sys.executable, "-m", "softpond", "sweep", str(tmp_path / "sweep.toml"), "--scheduler",
                              info["address"]], env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            deadline = time.monotonic() + 120
            while not os.listdir(marks) and p.poll() is None and time.monotonic() < deadline:
                time.sleep(0.05)
            warming = [int(m) for m in os.listdir(marks)]
            assert warming and set(warming) <= set(info["workers"]), (warming, info)
            os.kill(warming[0], signal.SIGKILL)  # in its warm-up (it sleeps 3 s before it warms)
            survivor = next(w for w in info["workers"] if w != warming[0])
            try:
                _, err = p.communicate(timeout=120)
            except subprocess.TimeoutExpired:
                records = len(list((tmp_path / "ds" / "items").glob("*.json")))
                pytest.fail(f"the sweep did not end within 120 s of the kill ({records} records)")
        finally:
            p.kill()
            p.wait()
    assert p.returncode == 0, err
    assert "Traceback" not in err
    status, rows = batch.read_manifest(tmp_path / "ds" / "manifest.csv")
    assert status["state"] == "ended" and status["items"] == status["of"] == len(rows) == 48
    assert {int(r["worker"].rsplit(":", 1)[1]) for r in rows} == {survivor}
    for r in rows:
        assert batch.png_sha256(tmp_path / "ds" / r["image"]) == r["sha256"]


def test_a_warm_up_that_never_ends_fails_within_its_bound(tmp_path, monkeypatch):
    """A worker that hangs in its warm-up (here it sleeps 60 s) ends the start of the run with a
    ClusterError after WARM_TIMEOUT_S (lowered here), not a wait without end."""
    marks = tmp_path / "marks"
    marks.mkdir()
    monkeypatch.setattr(batch, "WARM_TIMEOUT_S", 3.0)
    with _cluster(1, {**ENV, "SOFTPOND_TEST_WARM_MARKS": str(marks), "SOFTPOND_TEST_WARM_SLEEP": "60"}) as info:
        t0 = time.monotonic()
        with pytest.raises(batch.ClusterError, match="still warming up after 3 s"):
            with batch.OnDask(info["address"]):
                pass
        assert time.monotonic() - t0 < 3.0 + batch.CLOSE_S + 10.0
        assert os.listdir(marks)  # it was warming up


@pytest.mark.parametrize("address, needle", [
    ("foo://127.0.0.1:8786", "expected an address PROTOCOL://HOST:PORT"),
    ("tcp://127.0.0.1", "expected an address PROTOCOL://HOST:PORT"),
    ("tcp://[::1", "expected an address PROTOCOL://HOST:PORT"),
    ("tcp://127.0.0.1:1", "cannot connect"),
])
def test_a_bad_scheduler_address_is_one_line_and_ends_at_once(tmp_path, address, needle):
    (tmp_path / "sweep.toml").write_text(SWEEP)
    t0 = time.monotonic()
    p = subprocess.run([sys.executable, "-m", "softpond", "sweep", str(tmp_path / "sweep.toml"), "--scheduler",
                        address], env=ENV, capture_output=True, text=True, timeout=120)
    assert time.monotonic() - t0 < 30.0  # no wait in a finalizer (it used to be 40 s)
    assert p.returncode == 2, p.stderr
    errors = [ln for ln in p.stderr.splitlines() if ln.startswith("softpond: error:")]
    assert len(errors) == 1 and needle in errors[0] and "Traceback" not in p.stderr, p.stderr
    assert "TimeoutError" not in p.stderr


def test_a_result_the_cluster_cancelled_is_a_cluster_error_not_a_traceback():
    """A sweep whose scheduler was killed while a result was fetched ended in a traceback now and
    then: distributed raises FutureCancelledError ("scheduler-connection-lost"), which the
    fetch did not catch. It is the cluster's error now, said in one line: "lost the scheduler"
    when the scheduler is gone, else that the cluster cancelled the result."""
    from concurrent.futures import CancelledError

    from softpond.tools import batch

    class Cancelled:
        def result(self, timeout):
            raise CancelledError("softpond-item-8 cancelled for reason: scheduler-connection-lost")

    def executor(scheduler_gone: bool):
        ex = object.__new__(batch.OnDask)
        ex.address, ex._checked = "tcp://127.0.0.1:1", 0.0

        def check(doing):
            if scheduler_gone:
                raise batch.ClusterError(f"--scheduler {ex.address}: lost the scheduler while {doing} (OSError)")

        ex._check_cluster = check
        return ex

    with pytest.raises(batch.ClusterError, match="lost the scheduler while rendering"):
        executor(True)._result(Cancelled(), "rendering")
    with pytest.raises(batch.ClusterError, match="cancelled a result while rendering"):
        executor(False)._result(Cancelled(), "rendering")
