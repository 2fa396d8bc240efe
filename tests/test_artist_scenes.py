"""What an artist's scene needed (issue 39): an unlit material, colours per part of a mesh file,
parent transforms between ``[[mesh]]`` tables and linked keys in a product sweep.

- ``material = "unlit"`` shows the base colour as it is (no light), on the NumPy path (no kernel),
  and the physical water's rays that hit it bring back that colour; ``softpond export`` refuses
  it, naming the mesh, before it writes anything;
- ``color`` as a table colours a file's parts by their material (OBJ ``usemtl``, glTF material
  name), the others keep the file's; an unknown name is refused naming it;
- ``parent`` places a table in another's frame (the sail moves, turns and scales with its boat),
  refused naming the key when the parent is missing or the chain loops;
- a product sweep's ``[sweep] link`` makes keys vary together (one axis), checked before anything
  renders.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import softpond
from cli_helper import run
from script_helper import load_script
from softpond.scene import SceneError, load_scene

_QUAD = """v -4 -4 0
v 4 -4 0
v 4 4 0
v -4 4 0
vt 0 0
vt 1 0
vt 1 1
vt 0 1
vn 0 0 1
f 1/1/1 2/2/1 3/3/1 4/4/1
"""  # facing the camera at (0, 0, -10) after the z flip, filling the middle of a 32x32 frame
_VIEW = ("[objects]\nterrain = false\nsky = false\n[water]\nheight = -50\n[camera]\neye = [0, 0, -10]\n"
         "target = [0, 0, 0]\n[render]\nsize = [32, 32]\n")
COLOR = (0.25, 0.5, 0.75)


def _scene(folder: Path, toml: str, files: dict[str, str]) -> Path:
    folder.mkdir(exist_ok=True)
    for name, text in files.items():
        (folder / name).write_text(text)
    (folder / "scene.toml").write_text(toml)
    return folder / "scene.toml"


def _quad(folder: Path, material: str, light: str = "") -> Path:
    return _scene(folder, _VIEW + light + f'[[mesh]]\nfile = "quad.obj"\ncull = "none"\nmaterial = "{material}"\n'
                  f"color = {list(COLOR)}\n", {"quad.obj": _QUAD})


# ------------------------------------------------------------------------------ the unlit material

def test_an_unlit_mesh_shows_its_colour_as_is_whatever_the_light(tmp_path):
    dim = "[light]\nambient = [0.1, 0.1, 0.1]\ndiffuse = [0, 0, 0]\n"
    frames = {(m, light): softpond.render(load_scene(_quad(tmp_path / f"{m}{bool(light)}", m, light)))
              for m in ("unlit", "textured") for light in ("", dim)}
    for light in ("", dim):
        unlit, lit = frames["unlit", light], frames["textured", light]
        assert np.allclose(unlit.final[8:24, 8:24], np.float32(COLOR), rtol=0, atol=1e-7)  # the colour itself
        assert not np.allclose(lit.final[16, 16], np.float32(COLOR), atol=1e-3)  # the textured one is lit
        # no kernel covers it: the NumPy shader, while the textured mesh stays compiled
        assert unlit.stats["shaded_by"]["main"]["quad"] == "numpy"
        assert lit.stats["shaded_by"]["main"]["quad"] == "compiled"
    assert np.array_equal(frames["unlit", ""].final, frames["unlit", dim].final)
    assert not np.array_equal(frames["textured", ""].final, frames["textured", dim].final)


_CEILING = """v -2000 10 -2000
v 2000 10 -2000
v 2000 10 2000
v -2000 10 2000
vt 0 0
vt 1 0
vt 1 1
vt 0 1
f 1/1 2/2 3/3 4/4
"""  # above the water, wide enough that every reflected ray of the frame below hits it


def test_the_physical_water_sees_an_unlit_mesh_emit_its_colour(tmp_path):
    from softpond.physical import render_physical

    scene = load_scene(_scene(
        tmp_path / "c", "[objects]\nterrain = false\nsky = false\n[water]\nheight = 0\n[camera]\neye = [0, 5, -10]\n"
        "target = [0, 0, 10]\n[render]\nsize = [32, 32]\n"
        f'[[mesh]]\nfile = "ceiling.obj"\ncull = "none"\nmaterial = "unlit"\ncolor = {list(COLOR)}\n',
        {"ceiling.obj": _CEILING}))
    p = render_physical(scene)
    water = p.stages["water_mask"].reshape(32, 32) > 0
    assert water.sum() > 300
    assert p.stats["physical"]["missed"][0] == 0  # every reflected ray hit the ceiling
    assert np.allclose(p.stages["physical_reflect"][water], np.float32(COLOR), rtol=0, atol=1e-7)


def test_export_refuses_an_unlit_mesh_naming_it_before_writing(tmp_path, capsys):
    scene = _quad(tmp_path / "q", "unlit")
    code, err = run(["export", scene, tmp_path / "kit", "-q"], capsys)
    assert code == 2 and len(err) == 1, (code, err)
    assert "mesh 'quad'" in err[0] and "'unlit'" in err[0] and "port specification" in err[0]
    assert not (tmp_path / "kit").exists() and sorted(p.name for p in tmp_path.iterdir()) == ["q"]


def test_an_unlit_python_mesh_needs_its_texture(tmp_path):
    import dataclasses

    scene = load_scene(_quad(tmp_path / "q", "unlit"))
    bad = dataclasses.replace(scene, meshes=[dataclasses.replace(m, texture=None) if m.name == "quad" else m
                                             for m in scene.meshes])
    with pytest.raises(SceneError, match="material 'unlit' needs Mesh.texture"):
        softpond.render(bad)


# ------------------------------------------------------------------------------ colours per part

_TWO_PARTS = """mtllib two.mtl
v -4 -4 0
v 0 -4 0
v 0 4 0
v -4 4 0
v 0 -4 0
v 4 -4 0
v 4 4 0
v 0 4 0
vt 0 0
vn 0 0 1
usemtl hull
f 1/1/1 2/1/1 3/1/1 4/1/1
usemtl sail
f 5/1/1 6/1/1 7/1/1 8/1/1
"""  # two halves of the quad, one material each
_TWO_MTL = "newmtl hull\nKd 0.2 0.3 0.4\nnewmtl sail\nKd 0.9 0.9 0.9\n"


def _boat(folder: Path, color: str) -> Path:
    return _scene(folder, _VIEW + f'[[mesh]]\nfile = "two.obj"\nname = "boat"\ncull = "none"\nmaterial = "unlit"\n{color}',
                  {"two.obj": _TWO_PARTS, "two.mtl": _TWO_MTL})


def _halves(frame):
    """The colour at the middle of the frame's left and right halves (x is to the right: the
    file's x, mirrored by the z flip seen from -z, puts part x < 0 on the right)."""
    return tuple(frame.final[16, 10]), tuple(frame.final[16, 22])


def test_a_color_table_colours_each_material_of_an_obj_and_keeps_the_others(tmp_path):
    f = np.float32
    file_colors = _halves(softpond.render(load_scene(_boat(tmp_path / "a", ""))))
    assert sorted(file_colors) == sorted([tuple(f((0.2, 0.3, 0.4))), tuple(f((0.9, 0.9, 0.9)))])
    sail = file_colors.index(tuple(f((0.9, 0.9, 0.9))))
    table = _halves(softpond.render(load_scene(_boat(tmp_path / "b", "color = { sail = [0.8, 0.1, 0.1] }\n"))))
    assert table[sail] == tuple(f((0.8, 0.1, 0.1))) and table[1 - sail] == file_colors[1 - sail]
    every = _halves(softpond.render(load_scene(_boat(tmp_path / "c", "color = [0.5, 0.5, 0.5]\n"))))
    assert every == (tuple(f((0.5, 0.5, 0.5))),) * 2  # a list still colours every part
    # --set replaces the table, as a sweep's value does
    scene = load_scene(_boat(tmp_path / "b", "color = { sail = [0.8, 0.1, 0.1] }\n"),
                       ["mesh.boat.color={hull = [0.0, 1.0, 0.0]}"])
    swapped = _halves(softpond.render(scene))
    assert swapped[1 - sail] == tuple(f((0.0, 1.0, 0.0))) and swapped[sail] == file_colors[sail]


@pytest.mark.parametrize("color, needle", [
    ("color = { sial = [0.8, 0.1, 0.1] }\n", ("[[mesh]] 1 color: 'sial': no part of",
                                               "(its parts' materials: 'hull', 'sail')")),
    ("color = { sail = [2.0, 0.1, 0.1] }\n", ("[[mesh]] 1 color: expected a list of 3 numbers, each a number in "
                                               "[0, 1], or a table of them by the file's material names",)),
    ("color = {}\n", ("[[mesh]] 1 color: expected a list of 3 numbers",)),
])
def test_a_bad_color_table_is_refused_naming_the_key_and_the_name(tmp_path, color, needle):
    with pytest.raises(SceneError) as e:
        load_scene(_boat(tmp_path / "a", color))
    for n in needle:
        assert n in str(e.value), (n, str(e.value))


def test_a_color_table_keys_a_gltfs_parts_by_their_material_name(tmp_path):
    pytest.importorskip("pygltflib")
    from softpond.resources import examples_dir

    (tmp_path / "cove.glb").write_bytes((examples_dir() / "gltf_scene" / "cove.glb").read_bytes())

    def base_colors(color):
        scene = _scene(tmp_path, f'[[mesh]]\nfile = "cove.glb"\nmaterial = "unlit"\n{color}', {})
        s = load_scene(scene)
        return {m.name: s.textures[m.texture].levels[0] for m in s.meshes if m.texture}

    before = base_colors("")
    after = base_colors("color = { paint = [1.0, 0.0, 0.0] }\n")
    changed = [n for n in before if not np.array_equal(before[n], after[n])]
    assert changed == ["cove.1"]  # the one primitive of the material named paint
    assert not after["cove.1"][..., 1:].any() and after["cove.1"][..., 0].any()


# ------------------------------------------------------------------------------ parent transforms

_TRIANGLE = "v -1 0 0\nv 1 0 0\nv 1 1 0\nvt 0 0\nvn 0 0 1\nf 1/1/1 2/1/1 3/1/1\n"


def _fleet(folder: Path, boat: str, sail: str, extra: str = "") -> Path:
    return _scene(folder, "[objects]\nterrain = false\n" + extra +
                  f'[[mesh]]\nfile = "tri.obj"\nname = "boat"\n{boat}[[mesh]]\nfile = "tri.obj"\nname = "sail"\n{sail}',
                  {"tri.obj": _TRIANGLE})


def _positions(scene, name):
    return next(m for m in scene.meshes if m.name == name).positions.astype(np.float64)


def test_a_child_table_moves_turns_and_scales_with_its_parent(tmp_path):
    sail = 'parent = "boat"\nscale = 0.5\ntranslate = [0, 2, 0]\n'
    still = load_scene(_fleet(tmp_path / "a", "", sail))
    moved = load_scene(_fleet(tmp_path / "b", "rotate_y_deg = 90\ntranslate = [10, 0, 0]\n", sail))
    # the sail's own placement, in the boat's frame: the file's (-1, 0, 0) flipped in z, halved, raised
    assert np.allclose(_positions(still, "sail")[0], (-0.5, 2.0, 0.0))
    # then the boat's: a quarter turn about +y (x' = x cos + z sin, z' = z cos - x sin) and 10 along x
    assert np.allclose(_positions(moved, "sail"), [(10 + p[2], p[1], -p[0]) for p in _positions(still, "sail")],
                       atol=1e-5)
    assert np.allclose(_positions(moved, "boat"), [(10 + p[2], p[1], -p[0]) for p in _positions(still, "boat")],
                       atol=1e-5)
    # a sweep or --set of the boat's key moves the sail too
    swept = load_scene(_fleet(tmp_path / "a", "", sail), ["mesh.boat.translate=0,0,5"])
    assert np.allclose(_positions(swept, "sail"), _positions(still, "sail") + (0, 0, 5), atol=1e-6)
    # chains: a flag on the sail moves with the boat
    flag = load_scene(_scene(tmp_path / "c", "[objects]\nterrain = false\n"
                             '[[mesh]]\nfile = "tri.obj"\nname = "flag"\nparent = "sail"\ntranslate = [0, 1, 0]\n'
                             '[[mesh]]\nfile = "tri.obj"\nname = "boat"\ntranslate = [10, 0, 0]\n'
                             f'[[mesh]]\nfile = "tri.obj"\nname = "sail"\n{sail}', {"tri.obj": _TRIANGLE}))
    # (-1, 1, 0) in the sail's frame, which the sail's scale halves too, then raised by 2, then 10 along x
    assert np.allclose(_positions(flag, "flag")[0], (10 - 0.5, 2.0 + 0.5, 0.0))


@pytest.mark.parametrize("boat, sail, needles", [
    ("", 'parent = "bot"\n', ("[[mesh]] 2 parent: 'bot': no [[mesh]] table of that name (the tables: boat, sail)",)),
    ('parent = "sail"\n', 'parent = "boat"\n', ("[[mesh]] 2 parent: 'boat': the parents loop (boat -> sail -> boat)",)),
    ('parent = "boat"\n', "", ("[[mesh]] 1 parent: 'boat': the parents loop (boat -> boat)",)),
    ("", "parent = 3\n", ("[[mesh]] 2 parent: expected a name of 1 to 40 letters",)),
])
def test_a_bad_parent_is_refused_naming_the_table_and_key(tmp_path, boat, sail, needles):
    with pytest.raises(SceneError) as e:
        load_scene(_fleet(tmp_path / "a", boat, sail))
    for n in needles:
        assert n in str(e.value), (n, str(e.value))


# ------------------------------------------------------------------------------ linked sweep keys

def _sweep_file(folder: Path, sweep: str, params: str) -> Path:
    folder.mkdir(exist_ok=True)
    path = folder / "sweep.toml"
    path.write_text(f'output = "ds"\n[sweep]\n{sweep}[sweep.params]\n{params}size = ["16x16"]\n')
    return path


_DUSK = ('"light.direction" = [[0, -1, -3], [0.3, -0.15, -1]]\n'
         '"sky.horizon" = [[0.72, 0.82, 0.93], [0.93, 0.55, 0.32]]\ntime = [0.0, 1.0, 2.0]\n')


def test_linked_keys_vary_together_as_one_axis_of_the_product(tmp_path):
    from softpond.tools.sweep import load_sweep

    items, keys, _, info = load_sweep(_sweep_file(tmp_path, 'link = [["light.direction", "sky.horizon"]]\n', _DUSK))
    got = [(it.params["light.direction"], it.params["sky.horizon"], it.params["time"]) for it in items]
    noon, dusk = ([0, -1, -3], [0.72, 0.82, 0.93]), ([0.3, -0.15, -1], [0.93, 0.55, 0.32])
    # 2 x 3 items, not 2 x 2 x 3: the direction and the horizon side by side, time the fastest
    assert got == [(*pair, t) for pair in (noon, dusk) for t in (0.0, 1.0, 2.0)]
    assert keys == ["light.direction", "sky.horizon", "time", "size"] and info["link"] == [["light.direction",
                                                                                             "sky.horizon"]]
    unlinked, _, _, _ = load_sweep(_sweep_file(tmp_path / "u", "", _DUSK))
    assert len(unlinked) == 12


@pytest.mark.parametrize("sweep, params, needle", [
    ('link = [["light.direction", "sky.zenith"]]\n', _DUSK,
     "[sweep] link[0]: sky.zenith is not a key of [sweep.params]"),
    ('link = [["light.direction", "time"]]\n', _DUSK,
     "[sweep] link[0]: linked keys need lists of one length: time has 3 values, light.direction 2"),
    ('link = [["light.direction", "sky.horizon"], ["sky.horizon", "time"]]\n', _DUSK,
     "[sweep] link[1]: sky.horizon is in link[0] already"),
    ('link = ["light.direction"]\n', _DUSK, "[sweep] link: expected a list of groups of 2 or more"),
    ('mode = "list"\nlink = [["light.direction", "sky.horizon"]]\n', _DUSK.replace(", 2.0]", "]"),
     '[sweep] link: only with mode = "product"'),
])
def test_a_bad_link_fails_before_anything_renders(tmp_path, capsys, sweep, params, needle):
    code, err = run(["sweep", _sweep_file(tmp_path, sweep, params), "--workers", "0", "-q"], capsys)
    assert code == 2 and len(err) == 1 and needle in err[0], (code, err)
    assert not (tmp_path / "ds").exists()


def test_the_linked_sweep_of_the_scale_page_has_the_items_it_says(tmp_path):
    import re

    from softpond.tools.sweep import load_sweep

    page = (Path(__file__).resolve().parents[1] / "docs" / "scale.md").read_text()
    block = re.search(r"```toml\n(\s*\[sweep\]\n\s*link = .*?)```", page, re.S).group(1)
    count = re.search(r"is (\d+) x (\d+) = (\d+) items", page)
    text = "\n".join(line.strip() for line in block.splitlines())
    (tmp_path / "sweep.toml").write_text(f'output = "ds"\n{text}size = ["16x16"]\n')
    items = load_sweep(tmp_path / "sweep.toml")[0]
    assert len(items) == int(count.group(3)) == int(count.group(1)) * int(count.group(2))


# ------------------------------------------------------------------------------ the pond map

def _off_axis(scene, degrees: float, distance: float) -> np.ndarray:
    """The water point ``distance`` from the eye (top-down), ``degrees`` to the left of the view."""
    eye, target = np.asarray(scene.camera.eye), np.asarray(scene.camera.target)
    d = (target - eye)[[0, 2]] / np.hypot(*(target - eye)[[0, 2]])
    a = np.radians(degrees)
    x, z = eye[[0, 2]] + distance * np.array([d[0] * np.cos(a) - d[1] * np.sin(a), d[0] * np.sin(a) + d[1] * np.cos(a)])
    return np.array([x, scene.water.height, z])


def test_in_view_frames_what_the_picture_shows():
    from softpond.scene import default_scene
    from softpond.passes import in_view
    from softpond.scene.default import pond_layout

    scene = default_scene()
    fov_x, fov_y = pond_layout(scene)["fov_deg"]
    assert (fov_x, fov_y) == pytest.approx((45.0, 45.0))  # a square picture
    half = fov_x / 2  # at this shallow pitch the framed water reaches nearly the horizontal half angle
    inside = [_off_axis(scene, a, r) for a in (-half + 3, 0.0, half - 3) for r in (50.0, 80.0)]
    outside = [_off_axis(scene, a, r) for a in (-41.0, half + 3, 41.0) for r in (50.0, 80.0)]
    assert in_view(scene, np.array(inside)).all() and not in_view(scene, np.array(outside)).any()
    assert not in_view(scene, np.array([scene.camera.eye]) - (0, 1, 0)).any()  # below the eye: under the picture
    wide = in_view(scene, np.array(outside[2:4]), size=(2048, 512))  # 4:1: 2 atan(4 tan 22.5) = 117 degrees wide
    assert wide.all()


def test_the_map_outlines_the_field_of_view_and_labels_the_shore_and_heights():
    from softpond.figures import MARK_COLOR
    from softpond.scene import default_scene
    from softpond.scene.default import pond_layout

    md = load_script("make_docs")
    img = md.figure_pond_map()
    assert img.shape[:2] == md.MAP_SIZE[::-1] and max(md.MAP_SIZE) > 256  # more than 256 px for the 160 units
    plot = md.Plot(md.MAP_SIZE, md.MAP_RANGE, md.MAP_RANGE, md.MAP_BOX)
    scene = default_scene()

    def at(p):
        return img[plot.py(p[2]), plot.px(p[0])].astype(int)

    # from the target out to a point 41 degrees off the axis, the outline is crossed once: red
    target, off = np.array(scene.camera.target, float), _off_axis(scene, 41.0, 60.0)
    path = [at(target + s * (off - target)) for s in np.linspace(0.05, 1.0, 400)]
    assert any(tuple(c) == MARK_COLOR for c in path)
    # outside it the ground is faded towards white: lighter than the same kind of ground inside
    from softpond.passes import in_view

    framed, unframed = _off_axis(scene, 8.0, 60.0), np.array([-35.0, scene.water.height, 15.0])  # open water, off the red lines
    assert in_view(scene, np.array([framed])).all() and not in_view(scene, np.array([unframed])).any()
    inside, outside = at(framed), at(unframed)
    assert inside[2] > inside[0] and outside[2] > outside[0]  # blue: water
    assert inside.sum() < outside.sum()  # the framed one at full colour, the other faded
    # the shore's label, in black beside the loop's easternmost point
    shore = pond_layout()["shore"]["points"]
    ex, ez = shore[np.argmax(shore[:, 0])]
    label = img[plot.py(ez) - 5:plot.py(ez) + 6, plot.px(ex) + 6:plot.px(ex) + 90]
    assert (label.max(axis=-1) == 0).sum() > 40
    # the legend: both ramps' ends, deep water and high land, in their colours
    legend = img[md.MAP_BOX[3] + 26:, :].reshape(-1, 3)
    for ramp in (md.WATER_RGB, md.LAND_RGB):
        for end in (ramp[0], ramp[1]):
            assert (np.abs(legend.astype(int) - np.round(end)).max(axis=1) <= 1).any(), end
