"""The pond end to end: each stage's invariant (paper §2-§4), skipping, the CLI."""

import dataclasses

import numpy as np
import pytest

import softpond
from softpond import linalg
from softpond.cli import main as cli_main
from softpond.passes import camera_matrices, rasterize_pass, water_plane_world
from softpond.raster import interpolate, pixels_of
from softpond.scene import default_scene
from softpond.scene.model import Camera
from softpond.texture import Texture
from softpond.shading.water import fresnel_weight

SIZE = (128, 128)


@pytest.fixture(scope="module")
def scene():
    return default_scene()


def flat_water_scene(scene):
    """Flat wave maps (normal straight up), light straight down, no ambient, no specular:
    the water's colour is then exactly the blended map colour."""
    flat = Texture(np.broadcast_to(np.array([0.5, 0.5, 1.0], np.float32), (4, 4, 3)).copy())
    water = dataclasses.replace(
        scene.water, wave_map0=flat, wave_map1=flat, ripple_scale=(0.0, 0.0),
        material=dataclasses.replace(scene.water.material, ambient=(0.0,) * 3, spec=(0.0,) * 3),
    )
    light = dataclasses.replace(scene.light, direction=(0.0, -1.0, 0.0))
    render = dataclasses.replace(scene.render, size=SIZE, map_filter="nearest")
    return dataclasses.replace(scene, water=water, light=light, render=render)


@pytest.mark.parametrize("bias, stage", [(1.0, "refraction_map"), (-1.0, "reflection_map")])
def test_bias_extremes_show_one_map_exactly(scene, bias, stage):
    frame = softpond.render(flat_water_scene(scene), refract_bias=bias)
    mask = frame["water_mask"] > 0
    assert mask.sum() > 1000
    np.testing.assert_array_equal(frame["fresnel"][mask], 1.0 if bias > 0 else 0.0)
    np.testing.assert_array_equal(frame.final[mask], np.clip(frame[stage][mask], 0, 1))


def test_fresnel_weight_matches_the_papers_worked_examples():
    cos = np.array([1.0, np.sqrt(0.5), 0.0], np.float32)  # 0, 45 and 90 degrees
    w = fresnel_weight(cos, refract_bias=0.0, refract_power=1.0)
    np.testing.assert_allclose(w, [1.0, 0.7071, 0.0], atol=1e-4)
    # the refracted share is w, the reflected share 1 - w: 70/30 at 45 degrees
    assert abs((1 - w[1]) - 0.293) < 1e-3
    # bias and power: saturate(b + cos^p) stays in [0, 1]
    w = fresnel_weight(np.linspace(-1, 1, 101, dtype=np.float32), refract_bias=0.5, refract_power=3.0)
    assert w.min() == 0.5 and w.max() == 1.0


def test_reflection_of_a_point_lands_where_the_mirror_says(scene):
    """A column top above the water shows in the reflection map at the mirrored point's pixel."""
    cols = next(m for m in scene.meshes if m.name == "columns")
    top = cols.positions[np.argmax(cols.positions[:, 1])].astype(np.float64)
    h = scene.water.height
    mirrored = np.array([top[0], 2 * h - top[1], top[2]])
    view, proj = camera_matrices(scene, SIZE)
    vp = linalg.mul(view, proj)
    mirror = linalg.reflection(water_plane_world(scene))
    np.testing.assert_allclose(linalg.transform_points(top[None], mirror)[0, :3], mirrored, atol=1e-9)
    res = rasterize_pass("reflection", [m for m in scene.meshes if m.material != "water"],
                         linalg.mul(mirror, vp), SIZE, depth="d3d", flip_cull=True,
                         clip_plane=linalg.transform_plane(water_plane_world(scene), vp))
    c = linalg.transform_points(mirrored[None], vp)[0]
    px = int((c[0] / c[3] + 1) * 0.5 * SIZE[0])
    py = int((1 - c[1] / c[3]) * 0.5 * SIZE[1])
    # around that pixel the reflection pass sees the columns, at (unmirrored) world points
    # close to the column top
    win = res.vis.tri_id[max(py - 2, 0):py + 3, max(px - 2, 0):px + 3]
    off = res.offsets["columns"]
    assert np.any((win >= off) & (win < off + cols.indices.shape[0]))
    pix = pixels_of(res.vis, off, cols.indices.shape[0])
    world = interpolate(res.vis, cols.positions.astype(np.float32), cols.indices, pix, id_offset=off)
    ys, xs = np.divmod(pix, SIZE[0])
    near = (np.abs(ys - py) <= 2) & (np.abs(xs - px) <= 2)
    assert np.min(np.linalg.norm(world[near] - top, axis=1)) < 2.0


def reflection_world_heights(scene, clip: bool):
    view, proj = camera_matrices(scene, SIZE)
    vp = linalg.mul(view, proj)
    plane = water_plane_world(scene)
    res = rasterize_pass("reflection", [m for m in scene.meshes if m.material not in ("water", "sky")],
                         linalg.mul(linalg.reflection(plane), vp), SIZE, depth="d3d", flip_cull=True,
                         clip_plane=linalg.transform_plane(plane, vp) if clip else None)
    heights = []
    for mesh in scene.meshes:
        if mesh.name in res.clip:
            off = res.offsets[mesh.name]
            pix = pixels_of(res.vis, off, mesh.indices.shape[0])
            heights.append(interpolate(res.vis, mesh.positions.astype(np.float32), mesh.indices, pix, id_offset=off)[:, 1])
    return np.concatenate(heights)


def test_clip_plane_keeps_underwater_geometry_out_of_the_reflection(scene):
    """Paper Figure 3: without the clip plane, mirrored geometry from below the water lands in
    the reflection map; with it, only what was above the water does."""
    h = scene.water.height
    without = reflection_world_heights(scene, clip=False)
    with_clip = reflection_world_heights(scene, clip=True)
    assert np.sum(without < h - 0.05) > 100
    assert np.sum(with_clip < h - 0.05) == 0


def test_skipping_does_not_change_a_bit(scene):
    small = dataclasses.replace(scene, render=dataclasses.replace(scene.render, size=SIZE))
    on = softpond.render(small, time=1.5, skip=True)
    off = softpond.render(small, time=1.5, skip=False)
    assert on.final.tobytes() == off.final.tobytes()
    assert on.stats["map_scissor"] is not None and off.stats["map_scissor"] is None


@pytest.mark.parametrize("bias, unused", [(1.0, "reflection"), (-1.0, "refraction"), (3.5, "reflection"),
                                          (-2.0, "refraction")])
@pytest.mark.parametrize("shading", ["compiled", "numpy"])
def test_a_map_no_pixel_weighs_is_not_drawn(scene, bias, unused, shading):
    """refract_bias >= 1 gives every water pixel the weight 1 and <= -1 the weight 0 (issue 27):
    the map with no share is not drawn, and final keeps every bit of a frame that draws both."""
    small = dataclasses.replace(scene, render=dataclasses.replace(scene.render, size=SIZE, shading=shading))
    on = softpond.render(small, time=1.25, stages=None, refract_bias=bias)
    off = softpond.render(small, time=1.25, stages=None, refract_bias=bias, skip=False)
    assert on.final.tobytes() == off.final.tobytes()
    assert f"{unused}_map:weight 0 at every water pixel" in on.stats["skipped"]
    assert unused not in on.passes and f"{unused}_map" not in on.stats["ms_by_step"]
    other = {"reflection": "refraction", "refraction": "reflection"}[unused]
    assert other in on.passes
    # a stage that reads the map keeps it drawn, with the same final
    kept = softpond.render(small, time=1.25, stages=[f"{unused}_map"], refract_bias=bias)
    assert unused in kept.passes and kept.final.tobytes() == on.final.tobytes()
    assert not any("weight 0" in e for e in kept.stats["skipped"])


def test_a_weight_that_is_not_zero_draws_the_map_after_all(scene, monkeypatch):
    """The refraction side is a guess from the settings, checked on the shaded water: where a
    pixel does weigh the map, it is drawn and the water shaded again, and final is unchanged."""
    from softpond import pipeline

    small = dataclasses.replace(scene, render=dataclasses.replace(scene.render, size=SIZE))
    plain = softpond.render(small, time=1.25, stages=None)
    monkeypatch.setattr(pipeline, "weightless_map", lambda water: ("refraction", False))
    guessed = softpond.render(small, time=1.25, stages=None)
    assert guessed.final.tobytes() == plain.final.tobytes()
    assert "refraction" in guessed.passes
    assert not any("weight 0" in e for e in guessed.stats["skipped"])


def test_weightless_map_reads_only_what_bounds_the_weight(scene):
    from softpond.shading.water import weightless_map

    w = scene.water
    assert weightless_map(dataclasses.replace(w, refract_bias=1.0)) == ("reflection", True)
    assert weightless_map(dataclasses.replace(w, refract_bias=-1.0)) == ("refraction", False)
    assert weightless_map(dataclasses.replace(w, refract_bias=0.999)) is None
    # a fall-off divides the weight 1 below 1: both maps count; a weight 0 stays 0
    assert weightless_map(dataclasses.replace(w, refract_bias=1.0, distance_falloff=0.01)) is None
    assert weightless_map(dataclasses.replace(w, refract_bias=-1.0, depth_falloff=0.1)) == ("refraction", False)
    flat = Texture(np.zeros((4, 4, 1), np.float32))
    assert weightless_map(dataclasses.replace(w, refract_bias=5.0, bias_map=flat)) is None


def test_water_off_screen_skips_the_maps(scene):
    up = Camera(eye=(0.0, 30.0, 0.0), target=(0.0, 200.0, 1.0))
    frame = softpond.render(dataclasses.replace(scene, camera=up), size=SIZE)
    assert frame.stats["water_pixels"] == 0
    assert {"refraction_map", "reflection_map", "water_shader"} <= set(frame.stats["skipped"])
    assert "refraction" not in frame.passes and "reflection" not in frame.passes
    np.testing.assert_array_equal(frame["reflection_map"], 1.0)  # left cleared
    # a skipped shader and skipped maps have no time of their own in the frame's timings
    assert not {"refraction_map", "reflection_map", "water_shader"} & set(frame.stats["ms_by_step"])
    assert all(frame.stats["ms"][k] == 0.0 for k in ("reflection_map", "reflection_depth", "fresnel", "water_mask"))


def test_stages_of_a_frame_without_water_say_what_was_skipped(tmp_path):
    """``render --stages`` of a view with no water said nothing about what it left out (a
    sliver of water printed the scissor's note): it says the maps and the shader were skipped."""
    import subprocess
    import sys

    args = [sys.executable, "-m", "softpond", "render", "--size", "32x24", "--stages", str(tmp_path / "st"),
            "--set", "camera.eye=0,30,0", "--set", "camera.target=0,200,1"]
    p = subprocess.run(args, capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr
    assert "no water pixel is visible, so the maps and the water shader were skipped" in p.stderr
    water = subprocess.run(args[:6] + ["--stages", str(tmp_path / "st2")], capture_output=True, text=True, timeout=600)
    assert water.returncode == 0 and "no water pixel is visible" not in water.stderr


def test_camera_below_the_water_is_defined(scene):
    under = Camera(eye=(0.0, 0.5, -10.0), target=(5.0, 3.0, 20.0))
    frame = softpond.render(dataclasses.replace(scene, camera=under), size=SIZE)
    assert frame.stats["water_pixels"] == 0  # the water's back face is culled
    for name, arr in frame.stages.items():
        assert np.all(np.isfinite(arr)), name
    assert 0.0 <= frame.final.min() and frame.final.max() <= 1.0


def test_stages_are_finite_and_in_range(scene):
    frame = softpond.render(scene, time=3.0, size=SIZE)
    for name, arr in frame.stages.items():
        assert np.all(np.isfinite(arr)), name
    assert frame.final.shape == (SIZE[1], SIZE[0], 3) and frame.final.dtype == np.float32
    assert 0.0 <= frame.final.min() and frame.final.max() <= 1.0
    mask = frame["water_mask"] > 0
    f = frame["fresnel"][mask]
    assert 0.0 <= f.min() and f.max() <= 1.0
    n = frame["wave_normal"][mask]
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-5)
    steps = frame.stats["ms_by_step"]
    assert set(steps) == {"main_raster", "refraction_map", "reflection_map", "main_shade", "water_shader", "finish",
                          "total"}
    # stats["ms"] is per stage: each stage the frame kept, with the time of the step that wrote it
    assert list(frame.stats["ms"]) == [*frame.stages, "total"] and frame.stats["ms"]["total"] == steps["total"]
    for name, step in {"refraction_map": "refraction_map", "reflection_depth": "reflection_map", "depth": "main_raster",
                       "scene": "main_shade", "fresnel": "water_shader", "final": "finish"}.items():
        assert frame.stats["ms"][name] == steps[step] > 0.0, name
    assert list(softpond.render(scene, size=SIZE, stages=["fresnel"]).stats["ms"]) == ["fresnel", "final", "total"]


def test_time_scrolls_the_wave_maps_and_wraps(scene):
    small = dataclasses.replace(scene, render=dataclasses.replace(scene.render, size=(64, 64)))
    a = softpond.render(small, time=0.0)
    b = softpond.render(small, time=2.0)
    assert a.final.tobytes() != b.final.tobytes()
    # both wave maps repeat after 100 s (velocities are multiples of 0.01 uv/s)
    c = softpond.render(small, time=100.0)
    np.testing.assert_allclose(c["wave_normal"], a["wave_normal"], atol=2e-5)


def test_luna_demo_profile_differs_only_in_the_final_combination(scene):
    small = dataclasses.replace(scene, render=dataclasses.replace(scene.render, size=SIZE))
    paper = softpond.render(small)
    demo = softpond.render(small, profile="luna-demo")
    np.testing.assert_array_equal(paper["fresnel"], demo["fresnel"])
    mask = paper["water_mask"] > 0
    assert np.any(paper.final[mask] != demo.final[mask])


def test_extensions_change_the_water(scene):
    small = dataclasses.replace(scene, render=dataclasses.replace(scene.render, size=SIZE))
    base = softpond.render(small)
    mask = base["water_mask"] > 0
    murky = softpond.render(small, murk=0.8, impurity_color=(0.1, 0.3, 0.1))
    assert np.abs(murky["refract_color"][mask] - base["refract_color"][mask]).max() > 0.05
    deep = softpond.render(small, depth_falloff=0.5)
    assert np.all(deep["fresnel"][mask] <= base["fresnel"][mask])
    assert np.any(deep["fresnel"][mask] < base["fresnel"][mask] - 0.01)
    far = softpond.render(small, distance_falloff=0.05)
    assert np.all(far["fresnel"][mask] <= base["fresnel"][mask])


def test_oblique_clipping_renders_a_similar_reflection(scene):
    small = dataclasses.replace(scene, render=dataclasses.replace(scene.render, size=SIZE))
    user = softpond.render(small)
    obl = softpond.render(small, clip_method="oblique")
    mask = user["water_mask"] > 0
    diff = np.abs(user["reflect_color"][mask] - obl["reflect_color"][mask]).max(axis=1)
    assert np.mean(diff < 2 / 255) > 0.95


def test_unknown_override_is_an_error(scene):
    with pytest.raises(ValueError, match="bogus"):
        softpond.render(scene, bogus=1)
    with pytest.raises(ValueError, match="time"):
        softpond.render(scene, time=float("nan"))


def test_cli_render_writes_png_and_stages(tmp_path):
    out = tmp_path / "pond.png"
    stages = tmp_path / "stages"
    assert cli_main(["render", "--size", "64x48", "-o", str(out), "--stages", str(stages), "-q"]) == 0
    from PIL import Image

    assert Image.open(out).size == (64, 48)
    assert (stages / "contact_sheet.png").exists()
    arr = np.load(stages / "fresnel.npy")
    assert arr.shape == (48, 64) and arr.dtype == np.float32
    assert not list(tmp_path.rglob("*.tmp"))


@pytest.mark.parametrize("argv, needle", [
    (["render", "--size", "0x10"], "--size"),
    (["render", "--time", "nan"], "--time"),
    (["render", "/nonexistent/scene.toml"], "scene.toml"),
])
def test_cli_bad_input_exits_nonzero_with_one_line(argv, needle, capsys):
    with pytest.raises(SystemExit) if argv[1] in ("--size", "--time") else _nullcontext():
        code = cli_main(argv + ["-o", "/tmp/never.png", "-q"])
        assert code == 2
    err = capsys.readouterr().err
    assert needle in err and "Traceback" not in err


class _nullcontext:
    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False


@pytest.mark.parametrize("kwargs, needle", [
    (dict(size=(0, 4)), "size"),
    (dict(size=(64, 64.5)), "size"),
    (dict(map_size=(3,)), "map_size"),
    (dict(size=(8192, 8192), map_size=(8192, 8192)), "GiB"),
    (dict(size=(4000, 4000), supersample=4), "GiB"),
    (dict(supersample=5), "supersample"),
    (dict(precision="float16"), "precision"),
])
def test_bad_render_settings_are_refused_before_allocating(scene, kwargs, needle):
    with pytest.raises(ValueError, match=needle):
        softpond.render(scene, **kwargs)


def test_a_negative_lod_bias_sharpens_the_textures(scene):
    """lod_bias is added to every mip-mapped lookup's LOD: -1 picks finer levels (more texture
    contrast in the scene and the wave normals), and 0 is the default frame bit for bit."""
    small = dataclasses.replace(scene, render=dataclasses.replace(scene.render, size=(96, 96)))
    base, sharp = softpond.render(small), softpond.render(small, lod_bias=-1.0)
    assert np.array_equal(softpond.render(small, lod_bias=0.0).final, base.final)
    for stage in ("scene", "wave_normal"):
        assert not np.array_equal(sharp[stage], base[stage]), stage
    mask = base["water_mask"] > 0
    assert sharp["wave_normal"][mask].std(axis=0).sum() > base["wave_normal"][mask].std(axis=0).sum()


def test_supersampling_box_filters_the_final_image(scene):
    from softpond.pipeline import box_downsample

    img = np.arange(4 * 4 * 3, dtype=np.float32).reshape(4, 4, 3)
    down = box_downsample(img, 2)
    np.testing.assert_allclose(down[0, 0], img[:2, :2].reshape(-1, 3).mean(0))
    small = dataclasses.replace(scene, render=dataclasses.replace(scene.render, size=(48, 48)))
    ss = softpond.render(small, supersample=2)
    assert ss.final.shape == (48, 48, 3) and ss["depth"].shape == (96, 96)


def test_the_contact_sheet_keeps_each_stages_aspect_ratio():
    # a 1024x768 frame was squeezed into square tiles
    from softpond.image import contact_sheet

    wide = np.full((30, 120, 3), 200, np.uint8)
    sheet = contact_sheet({"wide": wide, "square": np.full((10, 10, 3), 100, np.uint8)}, tile=60, columns=2)
    cell = sheet[14:74, 0:60]  # below the label
    rows = np.where(np.all(cell == 200, axis=(1, 2)))[0]
    assert rows.size == 15 and np.all(np.all(cell[:, :, :] == 200, axis=-1).sum(axis=1)[rows] == 60)
    assert np.all(sheet[14:74, 60:120] == 100)


def test_quantize_unorm8_is_to_unorm8_over_255_in_place():
    """The maps' 8-bit storage in one pass gives the bits of ``to_unorm8(x) / 255``: NaN, the
    infinities, signed zeros, values outside [0, 1], every code and every rounding midpoint; in
    place on a strided view, leaving the rest of the array alone."""
    from softpond.image import quantize_unorm8, to_unorm8

    rng = np.random.default_rng(0)
    x = rng.uniform(-0.5, 1.5, (64, 80, 3)).astype(np.float32)
    special = [np.nan, np.inf, -np.inf, -0.0, 0.0, 1.0, 1e-40, -1e-40, 1.0000001, 2.0]
    x.flat[:len(special)] = special
    codes = np.arange(256, dtype=np.float32)
    x.flat[10:266] = codes / np.float32(255.0)
    x.flat[266:522] = (codes + np.float32(0.5)) / np.float32(255.0)
    want = np.divide(to_unorm8(x), np.float32(255.0), dtype=np.float32)
    assert quantize_unorm8(x.copy()).tobytes() == want.tobytes()
    y = x.copy()
    quantize_unorm8(y[3:40, 5:70])
    assert y[3:40, 5:70].tobytes() == want[3:40, 5:70].tobytes() and y[:3].tobytes() == x[:3].tobytes()
    with pytest.raises(ValueError, match="float32"):
        quantize_unorm8(x.astype(np.float64))


def test_box_culling_is_the_corner_by_corner_test():
    """passes._boxes_outside tests every mesh's box against every plane at once; each decision is
    the one a loop over the 8 corners and the planes makes with the same sums (a box is culled
    only when all 8 corners are strictly outside one plane, with the float32 margin)."""
    from softpond.passes import _boxes_outside, frustum_planes
    from softpond.scene.model import Mesh

    rng = np.random.default_rng(7)
    tri = np.zeros((1, 3), np.int32)
    seen = set()
    for trial in range(20):
        view = linalg.look_at_lh(tuple(rng.uniform(-60, 60, 3)), tuple(rng.uniform(-10, 10, 3)))
        matrix = linalg.mul(view, linalg.perspective_fov_lh(0.8, 1.3, 1.0, 500.0, "d3d"))
        planes = frustum_planes("d3d") + [tuple(rng.normal(size=4))]
        centres = rng.uniform(-150, 150, (12, 1, 3))
        meshes = [Mesh(f"m{k}", (c + rng.uniform(-4, 4, (5, 3))).astype(np.float32), tri, {}, "column")
                  for k, c in enumerate(centres)]
        expect = []
        for m in meshes:
            lo, hi = m.bounds
            corners = [(x, y, z, 1.0) for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])]
            clip = [[((c[0] * matrix[0, j] + c[1] * matrix[1, j]) + c[2] * matrix[2, j]) + c[3] * matrix[3, j]
                     for j in range(4)] for c in corners]
            expect.append(any(all(
                ((p[0] * a + p[1] * b) + p[2] * c) + p[3] * d
                < -1e-5 * ((abs(p[0] * a) + abs(p[1] * b)) + (abs(p[2] * c) + abs(p[3] * d)))
                for p in clip) for a, b, c, d in planes))
        assert _boxes_outside(meshes, matrix, planes).tolist() == expect, trial
        seen.update(expect)
    assert seen == {True, False}  # the draws cull some boxes and keep others

    def box(x1):  # x from -1.5 to x1, against the plane x + w >= 0
        return Mesh("b", np.array([[-1.5, 0.0, 0.0], [x1, 1.0, 1.0]], np.float32), tri, {}, "column")

    # within the margin for float32 rounding (|d| < 1e-5 of the terms' size) a box is kept
    assert _boxes_outside([box(-1.0 - 1e-5), box(-1.0 - 1e-4)], np.eye(4), [(1.0, 0.0, 0.0, 1.0)]).tolist() == [False, True]

