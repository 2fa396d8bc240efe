"""src/softpond/data/spec.md (shipped in the package), the port specification, against the code it specifies (scripts/spec_fingerprints.py).

When test_the_spec_matches_the_code fails after a change to a shader, a sampler or a pass: re-read
the spec section the message names, correct it, then `python scripts/spec_fingerprints.py
--update` records the new fingerprints.
"""

from __future__ import annotations

import importlib
import importlib.util
import linecache
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from softpond import resources

ROOT = Path(__file__).resolve().parents[1]
SPEC = resources.spec_path()  # shipped in the package


def _load():
    spec = importlib.util.spec_from_file_location("spec_fingerprints", ROOT / "scripts" / "spec_fingerprints.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules.setdefault("spec_fingerprints", module)
    spec.loader.exec_module(module)
    return module


sf = _load()


def test_the_spec_matches_the_code():
    found = sf.problems(SPEC.read_text())
    assert not found, "\n".join(found)


def test_every_formula_module_is_fingerprinted():
    names = {n for n, _ in sf.markers(SPEC.read_text())}
    for must in ("softpond.shading.materials._terrain", "softpond.shading.materials._sky", "softpond.shading.materials._lit",
                 "softpond.shading.materials._column", "softpond.shading.water.shade_water", "softpond.shading.water.fresnel_weight",
                 "softpond.scene.terrain.height_at", "softpond.texture.texture.mip_chain", "softpond.passes._plan_passes"):
        assert must in names, must


def test_script_exits_0_on_the_spec_and_1_on_a_stale_one(tmp_path):
    ok = subprocess.run([sys.executable, str(ROOT / "scripts" / "spec_fingerprints.py")], capture_output=True, text=True)
    assert ok.returncode == 0, ok.stderr
    stale = tmp_path / "spec.md"
    stale.write_text(SPEC.read_text().replace(f"sha256:{sf.fingerprint('softpond.shading.water.shade_water')}", "sha256:0123"))
    bad = subprocess.run([sys.executable, str(ROOT / "scripts" / "spec_fingerprints.py"), "--spec", str(stale)],
                         capture_output=True, text=True)
    assert bad.returncode == 1 and "softpond.shading.water.shade_water: stale" in bad.stderr, bad.stderr
    fixed = subprocess.run([sys.executable, str(ROOT / "scripts" / "spec_fingerprints.py"), "--spec", str(stale), "--update"],
                           capture_output=True, text=True)
    assert fixed.returncode == 0 and stale.read_text() == SPEC.read_text(), fixed.stderr


def _probe(tmp_path, body: str, name: str):
    """A real module on disk (a shader's stand-in) that the spec can fingerprint."""
    (tmp_path / f"{name}.py").write_text(body)
    sys.path.insert(0, str(tmp_path))
    try:
        linecache.clearcache()
        sys.modules.pop(name, None)
        importlib.invalidate_caches()
        importlib.import_module(name)
    finally:
        sys.path.remove(str(tmp_path))


def test_a_formula_or_literal_changed_in_the_code_fails_until_the_spec_follows(tmp_path):
    name = "specprobe_shader"
    _probe(tmp_path, "K = 0.25\n\ndef shade(x):\n    return x * K + 0.3\n", name)
    spec = (f"<!-- spec-of: {name}.shade sha256:{sf.fingerprint(name + '.shade')} -->\n\n"
            "| name | value | source |\n| --- | --- | --- |\n"
            f"| `K` | `0.25` | `{name}.K` |\n| offset | `0.3` | `{name}.shade` |\n"
            f"{sf.STAGES_BEGIN}\n{sf.stage_table()}\n{sf.STAGES_END}\n"
            f"{sf.UNIFORMS_BEGIN}\n{sf.uniform_table()}\n{sf.UNIFORMS_END}\n")
    assert sf.problems(spec) == []
    # the operation order changes, the numbers do not: only the fingerprint sees it
    _probe(tmp_path, "K = 0.25\n\ndef shade(x):\n    return 0.3 + x * K\n", name)
    assert any("stale" in p for p in sf.problems(spec)), sf.problems(spec)
    # a literal changes: the fingerprint, the stated literal and the unstated one all fail
    _probe(tmp_path, "K = 0.25\n\ndef shade(x):\n    return x * K + 0.35\n", name)
    found = sf.problems(sf.update(spec))
    assert any("0.3 is not a literal" in p for p in found) and any("[0.35]" in p for p in found), found
    # a module constant changes
    _probe(tmp_path, "K = 0.5\n\ndef shade(x):\n    return x * K + 0.3\n", name)
    assert any("constant K: spec says 0.25" in p for p in sf.problems(sf.update(spec))), sf.problems(sf.update(spec))
    sys.modules.pop(name, None)


@pytest.mark.parametrize("old, new, expect", [
    ("| `TERRAIN_TILE` | `16.0` |", "| `TERRAIN_TILE` | `8.0` |", "constant TERRAIN_TILE: spec says 8.0"),
    ("| `MUD_TINT` | `(0.50, 0.45, 0.36)` |", "| `MUD_TINT` | `(0.50, 0.45)` |", "constant MUD_TINT"),
    ("| normalize20 floor | `1e-20` | `softpond.shading.materials._normalize` |\n", "",
     "[1e-20] are not in the constants table"),
    ("| cloud opacity | `0.85` |", "| cloud opacity | `0.8` |", "constant cloud opacity: spec says 0.8"),
    ("| rock heights | `(24.0, 38.0)` |", "| rock heights | `(24.0, 36.0)` |", "36.0 is not a literal of softpond.shading.materials.terrain_edges"),
])
def test_a_spec_that_states_a_wrong_number_fails(old, new, expect):
    text = SPEC.read_text()
    assert old in text
    found = sf.problems(text.replace(old, new))
    assert any(expect in p for p in found), found


def test_the_stage_table_is_softpond_stages():
    from softpond import stages

    text = SPEC.read_text()
    block = sf.stage_block(text)
    for st in stages.STAGES:
        assert f"| `{st.name}` | {st.source} |" in block and st.meaning in block
    edited = text.replace("| `scene` | main |", "| `scene` | water |")
    assert any("stage table differs" in p for p in sf.problems(edited))


@pytest.fixture(scope="module")
def kit(tmp_path_factory):
    from softpond.tools.export import resolve_case, write_kit

    root = tmp_path_factory.mktemp("speckit")
    scene, t, label = resolve_case("default", size=(40, 30))
    manifest = write_kit(scene, t, root / "kit", label=label)
    return root / "kit", manifest


def test_the_kit_readme_carries_the_spec(kit):
    path, _ = kit
    readme = (path / "README.md").read_text()
    spec = SPEC.read_text()
    for line in spec.splitlines():
        if line.startswith("#"):
            assert "#" + line in readme, line  # every section, one heading level down
    body = spec.split("## Notation", 1)[1]
    assert body in readme.replace("### ", "## ")
    assert f"softpond compare {path.absolute()} PORT_OUT" in readme


def test_the_manifest_follows_the_stage_table_and_names_the_maps_samplers(kit):
    from softpond import stages
    from softpond.tools.export import STAGE_INFO

    _, m = kit
    for name, entry in m["stages"].items():
        st = stages.BY_NAME[name]
        assert (entry["kind"], entry["source_pass"], entry["description"]) == (st.kind, st.source, st.meaning)
        assert STAGE_INFO[name] == (st.kind, st.source, st.meaning)
        assert entry["channels"] == list(st.channels)
    for name in ("refraction_map", "reflection_map"):
        s = m["map_samplers"][name]
        assert s["filter"] == m["render"]["map_filter"] and s["address"] == "clamp"
    assert "spec.md" in m["materials"]["formulas"] and "spec.md" in m["water"]["formulas"]


def test_the_readme_command_works_from_any_directory(kit, tmp_path):
    path, _ = kit
    port_out = tmp_path / "port_out"
    shutil.copytree(path / "stages", port_out / "stages")  # a port that reproduces softpond exactly
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    line = next(ln.strip() for ln in (path / "README.md").read_text().splitlines() if ln.strip().startswith("softpond compare /"))
    argv = line.split()[:-1] + [str(port_out)]  # PORT_OUT
    proc = subprocess.run(argv, cwd=elsewhere, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stdout + proc.stderr


def test_python_m_softpond_runs_from_a_source_tree(tmp_path):
    env = {**os.environ, "PYTHONPATH": str(ROOT / "src")}
    proc = subprocess.run([sys.executable, "-m", "softpond", "golden", "list"], cwd=tmp_path, env=env,
                          capture_output=True, text=True)
    assert proc.returncode == 0 and "fig5_perturbed" in proc.stdout, proc.stderr
    bad = subprocess.run([sys.executable, "-m", "softpond", "export", "no_such_case", str(tmp_path / "k")], cwd=tmp_path,
                         env=env, capture_output=True, text=True)
    assert bad.returncode == 2 and "CASE: 'no_such_case'" in bad.stderr, bad.stderr


def test_golden_check_does_not_depend_on_the_current_directory(tmp_path):
    # the source tree's softpond (the installed wheel is checked by .ci/installed)
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1] / "src")}
    proc = subprocess.run([sys.executable, "-m", "softpond", "golden", "check", "murk", "--diff-dir", str(tmp_path / "d")],
                          cwd=tmp_path, capture_output=True, text=True, env=env)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert not (tmp_path / "golden").exists()


# -- the uniform records: every field the kit writes is defined in the spec -------------------------------------

def test_every_uniform_field_the_kit_writes_is_defined_and_every_defined_one_written(kit):
    _, m = kit
    assert sf.kit_field_problems(SPEC.read_text(), m["uniforms"]) == []
    assert sf.spec_fields(SPEC.read_text()) >= {"water.murk_color", "water.to_light", "water.specular", "terrain.edges"}


def test_a_kit_field_the_spec_does_not_define_fails(kit):
    _, m = kit
    text = SPEC.read_text()
    extra = {**m["uniforms"], "water": {**m["uniforms"]["water"], "foam": 0.5}}
    assert sf.kit_field_problems(text, extra) == ["the kit writes uniforms.water.foam, which the spec does not define"]
    row = next(line for line in text.splitlines() if line.startswith("| `water.murk_color` |"))
    found = sf.kit_field_problems(text.replace(row + "\n", ""), m["uniforms"])
    assert found == ["the kit writes uniforms.water.murk_color, which the spec does not define"]
    fewer = {k: v for k, v in m["uniforms"].items() if k != "sky"}
    assert any("the spec defines uniforms.sky.edges, which the kit does not write" == p
               for p in sf.kit_field_problems(text, fewer))


def test_the_uniform_table_is_the_record_classes_field_comments():
    text = SPEC.read_text()
    row = next(line for line in text.splitlines() if line.startswith("| `water.specular` |"))
    assert "water.material.spec · light.spec" in row  # the definition written beside the field
    edited = text.replace(row, row.replace("light.spec", "light.diffuse"))
    assert any("uniform table differs from the field comments" in p for p in sf.problems(edited))
    assert any("uniform table markers" in p for p in sf.problems(text.replace(sf.UNIFORMS_BEGIN, "")))
    assert sf.update(edited) == text


def test_a_record_field_without_a_definition_fails(tmp_path, monkeypatch):
    name = "specprobe_records"
    _probe(tmp_path, "from typing import NamedTuple\n\n\nclass Rec(NamedTuple):\n    \"\"\"A record.\"\"\"\n\n"
                     "    a: float  # scalar: `water.a`,\n    # continued here\n    b: float\n    c: float  # x | y\n", name)
    rec = sys.modules[name].Rec
    assert sf.field_definitions(rec) == {"a": "scalar: `water.a`, continued here", "b": "", "c": "x | y"}
    monkeypatch.setattr(sf, "uniform_records", lambda: [(["probe"], rec)])
    found = sf.uniform_problems()
    assert len(found) == 2 and "Rec.b: no definition" in found[0] and "Rec.c: its definition has a '|'" in found[1]
    assert "| `probe.a` | scalar: `water.a`, continued here |" in sf.uniform_table()
    sys.modules.pop(name, None)
