"""docs/extending.md's list of the files a water option touches is a measurement:
scripts/extension_experiment.py adds one end to end in a copy of the tree (issue 38). Each run
copies the tree and renders in it (about a minute on two cores)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from script_helper import load_script

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "scripts" / "extension_experiment.py"


def test_the_pages_table_is_the_experiments():
    proc = subprocess.run([sys.executable, str(SCRIPT), "--check"], capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-3000:]
    page = (ROOT / "docs" / "extending.md").read_text()
    block = proc.stdout[proc.stdout.index("<!-- extension-experiment:begin -->"):]
    assert block.rstrip("\n") in page
    for listed in ("src/softpond/stages.py", "src/softpond/tools/stress.py", "docs/api.md",
                   "src/softpond/data/kernels.json"):  # the places the last experiment found only by grep
        assert f"`{listed}`" in block
    # what one source drives is no hand edit: the probe's words are the stage table's, the kernel
    # leaves a setting it does not know to the reference, the formulas' test makes every case
    for driven in ("src/softpond/probe.py", "src/softpond/shading/water_kernel.py", "tests/test_formulas.py"):
        assert f"`{driven}`" not in block


def test_a_place_left_out_fails_the_experiment_naming_what_broke(tmp_path):
    # the same experiment without the NumPy shader's edit: the option reaches the record and the
    # kit but no pixel, and the record's field is read nowhere
    mod = load_script("extension_experiment")
    mod.RECIPE = tuple(e for e in mod.RECIPE if e.path != "src/softpond/shading/water.py")
    result = mod.experiment(tmp_path / "tree", kernels=False)
    text = "\n".join(result["failures"])
    assert "a glint of 0.5 brightens the specular stage on the water" in text
    assert "sun_glint" in text  # test_every_field_is_read_where_its_formula_is names the unread field
    assert "src/softpond/shading/water.py" not in result["by_hand"]
