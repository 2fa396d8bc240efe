"""The GL port (ports/gl/render.py) on Mesa llvmpipe agrees with softpond on every golden case
under the gpu-8bit profile, and the comparison catches the mistakes a port makes.

Skipped only when moderngl or an OpenGL 3.3 context (EGL) is unavailable; CI installs both
(libegl1, libegl-mesa0, libgl1-mesa-dri in .ci/run; moderngl in the test extra).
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
PORT_DIR = resources.port_script("gl").parent  # shipped in the package
PORT = PORT_DIR / "render.py"


def _gl_unavailable() -> str | None:
    try:
        import moderngl  # noqa: F401
    except ImportError as e:
        return f"moderngl is not installed ({e})"
    spec = importlib.util.spec_from_file_location("softpond_gl_port", PORT)
    port = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(port)
    try:
        ctx = port.create_context()
    except Exception as e:  # noqa: BLE001 - any failure to get a context means: no GL here
        return f"no OpenGL 3.3 context through EGL or the default backend ({str(e).splitlines()[0]})"
    ctx.release()
    return None


REASON = _gl_unavailable()
# Outside CI a machine without GL skips these tests; in CI (CI=true, which .ci/run sets) they
# run, so a missing GL driver fails them instead of passing CI with nothing checked.
pytestmark = pytest.mark.skipif(REASON is not None and os.environ.get("CI", "").lower() != "true",
                                reason=f"GL port not runnable: {REASON}")


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    return tmp_path_factory.mktemp("gl_port")


def run_port(kit, out, *args, check=True):
    env = {**os.environ, "EGL_PLATFORM": os.environ.get("EGL_PLATFORM", "surfaceless")}
    proc = subprocess.run([sys.executable, str(PORT), str(kit), str(out), *args], capture_output=True, text=True,
                          env=env)
    if check:
        assert proc.returncode == 0, proc.stderr
    return proc


def report_of(kit, out, **kw):
    rep = compare.run(kit, out, "gpu-8bit", **kw)
    return rep, compare.format_report(rep)


@pytest.fixture(scope="module")
def every_case(kits, work):
    """case -> (exit code, what it printed) of the port on the case's kit into work/CASE/gl,
    every golden case rendered by one process of the port (``port_batch``)."""
    env = {**os.environ, "EGL_PLATFORM": os.environ.get("EGL_PLATFORM", "surfaceless")}
    cases = golden.case_names()
    runs = run_port_batch(PORT, [(kits(c), work / c / "gl") for c in cases], env)
    return {c: runs[work / c / "gl"] for c in cases}


@pytest.mark.parametrize("case", golden.case_names())
def test_gl_port_agrees_with_softpond(case, kits, work, every_case):
    kit = kits(case)
    out = work / case / "gl"
    code, said = every_case[case]
    assert code == 0, said
    rep, text = report_of(kit, out)
    assert set(rep["stages"]) == set(export.STAGE_INFO) and not rep["missing"]
    assert rep["passed"], text
    for name in ("refraction_map", "reflection_map", "scene", "final"):
        assert rep["stages"][name]["gated"] and rep["stages"][name]["passed"], text
    info = json.loads((out / "port.json").read_text())
    # the maps' targets as the kit stores them (float32_maps: RGBA32F)
    stored = json.loads((kit / "manifest.json").read_text())["map_samplers"]["refraction_map"]["stored_as"]
    assert info["map_format"] == stored and info["case"] == case
    assert np.load(out / "stages/refraction_map.npy").dtype == (np.float32 if stored == "float32" else np.uint8)


def test_water_mask_matches_exactly(kits, work):
    """Coverage of the water is the same pixel for pixel: same snapping rules, same depth test."""
    kit = kits("fig5_perturbed")
    out = work / "mask" / "gl"
    run_port(kit, out)
    np.testing.assert_array_equal(np.load(out / "stages/water_mask.npy"), np.load(kit / "stages/water_mask.npy"))


def test_float_maps_and_softponds_clip_positions_agree_too(kits, work):
    kit = kits("fig3_clipped")
    out = work / "float" / "gl"
    run_port(kit, out, "--map-format", "float32", "--positions", "clip")
    assert np.load(out / "stages/refraction_map.npy").dtype == np.float32
    rep, text = report_of(kit, out)
    assert rep["passed"], text


def test_y_flipped_in_the_projection_agrees_too(kits, work):
    kit = kits("fig3_clipped")  # has a scissor, a clip plane and the flipped culls of the reflection
    out = work / "yflip" / "gl"
    run_port(kit, out, "--y-flip", "projection")
    rep, text = report_of(kit, out)
    assert rep["passed"], text
    np.testing.assert_array_equal(np.load(out / "stages/water_mask.npy"), np.load(kit / "stages/water_mask.npy"))


def _edited_kit(kit, dest, edit):
    shutil.copytree(kit, dest)
    m = json.loads((dest / "manifest.json").read_text())
    edit(m)
    (dest / "manifest.json").write_text(json.dumps(m))
    return dest


def test_a_port_that_drops_the_clip_plane_fails(kits, work):
    kit = kits("fig3_clipped")  # paper Figure 3: the column's submerged part would be mirrored

    def drop(m):
        for p in m["passes"]:
            p["clip_plane"] = None

    bad = _edited_kit(kit, work / "noclip" / "kit", drop)
    out = work / "noclip" / "gl"
    run_port(bad, out)
    rep, text = report_of(kit, out)
    assert not rep["passed"], text
    # the maps show it (geometry on the wrong side of the water); at this camera the water
    # hardly samples those texels, so it is the per-stage comparison that catches it
    assert not rep["stages"]["reflection_map"]["passed"] and not rep["stages"]["refraction_map"]["passed"], text


def test_a_port_that_never_enables_the_clip_distance_passes_llvmpipe_and_fails_port_lint(kits, work):
    """docs/porting.md, "What llvmpipe and lavapipe cannot catch": GL ignores a clip distance that
    is not enabled, but llvmpipe clips whenever the vertex shader writes gl_ClipDistance, so this
    port passes the clip cases bit for bit; the static check (softpond port-lint) is what fails it.
    Should llvmpipe ever honour the enable, the first assertion fails: then a case catches it."""
    from softpond.tools import portlint

    port = work / "port_noenable"
    shutil.copytree(PORT_DIR, port, ignore=shutil.ignore_patterns("__pycache__"))
    src = (port / "render.py").read_text()
    enable = "            self.ctx.enable_direct(CLIP_DISTANCE0)\n"
    assert src.count(enable) == 1
    (port / "render.py").write_text(src.replace(enable, "            pass  # GL_CLIP_DISTANCE0 never enabled\n"))
    for case in ("fig3_clipped", "clip_user_plane"):
        kit = kits(case)
        good, bad = work / "noenable" / case / "good", work / "noenable" / case / "bad"
        run_port(kit, good)
        proc = subprocess.run([sys.executable, str(port / "render.py"), str(kit), str(bad)], capture_output=True, text=True,
                              env={**os.environ, "EGL_PLATFORM": os.environ.get("EGL_PLATFORM", "surfaceless")})
        assert proc.returncode == 0, proc.stderr
        for stage in ("reflection_map", "refraction_map", "final"):
            np.testing.assert_array_equal(np.load(bad / f"stages/{stage}.npy"), np.load(good / f"stages/{stage}.npy"))
        assert report_of(kit, bad)[0]["passed"]
    found = portlint.lint(portlint.read_sources(port))
    assert [(f.path, f.rule) for f in found if f.severity == "error"] == [("scene.vert", "clip-distance-enable")]
    assert not [f for f in portlint.lint(portlint.read_sources(PORT_DIR)) if f.severity == "error"]


def test_a_port_that_gets_the_winding_wrong_fails(kits, work):
    kit = kits("fig5_perturbed")
    swap = {"ccw": "cw", "cw": "ccw", "none": "none"}

    def flip(m):
        for p in m["passes"]:
            for e in p["meshes"]:
                e["cull"] = swap[e["cull"]]

    bad = _edited_kit(kit, work / "winding" / "kit", flip)
    out = work / "winding" / "gl"
    run_port(bad, out)
    rep, text = report_of(kit, out)
    assert not rep["passed"] and not rep["stages"]["scene"]["passed"], text


def test_a_port_that_forgets_the_v_flip_of_its_render_targets_fails(kits, work):
    kit = kits("fig5_perturbed")
    shaders = work / "shaders_noflip"
    shutil.copytree(PORT_DIR, shaders, ignore=shutil.ignore_patterns("*.py", "__pycache__"))
    src = (shaders / "water.frag").read_text()
    line = "vec2 st = vec2(look.x, 1.0 - look.y);"
    assert src.count(line) == 1
    (shaders / "water.frag").write_text(src.replace(line, "vec2 st = look;"))
    out = work / "noflip" / "gl"
    run_port(kit, out, "--shader-dir", str(shaders))
    rep, text = report_of(kit, out)
    assert not rep["passed"] and not rep["stages"]["final"]["passed"], text
    assert rep["stages"]["refraction_map"]["passed"], text  # the maps themselves are right
    assert not rep["stages"]["refract_color"]["passed"], text  # and the lookup shows where it went wrong


def test_a_corrupted_stage_fails(kits, work):
    kit = kits("fig5_perturbed")
    out = work / "corrupt" / "gl"
    run_port(kit, out)
    assert report_of(kit, out)[0]["passed"]
    final = np.load(out / "stages/final.npy")
    np.save(out / "stages/final.npy", np.roll(final, 1, axis=0))  # off by one row
    (out / "stages/final.png").unlink()
    rep, text = report_of(kit, out)
    assert not rep["passed"] and not rep["stages"]["final"]["passed"], text


def test_port_reports_a_missing_kit(tmp_path):
    proc = run_port(tmp_path / "nothing", tmp_path / "out", check=False)
    assert proc.returncode != 0 and "manifest.json" in proc.stderr


def test_the_lod_bias_reaches_the_port_and_matters(work):
    """``lod_bias`` is a sampler state of the kit: a port applying it agrees with softpond, one
    that ignores it (the kit edited back to 0 for the port) does not."""
    from softpond.pipeline import apply_overrides

    scene, t, _ = export.resolve_case("fig5_perturbed")
    kit = work / "lod_bias" / "kit"
    export.write_kit(apply_overrides(scene, lod_bias=-1.0), t, kit, label="lod_bias")
    assert json.loads((kit / "manifest.json").read_text())["textures"]["sand"]["sampler"]["lod_bias"] == -1.0
    out = work / "lod_bias" / "gl"
    run_port(kit, out)
    rep, text = report_of(kit, out)
    assert rep["passed"], text
    ignored = _edited_kit(kit, work / "lod_bias" / "kit_ignored", lambda m: m["render"].update(lod_bias=0.0))
    out0 = work / "lod_bias" / "gl_ignored"
    run_port(ignored, out0)
    rep0, text0 = report_of(ignored, out0)
    assert not rep0["passed"], text0


def _edited_shaders(work, tag, file, old, new):
    """The port's GLSL with one documented rule broken (``old`` replaced by ``new``)."""
    shaders = work / f"shaders_{tag}"
    shutil.copytree(PORT_DIR, shaders, ignore=shutil.ignore_patterns("*.py", "__pycache__"))
    src = (shaders / file).read_text()
    assert src.count(old) == 1, (file, old)
    (shaders / file).write_text(src.replace(old, new))
    return shaders


def test_a_port_that_ignores_the_murk_blend_fails(kits, work):
    """The spec (src/softpond/data/spec.md), The water shader: refract_color is taken after the murk blend."""
    kit = kits("murk")
    shaders = _edited_shaders(work, "nomurk", "water.frag",
                              "if (u_murk > 0.0) refract_col = (1.0 - u_murk) * refract_col + u_murk * u_impurity_color;", "")
    out = work / "nomurk" / "gl"
    run_port(kit, out, "--shader-dir", str(shaders))
    rep, text = report_of(kit, out)
    assert not rep["passed"] and not rep["stages"]["final"]["passed"], text
    assert rep["stages"]["refraction_map"]["passed"] and not rep["stages"]["refract_color"]["passed"], text


def test_a_port_that_ignores_the_mud_tint_fails(kits, work):
    """The spec (src/softpond/data/spec.md), The terrain shader: the sand is darkened towards MUD_TINT under the water,
    which is what the refraction map shows."""
    kit = kits("fig5_perturbed")
    shaders = _edited_shaders(work, "nomud", "terrain.frag", "sand = sand * lerp3(vec3(1.0), u_mud_tint, mud);", "")
    out = work / "nomud" / "gl"
    run_port(kit, out, "--shader-dir", str(shaders))
    rep, text = report_of(kit, out)
    assert not rep["passed"] and not rep["stages"]["refraction_map"]["passed"], text


def test_a_port_that_clamps_what_the_kit_wraps_fails(kits, work):
    """The spec (src/softpond/data/spec.md), Samplers: the wave maps and the material textures wrap. A port that turns
    every mode into clamp-to-edge (as this one once did for all but wrap) fails."""
    kit = kits("fig5_perturbed")

    def clamp(m):
        for tex in m["textures"].values():
            tex["sampler"]["address"] = "clamp"

    bad = _edited_kit(kit, work / "clamped" / "kit", clamp)
    out = work / "clamped" / "gl"
    run_port(bad, out)
    rep, text = report_of(kit, out)
    assert not rep["passed"] and not rep["stages"]["final"]["passed"], text
    assert not rep["stages"]["scene"]["passed"], text  # the tiled terrain textures too


def _last_line(proc):
    lines = proc.stderr.strip().splitlines()
    return lines[-1] if lines else ""


@pytest.mark.parametrize("texture, address, expect", [
    ("clouds", "mirror_once", "textures.clouds.sampler.address: 'mirror_once' (u) is not one of"),
    ("wave_map0", ["mirror", "clamp_to_zero"], "textures.wave_map0.sampler.address: 'clamp_to_zero' (v) is not one of"),
    ("rock", 7, "textures.rock.sampler.address: 7 is neither a mode nor a pair"),
    ("stone", ["wrap"], "textures.stone.sampler.address: ['wrap'] is neither a mode nor a pair"),
])
def test_unknown_address_modes_are_refused_before_any_work(kits, work, texture, address, expect):
    kit = kits("fig5_perturbed")
    tag = f"{texture}_{address if isinstance(address, str) else '_'.join(map(str, address)) if isinstance(address, list) else address}"
    bad = _edited_kit(kit, work / "refuse" / tag / "kit",
                      lambda m: m["textures"][texture]["sampler"].update(address=address))
    out = work / "refuse" / tag / "gl"
    proc = run_port(bad, out, check=False)
    assert proc.returncode == 2 and expect in _last_line(proc), proc.stderr
    assert "renderer:" not in proc.stderr and not out.exists()  # refused before a context was made


@pytest.mark.parametrize("edit, expect", [
    (lambda m: m["textures"]["rock"]["sampler"].update(filter="anisotropic"), "textures.rock.sampler.filter: 'anisotropic'"),
    (lambda m: m["textures"]["stone"]["sampler"].update(lod_bias="big"), "textures.stone.sampler.lod_bias: 'big'"),
    (lambda m: m["water"].update(map_filter="cubic"), "water.map_filter: 'cubic'"),
    (lambda m: m["map_samplers"]["reflection_map"].update(address="wrap"), "map_samplers.reflection_map"),
])
def test_unknown_filters_and_biases_are_refused(kits, work, edit, expect):
    kit = kits("fig5_perturbed")
    tag = expect.split(":")[0].replace(".", "_")
    bad = _edited_kit(kit, work / "refuse_f" / tag / "kit", edit)
    proc = run_port(bad, work / "refuse_f" / tag / "gl", check=False)
    assert proc.returncode == 2 and expect in _last_line(proc), proc.stderr


def test_border_is_mapped_to_clamp_to_border(kits, work):
    """softpond's ``border`` (border colour 0 by default) is GL's CLAMP_TO_BORDER: the port
    renders it (softpond's stages were made with wrap, so only its sampler state is checked)."""
    spec = importlib.util.spec_from_file_location("softpond_gl_port_b", PORT)
    port = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(port)
    kit = kits("fig5_perturbed")
    bad = _edited_kit(kit, work / "border" / "kit", lambda m: m["textures"]["sand"]["sampler"].update(address="border"))
    st = port.sampler_state(port.Kit(bad), "sand")
    assert st["wrap"] == ["clamp-to-border", "clamp-to-border"] and st["border_color"] == [0.0, 0.0, 0.0, 0.0]
    assert run_port(bad, work / "border" / "gl").returncode == 0


def test_every_address_mode_is_the_sampler_objects_own_per_axis(kits):
    """mirror is GL_MIRRORED_REPEAT and border GL_CLAMP_TO_BORDER on its axis alone (moderngl's
    samplers can set neither): the GL sampler object's own state, read back from GL."""
    import ctypes

    spec = importlib.util.spec_from_file_location("softpond_gl_port_w", PORT)
    port = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(port)
    ctx = port.create_context()
    try:
        gl = port.GL()
        get = gl.function("glGetSamplerParameteriv", None, ctypes.c_uint, ctypes.c_uint, ctypes.POINTER(ctypes.c_int))
        getf = gl.function("glGetSamplerParameterfv", None, ctypes.c_uint, ctypes.c_uint, ctypes.POINTER(ctypes.c_float))
        for address, expect in ((["mirror", "border"], (0x8370, 0x812D)), (["border", "wrap"], (0x812D, 0x2901)),
                                (["clamp", "mirror"], (0x812F, 0x8370)), ("wrap", (0x2901, 0x2901))):
            st = port._gl_sampler({"filter": "trilinear", "address": address, "lod_bias": 0.5,
                                   "border_color": [0.5, 0.25, 1.0, 1.0]}, "textures.x.sampler", 9)
            obj = port.SamplerObject(gl, st, 9)
            got = []
            for pname in (port.GL_TEXTURE_WRAP_S, port.GL_TEXTURE_WRAP_T, port.GL_TEXTURE_MIN_FILTER):
                v = ctypes.c_int(0)
                get(obj.name, pname, ctypes.byref(v))
                got.append(v.value)
            border = (ctypes.c_float * 4)()
            getf(obj.name, port.GL_TEXTURE_BORDER_COLOR, border)
            max_lod = ctypes.c_float(0)
            getf(obj.name, port.GL_TEXTURE_MAX_LOD, ctypes.byref(max_lod))
            assert tuple(got[:2]) == expect and got[2] == port.GL_LINEAR_MIPMAP_LINEAR, (address, got)
            assert list(border) == [0.5, 0.25, 1.0, 1.0] and max_lod.value == 8.0
            obj.release()
    finally:
        ctx.release()


@pytest.mark.parametrize("case, mistake, edit", [
    # mirror taken for wrap, border for clamp, the border colour dropped, one axis for both: each
    # case of the sampler paths fails the port that gets its path wrong (the kit edited for the port only)
    ("wave_mirror", "mirror_as_wrap", lambda s: s.update(address="wrap")),
    ("wave_border", "border_as_clamp", lambda s: s.update(address="clamp")),
    ("wave_border", "no_border_color", lambda s: s.pop("border_color")),
    ("wave_address_pair", "u_mode_for_both", lambda s: s.update(address="mirror")),
])
def test_a_port_that_gets_the_wave_maps_address_wrong_fails(kits, work, case, mistake, edit):
    kit = kits(case)

    def wrong(m):
        for name in ("wave_map0", "wave_map1"):
            edit(m["textures"][name]["sampler"])

    tag = f"address_{mistake}"
    out = work / tag / "gl"
    run_port(_edited_kit(kit, work / tag / "kit", wrong), out)
    rep, text = report_of(kit, out)
    assert not rep["passed"] and not rep["stages"]["final"]["passed"], text
    assert rep["stages"]["refraction_map"]["passed"] and not rep["stages"]["wave_normal"]["passed"], text


def test_no_silent_fallback_to_another_renderer(kits, work):
    kit = kits("fig5_perturbed")
    out = work / "renderer" / "gl"
    proc = run_port(kit, out, "--renderer", "no-such-gpu-9000", check=False)
    line = _last_line(proc)
    assert proc.returncode == 3 and "--renderer 'no-such-gpu-9000'" in line and "renderer is '" in line, proc.stderr
    assert not out.exists()
    ok = run_port(kit, out)
    info = json.loads((out / "port.json").read_text())
    assert info["backend"] == "egl" and info["renderer"] and f"renderer: {info['renderer']}" in ok.stderr
    assert set(info["gpu_ms"]) == {"refraction_map", "reflection_map", "main"}


def test_targets_are_made_once_and_released(kits):
    """Renderer.render() reuses one set of GL objects per kit (it once allocated new targets and
    framebuffers, five of them RGBA32F, on every call and never freed them)."""
    spec = importlib.util.spec_from_file_location("softpond_gl_port_t", PORT)
    port = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(port)
    ctx = port.create_context()
    try:
        r = port.Renderer(ctx, port.Kit(kits("fig5_perturbed")))
        first = r.render()
        objects = [id(o) for o in r.targets["all"]], len(r.vaos), len(r.buffers)
        # a process that competes for the cores: llvmpipe once returned maps with tiles not yet
        # drawn when its threads were descheduled (Renderer._settle); bounded by its own timeout
        busy = subprocess.Popen([sys.executable, "-c", "import time\nt = time.time() + 60\nwhile time.time() < t: pass"])
        try:
            for _ in range(6):
                for _ in range(2):
                    timings = r.render(read_back=False)
                    assert all(v is None or 0.0 < v < 60.0 for v in timings.values()), timings
                again = r.render()
                assert ([id(o) for o in r.targets["all"]], len(r.vaos), len(r.buffers)) == objects
                for name in first:
                    assert np.array_equal(first[name], again[name]), name
        finally:
            busy.kill()
            busy.wait()
        r.release()
        assert r.targets is None and not r.vaos and not r.buffers and not r.textures.tex
    finally:
        ctx.release()


def test_a_broken_reflection_lookup_is_located_at_reflect_color(kits, work):
    """The reflection map sampled at (u, v) instead of GL's (u, 1 - v): the map is right, the
    lookup is not, and compare names reflect_color as the first stage beyond tolerance (not
    only "final"), in the text, the JSON and the HTML, with the lookup's troubleshooting row."""
    from softpond.tools import report

    kit = kits("fig5_perturbed")
    shaders = _edited_shaders(work, "reflect_uv", "water.frag", "vec3 reflect_col = sample_map(u_reflect_map, look);",
                              "vec3 reflect_col = texture(u_reflect_map, look).rgb;")
    out = work / "reflect_uv" / "gl"
    run_port(kit, out, "--shader-dir", str(shaders))
    arrays = {}
    rep = compare.run(kit, out, "gpu-8bit", arrays=arrays)
    text = compare.format_report(rep)
    assert not rep["passed"] and rep["stages"]["reflection_map"]["passed"], text
    ff = rep["first_failing"]
    assert ff["stage"] == "reflect_color" and not ff["not_compared_before"], text
    assert "1 - v" in ff["troubleshooting"]["cause"]
    assert text.splitlines()[1].startswith("first stage beyond tolerance (pipeline order): reflect_color"), text
    page = report.compare_html(rep, report.compare_images_for(rep, arrays))
    assert 'data-first-failing="reflect_color"' in page
    assert page.index('id="stage-reflect_color"') < page.index('id="stage-final"')


@pytest.mark.parametrize("case, file, old, new, stage", [
    # the clip plane dropped in the shaders (every distance 1): the maps first
    ("fig3_clipped", "scene.vert", "gl_ClipDistance[0] = ((u_clip_plane.x * c.x + u_clip_plane.y * c.y) + "
     "u_clip_plane.z * c.z) + u_clip_plane.w * c.w;", "gl_ClipDistance[0] = 1.0;", "refraction_map"),
    # the murk blend dropped: the lookup of the refraction map, its map right
    ("murk", "water.frag",
     "if (u_murk > 0.0) refract_col = (1.0 - u_murk) * refract_col + u_murk * u_impurity_color;", "", "refract_color"),
    # the specular power ignored
    ("fig5_perturbed", "water.frag", "pow(max(dot3(r, to_eye), 0.0), u_spec_power)", "pow(max(dot3(r, to_eye), 0.0), 8.0)",
     "specular"),
])
def test_a_broken_port_is_located_at_its_first_stage(kits, work, case, file, old, new, stage):
    kit = kits(case)
    tag = f"first_{stage}"
    shaders = _edited_shaders(work, tag, file, old, new)
    out = work / tag / "gl"
    run_port(kit, out, "--shader-dir", str(shaders))
    rep, text = report_of(kit, out)
    assert not rep["passed"] and rep["first_failing"]["stage"] == stage, text


def test_port_check_junit_of_the_gl_port_passing_and_broken(kits, work):
    """``softpond port-check`` on the GL port: JUnit XML with one passing testcase per case;
    with the reflection lookup broken, a failure per case naming reflect_color."""
    import xml.etree.ElementTree as ET

    cases = ["fig5_perturbed", "clip_user_plane"]
    shaders = _edited_shaders(work, "junit_reflect", "water.frag", "vec3 reflect_col = sample_map(u_reflect_map, look);",
                              "vec3 reflect_col = texture(u_reflect_map, look).rgb;")
    env = {**os.environ, "EGL_PLATFORM": os.environ.get("EGL_PLATFORM", "surfaceless"), "PYTHONPATH": str(ROOT / "src")}
    for c in cases:  # the session's kits: port-check checks them whole and reuses them instead of exporting
        shutil.copytree(kits(c), work / "pc_kits" / c)
    for label, extra, code in (("good", [], 0), ("broken", ["--shader-dir", str(shaders)], 1)):
        out = work / f"port_check_{label}"
        proc = subprocess.run([sys.executable, "-m", "softpond", "port-check", "-o", str(out), "--cases", ",".join(cases),
                               "--kits", str(work / "pc_kits"), "-q", "--", sys.executable, str(PORT), "{kit}", "{out}",
                               *extra], capture_output=True, text=True, env=env)
        assert proc.returncode == code, proc.stdout + proc.stderr
        suite = ET.parse(out / "junit.xml").getroot().find("testsuite")
        assert suite.get("tests") == "2" and suite.get("errors") == "0"
        assert suite.get("failures") == ("0" if label == "good" else "2")
        for tc in suite.findall("testcase"):
            f = tc.find("failure")
            if label == "good":
                assert f is None, tc.get("name")
            else:
                assert f.get("message").startswith("first stage beyond tolerance: reflect_color; failing: final"), \
                    f.get("message")
        assert all(f'href="reports/{c}.html"' in (out / "index.html").read_text() for c in cases)
