"""docs/physics.md and docs/img/physics/ are made by scripts/make_physics_docs.py: rebuild and
compare. When this fails after a change, run `python scripts/make_physics_docs.py` and commit
what it writes."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
pytest.importorskip("flip_evaluator")
pytest.importorskip("matplotlib")


def _load():
    spec = importlib.util.spec_from_file_location("make_physics_docs", ROOT / "scripts" / "make_physics_docs.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules.setdefault("make_physics_docs", module)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    mod = _load()
    out = tmp_path_factory.mktemp("physics_img")
    return mod, mod.build(out), out


def test_physics_study_is_up_to_date(built):
    mod, result, out = built
    problems = mod.stale(out, result)
    assert not problems, "; ".join(problems) + ": run `python scripts/make_physics_docs.py`"


def test_stale_check_catches_a_changed_table_or_figure(built, tmp_path, monkeypatch):
    """The check is not vacuous: a changed table or a changed figure is reported."""
    mod, result, out = built
    page = tmp_path / "physics.md"
    page.write_text(mod.PAGE.read_text().replace("| best fit |", "| best  fit |"))
    monkeypatch.setattr(mod, "PAGE", page)
    assert any("tables are stale" in p for p in mod.stale(out, result))
    img = tmp_path / "img"
    img.mkdir()
    for name in result["files"]:
        (img / name).write_bytes((mod.IMG / name).read_bytes())
    (img / result["files"][0]).write_bytes((mod.IMG / result["files"][1]).read_bytes())
    monkeypatch.setattr(mod, "IMG", img)
    assert any(f"{result['files'][0]} is stale" in p for p in mod.stale(out, result))
