"""``--probe X,Y`` (softpond.probe): one pixel's whole computation. Its stage values are the
frame's stage arrays at that pixel, bit for bit; each lookup's texels, weighted, give the sampled
value; ``compare --probe`` puts the port's value beside each stage, ``render --probe`` prints it.
"""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from softpond import probe as probe_mod
from softpond.pipeline import frame_setup, render
from softpond.stages import WATER_STAGES
from softpond.tools import export

ROOT = Path(__file__).resolve().parents[1]


def _water_pixels(frame, n=4):
    ys, xs = np.nonzero(frame.stages["water_mask"] > 0)
    pick = np.linspace(0, ys.size - 1, n).astype(int)
    return [(int(xs[i]), int(ys[i])) for i in pick]


@pytest.mark.parametrize("case", ["fig5_perturbed", "murk", "depth_falloff", "bias_map", "stress_trilinear_maps",
                                  "distance_falloff", "wave_nearest", "supersample_2"])
def test_probe_values_are_the_stages_at_the_pixel(case):
    scene, t, label = export.resolve_case(case)
    setup = frame_setup(scene, t, stages=True)
    frame = render(setup)
    for xy in _water_pixels(frame):
        p = probe_mod.probe(setup, xy, frame=frame, case=label)
        x, y = xy
        assert p.water
        for name in WATER_STAGES:  # the one-pixel water shader against the frame's (compiled) stage
            want = np.atleast_1d(frame.stages[name][y, x])
            assert np.array_equal(p.shaded[name], want), (case, xy, name, p.shaded[name], want)
        rows = {r[4]: r[2] for r in p.rows if r[4] is not None and r[5] == (y, x)}
        for name in ("wave_normal", "projected_uv", "perturbation", "refract_color", "reflect_color", "fresnel",
                     "specular", "depth"):
            assert np.array_equal(np.atleast_1d(np.asarray(rows[name], np.float32)),
                                  np.atleast_1d(frame.stages[name][y, x])), (case, xy, name)
        final = [r for r in p.rows if r[4] == "final"][0]
        k = scene.render.supersample  # final is the output's: pixel (x // k, y // k)
        assert final[5] == (y // k, x // k) and np.array_equal(final[2], frame.stages["final"][y // k, x // k])
        samples = [r for r in p.rows if r[1].endswith(" sample")]
        assert len(samples) == 4 and all("(equal)" in r[3] for r in samples), samples
        texels = [r for r in p.rows if "texel (" in r[1]]
        assert texels and all(0.0 <= float(r[3].split()[1]) <= 1.0 for r in texels)
        text = probe_mod.format_probe(p)
        order = [text.index(f"[{s}]") for s in ("main pass", "wave maps", "specular", "map coordinates",
                                                  "map lookups", "fresnel", "blend", "frame")]
        assert order == sorted(order)  # the spec's order


def test_a_pixel_off_the_water_says_so():
    scene, t, label = export.resolve_case("fig5_perturbed")
    setup = frame_setup(scene, t, stages=True)
    frame = render(setup)
    ys, xs = np.nonzero(frame.stages["water_mask"] == 0)
    p = probe_mod.probe(setup, (int(xs[0]), int(ys[0])), frame=frame)
    assert not p.water and "not a water pixel" in probe_mod.format_probe(p)
    with pytest.raises(ValueError, match="--probe: 160,0 is outside the 160x120 pass"):
        probe_mod.probe(setup, (160, 0), frame=frame)


@pytest.mark.parametrize("text", ["3", "a,b", "1,2,3", "-1,4", ""])
def test_bad_probe_coordinates_are_refused(text):
    with pytest.raises(ValueError, match="--probe"):
        probe_mod.parse_xy(text)


def _softpond(*args):
    """``softpond ARGS`` in a real process (the other tests run the command in this one, ``run_cli``)."""
    return subprocess.run([sys.executable, "-m", "softpond", *map(str, args)], capture_output=True, text=True,
                          env={**os.environ, "PYTHONPATH": str(ROOT / "src")})


def _kit_and_port(tmp_path, case, size=None, edit=None):
    """A kit of ``case`` and a port output of its stages (each through ``edit(name, array)``)."""
    scene, t, label = export.resolve_case(case, size=size)
    kit = tmp_path / "kit"
    export.write_kit(scene, t, kit, label=label)
    m = export.load_manifest(kit)
    port = tmp_path / "port" / "stages"
    port.mkdir(parents=True)
    for n, info in m["stages"].items():
        a = np.load(kit / info["npy"])
        np.save(port / f"{n}.npy", edit(n, a) if edit else a)
    return kit, port.parent, m


def test_compare_probe_puts_the_ports_values_beside_the_stages(tmp_path, run_cli):
    kit, _, m = _kit_and_port(tmp_path, "fig5_perturbed",
                              edit=lambda n, a: np.clip(1.0 - a, 0, 1) if n == "reflect_color" else a)
    water = np.load(kit / m["stages"]["water_mask"]["npy"])
    y, x = (int(v[0]) for v in np.nonzero(water > 0))
    p = run_cli("compare", kit, tmp_path / "port", "--probe", f"{x},{y}", "--no-flip")
    assert p.returncode == 0, p.stderr  # reflect_color only reports under gpu-8bit
    assert "first stage beyond tolerance (pipeline order): reflect_color" in p.stdout
    text = p.stdout[p.stdout.index("softpond probe:"):]
    lines = text.splitlines()
    i = next(k for k, ln in enumerate(lines) if ln.strip().startswith("reflect_color "))
    assert lines[i + 1].strip().startswith("port") and "|d| 0 " not in lines[i + 1]
    j = next(k for k, ln in enumerate(lines) if ln.strip().startswith("refract_color "))
    assert lines[j + 1].strip().startswith("port") and "|d| 0 (0.00/255)" in lines[j + 1]
    js = run_cli("compare", kit, tmp_path / "port", "--probe", f"{x},{y}", "--no-flip", "--json")
    rows = json.loads(js.stdout)["probe"]["rows"]
    rc = [r for r in rows if r["stage"] == "reflect_color"][0]
    assert np.allclose(rc["port"], 1.0 - np.asarray(rc["value"]), atol=1e-6)
    bad = run_cli("compare", kit, tmp_path / "port", "--probe", "9999,0", "--json")
    assert bad.returncode == 2 and "outside the kit's 160x120 main pass" in json.loads(bad.stdout)["error"]


def test_render_probe_prints_the_pixel(tmp_path):
    p = _softpond("render", "--size", "48x36", "-o", tmp_path / "x.png", "--probe", "24,30", "-q")
    assert p.returncode == 0, p.stderr
    assert p.stdout.startswith("softpond probe: pixel 24,30") and "[map lookups]" in p.stdout
    p = _softpond("render", "--size", "48x36", "-o", tmp_path / "y.png", "--probe", "48,0", "-q")
    assert p.returncode == 2 and "outside the 48x36 pass" in p.stderr and not (tmp_path / "y.png").exists()


def test_render_probe_on_a_flyover_is_the_pixel_of_the_frame_render_draws(tmp_path, run_cli):
    # the command's probe reads the setup its render draws (the camera on its path at --time,
    # then --size): the same text as the probe of that setup in this process, and not that of
    # the scene's own [camera], which the path moves
    from softpond.resources import example_path
    from softpond.scene import load_scene

    fly = load_scene(example_path("animation"))
    setup = frame_setup(fly, 1.25, stages=True, size=(48, 36))
    frame = render(setup, stages="all")
    xy = _water_pixels(frame, 1)[0]
    here = probe_mod.format_probe(probe_mod.probe(setup, xy, frame=frame, case=str(example_path("animation"))))
    p = run_cli("render", "example:animation", "--time", "1.25", "--size", "48x36", "-o", tmp_path / "f.png",
                  "--probe", f"{xy[0]},{xy[1]}", "-q")
    assert p.returncode == 0, p.stderr
    assert p.stdout.rstrip("\n") == here.rstrip("\n")
    still = frame_setup(dataclasses.replace(fly, camera_path=None), 1.25, stages=True, size=(48, 36))
    assert probe_mod.format_probe(probe_mod.probe(still, xy, case=str(example_path("animation")))) != here


@pytest.mark.parametrize("filt, address, uv", [
    ("bilinear", "border", (0.01, 0.5)), ("bilinear", "border", (-0.2, 1.05)), ("nearest", "border", (1.2, 0.3)),
    ("bilinear", "wrap", (-3.7, 2.2)), ("nearest", "clamp", (0.999, -1.0)), ("bilinear", "mirror", (1.3, -0.4)),
    ("trilinear", "wrap", (0.3, 0.7)), ("trilinear", "clamp", (1.01, 0.0)),
])
def test_a_lookups_texels_and_weights_give_the_samplers_value(filt, address, uv):
    """footprint() names the taps the sampler reads (border colour included) and their weights."""
    from softpond.texture import Sampler, Texture

    rng = np.random.default_rng(7)
    tex = Texture(rng.random((16, 8, 3)).astype(np.float32), mipmaps=True)
    s = Sampler(filt, address, 0.25, (0.9, 0.1, 0.4, 1.0))
    dx, dy = np.array([0.07, 0.01], np.float32), np.array([-0.02, 0.11], np.float32)
    fp = probe_mod.footprint(tex, s, np.asarray(uv, np.float32), dx, dy)
    got = s.sample(tex, np.asarray([uv], np.float32), uv_dx=dx[None], uv_dy=dy[None])[0]
    np.testing.assert_allclose(fp["value"], got, rtol=0, atol=2e-7)
    assert abs(sum(float(t[3]) for t in fp["taps"]) - 1.0) < 1e-6
    if address == "border" and (min(uv) < 0 or max(uv) > 1):
        assert any(t[1] < 0 or t[2] < 0 for t in fp["taps"])
    assert (fp["lod"] is None) == (filt != "trilinear")


# ---------------------------------------------------------------------------- issue 36


def test_compare_probe_takes_main_pass_pixels_as_render_probe_does(tmp_path, run_cli):
    """A supersampled kit: compare --probe refused a pixel of its 2x main pass as outside the
    output frame, which render --probe accepts (issue 36)."""
    kit, port, m = _kit_and_port(tmp_path, "supersample_2", size=(48, 36))
    assert m["size"] == [48, 36] and [p["target"] for p in m["passes"] if p["name"] == "main"] == [
        dict(width=96, height=72)]
    water = np.load(kit / m["stages"]["water_mask"]["npy"]) > 0
    ys, xs = np.nonzero(water)
    y, x = int(ys[-1]), int(xs[-1])
    assert x >= 48 or y >= 36  # beyond the output frame, inside the main pass
    p = run_cli("compare", kit, port, "--probe", f"{x},{y}", "--no-flip")
    assert p.returncode == 0, p.stderr
    assert f"softpond probe: pixel {x},{y}" in p.stdout and f"output pixel {x // 2},{y // 2}" in p.stdout
    bad = run_cli("compare", kit, port, "--probe", "96,0", "--no-flip")
    assert bad.returncode == 2 and "outside the kit's 96x72 main pass" in bad.stderr


def test_compare_probe_says_where_compare_does_not_judge(tmp_path, run_cli):
    """At a water pixel `scene` is not judged (its domain is the kit's dry pixels): the probe
    printed a 225/255 difference there as if it counted. Now it says so, on that line and in
    the JSON; a stage judged there has no note."""
    from softpond.tools import compare

    kit, port, m = _kit_and_port(tmp_path, "fig5_perturbed",
                                 edit=lambda n, a: np.clip(1.0 - a, 0, 1) if n == "scene" else a)
    water = np.load(kit / m["stages"]["water_mask"]["npy"]) > 0
    masks = compare.kit_masks(kit)
    ys, xs = np.nonzero(water & ~masks["final"][:water.shape[0], :water.shape[1]] & ~masks["fresnel"])
    x, y = int(xs[0]), int(ys[0])
    p = run_cli("compare", kit, port, "--probe", f"{x},{y}", "--no-flip")
    lines = p.stdout[p.stdout.index("softpond probe:"):].splitlines()
    i = next(k for k, ln in enumerate(lines) if ln.strip().startswith("scene "))
    assert lines[i + 1].strip().startswith("port") and "|d| 0 " not in lines[i + 1]
    assert "not judged here (outside the stage's domain" in lines[i + 1], lines[i + 1]
    j = next(k for k, ln in enumerate(lines) if ln.strip().startswith("fresnel "))
    assert lines[j + 1].strip().startswith("port") and "not judged" not in lines[j + 1]
    rows = json.loads(run_cli("compare", kit, port, "--probe", f"{x},{y}", "--no-flip", "--json").stdout)["probe"]["rows"]
    by_stage = {r["stage"]: r for r in rows if r.get("port") is not None and r["name"] == r["stage"]}
    assert by_stage["scene"]["judged"] is False and "domain" in by_stage["scene"]["not_judged"]
    assert by_stage["fresnel"]["judged"] is True and "not_judged" not in by_stage["fresnel"]
    # an edge-masked water pixel: fresnel is not judged there (the edge mask), and says so
    ys, xs = np.nonzero(water & masks["fresnel"])
    x, y = int(xs[0]), int(ys[0])
    p = run_cli("compare", kit, port, "--probe", f"{x},{y}", "--no-flip")
    lines = p.stdout[p.stdout.index("softpond probe:"):].splitlines()
    j = next(k for k, ln in enumerate(lines) if ln.strip().startswith("fresnel "))
    assert "not judged here (the edge mask)" in lines[j + 1], lines[j + 1]


def test_compare_probe_reads_only_the_stages_compared(tmp_path, run_cli):
    """--probe read every stage of the kit from TEST, --stages or not: a junk file left out by
    --stages ended the run as "pickled objects" (issue 36)."""
    kit, port, m = _kit_and_port(tmp_path, "fig5_perturbed")
    (port / "stages" / "scene.npy").write_bytes(b"junk, not an array")
    water = np.load(kit / m["stages"]["water_mask"]["npy"]) > 0
    ys, xs = np.nonzero(water)
    names = "refraction_map,reflection_map,fresnel,final"
    p = run_cli("compare", kit, port, "--stages", names, "--probe", f"{xs[0]},{ys[0]}", "--no-flip")
    assert p.returncode == 0, p.stderr
    probe_text = p.stdout[p.stdout.index("softpond probe:"):]
    lines = probe_text.splitlines()
    i = next(k for k, ln in enumerate(lines) if ln.strip().startswith("scene "))
    assert not lines[i + 1].strip().startswith("port")  # scene was not compared: no port value
    j = next(k for k, ln in enumerate(lines) if ln.strip().startswith("fresnel "))
    assert lines[j + 1].strip().startswith("port")
    p = run_cli("compare", kit, port, "--probe", f"{xs[0]},{ys[0]}", "--no-flip")  # scene compared: named
    assert p.returncode == 2 and "scene.npy: not a .npy file" in p.stderr and "pickle" not in p.stderr


@pytest.mark.parametrize("command", ["render", "compare"])
def test_a_negative_probe_is_refused_by_name_not_as_a_missing_argument(tmp_path, command, run_cli):
    """`--probe -1,0` was argparse's "expected one argument"."""
    args = (["render", "--size", "48x36", "-o", tmp_path / "x.png"] if command == "render"
            else ["compare", tmp_path, tmp_path / "t"])
    p = run_cli(*args, "--probe", "-1,0")
    assert p.returncode == 2 and "--probe: X,Y must be >= 0, got '-1,0'" in p.stderr, p.stderr
    assert "expected one argument" not in p.stderr


@pytest.mark.parametrize("case", ["fig5_perturbed", "murk", "bias_map", "stress_trilinear_maps", "wave_nearest",
                                  "supersample_2"])
def test_the_probes_fresnel_weight_is_the_stages_bit_for_bit(case):
    """The probe prints what the shader's formulas return (shading.formulas), never a
    restatement: without a fall-off its weight row is the ``fresnel`` stage's bits at every
    probed pixel (the former Python-float restatement missed it in the last bit at 2 of 8), and
    vPerturbMod is the one the perturbation was scaled by."""
    scene, t, label = export.resolve_case(case)
    setup = frame_setup(scene, t, stages=True)
    frame = render(setup)
    for x, y in _water_pixels(frame, n=8):
        p = probe_mod.probe(setup, (x, y), frame=frame, case=label)
        got = {r[1]: r[2] for r in p.rows}
        weight = np.float32(got["saturate(bias + pow(max(cos, 0), refract_power))"])
        assert weight.tobytes() == np.atleast_1d(frame.stages["fresnel"][y, x]).astype(np.float32)[0].tobytes(), (case, (x, y))
        vmod = np.float32(got["vPerturbMod = 1 - |v|^10"])
        normal_z, ripple_v = p.shaded["wave_normal"][2], np.float32(scene.water.ripple_scale[1])
        assert np.float32((normal_z * ripple_v) * vmod) == frame.stages["perturbation"][y, x][1], (case, (x, y))
