"""The physical water reference (softpond.physical, docs/physics.md): known answers, the BVH
against brute force, bad input, and bit-reproducibility across thread counts."""

from __future__ import annotations

import dataclasses
import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest
from scipy import ndimage

from softpond.physical import STAGE_NAMES, fresnel, refract, render_physical
from softpond.physical import bvh as bvh_mod
from softpond.resources import example_path
from softpond.scene import default_scene
from softpond.scene.mesh import grid_mesh, water_mesh


def _textbook(theta_deg: float, n1: float = 1.0, n2: float = 1.333) -> float:
    """R = (Rs + Rp) / 2 written with the angles (sin, asin, cos), independently of the code."""
    ti = math.radians(theta_deg)
    tt = math.asin(n1 * math.sin(ti) / n2)
    ci, ct = math.cos(ti), math.cos(tt)
    rs = ((n1 * ci - n2 * ct) / (n1 * ci + n2 * ct)) ** 2
    rp = ((n1 * ct - n2 * ci) / (n1 * ct + n2 * ci)) ** 2
    return 0.5 * (rs + rp)


@pytest.mark.parametrize("deg", [0.0, 45.0, 60.0, 89.0])
def test_fresnel_matches_the_textbook(deg):
    got = float(fresnel(math.cos(math.radians(deg))))
    assert abs(got - _textbook(deg)) < 1e-6


def test_fresnel_normal_incidence_and_total_internal_reflection():
    assert abs(float(fresnel(1.0)) - ((1.0 - 1.333) / (1.0 + 1.333)) ** 2) < 1e-12
    assert abs(float(fresnel(1.0)) - 0.0204) < 1e-4
    assert float(fresnel(0.0)) == 1.0  # grazing: everything is reflected
    crit = math.degrees(math.asin(1.0 / 1.333))
    assert abs(crit - 48.6) < 0.05
    below, beyond = math.cos(math.radians(crit - 0.5)), math.cos(math.radians(crit + 0.5))
    assert float(fresnel(below, 1.333, 1.0)) < 1.0
    assert float(fresnel(beyond, 1.333, 1.0)) == 1.0
    assert refract([math.sin(math.radians(crit + 0.5)), -math.cos(math.radians(crit + 0.5)), 0.0],
                   [0.0, 1.0, 0.0], 1.333, 1.0) is None


@pytest.mark.parametrize("deg", [0.0, 10.0, 30.0, 60.0, 85.0])
def test_snell(deg):
    ti = math.radians(deg)
    d = np.array([math.sin(ti), -math.cos(ti), 0.0])
    t = refract(d, [0.0, 1.0, 0.0])
    assert abs(float(np.sqrt(t @ t)) - 1.0) < 1e-12
    assert abs(1.0 * math.sin(ti) - 1.333 * t[0]) < 1e-12  # n1 sin θi = n2 sin θt
    assert t[1] < 0.0


def test_bvh_closest_hit_matches_brute_force():
    scene = default_scene()
    meshes = [m for m in scene.meshes if m.material != "water"]
    offsets, o = {}, 0
    for m in meshes:
        offsets[m.name] = o
        o += m.indices.shape[0]
    tree = bvh_mod.build(meshes, offsets)
    rng = np.random.default_rng(7)
    res, tmp = np.empty(3), np.empty(3)
    for _ in range(60):
        orig = np.array([rng.uniform(-60, 60), rng.uniform(0.5, 30), rng.uniform(-60, 60)])
        d = rng.normal(size=3)
        d /= np.sqrt(d @ d)
        k = bvh_mod.closest_hit(tree.arrays(), orig, d, 1e-5, res)
        best, t_best = -1, 1e300
        for j in range(tree.tris.shape[0]):
            if bvh_mod._hit_tri(tree.tris, tree.cull, j, orig, d, 1e-5, t_best, tmp):
                best, t_best = j, tmp[0]
        assert k == best
        if k >= 0:
            assert res[0] == t_best


def _eroded(mask, n=2):
    return ndimage.binary_erosion(mask > 0, iterations=n)


def test_flat_mirror_matches_the_planar_reflection():
    """ripple 0 and a flat normal: the traced reflection is the reflection map's (within 1/255,
    the map's 8-bit storage and its footprint), away from the water's edges."""
    f = render_physical(time=1.25, size=(160, 120), normal_scale=0.0, ripple_scale=(0.0, 0.0))
    inner = _eroded(f["water_mask"])
    assert inner.sum() > 5000
    assert float(f["error_reflect"][inner].max()) <= 1.0 / 255.0
    # and the frame with the Fresnel weight at 0 for both (reflection only) agrees likewise
    g = render_physical(time=1.25, size=(160, 120), normal_scale=0.0, ripple_scale=(0.0, 0.0),
                        refract_bias=-1.0, components=("reflect",))
    assert float(np.abs(g.final - g.technique.final).max(axis=2)[inner].max()) <= 1.0 / 255.0


def _floor_scene(depth: float):
    base = default_scene()
    h = base.water.height
    floor = grid_mesh(65, 65, -64.0, -64.0, 2.0, 2.0, h - depth, name="floor", material="terrain")
    sky = next(m for m in base.meshes if m.material == "sky")
    return dataclasses.replace(base, meshes=[floor, sky, water_mesh(base.water)])


@pytest.mark.parametrize("depth", [0.5, 3.0])
def test_flat_refraction_matches_the_analytic_offset(depth):
    """A flat surface over a flat floor: the refracted ray meets the floor at horizontal
    distance D tan θt from the surface point, D (tan θi - tan θt) short of the unbent ray."""
    scene = _floor_scene(depth)
    eye = (-30.0, 12.0, -30.0)
    f = render_physical(scene, 0.0, size=(96, 72), normal_scale=0.0, eye=eye, target=(0.0, 0.0, 0.0))
    r = f.rays
    ok = r["hit"][:, 1] >= 0
    assert ok.sum() > 2000
    p = r["points"][ok]
    hitp = p + r["t"][ok, 1, None] * r["dirs"][ok, 1]
    d = p - np.asarray(eye)
    d /= np.sqrt((d * d).sum(1))[:, None]
    sin_i = np.sqrt(d[:, 0] ** 2 + d[:, 2] ** 2)
    sin_t = sin_i / 1.333
    tan_i, tan_t = sin_i / -d[:, 1], sin_t / np.sqrt(1 - sin_t ** 2)
    horiz = d[:, [0, 2]] / sin_i[:, None]
    expect = p[:, [0, 2]] + depth * tan_t[:, None] * horiz
    on_floor = np.abs(expect).max(axis=1) < 63.0  # the others leave past the floor's edge
    assert on_floor.sum() > 2000
    p, hitp, expect, horiz, tan_i, tan_t = (a[on_floor] for a in (p, hitp, expect, horiz, tan_i, tan_t))
    assert np.abs(hitp[:, [0, 2]] - expect).max() < 1e-6 * (1 + np.abs(expect).max())
    assert np.abs(hitp[:, 1] - (scene.water.height - depth)).max() < 1e-5
    unbent = p[:, [0, 2]] + depth * tan_i[:, None] * horiz
    offset = np.sqrt(((unbent - hitp[:, [0, 2]]) ** 2).sum(1))
    assert np.abs(offset - depth * (tan_i - tan_t)).max() < 1e-5


def test_camera_under_water_sees_total_internal_reflection():
    f = render_physical(size=(96, 72), eye=(-10.0, 0.5, -10.0), target=(10.0, 2.5, 10.0))
    s = f.stats["physical"]
    assert s["camera_below_water"] and s["water_pixels"] > 0
    assert s["total_internal_reflection"] > 0  # the far water, seen beyond 48.6 degrees
    assert all(np.isfinite(f[k]).all() for k in STAGE_NAMES)
    tir = f.rays["hit"][:, 1] == -2
    assert np.all(f.rays["reflectance"][tir] == 1.0)


@pytest.mark.parametrize("kw, word", [({"ior": 0.5}, "ior"), ({"ior": "water"}, "ior"), ({"ior": float("nan")}, "ior"),
                                      ({"components": ("snell",)}, "components"),
                                      ({"normal_scale": -1.0}, "normal_scale"), ({"bogus": 1}, "bogus")])
def test_bad_input_is_refused_naming_it(kw, word):
    with pytest.raises(ValueError, match=word):
        render_physical(size=(32, 24), **kw)


_HASH = """
import hashlib, json, sys
from softpond.physical import render_physical, STAGE_NAMES
f = render_physical(time=0.7, size=(96, 72))
print(json.dumps({k: hashlib.sha256(f[k].tobytes()).hexdigest() for k in STAGE_NAMES}))
"""


def test_bits_do_not_depend_on_the_thread_count():
    out = []
    for threads in ("1", None):
        env = dict(os.environ)
        env.pop("NUMBA_NUM_THREADS", None)
        if threads:
            env["NUMBA_NUM_THREADS"] = threads
        p = subprocess.run([sys.executable, "-c", _HASH], capture_output=True, text=True, env=env, timeout=300)
        assert p.returncode == 0, p.stderr
        out.append(json.loads(p.stdout.strip().splitlines()[-1]))
    assert out[0] == out[1]


def test_cli_render_physical_writes_the_physical_stages(tmp_path):
    out, stages = tmp_path / "p.png", tmp_path / "st"
    p = subprocess.run([sys.executable, "-m", "softpond", "render", "--physical", "--size", "64x48", "-o", str(out),
                        "--stages", str(stages), "-q"], capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    arr = np.load(stages / "physical_final.npy")
    assert arr.shape == (48, 64, 3) and np.isfinite(arr).all()
    assert (stages / "error_final.png").is_file() and out.is_file()


def test_bench_reports_the_technique_against_physics():
    from softpond.tools import bench

    ph = bench.physics_error(48, {"rmse": 0.01, "flip_mean": 0.02})
    assert ph["rmse"] > 0.0 and set(ph["components"]) == {"reflect", "refract", "fresnel"}
    md = "\n".join(bench._physics_markdown(ph))
    assert "technique: against the physical reference" in md and f"{ph['rmse']:.4f}" in md
    assert "| settings: against the high-quality technique | 0.0100 | 0.0200 |" in md
    assert bench._physics_markdown(None) == []


def test_a_camera_override_wins_over_the_camera_path_as_in_render():
    """render_physical shares render()'s preamble (pipeline.frame_scene): on a scene with a
    camera path, an eye override is where both frames see from, and the rays start there."""
    from pathlib import Path

    from softpond import render
    from softpond.scene import load_scene

    scene = load_scene(example_path("animation"))
    kw = dict(eye=(-10.0, 30.0, -10.0), size=(48, 48))
    phys = render_physical(scene, 1.25, components=(), **kw)
    tech = render(scene, 1.25, **kw)
    assert np.array_equal(phys.technique.final, tech.final)
    # the rays start from the override's eye: unmirroring each reflected ray about its normal
    # gives the incident direction, from the eye to the surface point
    rays = phys.rays
    ok = (phys.rays["hit"][:, 0] != -2) & (np.linalg.norm(rays["normals"], axis=1) > 0.5)
    assert ok.sum() > 100
    n = rays["normals"][ok] / np.linalg.norm(rays["normals"][ok], axis=1, keepdims=True)
    r = rays["dirs"][ok, 0]
    incident = r - 2.0 * np.sum(r * n, axis=1, keepdims=True) * n
    to_point = rays["points"][ok] - np.array(kw["eye"])
    to_point /= np.linalg.norm(to_point, axis=1, keepdims=True)
    assert np.median(np.abs(incident - to_point)) < 1e-3


@pytest.mark.parametrize("settings", [{}, {"murk": 0.3}, {"profile": "luna-demo"}], ids=["default", "murk", "luna-demo"])
def test_no_physical_component_is_the_technique_bit_for_bit(settings):
    """With no component replaced, the physical frame blends the technique's own colours and
    weight with the technique's own step 8 and murk blend (water.water_color, water.murk_blend):
    the same bits as render(), not an ulp off."""
    from softpond import render

    kw = dict(size=(96, 96), **settings)
    phys = render_physical(None, 1.25, components=(), **kw)
    tech = render(None, 1.25, **kw)
    assert tech.stats["water_pixels"] > 1000
    assert np.array_equal(phys.final, tech.final)
    if settings.get("murk"):  # the traced refraction is tinted by the same blend: at least murk * impurity
        water = tech["water_mask"] > 0
        floor = np.float32(0.3) * np.asarray(default_scene().water.impurity_color, np.float32)
        assert np.all(phys["physical_refract"][water] >= floor * np.float32(1 - 1e-6))


def test_rays_that_hit_a_textured_mesh_are_shaded_with_its_texture():
    """A scene file's textured mesh (the OBJ lighthouse) seen in the traced reflection: its
    material shader gets the mesh's own texture (it used to be refused for want of one)."""
    from pathlib import Path

    from softpond import render
    from softpond.scene import load_scene

    scene = load_scene(example_path("obj_scene"))
    assert any(m.material == "textured" for m in scene.meshes)
    phys = render_physical(scene, 0.5, components=(), size=(64, 64))
    assert np.array_equal(phys.final, render(scene, 0.5, size=(64, 64)).final)
    assert np.isfinite(phys["physical_reflect"]).all()


def _render_cli(args, cwd):
    return subprocess.run([sys.executable, "-m", "softpond", "render", *args, "-q"], cwd=cwd, capture_output=True,
                          text=True, timeout=300)


def test_cli_physical_options_reach_render_physical(tmp_path):
    """--ior, --physical-components and --flat were Python-only: flat-water physics from the
    command line traced the rippled normal even with ripple_scale = [0, 0]."""
    size = (32, 24)
    p = _render_cli(["--physical", "--flat", "--ior", "1.5", "--physical-components", "fresnel", "--set",
                     "water.ripple_scale=0,0", "--size", "x".join(map(str, size)), "--stages", "st", "-o", "p.png"],
                    tmp_path)
    assert p.returncode == 0, p.stderr
    want = render_physical(size=size, ripple_scale=(0.0, 0.0), ior=1.5, components=("fresnel",), normal_scale=0.0)
    for name in ("physical_fresnel", "physical_reflect", "physical_refract", "physical_final"):
        assert np.array_equal(np.load(tmp_path / "st" / f"{name}.npy"), want[name]), name
    from PIL import Image

    from softpond.image import to_unorm8

    assert np.array_equal(np.asarray(Image.open(tmp_path / "p.png").convert("RGB")), to_unorm8(want.final))
    # flat: the weight is 1 - R(1 -> 1.5) at the view ray's angle to the vertical, not the ripple's
    rays = want.rays
    d = rays["points"] - np.asarray(default_scene().camera.eye, np.float64)
    cos_i = -d[:, 1] / np.linalg.norm(d, axis=1)
    got = want["physical_fresnel"].reshape(-1)[rays["pixels"]]
    assert rays["pixels"].size > 50
    np.testing.assert_allclose(got, 1.0 - fresnel(cos_i, 1.0, 1.5), atol=2e-6)
    rippled = render_physical(size=size, ripple_scale=(0.0, 0.0))["physical_fresnel"].reshape(-1)[rays["pixels"]]
    assert np.abs(rippled - got).max() > 0.01


@pytest.mark.parametrize("args, says", [
    (["--physical", "--ior", "0.5"], "--ior: ior must be a number in [1, 4]"),
    (["--physical", "--ior", "nan"], "--ior: ior must be a number in [1, 4]"),
    (["--physical", "--ior", "water"], "--ior: invalid float value"),
    (["--physical", "--physical-components", "reflect,snell"], "--physical-components: components: unknown component 'snell'"),
    (["--physical", "--normal-scale", "-1"], "--normal-scale: normal_scale must be"),
    (["--physical", "--flat", "--normal-scale", "1"], "--flat: not with --normal-scale"),
    (["--flat"], "--flat: only with --physical"),
    (["--ior", "1.5", "--frames", "0:1:1"], "--ior: only with --physical"),
])
def test_cli_physical_options_refuse_bad_values_naming_the_option(tmp_path, args, says):
    p = _render_cli([*args, "--size", "24x16", "-o", "p.png"], tmp_path)
    assert p.returncode == 2 and says in p.stderr, p.stderr
    assert "Traceback" not in p.stderr and not list(tmp_path.iterdir())
