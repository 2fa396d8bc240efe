"""The buffer budget covers what a render really uses (scene/config.py, docs/stability.md).

A render refused "before allocating" only protects the machine if the estimate it is refused by
is not below the real peak. The peak resident set of a real ``softpond render`` process is
measured at two sizes by scripts/measure_memory.py's own function, and its growth must stay
within what the budget predicts for the extra pixels.
"""

import importlib.util
from pathlib import Path

import pytest

from softpond.scene import validate as config

SCRIPT = Path(__file__).resolve().parents[1] / "scripts" / "measure_memory.py"


@pytest.fixture(scope="module")
def measure():
    spec = importlib.util.spec_from_file_location("measure_memory", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.parametrize("scene_text, supersample, stages", [
    ("", 1, False), ("[render]\nsupersample = 2\n", 2, False), ("", 1, True),
    ("[render]\nshading = 'numpy'\n", 1, True),
])
def test_the_peak_memory_of_a_render_is_within_the_budget(measure, scene_text, supersample, stages):
    a, b = 256, 640
    growth = measure.peak(b, scene_text, stages) - measure.peak(a, scene_text, stages)
    extra_main, extra_map = (b * b - a * a) * supersample**2, 2 * (b * b - a * a)
    budget = extra_main * config.BYTES_PER_MAIN_PIXEL + extra_map * config.BYTES_PER_MAP_PIXEL
    budget += (b * b - a * a) * config.BYTES_PER_STAGES_PIXEL if stages else 0
    assert 0 < growth <= budget, (growth, budget)


def test_the_budget_refuses_what_it_cannot_hold():
    need = config.check_buffer_budget((4096, 4096), None, supersample=2)
    assert need == 4096 * 4096 * (4 * config.BYTES_PER_MAIN_PIXEL + 2 * config.BYTES_PER_MAP_PIXEL)
    with pytest.raises(ValueError, match="4x4 samples"):
        config.check_buffer_budget((4096, 4096), None, supersample=4)
    assert (config.check_buffer_budget((1024, 1024), None, stages=True)
            > config.check_buffer_budget((1024, 1024), None))
