"""The frame setup (softpond.framesetup): one preamble for every entry point, its records built
in one place, and what it keeps between frames reused only for the same scene content."""

from __future__ import annotations

import ast
import dataclasses
from pathlib import Path

import numpy as np
import pytest

import softpond
from softpond import framesetup
from softpond.framesetup import FrameSetup, frame_setup, scene_key
from softpond.resources import example_path
from softpond.scene import default_scene, load_scene
from softpond.shading import uniforms

SIZE = (48, 40)
SRC = Path(softpond.__file__).parent


@pytest.fixture
def scene():
    """A default scene of its own: every section, list and dict a new object (a test edits them in place)."""
    s = default_scene()
    return dataclasses.replace(s, meshes=list(s.meshes), sky=dict(s.sky), camera=dataclasses.replace(s.camera),
                               light=dataclasses.replace(s.light), render=dataclasses.replace(s.render, size=SIZE),
                               water=dataclasses.replace(s.water, material=dataclasses.replace(s.water.material)))


def _same(a, b) -> bool:
    """The same stages, bits, per-pixel paths and draw order."""
    return (tuple(a.stages) == tuple(b.stages) and all(a.stages[k].tobytes() == b.stages[k].tobytes() for k in a.stages)
            and a.stats["shaded_by"] == b.stats["shaded_by"] and a.passes["main"].offsets == b.passes["main"].offsets)


def _fresh(scene, time=0.5, **kw):
    """The frame as a process that kept nothing would draw it."""
    framesetup.forget()
    return softpond.render(scene, time, **kw)


# -- what is kept, and when it is not --------------------------------------------------------------

@pytest.mark.parametrize("change", [
    lambda s: setattr(s.light, "direction", (0.3, -1.0, -2.0)),  # the light's record (kept per scene)
    lambda s: setattr(s.water, "height", 2.5),  # the terrain's layer edges, the plans, the clip plane
    lambda s: setattr(s.camera, "eye", (-40.0, 25.0, -50.0)),  # the view: plans, the water's eye
    lambda s: setattr(s.render, "shading", "numpy"),  # the per-pixel paths
    lambda s: setattr(s.render, "lod_bias", -0.5),  # the surfaces' records and the sampler table
    lambda s: s.sky.update(cloud_cover=(0.3, 0.6)),  # the sky's record, from a dict
    lambda s: setattr(s.water.material, "spec_power", 50.0),  # a nested section
    lambda s: s.meshes.reverse(),  # the draw order, the id ranges
], ids=["light", "water height", "eye", "shading", "lod_bias", "sky", "material", "mesh order"])
def test_a_setting_changed_in_place_is_never_drawn_from_what_was_kept(scene, change):
    before = softpond.render(scene, 0.5)  # keeps the scene and its view
    change(scene)
    again = softpond.render(scene, 0.5)
    assert not _same(again, before)  # the change shows
    assert _same(again, _fresh(scene))


def test_a_writeable_array_keys_nothing_and_an_edit_in_place_is_drawn(scene):
    terrain = next(m for m in scene.meshes if m.material == "terrain")
    positions = terrain.positions.copy()  # writeable
    scene.meshes[scene.meshes.index(terrain)] = dataclasses.replace(terrain, positions=positions)
    assert scene_key(scene) is None
    before = softpond.render(scene, 0.5)
    positions[:, 1] += 3.0  # the same array, raised
    after = softpond.render(scene, 0.5)
    assert _same(after, _fresh(scene)) and not _same(after, before)


def test_keys_tell_apart_what_compares_equal():
    s = default_scene()

    def key(**water):
        return scene_key(dataclasses.replace(s, water=dataclasses.replace(s.water, **water)))[0]

    assert key(height=0.0) != key(height=-0.0)  # 0.0 == -0.0, but not in a record
    assert key(height=2.0) != key(height=np.float32(2.0)) != key(height=2)
    assert key(height=2.0) == key(height=2.0)
    other_map = dataclasses.replace(s.water, wave_map0=s.water.wave_map1)
    assert scene_key(dataclasses.replace(s, water=other_map))[0] != scene_key(s)[0]  # textures by identity
    assert scene_key(s)[:2] == scene_key(default_scene())[:2]  # default scenes share their read-only arrays


def test_the_frames_of_a_scene_share_its_part_and_a_view_its_plans(scene):
    a, b = frame_setup(scene, 0.0), frame_setup(scene, 1.0)
    assert a.plans is b.plans and a.uniforms.terrain is b.uniforms.terrain and a.uniforms.sky is b.uniforms.sky
    assert a.uniforms.water is not b.uniforms.water  # it moves with the time
    assert not np.array_equal(a.uniforms.water.wave_offset0, b.uniforms.water.wave_offset0)
    fly = dataclasses.replace(load_scene(example_path("animation")), render=scene.render)
    c, d = frame_setup(fly, 0.0), frame_setup(fly, 1.0)
    assert c.scene.camera.eye != d.scene.camera.eye and c.plans is not d.plans
    assert c.uniforms.terrain is d.uniforms.terrain  # the flyover's scene part is kept across its views


def test_a_mesh_not_of_the_scene_gets_its_own_path(scene):
    setup = frame_setup(scene, 0.0)
    terrain = next(m for m in setup.scene.meshes if m.material == "terrain")
    stranger = dataclasses.replace(terrain, attributes={"normal": terrain.attributes["normal"]})  # same name, no uv
    assert setup.material_path(terrain) == "compiled" and setup.material_path(stranger) == "numpy"


def test_only_a_few_scenes_and_views_are_kept_alive():
    """A kept scene holds its arrays: once the caller drops a scene and draws others, it is freed."""
    import gc
    import weakref

    framesetup.forget()
    scene = default_scene()
    water = next(m for m in scene.meshes if m.material == "water")
    grid = water.positions.copy()
    grid.flags.writeable = False
    scene.meshes[scene.meshes.index(water)] = dataclasses.replace(water, positions=grid)
    softpond.render(scene, 0.0, size=SIZE)
    assert framesetup._kept_view(scene_key(frame_setup(scene, 0.0, size=SIZE).scene)) is not None
    gone = weakref.ref(grid)
    del scene, water, grid
    for k in range(framesetup.KEPT_SCENES):  # other settings: other scenes
        softpond.render(None, 0.0, size=SIZE, refract_bias=0.2 + 0.1 * k)
    gc.collect()
    assert gone() is None
    assert len(framesetup._SCENES.items) == framesetup.KEPT_SCENES
    fly = load_scene(example_path("animation"))
    for t in np.linspace(0.0, 2.0, 7):  # a view per frame, the scene's part kept
        frame_setup(fly, float(t), size=SIZE)
    assert [len(p.views.items) for p in framesetup._SCENES.items.values()][-1] == framesetup.KEPT_VIEWS


def test_records_per_frame_and_per_scene_are_built_once(scene, monkeypatch):
    """The water's record once a frame, the others once a scene: by counting the builders."""
    built = {"water": 0, "light": 0}
    real_water, real_light = uniforms.water_uniforms, uniforms.light_uniforms
    monkeypatch.setattr(uniforms, "water_uniforms", lambda *a, **k: built.__setitem__("water", built["water"] + 1)
                        or real_water(*a, **k))
    monkeypatch.setattr(uniforms, "light_uniforms", lambda *a, **k: built.__setitem__("light", built["light"] + 1)
                        or real_light(*a, **k))
    framesetup.forget()
    for t in (0.0, 0.5, 1.0):
        softpond.render(scene, t)
    assert built == {"water": 3, "light": 1}


# -- one preamble ----------------------------------------------------------------------------------

def test_render_takes_a_setup_and_draws_the_frame_of_its_preamble():
    fly = load_scene(example_path("animation"))
    setup = frame_setup(fly, 1.25, stages=True, size=SIZE, refract_bias=0.3)
    assert isinstance(setup, FrameSetup) and setup.scene.camera_path is None
    assert _same(softpond.render(setup), softpond.render(fly, 1.25, size=SIZE, refract_bias=0.3))
    for kw, named in (({"time": 1.25}, "time"), ({"time": 0.0}, "time"), ({"size": SIZE}, "size")):
        with pytest.raises(ValueError, match=f"FrameSetup .*{named}"):
            softpond.render(setup, **kw)
    with pytest.raises(ValueError, match="time must be a finite number"):  # None is no time
        softpond.render(fly, None)


def _calls(names) -> dict[str, list[int]]:
    """file (relative to src/softpond) -> lines that call one of ``names`` (by name or attribute)."""
    out: dict[str, list[int]] = {}
    for path in sorted(SRC.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Call):
                f = node.func
                name = f.id if isinstance(f, ast.Name) else f.attr if isinstance(f, ast.Attribute) else None
                if name in names:
                    out.setdefault(path.relative_to(SRC).as_posix(), []).append(node.lineno)
    return out


def test_shader_records_are_built_in_one_place():
    builders = {"frame_uniforms", "water_uniforms", "light_uniforms", "surface_uniforms", "sky_uniforms"}
    calls = {f: lines for f, lines in _calls(builders).items() if f != "shading/uniforms.py"}
    assert len(calls.pop("framesetup.py", [])) == 1, "the frame setup builds the records, in one call"
    assert not calls, f"shader records built outside the frame setup: {calls}"


def test_the_kernels_get_the_setups_records(scene, monkeypatch):
    from softpond.shading import materials_kernel, water_kernel

    seen = []
    for mod in (materials_kernel, water_kernel):
        real = mod.shade

        def shade(*a, real=real, **k):
            seen.append(a[-1] if "uniforms" not in k else k["uniforms"])
            return real(*a, **k)

        monkeypatch.setattr(mod, "shade", shade)
    softpond.render(scene, 0.5)
    assert seen and all(isinstance(u, (uniforms.FrameUniforms, uniforms.Water)) for u in seen)


# -- the entry points that take it -------------------------------------------------------------------

def test_a_flyover_passed_to_write_kit_gives_the_kit_the_eye_of_its_frame(tmp_path):
    """write_kit sets the scene up itself: with a camera path, the kit's eye, records and passes
    are those of the frame it holds, not of the scene file's [camera]."""
    from softpond.pipeline import apply_overrides
    from softpond.tools import export

    fly = apply_overrides(load_scene(example_path("animation")), size=SIZE)
    assert fly.camera_path is not None
    manifest = export.write_kit(fly, 1.25, tmp_path / "kit", label="flyover")
    frame = softpond.render(fly, 1.25)
    eye = frame.stats["camera"]["eye"]
    assert eye != list(fly.camera.eye)  # the path moved it
    assert manifest["water"]["eye"] == eye
    assert manifest["uniforms"]["water"]["eye"] == [float(np.float32(v)) for v in eye]
    main = next(p for p in manifest["passes"] if p["name"] == "main")
    for m in main["meshes"]:  # the kit's matrices put every mesh where the frame drew it
        if m["name"] in frame.passes["main"].clip:
            assert np.load(tmp_path / "kit" / m["clip_positions"]).tobytes() == frame.passes["main"].clip[m["name"]].tobytes()
    kit_final = np.load(tmp_path / "kit" / manifest["stages"]["final"]["npy"])
    assert kit_final.tobytes() == frame.final.tobytes()
    with pytest.raises(ValueError, match="frame is not the frame"):  # a frame of another camera is refused
        export.write_kit(fly, 0.0, tmp_path / "other", frame=frame)
    again = export.write_kit(frame_setup(fly, 1.25, stages=True), None, tmp_path / "again", frame=frame)
    assert again["water"] == manifest["water"] and again["passes"] == manifest["passes"]


def test_the_probe_reads_the_frame_of_its_setup_overrides_after_the_path():
    """The probe takes the setup render draws from: on a flyover with an eye override, the
    override's eye (it wins over the path), and the frame's own stages at the pixel."""
    from softpond import probe

    fly = load_scene(example_path("animation"))
    eye = (-10.0, 30.0, -10.0)
    setup = frame_setup(fly, 1.25, stages=True, size=SIZE, eye=eye)
    frame = softpond.render(fly, 1.25, size=SIZE, eye=eye)
    ys, xs = np.nonzero(frame.stages["water_mask"] > 0)
    p = probe.probe(setup, (int(xs[0]), int(ys[0])))
    assert setup.scene.camera.eye == eye and p.water
    for name, value in p.stages.items():
        assert np.array_equal(value, np.atleast_1d(frame.stages[name][probe.stage_at(p, name)])), name

