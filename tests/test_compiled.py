"""The compiled per-pixel path (the kernels of softpond.shading, issue 15) against the NumPy reference shaders:
the same bits for every stage, on every golden case, on random stress cases, with one numba
thread or several; the setting that picks the path; the fallbacks."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from softpond.tools import golden, stress
from softpond.pipeline import render


def _diff_stages(a, b) -> list[str]:
    assert tuple(a.stages) == tuple(b.stages)
    return [k for k in a.stages if a.stages[k].dtype != b.stages[k].dtype
            or a.stages[k].shape != b.stages[k].shape or a.stages[k].tobytes() != b.stages[k].tobytes()]


@pytest.mark.parametrize("name", golden.case_names())
def test_golden_case_same_bits_on_both_paths(name):
    (case,) = golden.select([name])
    scene, t = golden.case_scene(case)
    ref = render(scene, time=t, shading="numpy")
    fast = render(scene, time=t, shading="compiled")
    assert _diff_stages(ref, fast) == []
    assert all(v == "numpy" for p in ref.stats["shaded_by"].values() for v in p.values())


def test_default_frame_runs_the_compiled_kernels():
    frame = render(size=(64, 48))
    by = frame.stats["shaded_by"]
    assert set(by) == {"main", "refraction", "reflection"}
    assert all(v == "compiled" for p in by.values() for v in p.values()), by
    assert by["main"]["water"] == "compiled"


def test_unsupported_settings_fall_back_with_the_same_bits():
    # float64 water, nearest wave maps, the depth falloff: the NumPy water shader runs
    for settings in ({"precision": "float64"}, {"wave_filter": "nearest"}, {"depth_falloff": 0.3}):
        ref = render(size=(48, 40), shading="numpy", **settings)
        fast = render(size=(48, 40), **settings)
        assert fast.stats["shaded_by"]["main"]["water"] == "numpy", settings
        assert fast.stats["shaded_by"]["main"]["terrain"] == "compiled", settings
        assert _diff_stages(ref, fast) == [], settings


def test_a_water_setting_the_kernel_does_not_know_sends_the_water_to_the_reference():
    """A ``[water]`` setting added after the kernel (not in ``KERNEL_WATER_SETTINGS``) sends a
    scene that sets it to the reference, and leaves a scene at its default on the kernel."""
    import dataclasses

    from softpond.scene import default_scene
    from softpond.shading import path

    scene = default_scene()

    @dataclasses.dataclass
    class Newer(type(scene.water)):
        glow: float = 0.0

    base = {f.name: getattr(scene.water, f.name) for f in dataclasses.fields(scene.water)}
    at_default = dataclasses.replace(scene, water=Newer(**base))
    assert path.water(at_default) == "compiled"
    moved = dataclasses.replace(scene, water=Newer(**base, glow=0.5))
    assert path.unknown_to_kernel(moved.water) == ["glow"]
    assert path.water(moved) == "numpy"
    assert path.KERNEL_WATER_SETTINGS <= {f.name for f in dataclasses.fields(scene.water)}  # names that exist


def test_shading_setting_is_checked_before_any_work():
    with pytest.raises(ValueError, match="shading"):
        render(size=(8, 8), shading="fast")
    with pytest.raises(ValueError, match="shading"):
        render(size=(8, 8), shading=1)


STRESS_SEED = int(os.environ.get("SOFTPOND_COMPILED_SEED", "20261215"))
STRESS_CASES = int(os.environ.get("SOFTPOND_COMPILED_CASES", "100"))


def test_stress_cases_same_bits_on_both_paths():
    """Random stress frames (extreme cameras, scales, filters, precision, supersampling, maps):
    every stage has the same bits on both paths, or both raise the same error."""
    compared = 0
    failures = []
    for i in range(STRESS_CASES):
        case = stress.random_case(STRESS_SEED, i)
        scene = stress.build_scene(case)
        try:
            ref = render(scene, time=case.time, shading="numpy")
        except ValueError as e:
            with pytest.raises(ValueError) as got:
                render(scene, time=case.time, shading="compiled")
            assert str(got.value) == str(e), case.describe()
            continue
        fast = render(scene, time=case.time, shading="compiled")
        compared += 1
        diff = _diff_stages(ref, fast)
        if diff:
            failures.append(f"{case.describe()}: {diff}")
    assert failures == []
    assert compared >= STRESS_CASES // 2


_HASHES = """
import json, sys
from softpond.tools import golden
from softpond.pipeline import render
frame = render(size=(96, 80), time=2.5, supersample=int(sys.argv[1]))
print(json.dumps({k: golden.stage_hash(v) for k, v in frame.stages.items()}))
"""


@pytest.mark.parametrize("supersample", [1, 2])
def test_bits_do_not_depend_on_the_thread_count(supersample):
    runs = {}
    for threads in ("1", "2"):
        env = {**os.environ, "NUMBA_NUM_THREADS": threads}
        out = subprocess.run([sys.executable, "-c", _HASHES, str(supersample)], env=env, capture_output=True,
                             text=True, check=True).stdout
        runs[threads] = json.loads(out.strip().splitlines()[-1])
    assert runs["1"] == runs["2"]
    here = render(size=(96, 80), time=2.5, supersample=supersample, shading="numpy")
    assert runs["1"] == {k: golden.stage_hash(v) for k, v in here.stages.items()}


def test_non_finite_lookup_is_flagged_for_the_reference():
    """A lookup coordinate the sampler would refuse (not finite): the kernel flags it, so the
    caller runs the reference shader, whose sampler reports it, instead of shading garbage."""
    from softpond.shading import materials_kernel as cm, water_kernel as cw
    from softpond.passes import attribute_table
    from softpond.texture import Texture

    from softpond.framesetup import frame_setup
    from softpond.jit import readonly

    scene, t = golden.case_scene(golden.select(["default"])[0])
    frame = render(scene, time=t, size=(32, 32), skip=False)
    records = frame_setup(scene, t, size=(32, 32), skip=False).uniforms  # the kernels take the setup's records
    main = frame.passes["main"]
    by_name = {m.name: m for m in scene.meshes}
    maps = [Texture(frame.passes[k].color, mipmaps=False) for k in ("reflection", "refraction")]
    for name in ("water", "terrain"):
        mesh = by_name[name]
        table = attribute_table(mesh)[0]
        pixels = np.flatnonzero((main.vis.tri_id.reshape(-1) >= main.offsets[name])
                                & (main.vis.tri_id.reshape(-1) < main.offsets[name] + mesh.indices.shape[0]))
        assert pixels.size
        for poison in (False, True):
            tab = table.copy()
            if poison:
                tab[:, cm.columns(mesh)["uv"]] = np.inf
            tab = readonly(tab)  # read-only, as the passes hand it: the signature warm-up compiled (not a new one)
            out = np.zeros((32 * 32, 3), np.float32)
            if name == "water":
                ok = cw.shade(main, mesh, tab, pixels, scene, *maps, out, np.zeros(32 * 32, np.float32), None,
                              records.water)
            else:
                ok = cm.shade("terrain", main, mesh, tab, pixels, scene, out, records)
            assert ok is (not poison), (name, poison)


def test_the_path_runs_the_reference_where_the_kernel_flags_a_lookup(monkeypatch):
    """``shading.path`` runs the fallback itself: a kernel that flags a coordinate (its table
    poisoned) sends the same pixels to the reference, which writes the kernel's bits over them;
    the path builds the fragments itself, only for the reference."""
    from types import SimpleNamespace

    from softpond.passes import attribute_table, fragments
    from softpond.shading import path
    from softpond.shading.kernel_common import columns
    from softpond.shading.uniforms import frame_uniforms
    from softpond.texture import Texture

    from softpond.framesetup import frame_setup
    from softpond.jit import readonly

    scene, t = golden.case_scene(golden.select(["default"])[0])
    frame = render(scene, time=t, size=(32, 32), skip=False)
    records = frame_setup(scene, t, size=(32, 32), skip=False).uniforms  # the kernels take the setup's records
    main = frame.passes["main"]
    u = frame_uniforms(scene, t, (32, 32))
    by_name = {m.name: m for m in scene.meshes}
    refl, refr = (Texture(frame.passes[k].color, mipmaps=False) for k in ("reflection", "refraction"))
    for name in ("terrain", "water"):
        mesh = by_name[name]
        table = attribute_table(mesh)[0]
        poisoned = table.copy()
        poisoned[:, columns(mesh)["uv"]] = np.inf
        poisoned = readonly(poisoned)  # as the passes hand a table: the signature the warm-up compiled
        pixels = main.pixels(name)
        outs = {}
        for label, tab in (("kernel", table), ("fallback", poisoned)):
            made = []

            def counted(*args, **kwargs):
                made.append(1)
                return fragments(*args, **kwargs)

            monkeypatch.setattr(path, "attribute_table", lambda m, tab=tab: (tab, None))
            monkeypatch.setattr(path, "fragments", counted)
            if name == "water":
                out = SimpleNamespace(color=np.zeros((32 * 32, 3), np.float32), mask=np.zeros(32 * 32, np.float32),
                                      stages={"fresnel": np.zeros((32 * 32, 1), np.float32)})
                used = path.shade_water(mesh, scene, main, pixels, refl, refr, t, out, u.water, via=path.water(scene))
                outs[label] = (out.color, out.mask, out.stages["fresnel"])
            else:
                color = np.zeros((32 * 32, 3), np.float32)
                used = path.shade_material(mesh, scene, main, pixels, color, u, via=path.material(mesh, scene))
                outs[label] = (color,)
            assert used == ("compiled" if label == "kernel" else "numpy"), (name, label)
            assert bool(made) is (label == "fallback"), (name, label)  # fragments only for the reference
        for a, b in zip(outs["kernel"], outs["fallback"]):
            assert a.tobytes() == b.tobytes(), name


@pytest.mark.parametrize("shading", ["compiled", "numpy"])
def test_stages_on_demand_same_bits_whatever_else_is_asked(shading):
    full = render(size=(64, 48), time=1.5, shading=shading)
    assert tuple(full.stages) == tuple(s for s in full.stages)  # "all" is the default
    plain = render(size=(64, 48), time=1.5, shading=shading, stages=None)
    assert list(plain.stages) == ["final"]
    assert plain.final.tobytes() == full.final.tobytes()
    for ask in (["fresnel"], ["specular", "wave_normal"], ["perturbation", "refract_color", "depth"]):
        part = render(size=(64, 48), time=1.5, shading=shading, stages=ask)
        assert list(part.stages) == [k for k in full.stages if k in ask or k == "final"]
        for k, v in part.stages.items():
            assert v.tobytes() == full.stages[k].tobytes(), (ask, k)


def test_stages_argument_is_checked_before_any_work():
    for bad, word in (("some", "stages must be"), (["final", "nope"], "unknown stage 'nope'"), (3, "stages must be")):
        with pytest.raises(ValueError, match=word):
            render(size=(8, 8), stages=bad)


def test_scissor_rejection_keeps_the_bits_inside_and_the_clear_outside():
    """Triangles outside the scissor are rejected in setup (raster._triangle_kernel, issue 15):
    inside the scissor the buffers are those of the unscissored draw bit for bit, outside they
    hold the clear values, and the rejected triangles are counted (the counts still add up)."""
    from softpond.raster import rasterize

    rng = np.random.default_rng(15)
    w, h = 96, 80
    n = 600
    pos = np.empty((3 * n, 4), np.float32)
    pos[:, 3] = rng.uniform(0.2, 3.0, 3 * n)
    pos[:, 0:2] = rng.uniform(-1.4, 1.4, (3 * n, 2)) * pos[:, 3:4]  # some off-screen, in the guard band
    pos[:, 2] = rng.uniform(0.0, 1.0, 3 * n) * pos[:, 3]
    centres = np.repeat(rng.uniform(-1.2, 1.2, (n, 2)), 3, axis=0) * pos[:, 3:4]
    pos[:, 0:2] = (centres + 0.15 * (pos[:, 0:2] - centres)).astype(np.float32)  # small triangles
    tris = np.arange(3 * n, dtype=np.int32).reshape(n, 3)
    plane = np.array([[0.0, 1.0, 0.0, 0.2]])  # a user plane: cut triangles take the scan's other path
    full, s_full = rasterize(pos, tris, (w, h), clip_planes=plane)
    assert s_full.clipped > 0 and s_full.drawn > 0
    corners = rng.integers(0, 97, (24, 4))
    scissors = [(min(a, c), min(b, d) * h // 96, max(a, c), max(b, d) * h // 96) for a, b, c, d in corners]
    for sc in scissors + [(0, 60, 96, 80), (95, 79, 96, 80), (-5, -5, 200, 200), (30, 30, 30, 50)]:
        vis, st = rasterize(pos, tris, (w, h), clip_planes=plane, scissor=sc)
        inside = np.zeros((h, w), bool)
        inside[max(sc[1], 0):sc[3], max(sc[0], 0):sc[2]] = True
        assert np.array_equal(vis.tri_id[inside], full.tri_id[inside])
        assert vis.bary[inside].tobytes() == full.bary[inside].tobytes()
        assert vis.depth[inside].tobytes() == full.depth[inside].tobytes()
        assert np.all(vis.tri_id[~inside] == -1) and np.all(vis.depth[~inside] == 1.0)
        assert st.drawn + st.rejected + st.culled + st.degenerate + st.discarded_nonfinite == n
        assert int((vis.tri_id >= 0).sum()) <= st.pixels_written <= s_full.pixels_written
        if not inside.all():
            assert st.rejected > s_full.rejected, sc  # the scissor rejected some in setup


@pytest.mark.parametrize("layers", ["rgba_sand", "unmipped"])
def test_sand_only_terrain_lookups_keep_the_bits(layers):
    """The terrain kernel looks up the sand layer alone where the grass and rock weights are
    0 (all of the refraction map's terrain): a sand texture of 4 channels takes the packed
    path, and layers without mip levels (whose stack has levels the sand lacks) look the sand
    up in the stack; both give the NumPy shader's bits, and the map still has its terrain."""
    from softpond.scene import default_scene
    from softpond.texture import Texture

    rng = np.random.default_rng(7)
    if layers == "rgba_sand":
        textures = {"sand": Texture(rng.random((64, 64, 4), dtype=np.float32), mipmaps=True, name="sand")}
        for k in ("grass", "rock"):
            textures[k] = Texture(rng.random((64, 64, 3), dtype=np.float32), mipmaps=True, name=k)
    else:
        textures = {k: Texture(rng.random((64, 64, 3), dtype=np.float32), mipmaps=False, name=k)
                    for k in ("sand", "grass", "rock")}
    scene = default_scene(textures=textures)
    ref = render(scene, time=0.5, size=(96, 80), shading="numpy")
    fast = render(scene, time=0.5, size=(96, 80))
    assert fast.stats["shaded_by"]["refraction"]["terrain"] == "compiled"
    assert _diff_stages(ref, fast) == []
    refraction = fast.passes["refraction"]
    assert refraction.pixels("terrain").size > 1000  # the under-water terrain was shaded


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_the_final_clamp_is_numpys_saturate(dtype):
    """The frame's final colour is clamped by a kernel (``image.saturate_in_place``, one pass
    on all threads) with the NumPy reference's bits: NaN kept, -0 to +0, infinities clamped."""
    from softpond.image import saturate_in_place
    from softpond.shading.formulas import saturate

    x = (np.random.default_rng(7).standard_normal(70001) * 2).astype(dtype)
    x[:8] = [np.nan, -0.0, 0.0, 1.0, np.inf, -np.inf, np.nextafter(dtype(1), dtype(2)), -1e-30]
    want = saturate(x.copy())
    got = saturate_in_place(x.copy())
    assert got.dtype == dtype and got.tobytes() == want.tobytes()
    with pytest.raises(ValueError, match="saturate_in_place"):
        saturate_in_place(x[::2])
