"""What an artist's scene needed (issue 39): an unlit material, colours per part of a mesh file,
parent transforms between ``[[mesh]]`` tables and linked keys in a product sweep.

- ``material = "unlit"`` shows the base colour as it is (no light), on the NumPy path (no kernel),
  and the physical water's rays that hit it bring back that colour; ``softpond export`` refuses
  it, naming the mesh, before it writes anything.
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
