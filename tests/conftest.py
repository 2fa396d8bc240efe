"""Fixtures the whole suite shares: the kernels warmed before the first test, and the port kits
of tests/test_gl_port.py and tests/test_wgpu_port.py."""

import os

import pytest
from numba.core import event


@pytest.fixture(scope="session", autouse=True)
def _warm_kernels():
    """Every kernel a command can need compiled (or loaded from the cache) before the first test,
    as ``softpond warmup`` does: in a fresh clone the cache is cold, and a command that compiles
    prints the first run's notice on stderr, so without this whether a test's command says one
    line or several would depend on which test ran first. tests/test_warmup.py tests the notice
    and the warm-up themselves, each on a cache of its own."""
    from softpond.tools import warmup

    warmup.warm(jobs=None, say=lambda msg: None)
    with event.install_listener("numba:compile", _CompiledInTests()):
        yield


class _CompiledInTests(event.Listener):
    """numba's compile events after the warm-up, outermost only: a kernel a test calls with
    argument types the warm-up list does not hold (a writeable array where the passes hand a
    read-only one) compiles inside that test, tens of seconds on a fresh clone's cold cache.
    The terminal summary names each with its test (``pytest_terminal_summary``)."""

    def __init__(self):
        self.depth = 0

    def on_start(self, ev):
        self.depth += 1

    def on_end(self, ev):
        self.depth -= 1
        if not self.depth:
            f = ev.data["dispatcher"].py_func
            if f.__module__.startswith("softpond."):
                _compiled_in_tests.append((f"{f.__module__}.{f.__qualname__}", os.environ.get("PYTEST_CURRENT_TEST", "?")))


_compiled_in_tests: list[tuple[str, str]] = []


def pytest_terminal_summary(terminalreporter):
    if _compiled_in_tests:
        terminalreporter.section("kernels compiled during the tests (not by the warm-up: a cold cache pays each)")
        for name, test in _compiled_in_tests:
            terminalreporter.write_line(f"{name}  in {test.rsplit(' ', 1)[0]}")

from softpond.tools import export


@pytest.fixture(scope="module")
def kits(work):
    """case -> exported kit folder, each case exported once per module into the module's own
    ``work`` folder (a fixture each port test module defines)."""
    made = {}

    def get(case):
        if case not in made:
            scene, t, label = export.resolve_case(case)
            export.write_kit(scene, t, work / case / "kit", label=label)
            made[case] = work / case / "kit"
        return made[case]

    return get
