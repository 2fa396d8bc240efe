"""What an artist's scene needed (issue 39): an unlit material, colours per part of a mesh file,
parent transforms between ``[[mesh]]`` tables and linked keys in a product sweep.

- ``material = "unlit"`` shows the base colour as it is (no light), on the NumPy path (no kernel),
  and the physical water's rays that hit it bring back that colour; ``softpond export`` refuses
  it, naming the mesh, before it writes anything;
- ``color`` as a table colours a file's parts by their material (OBJ ``usemtl``, glTF material
  name), the others keep the file's; an unknown name is refused naming it.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

import softpond
from softpond.cli import main as cli_main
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


def run(argv, capsys):
    try:
        code = cli_main([str(a) for a in argv])
    except SystemExit as e:
        code = e.code
    return code, capsys.readouterr().err.strip().splitlines()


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
