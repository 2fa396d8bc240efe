"""The golden suite (docs/reproducibility.md): every case bit-exact against golden/, and the
machinery around it (hashes, reports, atomic updates, the CLI)."""

import dataclasses
import hashlib
import io
import json
import os
import shutil
from pathlib import Path

import numba
import numpy as np
import pytest
from PIL import Image

from softpond import resources
from softpond.tools import golden
from softpond.cli import main as cli_main

GOLDEN_DIR = resources.golden_dir()  # shipped in the package
SMALL_CASES = ["stress_odd_size", "camera_underwater"]  # the cheapest to render


# -- the suite ----------------------------------------------------------------------------------

@pytest.mark.parametrize("name", golden.case_names())
def test_golden_case_matches(name, tmp_path):
    out = io.StringIO()
    rc = golden.check([name], golden_dir=GOLDEN_DIR, diff_dir=tmp_path / "diff", out=out)
    assert rc == 0, out.getvalue()


def test_environment_is_what_it_claims():
    """The reduced-CPU run of .ci/run must really run without the SIMD targets it names, and
    numba must really compile for the CPU it names; otherwise that run proves nothing."""
    from numpy._core._multiarray_umath import __cpu_features__

    disabled = os.environ.get("NPY_DISABLE_CPU_FEATURES", "").replace(",", " ").split()
    for feature in disabled:
        assert not __cpu_features__.get(feature, False), f"{feature} is still enabled"
    if os.environ.get("NUMBA_CPU_NAME"):
        assert numba.config.CPU_NAME == os.environ["NUMBA_CPU_NAME"]


_TRANSCENDENTALS = """
import hashlib, numpy as np
x = (np.arange(1, 20001, dtype=np.float64) / 20001.0).astype(np.float32)
ys = [np.power(x, np.float32(2.2)), np.exp(x), np.sin(x * np.float32(10)), np.log(x)]
print(" ".join(hashlib.sha256(y.tobytes()).hexdigest() for y in ys))
"""


def test_the_reduced_cpu_environment_has_teeth():
    """numpy's float32 transcendentals give other bits with the dispatch targets disabled: the
    reduced-CPU run of .ci/run would catch one of them on a golden path (docs/reference.md, "CPU reproducibility hazards")."""
    import subprocess
    import sys

    from numpy._core._multiarray_umath import __cpu_baseline__, __cpu_dispatch__, __cpu_features__

    if os.environ.get("NPY_DISABLE_CPU_FEATURES"):
        pytest.skip("already running in the reduced environment")
    targets = [f for f in __cpu_dispatch__ if __cpu_features__.get(f) and f not in __cpu_baseline__]
    if not targets:
        pytest.skip("this CPU runs numpy's baseline code already")

    def run(env_extra):
        env = {**os.environ, **env_extra}
        return subprocess.run([sys.executable, "-c", _TRANSCENDENTALS], env=env, check=True,
                              capture_output=True, text=True).stdout.split()

    full, reduced = run({}), run({"NPY_DISABLE_CPU_FEATURES": " ".join(targets)})
    assert len(full) == len(reduced) == 4
    assert any(a != b for a, b in zip(full, reduced))


def test_the_suite_has_the_cases_the_contract_names():
    names = set(golden.case_names())
    assert len(names) == len(golden.CASES) >= 12
    required = {
        "default", "fig5_clean", "fig5_perturbed", "fig3_clipped", "fig3_unclipped",
        "fresnel_bias_plus1", "fresnel_bias_minus1", "murk", "bias_map", "depth_falloff",
        "distance_falloff", "luna_demo", "clip_user_plane", "clip_oblique", "camera_grazing",
        "camera_top_down", "camera_just_above", "camera_underwater", "water_offscreen", "low_res_maps",
        "example_gltf", "example_obj",  # the example scenes' mesh files (issue 16)
    }
    assert required <= names
    # a physical case renders the ray-traced water, not the technique's: part of what it renders
    keys = [json.dumps([c.name in golden.PHYSICAL_CASE_NAMES, c.time, c.settings, c.scene], sort_keys=True)
            for c in golden.CASES]
    assert len(set(keys)) == len(keys), "two cases render the same thing"


@pytest.fixture(scope="module")
def frames():
    cache = {}

    def get(name):
        if name not in cache:
            cache[name] = golden.render_case(golden.select([name])[0])
        return cache[name]

    return get


def test_cases_show_what_they_are_named_for(frames):
    """Independent of the stored bits: each case still shows the situation its name promises."""
    off = frames("water_offscreen")
    assert off.stats["water_pixels"] == 0 and "refraction_map" in off.stats["skipped"]
    under = frames("camera_underwater")
    assert under.stats["water_pixels"] == 0 and "water_shader" in under.stats["skipped"]
    top = frames("camera_top_down")
    assert top.stats["water_pixels"] > 0.5 * top.final.shape[0] * top.final.shape[1]
    assert frames("camera_just_above").stats["water_pixels"] > 0
    assert np.all(frames("fig5_clean")["perturbation"] == 0)
    assert np.any(frames("fig5_perturbed")["perturbation"] != 0)
    for name, value in (("fresnel_bias_plus1", 1.0), ("fresnel_bias_minus1", 0.0)):
        f = frames(name)
        assert np.all(f["fresnel"][f["water_mask"] > 0] == value)
    assert frames("low_res_maps")["reflection_map"].shape == (60, 80, 3)
    # Figure 3: the clip plane changes the reflection map, not the refraction map
    a, b = frames("fig3_clipped"), frames("fig3_unclipped")
    assert not np.array_equal(a["reflection_map"], b["reflection_map"])
    assert np.array_equal(a["refraction_map"], b["refraction_map"])
    # the oblique frustum moves the near plane onto the water: same picture (at 8 bits it can
    # be identical), different depths
    a, b = frames("clip_user_plane"), frames("clip_oblique")
    assert not np.array_equal(a["reflection_depth"], b["reflection_depth"])
    assert np.mean(np.abs(a["reflection_map"] - b["reflection_map"]) <= 2 / 255) > 0.99


def test_thread_count_and_rerun_do_not_change_a_bit():
    if numba.config.NUMBA_NUM_THREADS < 2:
        pytest.skip("needs NUMBA_NUM_THREADS >= 2")
    case = golden.select(["fig3_unclipped"])[0]
    many = golden.render_and_hash(case, with_summaries=False).entry["stages"]
    again = golden.render_and_hash(case, with_summaries=False).entry["stages"]
    saved = numba.get_num_threads()
    numba.set_num_threads(1)
    try:
        one = golden.render_and_hash(case, with_summaries=False).entry["stages"]
    finally:
        numba.set_num_threads(saved)
    assert many == again == one


# -- hashes -------------------------------------------------------------------------------------

def test_stage_hash_is_of_little_endian_c_order_bytes():
    a = np.arange(24, dtype=np.float32).reshape(2, 3, 4) / np.float32(7)
    expected = hashlib.sha256(a.astype("<f4").tobytes(order="C")).hexdigest()
    assert golden.stage_hash(a) == expected
    assert golden.stage_hash(np.asfortranarray(a)) == expected
    assert golden.stage_hash(a.astype(">f4")) == expected
    b = a.copy()
    b.flat[5] = np.nextafter(b.flat[5], np.float32(np.inf))
    assert golden.stage_hash(b) != expected


def test_pixel_hash_does_not_depend_on_png_encoding(tmp_path):
    rgb = (np.arange(30 * 20 * 3) % 251).astype(np.uint8).reshape(20, 30, 3)
    for level in (0, 9):
        Image.fromarray(rgb).save(tmp_path / f"{level}.png", compress_level=level)
    assert (tmp_path / "0.png").read_bytes() != (tmp_path / "9.png").read_bytes()
    assert golden.pixel_hash(golden._read_png(tmp_path / "0.png")) == golden.pixel_hash(rgb)
    assert golden.pixel_hash(golden._read_png(tmp_path / "9.png")) == golden.pixel_hash(rgb)


def test_summary_and_thumbnail_see_a_one_ulp_change():
    a = np.full((37, 53, 3), 0.3, np.float32)
    b = a.copy()
    b[20, 7, 1] = np.nextafter(b[20, 7, 1], np.float32(1))
    assert golden.summarize(a)["mean"] != golden.summarize(b)["mean"]
    ta, tb = golden.thumbnail(a), golden.thumbnail(b)
    assert ta.shape == (16, 16, 3) and np.count_nonzero(ta != tb) == 1
    np.testing.assert_allclose(ta, 0.3, rtol=1e-6)  # block means of a constant
    assert golden.thumbnail(np.zeros((5, 9))).shape == (5, 9)  # smaller than 16: one pixel per block


# -- check reports ------------------------------------------------------------------------------

def _nudged(monkeypatch, section: str, name: str):
    """Make ``golden`` render with one water/material constant one float32 ulp up."""
    original = golden._scene_for

    def scene_for(case):
        s = original(case)
        if section == "material":
            m = s.water.material
            m = dataclasses.replace(m, **{name: float(np.nextafter(np.float32(getattr(m, name)), np.float32(np.inf)))})
            return dataclasses.replace(s, water=dataclasses.replace(s.water, material=m))
        w = dataclasses.replace(s.water, **{name: float(np.nextafter(np.float32(getattr(s.water, name)), np.float32(np.inf)))})
        return dataclasses.replace(s, water=w)

    monkeypatch.setattr(golden, "_scene_for", scene_for)


@pytest.mark.parametrize("section, constant, stage", [
    ("water", "refract_power", "fresnel"),  # gRefractPower, 2.0 -> 2.0000002
    ("material", "spec_power", "specular"),  # gMtrl.specPower, 200 -> 200.00002
])
def test_one_ulp_change_to_a_shader_constant_fails_check_with_a_report(tmp_path, monkeypatch, section, constant, stage):
    gdir, ddir = tmp_path / "golden", tmp_path / "diff"
    golden.update(["fig5_perturbed"], golden_dir=gdir, out=io.StringIO())
    assert golden.check(["fig5_perturbed"], golden_dir=gdir, diff_dir=ddir, out=io.StringIO()) == 0

    _nudged(monkeypatch, section, constant)
    out = io.StringIO()
    rc = golden.check(["fig5_perturbed"], golden_dir=gdir, diff_dir=ddir, out=out)
    report = out.getvalue()
    assert rc == 1, report
    lines = report.splitlines()
    assert any(line.startswith("golden: fig5_perturbed: FAIL") for line in lines)
    stage_lines = {line.split()[0].rstrip(":"): k for k, line in enumerate(lines)
                   if line.startswith("    ") and not line.startswith("      ")}
    # the stage the constant feeds and the final image differ; the maps and geometry do not
    assert stage in stage_lines and "final" in stage_lines, report
    for untouched in ("refraction_map", "reflection_map", "depth", "water_mask", "projected_uv"):
        assert untouched not in stage_lines, report
    # by how much: a tiny block-mean change, located in some blocks; the 8-bit comparison
    k = stage_lines[stage]
    assert lines[k].endswith("float32 bits differ")
    assert lines[k + 1].startswith("      block means: max |d| ")
    d = float(lines[k + 1].split("max |d| ")[1].split()[0])
    assert 0 < d < 1e-4
    assert "pixels differ, max |d|" in report
    assert "softpond golden update fig5_perturbed" in report
    sheet = ddir / "fig5_perturbed.png"
    assert Image.open(sheet).size[0] > 0
    assert np.load(ddir / "fig5_perturbed" / f"{stage}.npy").dtype == np.float32


def test_check_fails_for_a_tampered_png_and_a_missing_case(tmp_path):
    gdir = tmp_path / "golden"
    golden.update([SMALL_CASES[0]], golden_dir=gdir, out=io.StringIO())
    png = gdir / f"{SMALL_CASES[0]}.png"
    rgb = golden._read_png(png)
    rgb[0, 0, 0] ^= 1
    Image.fromarray(rgb).save(png)
    out = io.StringIO()
    assert golden.check([SMALL_CASES[0]], golden_dir=gdir, diff_dir=None, out=out) == 1
    assert "do not match the manifest's png_sha256" in out.getvalue()
    out = io.StringIO()
    assert golden.check([SMALL_CASES[1]], golden_dir=gdir, diff_dir=None, out=out) == 1
    assert "no golden" in out.getvalue()


def test_check_reports_a_changed_case_definition(tmp_path):
    gdir = tmp_path / "golden"
    golden.update([SMALL_CASES[0]], golden_dir=gdir, out=io.StringIO())
    case = golden.select([SMALL_CASES[0]])[0]
    moved = dataclasses.replace(case, time=case.time + 0.5)
    out = io.StringIO()
    assert golden.check([case.name], golden_dir=gdir, diff_dir=None, out=out, cases=(moved,)) == 1
    assert "case definition changed" in out.getvalue()


# -- update ---------------------------------------------------------------------------------------

def _snapshot(d: Path) -> dict:
    return {p.relative_to(d).as_posix(): p.read_bytes() for p in sorted(d.rglob("*")) if p.is_file()}


@pytest.fixture
def small_goldens(tmp_path):
    gdir = tmp_path / "golden"
    golden.update(SMALL_CASES, golden_dir=gdir, out=io.StringIO())
    return gdir


def test_update_writes_manifest_pngs_and_thumbnails(small_goldens):
    m = golden.load_manifest(small_goldens)
    assert list(m["cases"]) == sorted(SMALL_CASES, key=golden.case_names().index)
    for name, e in m["cases"].items():
        rgb = golden._read_png(small_goldens / e["png"])
        assert golden.pixel_hash(rgb) == e["png_sha256"] and list(rgb.shape) == e["png_shape"]
        assert e["stages"]["final"]["shape"] == e["png_shape"]
        with np.load(small_goldens / e["thumbnails"]) as z:
            assert set(z.files) == set(e["stages"])
        assert e["settings"] == json.loads(json.dumps(golden.select([name])[0].settings))
    assert sorted(p.name for p in small_goldens.iterdir()) == sorted(
        ["manifest.json"] + [f"{n}.{ext}" for n in SMALL_CASES for ext in ("png", "npz")])


def test_update_keeps_unchanged_files_and_says_what_changed(small_goldens, monkeypatch):
    before = {p.name: p.stat().st_mtime_ns for p in small_goldens.iterdir()}
    out = io.StringIO()
    golden.update(SMALL_CASES, golden_dir=small_goldens, out=out)
    assert f"golden: {SMALL_CASES[0]}: unchanged" in out.getvalue()
    assert {p.name: p.stat().st_mtime_ns for p in small_goldens.iterdir()} == before

    _nudged(monkeypatch, "water", "refract_power")
    out = io.StringIO()
    golden.update([SMALL_CASES[0]], golden_dir=small_goldens, out=out)
    text = out.getvalue()
    assert f"golden: {SMALL_CASES[0]}: stages " in text and "fresnel" in text
    assert "1 of 1 cases changed" in text
    # a partial update keeps the other case's entry and files as they were
    m = golden.load_manifest(small_goldens)
    assert set(m["cases"]) == set(SMALL_CASES)
    assert (small_goldens / f"{SMALL_CASES[1]}.png").stat().st_mtime_ns == before[f"{SMALL_CASES[1]}.png"]
    assert golden.check(SMALL_CASES, golden_dir=small_goldens, diff_dir=None, out=io.StringIO()) == 0


def _interrupt_after(n_calls, real):
    calls = {"n": 0}

    def fn(*args):
        if calls["n"] >= n_calls:
            raise KeyboardInterrupt("simulated interruption")
        calls["n"] += 1
        return real(*args)

    return fn


@pytest.mark.parametrize("phase", ["writing", "renaming"])
def test_an_interrupted_update_leaves_the_old_goldens_intact(small_goldens, monkeypatch, phase):
    before = _snapshot(small_goldens)
    _nudged(monkeypatch, "water", "refract_power")  # so that every file would change
    if phase == "writing":  # the first staged file is written, then the writer dies
        monkeypatch.setattr(golden, "_write", _interrupt_after(1, golden._write))
    else:  # every file staged; the commit (the switch of the folders) dies
        monkeypatch.setattr(golden, "_commit", _interrupt_after(0, golden._commit))
    with pytest.raises(KeyboardInterrupt):
        golden.update(SMALL_CASES, golden_dir=small_goldens, out=io.StringIO())
    assert _snapshot(small_goldens) == before  # same files, same bytes, no temporaries
    assert not list(small_goldens.glob(".*"))
    monkeypatch.undo()
    assert golden.check(SMALL_CASES, golden_dir=small_goldens, diff_dir=None, out=io.StringIO()) == 0


def test_full_update_drops_cases_no_longer_defined(small_goldens):
    keep = golden.select([SMALL_CASES[1]])
    out = io.StringIO()
    golden.update([], golden_dir=small_goldens, out=out, cases=tuple(keep))
    assert f"golden: {SMALL_CASES[0]}: removed" in out.getvalue()
    assert set(golden.load_manifest(small_goldens)["cases"]) == {SMALL_CASES[1]}
    assert not (small_goldens / f"{SMALL_CASES[0]}.png").exists()


# -- command line -------------------------------------------------------------------------------

def test_cli_check_update_list_and_errors(tmp_path, capsys):
    gdir = str(tmp_path / "golden")
    name = SMALL_CASES[1]
    assert cli_main(["golden", "update", name, "--golden-dir", gdir]) == 0
    assert cli_main(["golden", "check", name, "--golden-dir", gdir, "--diff-dir", str(tmp_path / "d")]) == 0
    assert f"golden: {name}: ok" in capsys.readouterr().out
    assert cli_main(["golden", "list"]) == 0
    listing = capsys.readouterr().out
    assert all(n in listing for n in golden.case_names())
    assert cli_main(["golden", "check", "no_such_case", "--golden-dir", gdir]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no_such_case" in err[0]
    empty = tmp_path / "empty"
    empty.mkdir()
    assert cli_main(["golden", "check", "--golden-dir", str(empty)]) == 2
    assert "manifest.json" in capsys.readouterr().err
    (empty / "manifest.json").write_text("{not json")
    assert cli_main(["golden", "check", "--golden-dir", str(empty)]) == 2
    shutil.rmtree(empty)
