"""Fixtures the whole suite shares: the kernels warmed before the first test (and the kernels a
test calls that the warm-up does not compile, named in the summary), and the port kits of
tests/test_gl_port.py and tests/test_wgpu_port.py.

The suite runs on several processes with pytest-xdist (README's ``-n 2``) as well as on one: the
warm-up then runs once, in the controller, before the workers start, the kits are exported once
for all workers, and the summary gathers every worker's list."""

import fcntl
import functools
import os
import subprocess
import sys
from pathlib import Path

import pytest
from numba.core import event

# Every process a test starts runs this tree's softpond, as the tests themselves do (pyproject's
# pythonpath = ["src"]). Without it a child that imports softpond, or the softpond command, ran
# the installed copy: on CI (pip install '.[test]', not editable) that copy's kernel cache is
# cold, and the first children compiled every kernel again, a second warm-up spread over the
# tests. The installed product is checked by .ci/installed.
_SRC = str(Path(__file__).resolve().parents[1] / "src")
if _SRC not in os.environ.get("PYTHONPATH", "").split(os.pathsep):
    os.environ["PYTHONPATH"] = os.pathsep.join([_SRC, *filter(None, [os.environ.get("PYTHONPATH")])])


def _warm() -> None:
    from softpond.tools import warmup

    warmup.warm(jobs=None, say=lambda msg: None)


def pytest_sessionstart(session):
    """Under xdist the controller warms the kernels before it starts the workers (xdist starts
    them in its own, later, sessionstart): two workers warming a cold cache at once would compile
    every kernel twice, on two processes each."""
    if session.config.pluginmanager.hasplugin("dsession"):
        _warm()


@pytest.fixture(scope="session", autouse=True)
def _warm_kernels(request):
    """Every kernel a command can need compiled (or loaded from the cache) before the first test,
    as ``softpond warmup`` does: in a fresh clone the cache is cold, and a command that compiles
    prints the first run's notice on stderr, so without this whether a test's command says one
    line or several would depend on which test ran first. tests/test_warmup.py tests the notice
    and the warm-up themselves, each on a cache of its own. An xdist worker finds them in the
    cache its controller filled (``pytest_sessionstart``)."""
    if not hasattr(request.config, "workerinput"):
        _warm()
    with event.install_listener("numba:compile", _Outermost()):
        yield


_seen: set = set()
_compiled: set = set()  # (kernel, argument types) compiled at a call from Python (outermost)
_unlisted: list[tuple[str, str]] = []  # (kernel, test) for each such call the warm-up list lacks


class _Outermost(event.Listener):
    """numba's compile events of kernels called from Python (not of the callees they compile)."""

    depth = 0

    def on_start(self, ev):
        self.depth += 1

    def on_end(self, ev):
        self.depth -= 1
        if not self.depth:
            f = ev.data["dispatcher"].py_func
            _compiled.add((f"{f.__module__}.{f.__qualname__}", tuple(ev.data["args"])))


def _called() -> set:
    """(kernel, argument types) of every softpond kernel called from Python in this process:
    those compiled at such a call, and those of listed kernels loaded from the cache (numba
    counts a cache hit at a call from Python, and for a callee only while its caller compiles:
    so the hits of kernels the list does not name at all, the callees, are left out)."""
    from numba.core.registry import CPUDispatcher

    found = {c for c in _compiled if c[0].startswith("softpond.")}
    names = {k for k, _ in _listed()}
    for name, mod in list(sys.modules.items()):
        if name.startswith("softpond."):
            for obj in list(vars(mod).values()):
                if isinstance(obj, CPUDispatcher) and f"{name}.{obj.py_func.__qualname__}" in names:
                    found |= {(f"{name}.{obj.py_func.__qualname__}", sig) for sig, n in obj._cache_hits.items() if n}
    return found


@pytest.hookimpl(trylast=True)
def pytest_runtest_teardown(item):
    """Note each kernel a test called with argument types that the warm-up list does not hold
    (a writeable array where the passes hand a read-only one): on a fresh clone's cold cache
    that test compiles it, tens of seconds. The terminal summary names them."""
    from softpond.tools import warmup

    new = _called() - _seen
    _seen.update(new)
    if new and _listed():
        _unlisted.extend((name, item.nodeid) for name, sig in sorted(new, key=str)
                         if (name, warmup.spell_args(sig)) not in _listed())


@functools.lru_cache(maxsize=1)
def _listed() -> frozenset:
    """The warm-up list's (kernel, argument types); empty where the list cannot be read (the
    warm-up itself and tests/test_warmup.py say why)."""
    from softpond.tools import warmup

    try:
        return frozenset((e["kernel"], e["args"]) for e in warmup.kernel_list())
    except (OSError, ValueError, KeyError):
        return frozenset()


def pytest_sessionfinish(session):
    """An xdist worker hands its list to the controller, whose summary names them."""
    if hasattr(session.config, "workeroutput"):
        session.config.workeroutput["softpond_unlisted"] = _unlisted


@pytest.hookimpl(optionalhook=True)
def pytest_testnodedown(node, error):
    """The controller's side of ``pytest_sessionfinish`` (an xdist hook: absent without xdist)."""
    _unlisted.extend(tuple(x) for x in getattr(node, "workeroutput", {}).get("softpond_unlisted", []))


def pytest_terminal_summary(terminalreporter):
    if _unlisted:
        terminalreporter.section("kernels called with types softpond warmup does not compile (a cold cache "
                                 "compiles each in its test)")
        for name, test in _unlisted:
            terminalreporter.write_line(f"{name}  in {test}")


from softpond.tools import export


@pytest.fixture(scope="session")
def kits(tmp_path_factory):
    """case -> exported kit folder, each case exported once per run (the GL and the WebGPU
    port's modules judge the same cases: a kit is 0.6 s or more each, 40 cases). The kits are
    inputs no test writes: a test that alters one copies it first (``_edited_kit``). Under xdist
    the workers share one folder (their base temporary folders' parent, one per run), and a
    lock per case makes the first worker that asks export it while another waits for it;
    ``write_kit`` switches a whole kit in at once, so a kit that is there is complete."""
    base = tmp_path_factory.getbasetemp()
    root = (base.parent if os.environ.get("PYTEST_XDIST_WORKER") else base) / "kits"
    root.mkdir(exist_ok=True)

    def get(case):
        kit = root / case / "kit"
        (root / case).mkdir(exist_ok=True)
        with open(root / case / ".lock", "w") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)
            if not (kit / "manifest.json").is_file():
                scene, t, label = export.resolve_case(case)
                export.write_kit(scene, t, kit, label=label)
        return kit

    return get


@pytest.fixture
def run_cli(capsys):
    """``run_cli(*ARGS)``: ``softpond ARGS`` in this process through ``cli.main`` (the same
    parser, commands and exit codes, argparse's SystemExit included), as a CompletedProcess of
    its exit code, stdout and stderr. For checks of what a command prints and returns, where a
    real process adds only an interpreter's start and softpond's imports (a second or more a
    command, much more under load); a test about the process itself (its exit status, signals,
    what it leaves running) runs one."""
    from softpond.cli import main

    def run(*args):
        argv = [str(a) for a in args]
        capsys.readouterr()
        try:
            code = main(argv)
        except SystemExit as e:
            code = e.code
        out, err = capsys.readouterr()
        return subprocess.CompletedProcess(["softpond", *argv], code, out, err)

    return run
