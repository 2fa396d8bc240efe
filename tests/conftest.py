"""Fixtures the port tests share (tests/test_gl_port.py, tests/test_wgpu_port.py)."""

import pytest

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
