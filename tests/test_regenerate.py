"""scripts/regenerate.py: one command rewrites every generated page and list, and ``--check``
names each stale file with the command that rewrites it (issue 38)."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
from PIL import Image
from script_helper import load_script

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "scripts" / "regenerate.py"


def _run(root: Path, *args):
    return subprocess.run([sys.executable, str(root / "scripts" / "regenerate.py"), *args], cwd=root,
                          capture_output=True, text=True, timeout=600)


def _tree_copy(tmp_path: Path) -> Path:
    """scripts/, docs/ and src/softpond/ of the checkout in a folder of their own (a generator
    writes beside its script: the checkout is never touched)."""
    root = tmp_path / "tree"
    skip = shutil.ignore_patterns("__pycache__", "*.pyc")
    for part in ("scripts", "docs", "src/softpond"):
        shutil.copytree(ROOT / part, root / part, ignore=skip)
    return root


def test_every_script_with_a_check_mode_is_a_generator_it_runs():
    # a new generator with a --check that regenerate does not run would leave its files stale
    # after "the one command"; and each listed script exists with the arguments it is given
    names = {g.script for g in load_script("regenerate").GENERATORS}
    with_check = {p.name for p in (ROOT / "scripts").glob("*.py")
                  if re.search(r"add_argument\(\s*\"--check\"", p.read_text())} - {"regenerate.py"}
    assert with_check <= names, sorted(with_check - names)
    assert all((ROOT / "scripts" / n).is_file() for n in names)


def test_the_checkout_has_nothing_stale():
    # the quick generators (the physics page's own test renders its figures: tests/test_physics_docs.py)
    proc = _run(ROOT, "--check", "--only", "reference_pages", "spec", "docs", "examples", "notebook",
                "odd_textures", "kernels")
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    assert "regenerate: 7 generators found nothing stale" in proc.stdout


def test_a_stale_file_is_named_with_its_command_and_regenerating_fixes_it(tmp_path):
    root = _tree_copy(tmp_path)
    stages = root / "docs" / "stages.md"
    stages.write_text(stages.read_text().replace("| `final` |", "| `final_typo` |", 1))
    sand = root / "src" / "softpond" / "data" / "scenes" / "odd_textures" / "sand_37x23.png"
    Image.fromarray(np.zeros((23, 37, 3), np.uint8), "RGB").save(sand)

    proc = _run(root, "--check", "--only", "reference_pages", "spec", "odd_textures")
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert "docs/stages.md is out of date: run python scripts/make_reference_pages.py" in proc.stderr
    assert ("regenerate: stale or unchecked (exit 1): docs/scenes.md, docs/stages.md: run python "
            "scripts/regenerate.py --only reference_pages (or python scripts/make_reference_pages.py)") in proc.stderr
    assert "src/softpond/data/scenes/odd_textures/sand_37x23.png is out of date" in proc.stderr
    assert "--only odd_textures" in proc.stderr and "--only spec" not in proc.stderr  # spec ran and was current

    fixed = _run(root, "--only", "reference_pages", "odd_textures")
    assert fixed.returncode == 0, fixed.stdout + fixed.stderr
    assert stages.read_text() == (ROOT / "docs" / "stages.md").read_text()
    assert _run(root, "--check", "--only", "reference_pages", "odd_textures").returncode == 0


def test_a_generator_that_fails_is_shown_and_the_others_still_run(tmp_path):
    root = _tree_copy(tmp_path)
    (root / "scripts" / "make_reference_pages.py").write_text("raise SystemExit('the scene model has no table X')\n")
    proc = _run(root, "--check", "--only", "reference_pages", "odd_textures")
    assert proc.returncode == 1
    assert "the scene model has no table X" in proc.stderr  # the child's own error
    assert "regenerate: python scripts/make_odd_textures.py --check" in proc.stdout  # the next one ran
    assert "--only reference_pages" in proc.stderr and "--only odd_textures" not in proc.stderr
