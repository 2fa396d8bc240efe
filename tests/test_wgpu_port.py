"""The WebGPU port (ports/wgpu/render.py) on a Vulkan adapter (Mesa lavapipe in CI) agrees
with softpond on every golden case under the gpu-8bit profile, refuses what it cannot map,
never runs on an adapter it was not asked for, and the comparison catches its mistakes.

Skipped only when the wgpu package or a Vulkan adapter is missing; CI installs both
(mesa-vulkan-drivers and libvulkan1 in .ci/run, wgpu in the test extra), and
``test_ci_has_a_vulkan_adapter`` fails in CI (CI=true) when they are missing, so CI cannot skip.
"""

from __future__ import annotations

import importlib.util
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from port_batch import run_port_batch
from softpond import resources
from softpond.tools import compare, export, golden

ROOT = Path(__file__).resolve().parents[1]
PORT_DIR = resources.port_script("wgpu").parent  # shipped in the package
PORT = PORT_DIR / "render.py"


def _load_port():
    spec = importlib.util.spec_from_file_location("softpond_wgpu_port", PORT)
    port = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(port)
    return port


def _wgpu_unavailable() -> str | None:
    try:
        import wgpu  # noqa: F401
    except ImportError as e:
        return f"the wgpu package is not installed ({e})"
    port = _load_port()
    try:
        port.choose_adapter(None, "vulkan")
    except port.NoAdapter as e:
        return str(e)
    return None


REASON = _wgpu_unavailable()
needs_port = pytest.mark.skipif(REASON is not None, reason=f"WebGPU port not runnable: {REASON}")


def test_ci_has_a_vulkan_adapter():
    """In CI the port must run: a missing package or adapter is a failure there, not a skip."""
    if os.environ.get("CI", "").lower() != "true":
        pytest.skip("not in CI (CI=true): the port's tests skip where wgpu or Vulkan is missing")
    assert REASON is None, f"CI must install wgpu and a Vulkan driver (.ci/run): {REASON}"


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    return tmp_path_factory.mktemp("wgpu_port")


def run_port(kit, out, *args, check=True):
    proc = subprocess.run([sys.executable, str(PORT), str(kit), str(out), *args], capture_output=True, text=True)
    if check:
        assert proc.returncode == 0, proc.stderr
    return proc


def report_of(kit, out, **kw):
    rep = compare.run(kit, out, "gpu-8bit", **kw)
    return rep, compare.format_report(rep)


def _edited_kit(kit, dest, edit):
    shutil.copytree(kit, dest)
    m = json.loads((dest / "manifest.json").read_text())
    edit(m)
    (dest / "manifest.json").write_text(json.dumps(m))
    return dest


def _last_line(proc) -> str:
    lines = [ln for ln in proc.stderr.splitlines() if ln.startswith("render.py:")]
    assert len(lines) == 1, proc.stderr
    return lines[0]


@pytest.fixture(scope="module")
def every_case(kits, work):
    """case -> (exit code, what it printed) of the port on the case's kit into work/CASE/wgpu,
    every golden case rendered by one process of the port (``port_batch``)."""
    cases = golden.case_names()
    runs = run_port_batch(PORT, [(kits(c), work / c / "wgpu") for c in cases])
    return {c: runs[work / c / "wgpu"] for c in cases}


@needs_port
@pytest.mark.parametrize("case", golden.case_names())
def test_wgpu_port_agrees_with_softpond(case, kits, work, every_case):
    kit = kits(case)
    out = work / case / "wgpu"
    code, said = every_case[case]
    assert code == 0, said
    rep, text = report_of(kit, out)
    assert set(rep["stages"]) == set(export.STAGE_INFO) and not rep["missing"]
    assert rep["passed"], text
    for name in ("refraction_map", "reflection_map", "scene", "final"):
        assert rep["stages"][name]["gated"] and rep["stages"][name]["passed"], text
    info = json.loads((out / "port.json").read_text())
    assert info["case"] == case and info["adapter"]["backend_type"] == "Vulkan"
    # the maps' targets as the kit stores them (float32_maps: rgba32float)
    stored = json.loads((kit / "manifest.json").read_text())["map_samplers"]["refraction_map"]["stored_as"]
    assert info["map_format"] == stored
    assert np.load(out / "stages/refraction_map.npy").dtype == (np.float32 if stored == "float32" else np.uint8)
    assert info["adapter"]["device"] in info["renderer"] and info["renderer"] in said  # named, both places


@needs_port
def test_water_mask_matches_exactly(kits, work):
    """Coverage of the water is the same pixel for pixel: same snapping rules, same depth test."""
    kit = kits("fig5_perturbed")
    out = work / "mask" / "wgpu"
    run_port(kit, out)
    np.testing.assert_array_equal(np.load(out / "stages/water_mask.npy"), np.load(kit / "stages/water_mask.npy"))


@needs_port
def test_clip_plane_by_discard_agrees_too(kits, work):
    """Without the clip-distances feature the port discards on the interpolated plane distance."""
    kit = kits("fig3_clipped")
    out = work / "discard" / "wgpu"
    run_port(kit, out, "--clip", "discard")
    assert json.loads((out / "port.json").read_text())["clip"] == "discard"
    rep, text = report_of(kit, out)
    assert rep["passed"], text


@needs_port
def test_a_port_that_drops_the_clip_plane_fails(kits, work):
    kit = kits("fig3_clipped")

    def drop(m):
        for p in m["passes"]:
            p["clip_plane"] = None

    out = work / "noclip" / "wgpu"
    run_port(_edited_kit(kit, work / "noclip" / "kit", drop), out)
    rep, text = report_of(kit, out)
    assert not rep["stages"]["reflection_map"]["passed"] and not rep["stages"]["refraction_map"]["passed"], text


@needs_port
def test_a_port_that_gets_the_winding_wrong_fails(kits, work):
    kit = kits("fig5_perturbed")
    swap = {"ccw": "cw", "cw": "ccw", "none": "none"}

    def flip(m):
        for p in m["passes"]:
            for e in p["meshes"]:
                e["cull"] = swap[e["cull"]]

    out = work / "winding" / "wgpu"
    run_port(_edited_kit(kit, work / "winding" / "kit", flip), out)
    rep, text = report_of(kit, out)
    assert not rep["passed"] and not rep["stages"]["scene"]["passed"], text


@needs_port
def test_a_port_that_samples_its_maps_at_1_minus_v_fails(kits, work):
    """The GL port's ``t = 1 - v`` carried over to WebGPU, whose texture origin is the top."""
    kit = kits("fig5_perturbed")
    shaders = work / "shaders_glflip"
    shutil.copytree(PORT_DIR, shaders, ignore=shutil.ignore_patterns("*.py", "__pycache__"))
    src = (shaders / "water.wgsl").read_text()
    line = "let look = vec2f(u, v) + perturb;"
    assert src.count(line) == 1
    (shaders / "water.wgsl").write_text(src.replace(line, "let look = vec2f(u, 1.0 - v) + perturb;"))
    out = work / "glflip" / "wgpu"
    run_port(kit, out, "--shader-dir", str(shaders))
    rep, text = report_of(kit, out)
    assert not rep["passed"] and not rep["stages"]["final"]["passed"], text
    assert rep["stages"]["refraction_map"]["passed"], text
    assert not rep["stages"]["refract_color"]["passed"], text


@needs_port
def test_the_lod_bias_reaches_the_port_and_matters(work):
    from softpond.pipeline import apply_overrides

    scene, t, _ = export.resolve_case("fig5_perturbed")
    kit = work / "lod_bias" / "kit"
    export.write_kit(apply_overrides(scene, lod_bias=-1.0), t, kit, label="lod_bias")
    out = work / "lod_bias" / "wgpu"
    run_port(kit, out)
    rep, text = report_of(kit, out)
    assert rep["passed"], text

    def zero(m):
        for tex in m["textures"].values():
            tex["sampler"]["lod_bias"] = 0.0

    ignored = _edited_kit(kit, work / "lod_bias" / "kit_ignored", zero)
    out0 = work / "lod_bias" / "wgpu_ignored"
    run_port(ignored, out0)
    rep0, text0 = report_of(kit, out0)
    assert not rep0["passed"], text0


@needs_port
@pytest.mark.parametrize("texture, address, expect", [
    ("sand", "border", "textures.sand.sampler.address: 'border' (u) has no WebGPU equivalent"),
    ("stone", ["wrap", "border"], "textures.stone.sampler.address: 'border' (v) has no WebGPU equivalent"),
    ("clouds", "mirror_once", "textures.clouds.sampler.address: 'mirror_once' (u) is not one of"),
])
def test_unmappable_address_modes_are_refused_before_any_work(kits, work, texture, address, expect):
    kit = kits("fig5_perturbed")
    tag = f"{texture}_{address if isinstance(address, str) else '_'.join(address)}"
    bad = _edited_kit(kit, work / "refuse" / tag / "kit",
                      lambda m: m["textures"][texture]["sampler"].update(address=address))
    out = work / "refuse" / tag / "wgpu"
    proc = run_port(bad, out, check=False)
    assert proc.returncode == 2 and expect in _last_line(proc), proc.stderr
    assert not out.exists()


@needs_port
def test_mirror_address_is_mapped(kits, work):
    """softpond's ``mirror`` is WebGPU's mirror-repeat: the port renders it (softpond's stages
    were made with wrap, so only that it runs and names its sampler is checked here)."""
    port = _load_port()
    kit = kits("fig5_perturbed")
    bad = _edited_kit(kit, work / "mirror" / "kit", lambda m: m["textures"]["sand"]["sampler"].update(address="mirror"))
    state, _ = port.sampler_state(port.Kit(bad), "sand")
    assert state["address_mode_u"] == state["address_mode_v"] == "mirror-repeat"
    assert run_port(bad, work / "mirror" / "wgpu").returncode == 0


@needs_port
@pytest.mark.parametrize("mistake, old, new", [
    # the border colour's tap read as the clamped edge texel, or as black
    ("border_as_edge", "if (x < 0 || y < 0) { return wat.wave_border.xyz; }", "if (x < 0 || y < 0) { return vec3f(0.0); }"),
    # the level's size from textureDimensions(t, level) is the same here, but a mirror fold
    # that forgets the period's second half is not
    ("mirror_as_wrap", "return select(m, 2 * n - 1 - m, m >= n);", "return m % n;"),
])
def test_a_broken_border_emulation_fails_its_case(kits, work, mistake, old, new):
    """WebGPU has no border colour: water.wgsl filters the wave maps itself where their address
    has border (WAVE_BORDER). wave_border and wave_address_pair judge that code."""
    case = "wave_border" if mistake == "border_as_edge" else "wave_address_pair"
    kit = kits(case)
    shaders = work / f"shaders_{mistake}"
    shutil.copytree(PORT_DIR, shaders, ignore=shutil.ignore_patterns("*.py", "__pycache__"))
    src = (shaders / "water.wgsl").read_text()
    assert src.count(old) == 1
    (shaders / "water.wgsl").write_text(src.replace(old, new))
    out = work / mistake / "wgpu"
    run_port(kit, out, "--shader-dir", str(shaders))
    rep, text = report_of(kit, out)
    assert not rep["passed"] and not rep["stages"]["final"]["passed"], text
    assert rep["stages"]["refraction_map"]["passed"] and not rep["stages"]["wave_normal"]["passed"], text


@needs_port
def test_a_bad_border_color_is_refused(kits, work):
    kit = kits("wave_border")
    bad = _edited_kit(kit, work / "border_color" / "kit",
                      lambda m: m["textures"]["wave_map1"]["sampler"].update(border_color=[0.5, "blue", 1.0, 1.0]))
    proc = run_port(bad, work / "border_color" / "wgpu", check=False)
    assert proc.returncode == 2 and "textures.wave_map1.sampler.border_color: [0.5, 'blue', 1.0, 1.0]" in _last_line(proc)


@needs_port
def test_an_unknown_filter_is_refused(kits, work):
    kit = kits("fig5_perturbed")
    bad = _edited_kit(kit, work / "filter" / "kit", lambda m: m["textures"]["rock"]["sampler"].update(filter="anisotropic"))
    proc = run_port(bad, work / "filter" / "wgpu", check=False)
    assert proc.returncode == 2 and "textures.rock.sampler.filter: 'anisotropic'" in _last_line(proc), proc.stderr


@needs_port
def test_no_silent_fallback_to_another_adapter(kits, work):
    kit = kits("fig5_perturbed")
    out = work / "adapter" / "wgpu"
    proc = run_port(kit, out, "--adapter", "no-such-gpu-9000", check=False)
    line = _last_line(proc)
    assert proc.returncode == 3 and "'no-such-gpu-9000'" in line and "found:" in line, proc.stderr
    assert not out.exists()


def test_port_reports_a_missing_kit(tmp_path):
    proc = run_port(tmp_path / "nothing", tmp_path / "out", check=False)
    assert proc.returncode == 2 and "manifest.json" in _last_line(proc)
    assert not (tmp_path / "out").exists()


def test_port_reports_a_kit_that_is_not_one(tmp_path):
    (tmp_path / "kit").mkdir()
    (tmp_path / "kit" / "manifest.json").write_text('{"format": "something-else"}')
    proc = run_port(tmp_path / "kit", tmp_path / "out", check=False)
    assert proc.returncode == 2 and "not a version-1 softpond port kit" in _last_line(proc)


def test_the_uniforms_are_the_shaders_named_structs_packed_by_name():
    # the water's scalars were packed into p0.x..p2.y and the materials' into params/cloud: the
    # shader read wat.p1.z for the depth fall-off, and the order lived in two files. Each member is
    # named now, and the buffer is laid out from the shader's own struct by name (WGSL's rules)
    import re

    port = _load_port()
    for source, struct, var in (("water.wgsl", "Water", "wat"), ("scene.wgsl", "Material", "mat_u")):
        text = (PORT_DIR / source).read_text()
        names = [n for n, _ in port.struct_members(text, struct)]
        assert not [n for n in names if re.fullmatch(r"p\d+|params|cloud", n)], names
        assert set(re.findall(rf"\b{var}\.(\w+)", text)) <= set(names)
    layout = [("a", "f32"), ("b", "vec2f"), ("c", "f32"), ("d", "vec4f"), ("e", "f32")]
    assert port.pack_struct(layout, dict(a=1, b=[2, 3], c=4, d=[5, 6, 7], e=8)) == [
        1, 0, 2, 3, 4, 0, 0, 0, 5, 6, 7, 0, 8, 0, 0, 0]  # vec2f at 2 floats, vec4f at 4, the size a multiple of 4
    with pytest.raises(ValueError, match=r"its members \['e'\] have no value"):
        port.pack_struct(layout, dict(a=1, b=[2, 3], c=4, d=[5, 6, 7]))
    with pytest.raises(ValueError, match=r"uniform values \['murk'\] are not in the struct"):
        port.pack_struct(layout, dict(a=1, b=[2, 3], c=4, d=[5, 6, 7], e=8, murk=0.5))
