"""Batches of frames: the items of a sweep or an animation, where they render, and the data set.

``softpond sweep SWEEP.toml`` (``tools/sweep.py``) and ``softpond render --frames`` (``cli.py``)
both make a list of *items* and hand it here; docs/scale.md is the user's guide.

- **An item** is one ``softpond render``: a scene file (or the default scene), ``--set`` texts,
  a time, a size, whether every stage is kept. Its ``key`` is the SHA-256 of the canonical JSON
  of all of that plus the SHA-256 of the scene file's bytes and of every other file its scene
  reads (``Item.inputs``: meshes, MTL files, textures, heightmaps, by resolved path): what the
  item is, whatever its index. ``Item.command`` is the ``softpond render`` line that renders the
  same pixels alone.
- **Checked first**: ``check_items`` builds every item's scene and runs every check ``render()``
  runs before drawing (the scene file's and ``--set``'s, the camera on its path at the item's
  time, the memory budget), so a bad value in the last item fails before the first renders; the
  files the scene read (``files.scene_reads``) complete the item's key. The worker hashes what it
  reads too, and a result whose files differ from the key's (a file edited during the run, a
  worker with another copy at that path) fails its item rather than be recorded.
- **Where**: ``InProcess`` (``--workers 0``), ``LocalPool`` (``--workers N``: N processes
  started with ``spawn``, one numba thread each, warmed up before the first item) or ``OnDask``
  (``--scheduler ADDRESS``: a ``dask.distributed`` cluster). Workers return the encoded bytes
  (``render_item``) and this process writes them, so workers need no access to the outputs;
  they do need softpond and the scene file (and the images it names) at the same path.
- **The data set folder** (``Dataset``): ``dataset.json`` (what made it), ``images/NAME.png``,
  ``items/NAME.json`` (the item's record, written after its image: the item is complete when
  the record's key is the item's and the PNG's decoded pixels have the record's hash; it holds
  the camera the item was rendered with, ``passes.camera_record``),
  ``stages/NAME/`` (with stages) and ``manifest.csv`` (a first line saying how many items it
  lists and whether the run had ended, then one row per complete item; rewritten atomically
  every few seconds and at the end). Every file is written atomically
  (``softpond.outputs``); a rerun skips complete items, renders the rest and removes what a
  killed run left (temporaries whose writer is dead).

The hash of an image is the golden images' (``golden.pixel_hash``: SHA-256 of the decoded 8-bit
RGB pixels), so a manifest row and ``softpond render``'s PNG hashed the same way must agree
(tests/test_batch.py checks it), wherever the item rendered.
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import os
import re
import shlex
import signal
import socket
import sys
import threading
import time
import uuid
import warnings
from concurrent.futures import CancelledError
from dataclasses import dataclass, field, replace
from pathlib import Path

from ..cliargs import CliError

FORMAT = "softpond-dataset/1"
ITEM_FORMAT = "softpond-item/1"
MAX_ITEMS = 100_000
MANIFEST = "manifest.csv"
INFO = "dataset.json"
LOCK = "dataset.lock"  # held (flock) by the run writing the folder
MANIFEST_EVERY_S = 5.0  # the manifest is rewritten at most this often while items arrive
WARM_TIMEOUT_S = 900.0  # a cold numba cache compiles for minutes on a loaded machine
WARM_SIZE = (8, 8)  # the frame a worker renders to load its compiled code before the first item


# -- items --------------------------------------------------------------------------------------

def toml_value(v) -> str:
    """A Python value read from TOML written back as TOML (``--set`` texts): the same value
    when parsed again (floats by ``repr``, which round-trips exactly)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{json.dumps(str(k))} = {toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(f"no TOML value for {type(v).__name__}")


def scene_key_check(key: str):
    """The check of a dotted scene key (``water.material.spec_power``, ``mesh.0.scale``):
    ``config.key_check``."""
    from ..scene.config import key_check

    return key_check(key)


def set_text(key: str, value, base: Path) -> str:
    """``--set`` text for a scene key: a file path made absolute from ``base`` (the sweep file's
    folder, or the current folder for the command line's), so any worker reads the same file."""
    from ..scene import checks

    if scene_key_check(key) is checks.path and isinstance(value, str) and value:
        q = Path(value).expanduser()
        value = str(q if q.is_absolute() else (base / q).absolute())
    return f"{key}={toml_value(value)}"


def absolute_set(text: str) -> str:
    """A command line's ``--set`` text in the canonical form of ``set_text`` (its file path, if
    it sets one, absolute from the current folder, as ``softpond render`` reads it)."""
    from ..scene.config import parse_set

    doc = parse_set(text)
    key = text.partition("=")[0].strip()
    value = doc
    for part in key.split("."):
        value = value[part]
    return set_text(key, value, Path.cwd())


def file_sha256(path) -> str | None:
    if path is None:
        return None
    from ..scene.config import MAX_SCENE_BYTES
    from ..scene.files import read_regular_file

    return hashlib.sha256(read_regular_file(path, "scene", MAX_SCENE_BYTES)).hexdigest()


def _canonical(obj) -> bytes:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), ensure_ascii=True).encode()


@dataclass(frozen=True)
class Item:
    """One frame to render. ``params``: the values that vary between items, by key (``time``,
    ``size`` as [W, H], scene keys as ``table.key``), for the manifest; ``spec``: what the worker
    renders (``render_item``); ``key``: the identity (module docstring); ``inputs``: every file
    its scene reads (resolved path -> SHA-256), None until ``check_items`` loaded the scene."""

    index: int
    params: dict
    spec: dict
    key: str
    scene_sha256: str | None = None
    inputs: dict | None = None

    def with_inputs(self, inputs: dict) -> "Item":
        """This item keyed by the files its scene read (``item_key``)."""
        inputs = dict(inputs)
        return replace(self, inputs=inputs, key=item_key(self.spec, self.scene_sha256, inputs))

    @property
    def name(self) -> str:
        return f"{self.index:05d}"

    def command(self, output: str | None = None) -> str:
        """The ``softpond render`` line that renders this item's pixels alone."""
        s = self.spec
        argv = ["softpond", "render"] + ([s["scene"]] if s["scene"] else [])
        for text in s["sets"]:
            argv += ["--set", text]
        argv += ["--time", repr(s["time"])]
        if s["size"]:
            argv += ["--size", f"{s['size'][0]}x{s['size'][1]}"]
        for folder in s.get("allow", ()):
            argv += ["--allow-folder", folder]
        argv += ["-o", output or f"{self.name}.png"]
        return shlex.join(argv)


def make_item(index: int, params: dict, scene: str | None, scene_sha256: str | None, sets: list[str],
              time: float, size, stages: bool, allow=()) -> Item:
    """``allow``: the folders of ``--allow-folder`` (resolved); kept in the spec only when given,
    so that the keys of items without it stay what they were."""
    spec = {"scene": scene, "sets": list(sets), "time": float(time), "size": list(size) if size else None,
            "stages": bool(stages)}
    if allow:
        spec["allow"] = [str(a) for a in allow]
    return Item(index, dict(params), spec, item_key(spec, scene_sha256, None), scene_sha256)


def item_key(spec: dict, scene_sha256: str | None, inputs: dict | None) -> str:
    """An item's key: the SHA-256 of its spec, its scene file's hash and the hashes of the other
    files its scene reads (``inputs`` less the scene file; left out when there are none, so that
    the keys of items whose scene reads no other file stay what they were)."""
    scene = os.path.realpath(spec["scene"]) if spec["scene"] else None
    others = {p: h for p, h in (inputs or {}).items() if p != scene}
    ident = {"format": ITEM_FORMAT, "scene_sha256": scene_sha256, **spec}
    if others:
        ident["inputs"] = others
    return hashlib.sha256(_canonical(ident)).hexdigest()


def changed_input(expected: dict, got: dict | None) -> str | None:
    """The first file (resolved path) whose hash in ``got`` is not the one in ``expected``, or
    that only one of them has; None when they agree (a resume: the record's files and today's)."""
    got = got if isinstance(got, dict) else {}
    for path in sorted(set(expected) | set(got)):
        if expected.get(path) != got.get(path):
            return path
    return None


def unmatched_input(expected: dict, got: dict | None) -> str | None:
    """A file of ``expected`` whose content the worker's files (``got``) lack, or one of ``got``
    that ``expected`` lacks; None when they read the same contents. By content, not path: a
    worker may resolve the same shared file to another path (its mounts, its links)."""
    got = got if isinstance(got, dict) else {}
    missing = sorted(set(expected.values()) ^ set(got.values()))
    if not missing:
        return None
    return next((p for p, h in sorted(expected.items()) if h in missing), None) or \
        next(p for p, h in sorted(got.items()) if h in missing)


def prepare(spec: dict, scene=None):
    """The frame setup of an item (``framesetup.FrameSetup``, which ``render`` draws), every
    check of ``render()`` made except drawing: the scene file and ``--set`` values, the camera on
    its path at the item's time, the size, the memory budget. Raises what ``softpond render``
    would (SceneError, ValueError)."""
    from ..framesetup import frame_setup
    from ..scene import default_scene, load_scene

    if scene is None:  # (check_items passes the scene it loaded for several items)
        scene = (load_scene(spec["scene"], spec["sets"], spec.get("allow", ())) if spec["scene"] or spec["sets"]
                 else default_scene())
    overrides = {"size": tuple(spec["size"])} if spec["size"] else {}
    return frame_setup(scene, spec["time"], stages=spec["stages"], **overrides)


def check_items(items: list[Item], where) -> list[Item]:
    """Hold every item to ``prepare``'s checks before anything renders; the first problem as a
    CliError prefixed by ``where(item)`` (which item it is). Items of the same scene file and
    ``--set`` texts share one load of the scene. Returns the items keyed by the files their
    scene read (``Item.with_inputs``)."""
    from ..scene import default_scene, load_scene
    from ..scene.files import scene_reads

    cache: dict = {}
    out = []
    for item in items:
        s = item.spec
        try:
            ident = (s["scene"], tuple(s["sets"]), tuple(s.get("allow", ())))
            if ident not in cache:
                cache.clear()  # one scene at a time: an animation's frames share it
                with scene_reads() as reads:
                    scene = (load_scene(s["scene"], s["sets"], s.get("allow", ())) if s["scene"] or s["sets"]
                             else default_scene())
                cache[ident] = (scene, reads.files)
            prepare(s, cache[ident][0])
        except (ValueError, TypeError) as e:
            raise CliError(f"{where(item)}{str(e).splitlines()[0] if str(e) else type(e).__name__}") from None
        out.append(item.with_inputs(cache[ident][1]))
    return out


# -- rendering one item (in a worker) -----------------------------------------------------------

_FINGERPRINT = None


def code_fingerprint() -> str:
    """SHA-256 of softpond's own source files (paths and bytes): the client and every worker must
    run the same code for the items to have the same bits wherever they render (a version
    number does not change with every edit)."""
    global _FINGERPRINT
    if _FINGERPRINT is None:
        root = Path(__file__).resolve().parents[1]
        h = hashlib.sha256()
        for f in sorted(root.rglob("*.py")):
            h.update(f.relative_to(root).as_posix().encode() + b"\0" + f.read_bytes() + b"\0")
        _FINGERPRINT = h.hexdigest()
    return _FINGERPRINT


def worker_name() -> str:
    return f"{socket.gethostname()}:{os.getpid()}"


def render_item(spec: dict, threads: int | None = None) -> dict:
    """Render one item and encode it: the PNG bytes (``image.FAST_PNG``, as ``softpond render``
    writes them), the pixel hash, the stage folder's files when asked, timings. Runs in a
    worker; pure but for the timings. ``threads``: numba threads for this item (None: as set)."""
    import numpy as np

    from ..image import FAST_PNG, png_bytes, to_unorm8
    from ..pipeline import render
    from ..scene import SceneWarning
    from ..scene.files import scene_reads
    from .golden import pixel_hash, stage_hash

    t0 = time.perf_counter()
    if threads is not None:
        import numba

        numba.set_num_threads(max(1, min(threads, numba.config.NUMBA_NUM_THREADS)))
    with warnings.catch_warnings(), scene_reads() as reads:  # the client warned of the scene when it checked
        warnings.simplefilter("ignore", SceneWarning)
        setup = prepare(spec)
    t1 = time.perf_counter()
    frame = render(setup, stages="all" if spec["stages"] else None)
    t2 = time.perf_counter()
    rgb8 = to_unorm8(frame.final)
    out = {"png": png_bytes(rgb8, FAST_PNG), "sha256": pixel_hash(rgb8), "shape": list(np.shape(rgb8)),
           "stages": None, "stage_sha256": None, "inputs": reads.files}
    if spec["stages"]:
        from ..frametools import stage_files

        out["stages"] = list(stage_files(frame))
        out["stage_sha256"] = {name: stage_hash(arr) for name, arr in frame.stages.items()}
    out.update(load_s=t1 - t0, render_s=t2 - t1, item_s=time.perf_counter() - t0, worker=worker_name(),
               code=code_fingerprint(), camera=frame.stats["camera"])
    return out


def warm_up(spec: dict | None = None) -> tuple[str, str]:
    """Import the pipeline and render a tiny frame, so the first item does not pay numba's
    start (cache loads, or the compile on a cold cache); the worker's name and code. ``spec``:
    an item whose scene the frame is (a mesh scene needs kernels the default scene does not)."""
    from ..pipeline import render

    if spec is None:
        render(time=0.0, stages=None, size=WARM_SIZE)
    else:
        render(prepare(dict(spec, size=list(WARM_SIZE))), stages="all" if spec["stages"] else None)
    return worker_name(), code_fingerprint()


# -- where items render -------------------------------------------------------------------------

class Executor:
    """Runs ``render_item`` on specs; ``results(specs)`` yields (position, result) as each
    finishes. Use as a context manager: ``start_s`` is what starting (and warming) took."""

    label = ""
    start_s = 0.0
    warm_spec = None  # the item whose scene local workers warm up on (``run`` sets it)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False

    def results(self, specs):
        raise NotImplementedError


class InProcess(Executor):
    """Items one after another in this process (numba's threads as configured)."""

    label = "in this process"

    def __enter__(self):
        t0 = time.perf_counter()
        warm_up(self.warm_spec)
        self.start_s = time.perf_counter() - t0
        return self

    def results(self, specs):
        for i, spec in enumerate(specs):
            yield i, _outcome(i, lambda: render_item(spec))


class ItemFailed(RuntimeError):
    """An item's render raised in its worker: which item (``position`` in the specs), and why."""

    def __init__(self, position: int, error: BaseException):
        super().__init__(f"{type(error).__name__}: {' '.join(str(error).split())[:300]}")
        self.position, self.error, self.name = position, error, str(position)


def _outcome(position: int, get):
    """``get()``, the result of the item at ``position``; what its render raised as ItemFailed
    (an error of the item, not of the machinery: a worker that died is BrokenProcessPool)."""
    try:
        return get()
    except (ValueError, TypeError, ArithmeticError, MemoryError, RecursionError) as e:
        raise ItemFailed(position, e) from e


def _init_worker(parent: int, barrier, spec=None) -> None:
    """A local pool process: Ctrl-C is the parent's to handle; exit when the parent is gone (a
    killed sweep leaves no worker behind); warm up, then wait for the others."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)

    def watch():
        while os.getppid() == parent:
            time.sleep(0.5)
        os._exit(1)

    threading.Thread(target=watch, daemon=True).start()
    try:
        warm_up(spec)
    except BaseException:
        barrier.abort()
        raise
    try:
        barrier.wait(WARM_TIMEOUT_S)
    except threading.BrokenBarrierError:  # another worker failed, or the parent gave up: no item comes
        os._exit(1)


def _noop() -> int:
    return os.getpid()


class LocalPool(Executor):
    """``n`` processes of this machine (``spawn``: no fork of a process whose numba threads run),
    each with ``NUMBA_NUM_THREADS=1``; all warmed up before the first item."""

    def __init__(self, n: int):
        self.n = n
        self.label = f"on {n} local worker process{'es' if n != 1 else ''}"
        self.pool = None

    def __enter__(self):
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor
        from concurrent.futures.process import BrokenProcessPool

        t0 = time.perf_counter()
        ctx = multiprocessing.get_context("spawn")
        barrier = ctx.Barrier(self.n)  # the workers wait for each other: no item starts before all are warm
        saved = os.environ.get("NUMBA_NUM_THREADS")
        os.environ["NUMBA_NUM_THREADS"] = "1"  # read by each child as it starts (spawned below)
        try:
            self.pool = ProcessPoolExecutor(self.n, mp_context=ctx, initializer=_init_worker,
                                            initargs=(os.getpid(), barrier, self.warm_spec))
            warm = [self.pool.submit(_noop) for _ in range(self.n)]  # one process started per submit
        finally:
            if saved is None:
                os.environ.pop("NUMBA_NUM_THREADS", None)
            else:
                os.environ["NUMBA_NUM_THREADS"] = saved
        try:
            for f in warm:  # done once every worker is past the barrier; a worker that died breaks the pool
                f.result()
        except BaseException as e:  # a worker failed, or Ctrl-C: the others stop waiting, and exit
            barrier.abort()
            self._stop()
            if isinstance(e, BrokenProcessPool):
                raise RuntimeError("a worker process failed to start (run with --workers 0 to see why)") from None
            raise
        self.start_s = time.perf_counter() - t0
        return self

    def _stop(self) -> None:
        if self.pool is not None:
            self.pool.shutdown(wait=True, cancel_futures=True)
            self.pool = None

    def __exit__(self, *exc):
        self._stop()
        return False

    def results(self, specs):
        from concurrent.futures import as_completed

        futures = {self.pool.submit(render_item, spec, 1): i for i, spec in enumerate(specs)}
        try:
            for f in as_completed(futures):
                i = futures.pop(f)
                yield i, _outcome(i, f.result)
        finally:
            for f in futures:
                f.cancel()


def _dask_warm() -> tuple[str, str]:
    import numba

    numba.set_num_threads(1)
    return warm_up()


CLUSTER_POLL_S = 0.05  # how often the client looks for finished items (and, each second, at the cluster)
NO_WORKER_S = 20.0  # a cluster with no worker for this long ends the run (a restarted worker is back sooner)
SCHEDULER_CALL_S = 5.0  # a question to the scheduler unanswered for this long: the scheduler is lost
CLOSE_S = 5.0  # closing the client of a cluster that went away waits at most this long
_ADDRESS = re.compile(r"(tcp|tls|ws|wss)://(\[[0-9A-Fa-f:.]+\]|[A-Za-z0-9_.-]+):([0-9]{1,5})/?")


class ClusterError(RuntimeError):
    """The cluster went away under a run: no worker left for ``NO_WORKER_S``, the scheduler lost,
    a worker that died under an item. One line; the command exits 1, the data set keeps every
    complete item and its manifest (docs/scale.md, "When the cluster fails")."""


def check_scheduler_address(text: str) -> tuple[str, int]:
    """(host, port) of a ``--scheduler`` address, PROTOCOL://HOST:PORT with PROTOCOL tcp, tls,
    ws or wss; CliError naming the flag otherwise (before any connection is tried: a Client
    built on a malformed address waits 40 s in its finalizer)."""
    from ..scene.checks import show_value

    m = _ADDRESS.fullmatch(text) if isinstance(text, str) else None
    if m is None or not 1 <= int(m.group(3)) <= 65535:
        raise CliError(f"--scheduler: expected an address PROTOCOL://HOST:PORT (tcp, tls, ws or wss), e.g. "
                       f"tcp://HOST:8786, got {show_value(text)}")
    return m.group(2).strip("[]"), int(m.group(3))


def _client_class():
    """distributed's Client, with a finalizer that waits at most ``CLOSE_S``: the stock one waits
    twice the connect timeout for a scheduler that is gone, after the run has ended."""
    from distributed import Client

    class RunClient(Client):
        def __del__(self):
            try:
                if self.status not in ("closed", "newly-created"):
                    self.close(timeout=CLOSE_S)
            except BaseException:  # noqa: BLE001 - a finalizer of a lost cluster: nothing to report to
                pass

    return RunClient


class OnDask(Executor):
    """The workers of a ``dask.distributed`` scheduler at ``address``; every worker warmed up
    (a worker that dies while it warms up leaves its warm-up to another: the run goes on with
    those left, the label counts those that warmed up; ``WARM_TIMEOUT_S`` bounds the wait).

    Faults end the run in bounded time with a ``ClusterError`` (docs/scale.md): the client polls
    its futures, and each second asks the scheduler how many workers it has (an answer slower
    than ``SCHEDULER_CALL_S``, or the client's connection lost: the scheduler is gone; no worker
    for ``NO_WORKER_S``: the cluster is gone)."""

    def __init__(self, address: str, connect_timeout: float = 20.0):
        self.address = address
        self.connect_timeout = connect_timeout
        self.client = None
        self.label = f"on the Dask cluster at {address}"
        self._no_worker_since = None
        self._checked = 0.0

    def __enter__(self):
        host, port = check_scheduler_address(self.address)
        t0 = time.perf_counter()
        try:  # a plain TCP connection first: an address with nothing behind it fails here, no Client built
            socket.create_connection((host, port), timeout=self.connect_timeout).close()
        except OSError as e:
            raise CliError(f"--scheduler {self.address}: cannot connect ({e.strerror or type(e).__name__})") from None
        self._quiet_logs()
        try:
            self.client = _client_class()(self.address, timeout=self.connect_timeout, set_as_default=False)
        except (OSError, TimeoutError) as e:
            self._restore_logs()
            raise CliError(f"--scheduler {self.address}: cannot connect ({' '.join(str(e).split())[:200]})") from None
        try:
            workers = list(self.client.scheduler_info()["workers"])
            if not workers:
                raise CliError(f"--scheduler {self.address}: the cluster has no workers")
            # One warm-up per worker, placed on it but free to run elsewhere: pinned to its worker
            # (allow_other_workers=False), the warm-up of a worker killed while it warmed waited
            # for that worker forever, and the run with it; now a survivor runs it.
            warm = [self.client.submit(_dask_warm, workers=[w], allow_other_workers=True, pure=False)
                    for w in workers]
            warmed = set()
            for _, f in self._as_done({f.key: (i, f) for i, f in enumerate(warm)}, "warming up", WARM_TIMEOUT_S):
                name, code = self._result(f, "warming up")
                if code != code_fingerprint():
                    raise CliError(f"--scheduler: worker {name} runs other softpond code than this one "
                                   "(install the same softpond on every worker; docs/scale.md)")
                warmed.add(name)
            self.label = f"on {len(warmed)} Dask worker{'s' if len(warmed) != 1 else ''} at {self.address}"
        except BaseException:
            self.__exit__()
            raise
        self.start_s = time.perf_counter() - t0
        return self

    def __exit__(self, *exc):
        if self.client is not None:
            try:
                self.client.close(timeout=CLOSE_S)
            except BaseException:  # noqa: BLE001 - a cluster that is gone cannot be closed in time
                pass
            self.client = None
        self._restore_logs()
        return False

    def _quiet_logs(self) -> None:
        """distributed's loggers (each has its own level) and asyncio's to CRITICAL while the run
        goes: a lost worker or scheduler is reported in one line, not in its warnings and tracebacks."""
        import logging

        names = ["distributed", "asyncio"]
        names += [n for n in logging.root.manager.loggerDict if n.startswith("distributed.")]
        self._levels = {n: logging.getLogger(n).level for n in names}
        for n in names:
            logging.getLogger(n).setLevel(logging.CRITICAL)

    def _restore_logs(self) -> None:
        """The levels as they were, after the tasks a lost cluster left (a gather that never ended:
        "Task exception was never retrieved") were collected while the loggers are still quiet."""
        import gc
        import logging

        gc.collect()
        for n, level in getattr(self, "_levels", {}).items():
            logging.getLogger(n).setLevel(level)
        self._levels = {}

    def _check_cluster(self, doing: str) -> None:
        """Once a second while nothing finishes: ClusterError when the scheduler is lost or the
        cluster has had no worker for ``NO_WORKER_S``."""
        now = time.monotonic()
        if now - self._checked < 1.0:
            return
        self._checked = now
        if self.client.status not in ("running",):
            raise ClusterError(f"--scheduler {self.address}: lost the scheduler while {doing} "
                               f"(client {self.client.status})")
        try:
            info = self.client.sync(self.client.scheduler.identity, n_workers=0, callback_timeout=SCHEDULER_CALL_S)
        except BaseException as e:  # noqa: BLE001 - OSError, CommClosedError, TimeoutError: it is gone
            if isinstance(e, KeyboardInterrupt):
                raise
            raise ClusterError(f"--scheduler {self.address}: lost the scheduler while {doing} "
                               f"({type(e).__name__})") from None
        if info.get("n_workers", 0):
            self._no_worker_since = None
        elif self._no_worker_since is None:
            self._no_worker_since = now
        elif now - self._no_worker_since > NO_WORKER_S:
            raise ClusterError(f"--scheduler {self.address}: no worker left for {NO_WORKER_S:g} s while {doing}")

    def _result(self, f, doing: str):
        """A finished future's result. Fetching it can wait (its data was on a worker that died:
        the scheduler computes it again, on a worker that may never come) or fail (the scheduler
        died meanwhile): the cluster is watched while it waits, and a ClusterError ends it."""
        while True:
            try:
                return f.result(timeout=1.0)
            except TimeoutError:
                self._check_cluster(doing)
            except OSError:
                self._checked = 0.0
                self._check_cluster(doing)  # raises ClusterError when the scheduler is gone
                raise
            except CancelledError as e:  # the cluster dropped it: distributed's FutureCancelledError
                # (e.g. "scheduler-connection-lost"), which escaped as a traceback
                self._checked = 0.0
                self._check_cluster(doing)  # the scheduler gone: "lost the scheduler"
                raise ClusterError(f"--scheduler {self.address}: the cluster cancelled a result while {doing} "
                                   f"({type(e).__name__})") from None

    def _as_done(self, futures: dict, doing: str, limit_s: float | None = None):
        """(position, future) of each future as it finishes, the cluster watched meanwhile; a
        future the cluster lost (cancelled, its worker killed) is a ClusterError, and so is
        waiting more than ``limit_s`` seconds for them all."""
        from distributed import as_completed

        done = as_completed([f for _, f in futures.values()], loop=self.client.loop)
        self._no_worker_since, self._checked = None, time.monotonic()
        start = time.monotonic()
        while not done.is_empty():
            batch = done.next_batch(block=False)
            if not batch:
                if limit_s is not None and time.monotonic() - start > limit_s:
                    raise ClusterError(f"--scheduler {self.address}: still {doing} after {limit_s:g} s")
                self._check_cluster(doing)
                time.sleep(CLUSTER_POLL_S)
                continue
            for f in batch:
                i = futures.pop(f.key)[0]
                if f.status in ("cancelled", "lost") or (f.status == "error" and _cluster_fault(f)):
                    if self.client.status != "running":
                        raise ClusterError(f"--scheduler {self.address}: lost the scheduler while {doing} "
                                           f"(client {self.client.status})")
                    why = "cancelled" if f.status != "error" else type(f.exception()).__name__
                    raise ClusterError(f"--scheduler {self.address}: the cluster lost an item while {doing} "
                                       f"({why}: its worker or the scheduler died)")
                yield i, f

    def results(self, specs):
        futures = {}  # key -> (position, future); a future is dropped once its result is written
        for i, spec in enumerate(specs):
            f = self.client.submit(render_item, spec, 1, pure=False, key=f"softpond-item-{i}-{uuid.uuid4().hex[:12]}")
            futures[f.key] = (i, f)
        try:
            for i, f in self._as_done(futures, "rendering"):
                yield i, _outcome(i, lambda: self._result(f, "rendering"))
        finally:
            if futures and self.client is not None and self.client.status == "running":
                try:
                    self.client.cancel([f for _, f in futures.values()])
                except BaseException:  # noqa: BLE001 - the cluster is going away: nothing left to cancel
                    pass


def _cluster_fault(f) -> bool:
    """Whether an errored future failed for the cluster's sake (KilledWorker: its worker died on
    it, again and again; a comm error), not for the item's."""
    try:
        e = f.exception(timeout=SCHEDULER_CALL_S)
    except BaseException:  # noqa: BLE001
        return True
    return type(e).__name__ in ("KilledWorker", "CommClosedError", "FutureCancelledError", "CancelledError")


def executor_for(workers: int | None, scheduler: str | None) -> Executor:
    """The executor of ``--workers`` / ``--scheduler`` (checked by ``check_executor_args``)."""
    if scheduler:
        return OnDask(scheduler)
    n = default_workers() if workers is None else workers
    return InProcess() if n == 0 else LocalPool(n)


def default_workers() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


MAX_WORKERS = 1024


def parse_workers(text: str) -> int:
    import argparse

    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--workers: expected a number of processes, got {text!r}") from None
    if not 0 <= n <= MAX_WORKERS:
        raise argparse.ArgumentTypeError(f"--workers: must be in 0..{MAX_WORKERS} (0: in this process), got {text!r}")
    return n


def add_executor_args(p) -> None:
    p.add_argument("--workers", type=parse_workers, default=None, metavar="N",
                   help=f"worker processes on this machine, one numba thread each (default: one per core, "
                        f"{default_workers()} here; 0: render in this process)")
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="render on the workers of this dask.distributed scheduler, e.g. tcp://HOST:8786 "
                        "(pip install 'softpond[dask]'; docs/scale.md)")


def check_executor_args(args) -> None:
    """``--workers`` / ``--scheduler`` before any work: one of them, a scheduler address with a
    protocol, dask.distributed installed for it."""
    if args.scheduler is None:
        return
    if args.workers is not None:
        raise CliError("--workers: not with --scheduler (the cluster's workers render)")
    check_scheduler_address(args.scheduler)
    try:
        import distributed  # noqa: F401 - the optional extra, checked before any work
    except ImportError:
        raise CliError("--scheduler: needs dask.distributed (pip install 'softpond[dask]')") from None


# -- the data set folder ------------------------------------------------------------------------

_PNG_END = b"\x00\x00\x00\x00IEND\xaeB`\x82"  # the IEND chunk: a PNG without it was cut short


def png_sha256(path) -> str | None:
    """The pixel hash (``golden.pixel_hash``) of an 8-bit RGB PNG file; None when it is missing,
    not one, or cut short (Pillow decodes a PNG that lacks its end)."""
    import numpy as np
    from PIL import Image

    from .golden import pixel_hash

    try:
        data = Path(path).read_bytes()
        if not data.endswith(_PNG_END):
            return None
        with Image.open(io.BytesIO(data)) as im:
            if im.mode != "RGB" or im.format != "PNG":
                return None
            return pixel_hash(np.asarray(im))
    except (OSError, ValueError, SyntaxError):
        return None


def is_dataset(folder: Path) -> bool:
    """Whether a folder is a data set (its ``dataset.json``), or one that a run killed before it
    wrote ``dataset.json`` left: the lock and empty subfolders (temporaries aside)."""
    from ..outputs import is_temporary

    folder = Path(folder)
    try:
        info = json.loads((folder / INFO).read_text())
        return isinstance(info, dict) and info.get("format") == FORMAT
    except (OSError, ValueError):
        pass
    try:
        for e in os.listdir(folder):
            if e in Dataset.SUBFOLDERS and (folder / e).is_dir() and not (folder / e).is_symlink():
                if any(not is_temporary(x) for x in os.listdir(folder / e)):
                    return False
            elif e != LOCK and not is_temporary(e):
                return False
    except OSError:
        return False
    return True


def check_subfolders(root: Path, flag: str) -> None:
    """A data set's ``images/``, ``items/``, ``stages/`` are its own folders: a symbolic link
    there (or anything but a folder) would send the writes of a resume elsewhere; CliError."""
    from ..scene.checks import show_value

    for sub in Dataset.SUBFOLDERS:
        p = Path(root) / sub
        if p.is_symlink() or (os.path.lexists(p) and not p.is_dir()):
            what = f"a symbolic link (-> {show_value(os.readlink(p))})" if p.is_symlink() else "not a folder"
            raise CliError(f"{flag}: {show_value(str(p))} is {what}: a data set's {sub}/ must be its own folder; "
                           "refusing to write through it")


def clear_debris(folder: Path) -> list[Path]:
    """Remove the temporaries of killed writers in ``folder`` (``outputs.remove_debris`` for
    each file a temporary there was meant to become)."""
    from ..outputs import is_temporary, remove_debris

    try:
        entries = os.listdir(folder)
    except OSError:
        return []
    targets = set()
    for e in entries:
        if is_temporary(e):
            core = e[1:-len(".tmp")]
            core = core[:-len(".old")] if core.endswith(".old") else core
            targets.add(core.rpartition(".")[0])
    removed = []
    for name in sorted(targets):
        removed += remove_debris(Path(folder) / name)
    return removed


@dataclass
class Summary:
    total: int
    complete_before: int
    rendered: int = 0
    wall_s: float = 0.0
    start_s: float = 0.0
    items_s: float = 0.0  # from the first item submitted to the last written
    store_s: float = 0.0  # this process writing the items (images, records), fsyncs included
    png_bytes: int = 0  # the encoded images received

    @property
    def items_per_s(self) -> float:
        return self.rendered / self.items_s if self.items_s > 0 else 0.0


class Dataset:
    """A data set folder (module docstring). ``Dataset.open`` validates it before any work."""

    SUBFOLDERS = ("images", "items", "stages")

    def __init__(self, root: Path, shown: str):
        self.root = root
        self.shown = shown

    @classmethod
    def check(cls, path, flag: str) -> "Dataset":
        """Validate the folder without writing: missing (its parent must exist), empty, or a
        data set (``dataset.json``); anything else is refused."""
        from ..outputs import set_target

        root = set_target(path, flag, recognise=is_dataset, what="softpond data set")
        check_subfolders(root, flag)
        return cls(root, str(path))

    def create(self, info: dict) -> None:
        """Make the folder (or take an existing one) for this run: locked against a second run
        writing it at the same time, the debris of killed runs removed, ``dataset.json`` written."""
        import fcntl

        from ..outputs import write_file

        self.root.mkdir(exist_ok=True)
        self._lock = os.open(self.root / LOCK, os.O_RDWR | os.O_CREAT | getattr(os, "O_CLOEXEC", 0), 0o666)
        try:
            fcntl.flock(self._lock, fcntl.LOCK_EX | fcntl.LOCK_NB)  # released when this process ends
        except BlockingIOError:
            os.close(self._lock)
            raise CliError(f"{self.shown}: another softpond run is writing this data set folder") from None
        check_subfolders(self.root, self.shown)
        for sub in self.SUBFOLDERS:
            (self.root / sub).mkdir(exist_ok=True)
        check_subfolders(self.root, self.shown)  # (made by another process between the two?)
        for folder in (self.root, *(self.root / s for s in self.SUBFOLDERS)):
            clear_debris(folder)
        write_file(self.root / INFO, (json.dumps({"format": FORMAT, "code": code_fingerprint(), **info}, indent=1)
                                      + "\n").encode())

    def release(self) -> None:
        if getattr(self, "_lock", None) is not None:
            os.close(self._lock)  # closing the descriptor releases the flock
            self._lock = None

    def image(self, item: Item) -> Path:
        return self.root / "images" / f"{item.name}.png"

    def record_path(self, item: Item) -> Path:
        return self.root / "items" / f"{item.name}.json"

    def stages(self, item: Item) -> Path:
        return self.root / "stages" / item.name

    def stored(self, item: Item) -> dict | None:
        """The record stored for the item's name, whatever its key, or None."""
        try:
            rec = json.loads(self.record_path(item).read_text())
        except (OSError, ValueError):
            return None
        return rec if isinstance(rec, dict) and rec.get("format") == ITEM_FORMAT else None

    def record(self, item: Item) -> dict | None:
        """The item's record when the item is complete (module docstring), else None."""
        rec = self.stored(item)
        if rec is None or rec.get("key") != item.key:
            return None
        if png_sha256(self.image(item)) != rec.get("sha256"):
            return None
        if item.spec["stages"] and not (self.stages(item) / "contact_sheet.png").is_file():
            return None
        return rec

    def store(self, item: Item, result: dict, run: str) -> dict:
        """Write an item: its stages (a set), its image, then its record (what makes it complete)."""
        from ..outputs import AtomicSet, write_file

        if result["stages"] is not None:
            with AtomicSet(self.stages(item)) as s:
                for rel, data in result["stages"]:
                    s.write(rel, data)
        write_file(self.image(item), result["png"])
        h, w = result["shape"][:2]
        rec = {"format": ITEM_FORMAT, "index": item.index, "name": item.name, "key": item.key,
               "params": item.params, "image": f"images/{item.name}.png",
               "stages": f"stages/{item.name}" if result["stages"] is not None else None,
               "sha256": result["sha256"], "width": w, "height": h,
               "render_s": round(result["render_s"], 6), "item_s": round(result["item_s"], 6),
               "worker": result["worker"], "run": run, "code": result["code"],
               "command": item.command(), "spec": item.spec, "stage_sha256": result["stage_sha256"],
               "camera": result["camera"], "inputs": result["inputs"]}
        write_file(self.record_path(item), (json.dumps(rec, indent=1) + "\n").encode())
        return rec

    def write_manifest(self, items: list[Item], records: dict[int, dict], param_keys: list[str],
                       ended: bool = True) -> None:
        """``manifest.csv``: its first line says what it covers (``manifest_status``), then a header
        and one row per complete item. ``ended``: written as the run ended (else while items
        still arrive: a kill leaves it behind the records, and it says so)."""
        from ..outputs import write_file

        columns = ["index", "name", "image", *param_keys, "sha256", "width", "height", "render_s", "item_s",
                   "worker", "run", "key", "command", *CAMERA_COLUMNS]
        buf = io.StringIO()
        listed = sum(1 for item in items if item.index in records)
        buf.write(manifest_status(listed, len(items), ended) + "\n")
        out = csv.writer(buf, lineterminator="\n")
        out.writerow(columns)
        for item in items:
            rec = records.get(item.index)
            if rec is None:
                continue
            row = {**{k: rec[k] for k in columns if k in rec}, **{k: manifest_value(item.params.get(k), k)
                                                                  for k in param_keys}, **camera_columns(rec)}
            out.writerow([row.get(c, "") for c in columns])
        write_file(self.root / MANIFEST, buf.getvalue().encode())

    def stale(self, items: list[Item]) -> int:
        """How many records in ``items/`` belong to no item of this run (kept, not listed)."""
        names = {it.name for it in items}
        try:
            return sum(1 for e in os.listdir(self.root / "items") if e.endswith(".json") and e[:-5] not in names)
        except OSError:
            return 0


MANIFEST_STATUS = "# softpond-manifest/1"


def manifest_status(listed: int, total: int, ended: bool) -> str:
    """The manifest's first line: how many of the run's items it lists, and whether the run had
    ended when it was written (``state=ended``) or was still rendering (``state=running``: a
    kill then leaves it up to ``MANIFEST_EVERY_S`` behind ``items/``). A CSV reader skips it as
    a comment (pandas ``comment="#"``; ``read_manifest``)."""
    stamp = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
    return (f"{MANIFEST_STATUS} items={listed} of={total} state={'ended' if ended else 'running'} "
            f"written={stamp}")


def read_manifest(path) -> tuple[dict, list[dict]]:
    """(status, rows) of a ``manifest.csv``: the first line's ``key=value`` fields (``items``,
    ``of`` as int, ``state``, ``written``) and the rows as ``csv.DictReader`` gives them."""
    with open(path, newline="") as f:
        head = f.readline()
        if not head.startswith(MANIFEST_STATUS):
            raise ValueError(f"{path}: not a softpond manifest (its first line is not {MANIFEST_STATUS} ...)")
        status = dict(kv.split("=", 1) for kv in head.split()[2:] if "=" in kv)
        for k in ("items", "of"):
            status[k] = int(status[k])
        return status, list(csv.DictReader(f))
CAMERA_COLUMNS = ("eye", "target", "view", "projection")  # the manifest's columns of an item's camera


def camera_columns(record: dict) -> dict:
    """The manifest's camera columns of an item's record (``passes.camera_record``): eye, target
    and the view and projection matrices as JSON (exact floats); empty for a record without one."""
    cam = record.get("camera") or {}
    return {k: json.dumps(cam[k]) for k in CAMERA_COLUMNS if k in cam}


def manifest_value(v, key: str | None = None) -> str:
    """A parameter as the manifest's CSV shows it: numbers and words as themselves, sizes as
    WxH, other lists as JSON."""
    if v is None:
        return ""
    if key == "size":
        return f"{v[0]}x{v[1]}"
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float, str)):
        return repr(v) if isinstance(v, float) else str(v)
    return json.dumps(v)


def bar(total: int, quiet: bool, desc: str):
    """A tqdm progress bar on stderr, shown only on a terminal and without -q."""
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit="item", file=sys.stderr, leave=False,
                disable=quiet or not sys.stderr.isatty())


def run(items: list[Item], dataset: Dataset, executor: Executor, param_keys: list[str], *, info: dict,
        quiet: bool = False, say=None) -> Summary:
    """Render every item of ``items`` that is not complete in ``dataset``, on ``executor``;
    write each as it arrives, the manifest every few seconds and at the end."""
    say = say or (lambda msg: None)
    t_start = time.perf_counter()
    dataset.create(info)
    try:
        records: dict[int, dict] = {}
        changed: dict[str, int] = {}  # a file whose edit makes items render again -> how many
        for item in items:
            rec = dataset.record(item)
            if rec is not None:
                records[item.index] = rec
            elif item.inputs and (old := dataset.stored(item)) is not None and isinstance(old.get("inputs"), dict):
                path = changed_input(item.inputs, old["inputs"])
                if path is not None:
                    changed[path] = changed.get(path, 0) + 1
    except BaseException:
        dataset.release()
        raise
    pending = [it for it in items if it.index not in records]
    summary = Summary(len(items), len(records))
    run_id = uuid.uuid4().hex
    stale = dataset.stale(items)
    say(f"softpond: {len(items)} item{'s' if len(items) != 1 else ''}, {len(records)} already complete"
        + (f"; {stale} record{'s' if stale != 1 else ''} of items not in this run kept, not listed" if stale else ""))
    for path, n in sorted(changed.items()):
        say(f"softpond: {n} item{'s' if n != 1 else ''} render again: {path} changed since "
            f"{'they were' if n != 1 else 'it was'} rendered")
    last = time.perf_counter()
    try:
        if pending:
            if isinstance(executor, LocalPool) and executor.n > len(pending):  # no idle processes to start
                executor = LocalPool(len(pending))
            executor.warm_spec = pending[0].spec  # the workers warm up on the kernels the items need
            with executor:
                if not isinstance(executor, InProcess):
                    say(f"softpond: {executor.label[3:]} ready in {executor.start_s:.1f} s")
                say(f"softpond: rendering {len(pending)} item{'s' if len(pending) != 1 else ''} {executor.label}")
                t0 = time.perf_counter()
                with bar(len(pending), quiet, "items") as progress:
                    for pos, result in executor.results([it.spec for it in pending]):
                        if result["code"] != code_fingerprint():
                            raise ItemFailed(pos, RuntimeError(f"{result['worker']} runs other softpond code than "
                                                               "this process: the bits may differ"))
                        item = pending[pos]
                        path = None if item.inputs is None else unmatched_input(item.inputs, result["inputs"])
                        if path is not None:
                            raise ItemFailed(pos, RuntimeError(
                                f"{path} changed after the items were checked, or {result['worker']} reads "
                                "another file at that path: its pixels would not be the item's (run again)"))
                        t1 = time.perf_counter()
                        records[item.index] = dataset.store(item, result, run_id)
                        summary.store_s += time.perf_counter() - t1
                        summary.png_bytes += len(result["png"])
                        summary.rendered += 1
                        progress.update(1)
                        if time.perf_counter() - last > MANIFEST_EVERY_S:
                            dataset.write_manifest(items, records, param_keys, ended=False)
                            last = time.perf_counter()
                summary.items_s = time.perf_counter() - t0
                summary.start_s = executor.start_s
    except ItemFailed as e:
        e.name = pending[e.position].name
        raise
    finally:
        try:
            dataset.write_manifest(items, records, param_keys)
        finally:
            dataset.release()
        summary.wall_s = time.perf_counter() - t_start
    return summary


def run_command(items: list[Item], dataset: Dataset, executor: Executor, param_keys: list[str], *, info: dict,
                quiet: bool, say) -> Summary | None:
    """``run`` for a command: its summary line, or the one-line error of an item that failed or a
    worker that died (None: exit 1; what was complete stays, the manifest lists it)."""
    from concurrent.futures.process import BrokenProcessPool

    try:
        summary = run(items, dataset, executor, param_keys, info=info, quiet=quiet, say=say)
    except ItemFailed as e:
        print(f"softpond: error: item {e.name} failed: {e}", file=sys.stderr)
        return None
    except ClusterError as e:
        print(f"softpond: error: {' '.join(str(e).split())}; the data set keeps every complete item, "
              f"listed in {Path(dataset.shown) / MANIFEST}", file=sys.stderr)
        return None
    except (BrokenProcessPool, RuntimeError) as e:
        print(f"softpond: error: {' '.join(str(e).split()) or type(e).__name__} (a worker process died?)",
              file=sys.stderr)
        return None
    rate = f" ({summary.items_per_s:.2f} items/s)" if summary.rendered else ""
    say(f"softpond: rendered {summary.rendered} item{'s' if summary.rendered != 1 else ''} in "
        f"{summary.items_s:.1f} s{rate}; {summary.complete_before} were complete; "
        f"manifest: {Path(dataset.shown) / MANIFEST}")
    return summary


def animated_png(paths: list[Path], step_s: float) -> bytes:
    """An animated PNG (APNG, Pillow's writer) of the PNG files ``paths``, ``step_s`` seconds a
    frame, looping; every frame is decoded first (memory: all frames at once)."""
    from PIL import Image

    from ..image import FAST_PNG

    frames = []
    for p in paths:
        with Image.open(p) as im:
            frames.append(im.convert("RGB"))
    buf = io.BytesIO()
    frames[0].save(buf, format="PNG", save_all=True, append_images=frames[1:], duration=max(1, round(step_s * 1000)),
                   loop=0, compress_level=FAST_PNG)
    return buf.getvalue()
