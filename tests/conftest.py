"""Fixtures the whole suite shares: the kernels warmed before the first test, and the port kits
of tests/test_gl_port.py and tests/test_wgpu_port.py."""

import pytest


@pytest.fixture(scope="session", autouse=True)
def _warm_kernels():
    """Every kernel a command can need compiled (or loaded from the cache) before the first test,
    as ``softpond warmup`` does: in a fresh clone the cache is cold, and a command that compiles
    prints the first run's notice on stderr, so without this whether a test's command says one
    line or several would depend on which test ran first. tests/test_warmup.py tests the notice
    and the warm-up themselves, each on a cache of its own."""
    from softpond.tools import warmup

    warmup.warm(jobs=None, say=lambda msg: None)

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
