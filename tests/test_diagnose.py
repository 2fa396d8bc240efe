"""compare names the cause: the first stage beyond tolerance in pipeline order, with the
troubleshooting row of docs/porting.md that matches (softpond.tools.diagnose), in the text, the
JSON and the HTML; and ``--json`` keeps a valid JSON object on stdout when the exit code is 2.

The broken ports here are the kit's own stages with one stage and everything after it spoiled,
as a port's bug spoils what follows it; tests/test_gl_port.py does the same with the GL port.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from softpond.image import write_npy
from softpond.stages import NAMES
from softpond.tools import compare, diagnose, export

ROOT = Path(__file__).resolve().parents[1]
SIZE = (48, 36)


@pytest.fixture(scope="module")
def kit(tmp_path_factory):
    scene, t, label = export.resolve_case("default", time=0.5, size=SIZE)
    out = tmp_path_factory.mktemp("diagnose") / "kit"
    export.write_kit(scene, t, out, label=label)
    return out


def _port(kit, dest, spoil=(), drop=()):
    """The kit's stages as a port's output; ``spoil``: stages inverted inside their domain
    (``1 - a`` in [0, 1], the wave normal negated), so that a stage that only reports still only
    reports: a value outside the domain fails a stage by itself (tests/test_compare_hostile.py)."""
    (dest / "stages").mkdir(parents=True, exist_ok=True)
    m = export.load_manifest(kit)
    for n in m["stages"]:
        if n in drop:
            continue
        a = np.load(kit / m["stages"][n]["npy"])
        if n in spoil:
            a = (-a if n == "wave_normal" else np.clip(1.0 - a, 0, 1)).astype(a.dtype)
        write_npy(dest / "stages" / f"{n}.npy", a)
    return dest


def _after(stage):
    return NAMES[NAMES.index(stage):]


def test_a_faithful_port_has_no_first_failing_stage(kit, tmp_path):
    rep = compare.run(kit, _port(kit, tmp_path / "ok"), flip=False)
    assert rep["passed"] and rep["first_failing"] is None
    assert "first stage beyond tolerance: none" in compare.format_report(rep)


@pytest.mark.parametrize("stage", ["reflection_map", "wave_normal", "reflect_color", "specular", "final"])
def test_the_first_spoiled_stage_is_named_with_its_row(kit, tmp_path, stage):
    spoil = [s for s in _after(stage) if s not in ("water_mask", "depth", "refraction_depth", "reflection_depth")]
    rep = compare.run(kit, _port(kit, tmp_path / stage, spoil=spoil), flip=False)
    ff = rep["first_failing"]
    assert not rep["passed"] and ff["stage"] == stage, ff
    row = diagnose.matching_row(stage, rep["stages"])
    assert row.stage == stage and ff["troubleshooting"]["cause"] == row.cause
    assert ff["decides"] == (stage in ("reflection_map", "final"))
    head = compare.format_report(rep).splitlines()[1]
    assert head.startswith(f"first stage beyond tolerance (pipeline order): {stage} ")
    assert diagnose._plain(row.cause) in head
    js = json.loads(json.dumps(compare._json_safe(rep)))
    assert js["first_failing"]["stage"] == stage


def test_the_lookup_row_needs_the_maps_to_pass(kit):
    """reflect_color first beyond while the reflection map passes: the lookup row; the same
    stage with the map failing (a port that wrote no map) gets the generic row's advice."""
    ok = {"passed": True, "note": ""}
    results = {"reflection_map": ok, "projected_uv": ok, "perturbation": ok, "reflect_color": {"passed": False, "note": ""}}
    assert "1 - v" in diagnose.matching_row("reflect_color", results).cause
    results["reflection_map"] = {"passed": False, "note": ""}
    assert diagnose.matching_row("reflect_color", results) is diagnose.GENERIC


def test_stages_the_port_did_not_write_are_named_before_the_first(kit, tmp_path):
    drop = ["wave_normal", "projected_uv", "perturbation", "refract_color", "reflect_color", "fresnel", "specular"]
    rep = compare.run(kit, _port(kit, tmp_path / "few", spoil=["final"], drop=drop), flip=False)
    ff = rep["first_failing"]
    assert ff["stage"] == "final" and ff["not_compared_before"] == drop
    assert "not judged before it: wave_normal" in compare.format_report(rep)


def test_html_opens_on_the_first_failing_stage(kit, tmp_path):
    from softpond.tools import report

    arrays = {}
    rep = compare.run(kit, _port(kit, tmp_path / "h", spoil=_after("reflect_color")),
                      flip=False, arrays=arrays)
    text = report.compare_html(rep, report.compare_images_for(rep, arrays))
    assert 'data-first-failing="reflect_color"' in text
    sections = [text.index(f'id="stage-{n}"') for n in rep["stages"]]
    assert text.index('id="first-failing"') < text.index('id="stage-reflect_color"') == min(sections)
    assert text.index('id="stage-reflect_color"') < text.index("<h2>Metrics</h2>")


def test_the_porting_page_shows_the_table():
    text = (ROOT / "docs" / "porting.md").read_text()
    begin, end = "<!-- troubleshooting:begin -->", "<!-- troubleshooting:end -->"
    body = text.split(begin, 1)[1].split(end, 1)[0].strip()
    assert body == diagnose.markdown_table(), "docs/porting.md: run python scripts/port_agreement.py --troubleshooting"


def _cli(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "softpond.cli", "compare", *map(str, args)], capture_output=True,
                          text=True, cwd=cwd, env={**os.environ, "PYTHONPATH": str(ROOT / "src")})


@pytest.mark.parametrize("case", ["missing test", "truncated", "bad option"])
def test_json_on_exit_2_is_a_json_object_with_the_error(kit, tmp_path, case):
    port = _port(kit, tmp_path / "p2")
    args = [kit, port, "--json", "--no-flip"]
    if case == "missing test":
        args[1] = tmp_path / "nothing"
    elif case == "truncated":
        f = port / "stages" / "final.npy"
        f.write_bytes(f.read_bytes()[:-1])
    else:
        args += ["--stages", "no_such_stage"]
    p = _cli(*args)
    assert p.returncode == 2, p.stderr
    rep = json.loads(p.stdout)
    assert rep["passed"] is False and rep["exit_code"] == 2 and rep["stages"] == {}
    line = p.stderr.strip().splitlines()
    assert len(line) == 1 and line[0] == f"softpond: error: {rep['error']}"
    assert "Traceback" not in p.stderr


def test_json_of_a_failing_port_is_exit_1_with_the_first_stage(kit, tmp_path):
    port = _port(kit, tmp_path / "p1", spoil=["final"])
    p = _cli(kit, port, "--json", "--no-flip")
    assert p.returncode == 1
    assert json.loads(p.stdout)["first_failing"]["stage"] == "final"
    shutil.rmtree(port)
