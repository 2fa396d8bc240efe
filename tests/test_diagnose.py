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
    assert rep["passed"] and rep["first_failing"] is None and rep["first_departing"] is None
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


# ---------------------------------------------------------------------------- where a port first departs

# A port as a script: it writes the kit's reference stages as its output, then does what a
# lavapipe bug did (``textureDimensions`` per level): black texels in 0.3% of the refraction
# map, and through them black in refract_color on 2% of the water (more than the allowance).
BLACK_TEXEL_PORT = """
import sys
from pathlib import Path
import numpy as np
from softpond.image import write_npy
from softpond.tools import compare, export

kit, out = Path(sys.argv[1]), Path(sys.argv[2]) / "stages"
out.mkdir(parents=True)
m = export.load_manifest(kit)
masks = compare.kit_masks(kit, m)
rng = np.random.default_rng(7)
for name, info in m["stages"].items():
    a = np.load(kit / info["npy"])
    if name == "refraction_map":
        ys, xs = np.nonzero(~masks[name])  # texels compare counts, so that the allowance covers them
        pick = rng.choice(ys.size, int(0.003 * a.shape[0] * a.shape[1]), replace=False)
        a[ys[pick], xs[pick]] = 0.0
    if name == "refract_color":
        water = np.load(kit / m["stages"]["water_mask"]["npy"]) > 0
        ys, xs = np.nonzero(water & ~masks[name])
        pick = rng.choice(ys.size, int(0.02 * ys.size), replace=False)
        a[ys[pick], xs[pick]] = 0.0
    write_npy(out / (name + ".npy"), a)
"""


@pytest.fixture(scope="module")
def black_texels(tmp_path_factory):
    """(kit, the black-texel port's output) at 96x72, where 0.3% of the map is 20 texels."""
    work = tmp_path_factory.mktemp("depart")
    scene, t, label = export.resolve_case("default", time=0.5, size=(96, 72))
    export.write_kit(scene, t, work / "kit", label=label)
    (work / "port.py").write_text(BLACK_TEXEL_PORT)
    p = subprocess.run([sys.executable, str(work / "port.py"), str(work / "kit"), str(work / "out")],
                       capture_output=True, text=True, env={**os.environ, "PYTHONPATH": str(ROOT / "src")})
    assert p.returncode == 0, p.stderr
    return work / "kit", work / "out"


def test_black_texels_under_the_allowance_are_where_the_port_departs(black_texels, tmp_path):
    """The map passes the profile (0.3% < 0.5%) and refract_color is the first stage beyond it,
    but the port departs at the map: text, JSON and HTML name refraction_map, with its hints,
    not the lookup's "the maps and the coordinates are right"."""
    from softpond.tools import report

    kit, out = black_texels
    arrays = {}
    rep = compare.run(kit, out, flip=False, arrays=arrays)
    m = rep["stages"]["refraction_map"]
    assert m["passed"] and 0 < m["share_beyond"] <= 0.005 and m["departing_pixels"] > 0, m
    ff, fd = rep["first_failing"], rep["first_departing"]
    assert ff["stage"] == "refract_color" and fd["stage"] == "refraction_map" and fd["passed"]
    row = diagnose.matching_row("refraction_map", rep["stages"])
    assert row.stage == "refraction_map"
    assert ff["hints_for"] == "refraction_map" and ff["troubleshooting"]["cause"] == row.cause
    assert fd["troubleshooting"]["cause"] == row.cause
    lookup = next(r for r in diagnose.TROUBLESHOOTING if r.stage == "refract_color")
    text = compare.format_report(rep)
    lines = text.splitlines()
    assert lines[1].startswith("first stage beyond tolerance (pipeline order): refract_color ")
    assert "hints are for where the port first departs, refraction_map" in lines[1]
    assert lines[2].startswith("where the port first departs (pipeline order): refraction_map (decides, within the "
                               "profile): ")
    assert f"beyond {diagnose.DEPART}/255" in lines[2] and diagnose._plain(row.cause) in lines[2]
    assert diagnose._plain(lookup.cause) not in text
    p = _cli(kit, out, "--json", "--no-flip")
    js = json.loads(p.stdout)
    assert js["first_departing"]["stage"] == "refraction_map" and js["first_failing"]["hints_for"] == "refraction_map"
    assert js["first_failing"]["troubleshooting"]["cause"] == row.cause
    page = report.compare_html(rep, report.compare_images_for(rep, arrays))
    assert 'data-first-departing="refraction_map"' in page and 'data-first-failing="refract_color"' in page
    sections = [page.index(f'id="stage-{n}"') for n in rep["stages"]]
    assert page.index('id="stage-refraction_map"') == min(sections)
    assert page.index('id="first-departing"') < page.index('id="first-failing"')
    block = page[page.index('id="first-departing"'):page.index('id="first-failing"')]
    assert 'class="troubleshooting"' in block and row.symptom.split(",")[0] in block
    assert lookup.symptom.split(",")[0] not in page


def test_a_departure_within_the_profile_is_named_alone(black_texels, tmp_path):
    """Only the map's black texels (the port's refract_color right): nothing is beyond the
    profile, the comparison passes, and the departure is named with its row; the HTML opens on it."""
    from softpond.tools import report

    kit, out = black_texels
    port = _port(kit, tmp_path / "maps_only")
    shutil.copy(out / "stages" / "refraction_map.npy", port / "stages" / "refraction_map.npy")
    arrays = {}
    rep = compare.run(kit, port, flip=False, arrays=arrays)
    assert rep["passed"] and rep["first_failing"] is None and rep["first_departing"]["stage"] == "refraction_map"
    row = diagnose.matching_row("refraction_map", rep["stages"])
    lines = compare.format_report(rep).splitlines()
    assert lines[1].startswith("first stage beyond tolerance: none")
    assert lines[2].startswith("where the port first departs (pipeline order): refraction_map (decides, within the "
                               "profile)") and diagnose._plain(row.cause) in lines[2]
    page = report.compare_html(rep, report.compare_images_for(rep, arrays))
    assert 'data-first-departing="refraction_map"' in page and 'class="troubleshooting"' in page
    assert page.index('id="first-departing"') < page.index('id="stage-refraction_map"') == min(
        page.index(f'id="stage-{n}"') for n in rep["stages"])


def test_a_departure_needs_a_quiet_stage_and_the_limit(kit, tmp_path):
    """A pixel beyond DEPART in a quiet stage departs (even one pixel, inside the allowance); the
    same in a loud stage (fresnel, which a GPU's conforming wave-map texels move by 20/255), or up to the limit
    in a quiet one, does not."""
    m = export.load_manifest(kit)
    water = np.load(kit / m["stages"]["water_mask"]["npy"]) > 0
    masks = compare.kit_masks(kit, m)

    def one_pixel(stage, delta):
        dest = _port(kit, tmp_path / f"{stage}_{delta}")
        a = np.load(dest / "stages" / f"{stage}.npy")
        ys, xs = np.nonzero(water & ~masks[stage])
        a[ys[0], xs[0]] = np.where(a[ys[0], xs[0]] > 0.5, a[ys[0], xs[0]] - delta / 255, a[ys[0], xs[0]] + delta / 255)
        write_npy(dest / "stages" / f"{stage}.npy", a)
        return compare.run(kit, dest, flip=False)

    rep = one_pixel("refract_color", diagnose.DEPART + 2)
    assert rep["first_departing"]["stage"] == "refract_color" and rep["first_departing"]["pixels"] == 1
    # here one pixel is 0.67% of the stage: beyond the profile too, and the one line says both
    assert rep["first_failing"]["stage"] == "refract_color" == rep["first_failing"]["hints_for"]
    lines = compare.format_report(rep).splitlines()
    assert "; the port departs here: 1 of " in lines[1] and "usual cause" in lines[1]
    assert not lines[2].startswith("where the port first departs")
    assert "refract_color" in diagnose.QUIET
    assert one_pixel("refract_color", diagnose.DEPART - 1)["first_departing"] is None
    assert "fresnel" not in diagnose.QUIET
    assert one_pixel("fresnel", diagnose.DEPART + 2)["first_departing"] is None


def _agreement_worst() -> dict[str, float]:
    """Per stage, the largest "max abs: worst" over every agreement table of docs/porting.md, in
    1/255 steps (a data stage's own units times 255)."""
    worst: dict[str, float] = {}
    col = None
    for line in (ROOT / "docs" / "porting.md").read_text().splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")] if line.startswith("|") else None
        if cells is None:
            col = None
        elif "max abs: worst (case)" in cells:
            col = cells.index("max abs: worst (case)")
        elif col is not None and cells[0].startswith("`"):
            value = cells[col].split()[0]
            v = float(value[:-4]) if value.endswith("/255") else 255 * float(value)
            name = cells[0].strip("`")
            worst[name] = max(worst.get(name, 0.0), v)
    return worst


def test_the_quiet_stages_are_the_measured_ones():
    """diagnose.QUIET is what the reference ports measure (docs/porting.md's agreement tables,
    from scripts/port_agreement.py): the stages whose worst is within QUIET_NOISE/255."""
    worst = _agreement_worst()
    assert set(worst) == set(NAMES), "docs/porting.md: an agreement table lacks a stage"
    quiet = {n for n, v in worst.items() if v <= diagnose.QUIET_NOISE}
    assert quiet == set(diagnose.QUIET), {n: worst[n] for n in quiet ^ set(diagnose.QUIET)}
    assert diagnose.DEPART >= 8 * max(worst[n] for n in quiet)
