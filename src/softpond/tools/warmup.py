"""``softpond warmup``: compile every kernel a command can need, ahead of time, on all cores.

A first run compiles softpond's numba kernels for this CPU (a minute or more on a slow machine;
later runs load them from numba's cache: docs/performance.md, "The first run and the kernel
cache"). numba
compiles one kernel at a time per process, so ``warmup`` hands the kernels to several processes
(``--jobs``, default: every core), the costliest first.

Which kernels: ``softpond/data/kernels.json`` lists every kernel that softpond's commands call
from Python with the argument types they call it with (its callees compile inside it). The list
is made by ``python scripts/kernel_signatures.py``, which runs ``workloads`` (every golden case,
the default scene with its stages, a port kit, mesh scenes included) on an empty cache and
records numba's compile events; tests/test_warmup.py runs them on a warm cache and fails when
the list and what they call differ. A kernel is compiled by its exact signature
(``Dispatcher.compile``), the same cache entry as a call with those types makes.

A record argument (``Water``, ``Frags``, ...) is spelled with its field names, and reading the
list checks them against the record's class: a field added, removed or renamed since the list
was made is ``StaleKernelList`` ("kernels.json is stale: run ..."), before any kernel compiles,
where the stale types used to reach numba and fail inside it (an ``IndexError`` at the test
suite's warm-up). The list holds no timings: the costliest kernels are handed out first by the
first run's estimates (``firstrun.estimates``, ``data/compile_estimates.json``).
"""

from __future__ import annotations

import json
import os
import sys
import time

from ..cliargs import CliError

KERNELS_FILE = "kernels.json"
REMAKE = "python scripts/kernel_signatures.py"  # the command that rewrites the list


class StaleKernelList(CliError):
    """The shipped list spells a record whose class has changed since the list was made."""


def kernel_list() -> list[dict]:
    """The shipped list, ``{"kernel": "module.qualname", "args": "the numba types, as
    ``spell_args`` writes them"}`` per kernel, each signature read back (``signature``) so that a
    stale record is ``StaleKernelList`` here, before anything compiles."""
    from .. import resources

    entries = json.loads((resources.data_dir() / KERNELS_FILE).read_text())["kernels"]
    for e in entries:
        signature(e["args"])
    return entries


def _record(qualname: str):
    """The NamedTuple class ``module.Class`` of a kernel's record argument."""
    import importlib

    module, _, name = qualname.rpartition(".")
    return getattr(importlib.import_module(module), name)


def _checked_record(qualname: str, fields: tuple):
    """The record class ``qualname``, whose fields must be ``fields`` (as the list names them)."""
    cls = _record(qualname)
    if tuple(cls._fields) != tuple(fields):
        now, listed = set(cls._fields), set(fields)
        what = "; ".join(filter(None, (
            f"new field{'s' if len(now - listed) > 1 else ''} {', '.join(sorted(now - listed))}" if now - listed else "",
            f"no field{'s' if len(listed - now) > 1 else ''} {', '.join(sorted(listed - now))}" if listed - now else "",
        ))) or "its fields in another order"
        raise StaleKernelList(f"{KERNELS_FILE} is stale: {qualname} has {what} since the list was made: run {REMAKE}")
    return cls


def _types_namespace() -> dict:
    from numba.core import types

    ns = {name: getattr(types, name) for name in dir(types) if not name.startswith("_")}
    ns["named"] = lambda qualname, members: types.NamedTuple(
        tuple(members.values()), _checked_record(qualname, tuple(members)))
    ns["named_uni"] = lambda qualname, dtype, fields: types.NamedUniTuple(
        dtype, len(fields), _checked_record(qualname, fields))
    return ns


def spell(t) -> str:
    """A numba type as an expression ``signature`` reads back: its ``repr`` (numba's types print
    as their constructors), except a named tuple (the kernels' records, ``Frags``, ``Water``, ...),
    whose repr does not say where its class lives, and the tuples that may hold one. A record is
    spelled with its field names (``named('module.Class', {'field': type, ...})``), which
    ``signature`` checks against the class."""
    from numba.core import types

    def members(ts):
        return "(" + "".join(f"{spell(x)}, " for x in ts) + ")"

    if isinstance(t, (types.NamedTuple, types.NamedUniTuple)):
        cls = t.instance_class
        where = f"{cls.__module__}.{cls.__qualname__}"
        if isinstance(t, types.NamedUniTuple):
            return f"named_uni({where!r}, {spell(t.dtype)}, {tuple(cls._fields)!r})"
        return f"named({where!r}, {{{', '.join(f'{f!r}: {spell(x)}' for f, x in zip(cls._fields, t.types))}}})"
    if isinstance(t, types.UniTuple):
        return f"UniTuple({spell(t.dtype)}, {t.count})"
    if isinstance(t, types.Tuple):
        return f"Tuple({members(t.types)})"
    return repr(t)


def spell_args(args) -> str:
    """A kernel's argument types as the list holds them (``spell`` of each, as a tuple)."""
    return "(" + "".join(f"{spell(a)}, " for a in args) + ")"


def signature(args_repr: str) -> tuple:
    """The argument types that ``spell_args`` wrote."""
    sig = eval(args_repr, {"__builtins__": {}}, _types_namespace())  # noqa: S307 - the shipped list
    return tuple(sig)


def dispatcher(name: str):
    import importlib

    module, _, qualname = name.rpartition(".")
    return getattr(importlib.import_module(module), qualname)


def compile_one(entry: dict) -> tuple[str, float, bool]:
    """Compile (or load from the cache) one listed kernel: (name, seconds, compiled)."""
    disp = dispatcher(entry["kernel"])
    sig = signature(entry["args"])
    t0 = time.perf_counter()
    disp.compile(sig)
    return entry["kernel"], time.perf_counter() - t0, bool(disp._cache_misses.get(sig))


def cache_location() -> str:
    import numba

    return (numba.config.CACHE_DIR or "beside softpond's modules (their __pycache__ folders; numba's user "
                                      "cache folder where those are not writable)")


def warm(jobs: int | None = None, say=print) -> dict:
    """Compile every listed kernel on ``jobs`` processes (one: in this process); what it did.
    The costliest first by the first run's estimates; a kernel they do not time (no default
    render calls it) is taken for as costly as the costliest."""
    from ..firstrun import estimates

    cost = estimates()
    unknown = max(cost.values(), default=0.0)
    entries = sorted(kernel_list(), key=lambda e: -cost.get(e["kernel"], unknown))
    jobs = max(1, min(jobs or os.cpu_count() or 1, len(entries)))
    t0 = time.perf_counter()
    say(f"softpond warmup: {len(entries)} kernels on {jobs} process{'es' if jobs > 1 else ''} "
        f"(numba's cache: {cache_location()})")
    done = []

    def report(result):
        name, seconds, compiled = result
        done.append(result)
        say(f"softpond warmup: [{len(done)}/{len(entries)}] {name.rsplit('.', 1)[-1]} "
            f"{'compiled in' if compiled else 'loaded from the cache in'} {seconds:.1f} s")

    if jobs == 1:
        for e in entries:
            report(compile_one(e))
    else:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor, as_completed

        with ProcessPoolExecutor(jobs, mp_context=multiprocessing.get_context("spawn")) as pool:
            for f in as_completed([pool.submit(compile_one, e) for e in entries]):
                report(f.result())
    wall = time.perf_counter() - t0
    n_compiled = sum(1 for r in done if r[2])
    say(f"softpond warmup: {len(entries)} kernels ready in {wall:.1f} s ({n_compiled} compiled, "
        f"{len(entries) - n_compiled} already in the cache)")
    return {"kernels": len(entries), "compiled": n_compiled, "wall_s": wall}


# -- what the list is made from (scripts/kernel_signatures.py, tests/test_warmup.py) -------------

def workloads():
    """(label, callable): what softpond's commands run, every kernel a command can reach: every
    golden case as ``golden check`` renders and hashes it (mesh scenes and the ray-traced water
    included), the settings ``softpond bench`` sweeps that no case uses (float64 precision,
    supersampling, nearest maps, a LOD bias), a frame's stage files as ``render --stages``
    writes them, a port kit, and the probe of ``compare --probe`` and ``render --probe`` (the
    sampler's addressing it calls from Python, per filter: ``probe.footprint``)."""
    import tempfile

    from ..pipeline import render
    from ..scene import default_scene
    from . import export, golden

    def stage_folder():
        from ..frametools import stage_files

        frame = render(default_scene(), time=0.0, stages="all", size=(64, 48))
        for _ in stage_files(frame, "npy"):
            pass

    def kit():
        with tempfile.TemporaryDirectory() as tmp:
            scene, t, label = export.resolve_case("example_gltf")
            export.write_kit(scene, t, os.path.join(tmp, "kit"), label=label)

    def setting(**kw):  # render settings no golden case uses (softpond bench sweeps them)
        return lambda: render(default_scene(), time=0.0, size=(32, 24), **kw)

    def probe_pixel(**kw):  # one water pixel's whole computation, with these sampler filters
        import numpy as np

        from .. import probe
        from ..framesetup import frame_setup

        setup = frame_setup(default_scene(), 0.0, stages=True, size=(32, 24), **kw)
        frame = render(setup, stages="all")
        ys, xs = np.nonzero(frame.stages["water_mask"] > 0)
        probe.probe(setup, (int(xs[0]), int(ys[0])), frame=frame)

    out = [(f"golden {c.name}", (lambda c=c: golden.render_and_hash(c))) for c in golden.CASES]
    out += [(f"render {k}={v!r}", setting(**{k: v})) for k, v in
            (("precision", "float64"), ("supersample", 2), ("map_filter", "nearest"), ("lod_bias", -1.0))]
    out += [(f"probe {kw}", (lambda kw=kw: probe_pixel(**kw))) for kw in
            ({}, {"wave_filter": "nearest"}, {"wave_filter": "bilinear", "map_filter": "trilinear"})]
    return out + [("render --stages", stage_folder), ("export example_gltf", kit)]


def called_kernels() -> list[dict]:
    """Run ``workloads`` in this process and return the kernels called from Python, as the list
    holds them (sorted). A kernel compiled here is seen by numba's compile events (the outermost
    only: a callee compiles inside its caller); in a process whose kernels come from the cache,
    numba counts a cache hit only for a kernel called from Python (a callee loads inside it)."""
    from numba.core import event
    from numba.core.registry import CPUDispatcher

    found: set = set()
    depth = [0]

    class Outermost(event.Listener):
        def on_start(self, ev):
            depth[0] += 1

        def on_end(self, ev):
            depth[0] -= 1
            if not depth[0]:
                d = ev.data["dispatcher"]
                found.add((f"{d.py_func.__module__}.{d.py_func.__qualname__}", spell_args(ev.data["args"])))

    with event.install_listener("numba:compile", Outermost()):
        for _, run in workloads():
            run()
    for mod in [m for name, m in list(sys.modules.items()) if name.startswith("softpond.")]:
        for obj in list(vars(mod).values()):
            if isinstance(obj, CPUDispatcher) and obj.py_func.__module__ == mod.__name__:
                found.update((f"{mod.__name__}.{obj.py_func.__qualname__}", spell_args(sig))
                             for sig, hits in obj._cache_hits.items() if hits)
    return [{"kernel": k, "args": a} for k, a in sorted(found)]


def _cmd_warmup(args) -> int:
    if args.jobs is not None and args.jobs < 1:
        raise CliError(f"--jobs: {args.jobs}: expected a count of processes >= 1")
    say = (lambda msg: None) if args.quiet else (lambda msg: print(msg, file=sys.stderr, flush=True))
    warm(args.jobs, say)
    return 0


def register(subparsers) -> None:
    p = subparsers.add_parser("warmup", help="compile every kernel ahead (a first run otherwise compiles them)",
                              description="Compile every numba kernel softpond's commands can need for this CPU "
                                          "(mesh scenes and --physical included) into numba's cache, on several "
                                          "processes (docs/performance.md, 'The first run and the kernel cache').")
    p.add_argument("--jobs", type=int, default=None, help="processes (default: every core)")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress messages")
    p.set_defaults(func=_cmd_warmup)
