"""Own scenes, as an artist meets them (issue 29): ``[[mesh]]`` keys set and swept like any other.

- ``--set mesh.N.KEY`` / ``mesh.NAME.KEY`` changes that ``[[mesh]]`` table of the scene file, held
  to the file's own check; a wrong table, key or value ends with one line listing what is accepted;
- a sweep over ``mesh.0.scale`` renders each scale (the images differ, the manifest has the column)
  and checks a missing table before anything renders.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from softpond.cli import main as cli_main
from cli_helper import run
from softpond.resources import examples_dir
from softpond.tools import batch
from softpond.scene import SceneError, load_scene

EXAMPLES = examples_dir()
OBJ = EXAMPLES / "obj_scene" / "lighthouse.obj"


def one_line_error(code, err, *needles):
    assert code == 2 and len(err) == 1 and err[0].startswith("softpond: error: "), (code, err)
    for needle in needles:
        assert needle in err[0], (needle, err[0])


@pytest.fixture
def boat_scene(tmp_path):
    scene = tmp_path / "scene.toml"
    scene.write_text(f'[[mesh]]\nfile = "{OBJ.name}"\nname = "boat"\ntranslate = [-12.0, -3.0, -8.0]\n'
                     f'[[mesh]]\nfile = "{OBJ.name}"\nmaterial = "column"\n')
    (tmp_path / OBJ.name).write_bytes(OBJ.read_bytes())
    (tmp_path / "lighthouse.mtl").write_bytes((OBJ.parent / "lighthouse.mtl").read_bytes())
    (tmp_path / "stripes.png").write_bytes((OBJ.parent / "stripes.png").read_bytes())
    return scene


def _mesh(scene, name):
    return next(m for m in scene.meshes if m.name == name)


def test_set_reaches_a_mesh_table_by_index_and_by_name(boat_scene):
    base = load_scene(boat_scene)
    by_index = load_scene(boat_scene, ["mesh.0.scale=2"])
    by_name = load_scene(boat_scene, ["mesh.boat.scale=2"])
    in_file = boat_scene.parent / "scaled.toml"
    in_file.write_text(boat_scene.read_text().replace('name = "boat"', 'name = "boat"\nscale = 2'))
    from_file = load_scene(in_file)
    for s in (by_index, by_name):
        assert np.array_equal(_mesh(s, "boat").positions, _mesh(from_file, "boat").positions)
        assert not np.array_equal(_mesh(s, "boat").positions, _mesh(base, "boat").positions)
        # the other table is untouched
        assert np.array_equal(_mesh(s, "lighthouse").positions, _mesh(base, "lighthouse").positions)
    # the second table by its default name (the file's stem), and a later --set over an earlier one
    s = load_scene(boat_scene, ["mesh.lighthouse.translate=[1, 2, 3]", "mesh.1.translate=[0, 0, 0]"])
    assert np.array_equal(_mesh(s, "lighthouse").positions, _mesh(base, "lighthouse").positions)


@pytest.mark.parametrize("sets, needles", [
    (["mesh.scale=2"], ["--set mesh.scale", "mesh.N.KEY", "mesh.NAME.KEY", "scale, rotate_y_deg"]),
    (["mesh.0=2"], ["--set mesh.0", "mesh.N.KEY"]),
    (["mesh.2.scale=2"], ["--set mesh.2.scale", "no [[mesh]] table 2", "mesh.0 = mesh.boat", "mesh.1 = mesh.lighthouse"]),
    (["mesh.rock.scale=2"], ["no [[mesh]] table named 'rock'", "mesh.0 = mesh.boat"]),
    (["mesh.0.scale=-1"], ["--set: mesh.0 scale: expected a number > 0", "got -1"]),
    (["mesh.boat.scale=[1, 2]"], ["--set: mesh.boat scale"]),
    (["mesh.0.bogus=1"], ["--set: mesh.0 bogus: unknown key", "known: file, name"]),
    (["mesh.0.cull=sideways"], ["--set: mesh.0 cull", "'ccw'"]),
    (["bogus=1"], ["--set bogus", "camera_path", "water.material", "mesh.N.KEY"]),
])
def test_a_bad_mesh_set_is_one_line_listing_what_is_accepted(boat_scene, tmp_path, capsys, sets, needles):
    argv = ["render", boat_scene, "-q", "--size", "8x8", "-o", tmp_path / "o.png"]
    for s in sets:
        argv += ["--set", s]
    one_line_error(*run(argv, capsys), *needles)
    assert not (tmp_path / "o.png").exists()


def test_a_mesh_set_without_mesh_tables_says_so(tmp_path, capsys):
    one_line_error(*run(["render", "-q", "--set", "mesh.0.scale=2", "-o", tmp_path / "o.png"], capsys),
                   "no [[mesh]] table 0", "none: a [[mesh]] table is added in a scene file")


def test_a_mesh_set_path_is_relative_to_the_current_folder(boat_scene, tmp_path, monkeypatch):
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    with pytest.raises(SceneError, match=str(elsewhere / "other.obj")):
        load_scene(boat_scene, ["mesh.boat.file=other.obj"])


def _sweep(folder: Path, scene: Path, params: str) -> Path:
    sweep = folder / "sweep.toml"
    # the scene beside the sweep file: a sweep file's paths stay in its folder (files.confined)
    sweep.write_text(f'scene = "{Path(scene).relative_to(folder)}"\noutput = "ds"\n[sweep.params]\n{params}\nsize = ["24x16"]\n')
    return sweep


def test_a_sweep_over_a_mesh_key_renders_each_value(boat_scene, tmp_path, capsys):
    sweep = _sweep(tmp_path, boat_scene, '"mesh.0.scale" = [1.0, 3.0]\n"mesh.lighthouse.rotate_y_deg" = [45]')
    # the camera looks at the boat: moved where it is seen
    boat_scene.write_text(boat_scene.read_text().replace("[-12.0, -3.0, -8.0]", "[8.0, -3.0, 10.0]"))
    assert cli_main(["sweep", str(sweep), "--workers", "0", "-q"]) == 0
    rows = batch.read_manifest(tmp_path / "ds" / "manifest.csv")[1]
    assert [r["mesh.0.scale"] for r in rows] == ["1.0", "3.0"]
    assert [r["mesh.lighthouse.rotate_y_deg"] for r in rows] == ["45", "45"]
    a, b = (np.asarray(Image.open(tmp_path / "ds" / r["image"])) for r in rows)
    assert not np.array_equal(a, b)
    rec = json.loads((tmp_path / "ds" / "items" / "00001.json").read_text())
    assert "mesh.0.scale=3.0" in rec["spec"]["sets"]


@pytest.mark.parametrize("params, needles", [
    ('"mesh.scale" = [1.0]', ["[sweep.params] mesh.scale: unknown key", "mesh.N.KEY", "mesh.NAME.KEY"]),
    ('"mesh.0.scale" = [1.0, -2.0]', ["mesh.0.scale: value 1 (-2.0): expected a number > 0"]),
    ('"mesh.0.bogus" = [1.0]', ["mesh.0.bogus: unknown key"]),
    ('"mesh.rock.scale" = [1.0]', ["item 0", "no [[mesh]] table named 'rock'"]),
    ('"mesh.5.scale" = [1.0]', ["item 0", "no [[mesh]] table 5"]),
])
def test_a_bad_mesh_sweep_key_fails_before_anything_renders(boat_scene, tmp_path, capsys, params, needles):
    sweep = _sweep(tmp_path, boat_scene, params)
    one_line_error(*run(["sweep", sweep, "--workers", "0"], capsys), *needles)
    assert not (tmp_path / "ds").exists()


# -- the camera in every record, the command in dataset.json -----------------------------------

CAMERA_PATH = """
[camera_path]
times = [0, 1]
eye = [[-46, 21, -52], [-30, 15, -60]]
target = [[8, 0, 10], [0, 2, 12]]
interpolation = "linear"
"""


def test_an_animation_records_the_camera_of_each_frame_and_its_command(tmp_path, capsys):
    from softpond import linalg
    from softpond.passes import camera_matrices, plan_passes
    from softpond.scene.camera_path import place_camera
    from softpond.tools import batch

    scene_file = tmp_path / "fly.toml"
    scene_file.write_text(CAMERA_PATH)
    argv = ["render", str(scene_file), "--frames", "0:1.5:0.5", "--size", "20x12", "--workers", "0", "-q",
            "-o", str(tmp_path / "fly")]
    assert cli_main(argv) == 0
    ds = tmp_path / "fly"
    info = json.loads((ds / "dataset.json").read_text())
    assert info["command"] == "softpond " + " ".join(argv)
    assert info["frames"] == {"given": "0:1.5:0.5", "start": 0.0, "stop": 1.5, "step": 0.5, "count": 3}
    rows = batch.read_manifest(ds / "manifest.csv")[1]
    scene = load_scene(scene_file)
    eyes = []
    for row in rows:
        rec = json.loads((ds / "items" / f"{row['name']}.json").read_text())
        placed = place_camera(scene, float(row["time"]))
        cam = rec["camera"]
        assert cam["eye"] == list(placed.camera.eye) and cam["target"] == list(placed.camera.target)
        view, proj = camera_matrices(placed, (20, 12))
        assert np.array_equal(cam["view"], view) and np.array_equal(cam["projection"], proj)
        # the matrices are those the main pass drew with
        main = plan_passes(placed, (20, 12), placed.render.map_size or (20, 12))["main"].matrix
        assert np.array_equal(linalg.mul(np.array(cam["view"]), np.array(cam["projection"])), main)
        for k in batch.CAMERA_COLUMNS:  # the manifest's columns are the record's, exactly
            assert json.loads(row[k]) == cam[k]
        eyes.append(tuple(cam["eye"]))
    assert eyes == [(-46.0, 21.0, -52.0), (-38.0, 18.0, -56.0), (-30.0, 15.0, -60.0)]


def test_a_sweep_records_the_camera_its_items_set_and_its_command(tmp_path):
    sweep = tmp_path / "sweep.toml"
    sweep.write_text('output = "ds"\n[sweep.params]\n"camera.eye" = [[-40, 20, -50], [10, 30, -60]]\nsize = ["16x16"]\n')
    argv = ["sweep", str(sweep), "--workers", "0", "-q"]
    assert cli_main(argv) == 0
    info = json.loads((tmp_path / "ds" / "dataset.json").read_text())
    assert info["command"] == "softpond " + " ".join(argv)
    rows = batch.read_manifest(tmp_path / "ds" / "manifest.csv")[1]
    assert [json.loads(r["eye"]) for r in rows] == [[-40.0, 20.0, -50.0], [10.0, 30.0, -60.0]]


# -- a closed mesh facing inward ----------------------------------------------------------------

CUBE_V = [(-1, -1, -1), (1, -1, -1), (1, 1, -1), (-1, 1, -1), (-1, -1, 1), (1, -1, 1), (1, 1, 1), (-1, 1, 1)]
CUBE_F = [(1, 4, 3, 2), (5, 6, 7, 8), (1, 2, 6, 5), (2, 3, 7, 6), (3, 4, 8, 7), (4, 1, 5, 8)]  # CCW seen from outside


def _cube(path: Path, faces, seams: bool = False) -> Path:
    """An OBJ cube; ``seams``: every face with its own vertices (as uv seams split them)."""
    if seams:
        lines = [f"v {x} {y} {z}\n" for f in faces for x, y, z in (CUBE_V[i - 1] for i in f)]
        lines += [f"f {' '.join(str(4 * k + j + 1) for j in range(4))}\n" for k in range(len(faces))]
    else:
        lines = [f"v {x} {y} {z}\n" for x, y, z in CUBE_V] + [f"f {' '.join(map(str, f))}\n" for f in faces]
    path.write_text("".join(lines))
    return path


def _warnings_of(capsys, argv):
    code = cli_main([str(a) for a in argv])
    err = capsys.readouterr().err.strip().splitlines()
    return code, [line for line in err if line.startswith("softpond: warning:")], err


@pytest.mark.parametrize("seams", [False, True])
def test_an_inside_out_closed_mesh_is_warned_of_in_one_line(tmp_path, capsys, seams):
    _cube(tmp_path / "box.obj", [f[::-1] for f in CUBE_F], seams)
    _cube(tmp_path / "good.obj", CUBE_F, seams)
    scene = tmp_path / "s.toml"
    scene.write_text('[[mesh]]\nfile = "good.obj"\ntranslate = [8, 2, 10]\n'
                     '[[mesh]]\nfile = "box.obj"\nscale = 2\ntranslate = [8, 2, 10]\n')
    code, warned, err = _warnings_of(capsys, ["render", scene, "--size", "16x16", "-o", tmp_path / "o.png"])
    assert code == 0 and (tmp_path / "o.png").is_file()
    assert len(warned) == 1, err
    assert "[[mesh]] 2 (box): the mesh is closed and 100% of it faces inward" in warned[0]
    assert "warn_inward = false" in warned[0]
    # Python: a SceneWarning
    from softpond.scene import SceneWarning

    with pytest.warns(SceneWarning, match=r"\[\[mesh\]\] 2 \(box\)"):
        load_scene(scene)


def test_a_sweep_warns_once_not_once_per_item(tmp_path, capsys):
    _cube(tmp_path / "box.obj", [f[::-1] for f in CUBE_F])
    scene = tmp_path / "s.toml"
    scene.write_text('[[mesh]]\nfile = "box.obj"\n')
    sweep = _sweep(tmp_path, scene, '"mesh.box.scale" = [1.0, 2.0, 3.0]')
    code, warned, err = _warnings_of(capsys, ["sweep", sweep, "--workers", "0", "-q"])
    assert code == 0 and len(warned) == 1 and "(box)" in warned[0], err


def test_warn_inward_false_silences_it_and_right_or_open_meshes_never_warn(tmp_path, capsys, recwarn):
    _cube(tmp_path / "box.obj", [f[::-1] for f in CUBE_F])
    _cube(tmp_path / "open.obj", [f[::-1] for f in CUBE_F[:5]])  # a face missing: no inside, no warning
    scene = tmp_path / "s.toml"
    scene.write_text('[[mesh]]\nfile = "box.obj"\nwarn_inward = false\n[[mesh]]\nfile = "open.obj"\n')
    code, warned, err = _warnings_of(capsys, ["render", scene, "--size", "8x8", "-o", tmp_path / "o.png"])
    assert code == 0 and warned == [], err
    code, warned, err = _warnings_of(capsys, ["render", scene, "--set", "mesh.box.warn_inward=true", "--size",
                                              "8x8", "-o", tmp_path / "o.png"])
    assert code == 0 and len(warned) == 1 and "(box)" in warned[0], err
    recwarn.clear()
    for example in ("obj_scene", "gltf_scene"):  # the examples' meshes face out
        pytest.importorskip("pygltflib")
        load_scene(EXAMPLES / example / "scene.toml")
    from softpond.scene import SceneWarning

    assert not [w for w in recwarn if issubclass(w.category, SceneWarning)]


def _cube_with_normals(path: Path, sign: float) -> Path:
    """The outward-wound OBJ cube with per-face normals, outward (``sign`` 1) or inward (-1)."""
    normals = [(0, 0, -1), (0, 0, 1), (0, -1, 0), (1, 0, 0), (0, 1, 0), (-1, 0, 0)]  # of CUBE_F's faces
    lines = [f"v {x} {y} {z}\n" for x, y, z in CUBE_V]
    lines += [f"vn {sign * x} {sign * y} {sign * z}\n" for x, y, z in normals]
    lines += [f"f {' '.join(f'{i}//{k + 1}' for i in f)}\n" for k, f in enumerate(CUBE_F)]
    path.write_text("".join(lines))
    return path


def test_normals_that_point_against_a_right_winding_are_warned_of(tmp_path, capsys):
    """Inverted vertex normals on a mesh wound the right way light it from behind: warned of in
    one line (the winding check alone saw nothing); right normals, and warn_inward = false, never."""
    _cube_with_normals(tmp_path / "lit.obj", 1.0)
    _cube_with_normals(tmp_path / "dark.obj", -1.0)
    scene = tmp_path / "s.toml"
    scene.write_text('[[mesh]]\nfile = "lit.obj"\ntranslate = [8, 2, 10]\n[[mesh]]\nfile = "dark.obj"\n'
                     'translate = [8, 2, 14]\n')
    code, warned, err = _warnings_of(capsys, ["render", scene, "--size", "16x16", "-o", tmp_path / "o.png"])
    assert code == 0 and len(warned) == 1, err
    assert "[[mesh]] 2 (dark): the file's normals point against the faces' fronts on 100% of the mesh" in warned[0]
    assert "lit from behind" in warned[0] and "warn_inward = false" in warned[0]
    code, warned, err = _warnings_of(capsys, ["render", scene, "--set", "mesh.dark.warn_inward=false", "--size",
                                              "16x16", "-o", tmp_path / "o.png"])
    assert code == 0 and warned == [], err
    # a reversed winding with its normals reversed too: the inward warning alone, not both
    (tmp_path / "flipped.obj").write_text("".join(
        ln if not ln.startswith("f ") else "f " + " ".join(reversed(ln.split()[1:])) + "\n"
        for ln in (tmp_path / "dark.obj").read_text().splitlines(keepends=True)))
    scene.write_text('[[mesh]]\nfile = "flipped.obj"\n')
    code, warned, err = _warnings_of(capsys, ["render", scene, "--size", "8x8", "-o", tmp_path / "o.png"])
    assert code == 0 and len(warned) == 1 and "faces inward" in warned[0], err


def test_normals_against_share_is_by_area():
    from softpond.scene.mesh import normals_against_share

    pos = np.array([[0, 0, 0], [0, 0, 1], [1, 0, 0], [0, 0, 0], [0, 0, 3], [3, 0, 0]], np.float32)
    idx = np.array([[0, 1, 2], [3, 4, 5]], np.int32)  # clockwise from +y: both face up, areas 0.5 and 4.5
    up = np.tile([0.0, 1.0, 0.0], (6, 1)).astype(np.float32)
    assert normals_against_share(pos, idx, up) == 0.0
    assert normals_against_share(pos, idx, -up) == 1.0
    small_down = up.copy()
    small_down[:3] *= -1
    assert normals_against_share(pos, idx, small_down) == pytest.approx(0.1)


def test_a_camera_inside_the_terrain_is_warned_of_in_one_line(tmp_path, capsys):
    """An eye below the terrain's surface (the [camera] eye, or the camera path's between its
    keyframes) renders, with one warning; above it, or with no terrain, never."""
    out = ["--size", "8x8", "-o", tmp_path / "o.png"]
    code, warned, err = _warnings_of(capsys, ["render", "--set", "camera.eye=[-46, -3, -52]", *out])
    assert code == 0 and len(warned) == 1, err
    assert "[camera] eye (-46, -3, -52) is" in warned[0] and "below the terrain's surface" in warned[0]
    assert "inside the ground" in warned[0]
    scene = tmp_path / "s.toml"  # keyframes above the ground, the straight line between them through a hill
    scene.write_text("[camera_path]\ninterpolation = 'linear'\ntimes = [0, 1]\n"
                     "eye = [[-120, 40, 0], [120, 40, 0]]\n[camera]\ntarget = [0, 0, 0]\n"
                     "[terrain]\nheightmap = 'hill.png'\nmin_height = 0\nmax_height = 80\n")
    from PIL import Image

    yy, xx = np.mgrid[0:33, 0:33]
    hill = np.clip(255 - 24 * np.hypot(xx - 16, yy - 16), 0, 255).astype(np.uint8)  # 80 high at the centre
    Image.fromarray(hill).save(tmp_path / "hill.png")
    code, warned, err = _warnings_of(capsys, ["render", scene, *out])
    assert code == 0 and len(warned) == 1, err
    assert "[camera_path] eye at t=" in warned[0] and "below the terrain's surface" in warned[0]
    for argv in (["render", *out], ["render", "--set", "camera.eye=[-46, -3, -52]", "--set", "objects.terrain=false",
                                    *out]):
        code, warned, err = _warnings_of(capsys, argv)
        assert code == 0 and warned == [], err


def test_inward_share_is_zero_out_one_in_and_none_when_open():
    from softpond.scene.mesh import inward_share

    def tris(faces):
        return np.array([(f[0] - 1, f[k] - 1, f[k + 1] - 1) for f in faces for k in (1, 2)], np.int32)

    pos = np.array(CUBE_V, np.float32)
    pos[:, 2] *= -1  # as the OBJ reader converts: z negated, windings reversed
    out = tris([f[::-1] for f in CUBE_F])
    assert inward_share(pos, out) == 0.0
    assert inward_share(pos, out[:, ::-1].copy()) == 1.0
    half = out.copy()
    half[:6] = half[:6, ::-1]  # three of six faces flipped: half of the surface, not "most"
    assert inward_share(pos, half) == 0.5
    assert inward_share(pos, out[:-2]) is None


# -- units and the map of the default pond ------------------------------------------------------

def _make_docs():
    import importlib.util
    import sys

    script = Path(__file__).resolve().parents[1] / "scripts" / "make_docs.py"
    spec = importlib.util.spec_from_file_location("make_docs", script)
    module = importlib.util.module_from_spec(spec)
    sys.modules.setdefault("make_docs", module)
    spec.loader.exec_module(module)
    return module


def test_the_pond_layout_is_the_scenes_geometry():
    from softpond.scene import default_scene
    from softpond.scene.default import pond_layout
    from softpond.scene.terrain import height_at

    scene = default_scene()
    lay = pond_layout(scene)
    water = next(m for m in scene.meshes if m.name == "water")
    gx0, gz0, gx1, gz1 = lay["water_grid"]
    assert (water.positions[:, 0].min(), water.positions[:, 2].min()) == (gx0, gz0)
    assert (water.positions[:, 0].max(), water.positions[:, 2].max()) == (gx1, gz1)
    shore = lay["shore"]["points"]
    assert len(shore) > 100
    h = height_at(scene.terrain_height, scene.terrain_extent, shore[:, 0], shore[:, 1])
    assert np.abs(h - lay["water_height"]).max() < 1e-4  # the waterline is where the terrain meets the plane
    columns = next(m for m in scene.meshes if m.name == "columns")
    for c in lay["columns"]:  # each listed column has geometry around its centre, up to its top
        near = np.hypot(columns.positions[:, 0] - c["x"], columns.positions[:, 2] - c["z"]) <= c["base_radius"] + 1e-4
        assert near.any() and np.isclose(columns.positions[near, 1].max(), c["top_y"])
        assert c["water_depth"] > 0  # they stand in the water


def test_the_map_draws_the_columns_the_camera_and_the_shore_where_they_are():
    from softpond.scene.default import pond_layout

    md = _make_docs()
    img = md.figure_pond_map()
    assert img.shape[:2] == md.MAP_SIZE[::-1]
    lay = pond_layout()
    plot = md.Plot(md.MAP_SIZE, md.MAP_RANGE, md.MAP_RANGE, md.MAP_BOX)
    for c in lay["columns"]:
        assert tuple(img[plot.py(c["z"]), plot.px(c["x"])]) == (120, 120, 120)
    eye = lay["camera"].eye
    assert tuple(img[plot.py(eye[2]), plot.px(eye[0])]) == md.MARK_COLOR
    x, z = lay["shore"]["points"][0]
    assert tuple(img[plot.py(z), plot.px(x)]) == (0, 0, 0)
    # the origin is open water (blue), a corner of the map is land
    o = img[plot.py(10.0), plot.px(-25.0)]
    corner = img[plot.py(70.0), plot.px(-70.0)]
    assert o[2] > o[0] and corner[1] > corner[2]


# -- one list of what is skipped ----------------------------------------------------------------

def test_every_skip_entry_a_render_writes_is_a_row_of_the_table_and_every_row_is_written(tmp_path):
    import softpond
    from softpond import skips

    _cube(tmp_path / "high.obj", CUBE_F)
    scene_file = tmp_path / "s.toml"
    # a box wholly above the water (no refraction) and one wholly below it (no reflection)
    scene_file.write_text('[[mesh]]\nfile = "high.obj"\nname = "high"\ntranslate = [0, 30, 0]\n'
                          '[[mesh]]\nfile = "high.obj"\nname = "low"\nscale = 0.5\ntranslate = [6, 0.5, 20]\n')
    own = load_scene(scene_file)
    views = {
        "default": {},
        "underwater": dict(eye=(-10.0, 0.5, -10.0), target=(10.0, 2.5, 10.0)),
        "water off screen": dict(target=(-46.0, 60.0, 40.0)),
        "away from the columns": dict(target=(-120.0, 10.0, -100.0)),
        "refract_bias 1": dict(refract_bias=1.0),
        "refract_bias -1": dict(refract_bias=-1.0),
    }
    written = {}
    for label, view in views.items():
        for scene in (None, own):
            for entry in softpond.render(scene, size=(32, 32), stages=None, **view).stats["skipped"]:
                written.setdefault(entry, label)
    rows = {}
    for entry in written:
        row = skips.row_of(entry)
        assert row is not None, f"{entry!r} ({written[entry]}) is in no row of softpond.skips.SKIPS"
        rows.setdefault(row.entry, []).append(entry)
    assert set(rows) == {s.entry for s in skips.SKIPS}, set(s.entry for s in skips.SKIPS) - set(rows)
    assert {"main:columns", "main:water", "refraction:high", "reflection:low"} <= set(written)
    # no skipping: nothing listed
    assert softpond.render(own, size=(32, 32), stages=None, skip=False, **views["underwater"]).stats["skipped"] == []


def test_the_pipeline_writes_skip_entries_only_through_the_table():
    # every place the pipeline adds to stats["skipped"] goes through softpond.skips (no literal entry)
    root = Path(__file__).resolve().parents[1] / "src" / "softpond"
    text = (root / "pipeline.py").read_text()
    adds = ("skipped +=", "skipped.append(", "skipped + [", "_Maps(")  # every way an entry gets in
    lines = [ln for ln in text.splitlines() if any(a in ln for a in adds) and not ln.rstrip().endswith("[])")]
    assert len(lines) >= 4 and all("skip_table." in ln for ln in lines), lines
    assert "outside the scissor {" not in text and ":outside" not in text
    passes = (root / "passes.py").read_text()
    assert [ln.strip() for ln in passes.splitlines() if "skipped.append" in ln] == ["result.skipped.append(mesh.name)"]


# -- what render writes: --stages alone, --physical -o ------------------------------------------

def test_stages_without_o_writes_only_the_stages(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert cli_main(["render", "--size", "16x16", "-q", "--stages", "st"]) == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["st"]  # no pond.png beside it
    assert (tmp_path / "st" / "final.png").is_file() and (tmp_path / "st" / "contact_sheet.png").is_file()
    assert cli_main(["render", "--size", "16x16", "-q"]) == 0  # without --stages: pond.png, as before
    assert (tmp_path / "pond.png").is_file()
    assert cli_main(["render", "--size", "16x16", "-q", "--stages", "st2", "-o", "both.png"]) == 0
    assert np.array_equal(np.asarray(Image.open(tmp_path / "both.png")), np.asarray(Image.open(tmp_path / "st2" / "final.png")))


def test_physical_o_writes_the_physical_frame_and_says_so(tmp_path, capsys):
    from softpond.image import to_unorm8
    from softpond.physical import render_physical

    out = tmp_path / "phys.png"
    assert cli_main(["render", "--size", "24x16", "--physical", "-o", str(out)]) == 0
    assert "(the physical frame)" in capsys.readouterr().err
    phys = render_physical(None, time=0.0, size=(24, 16))
    got = np.asarray(Image.open(out))
    assert np.array_equal(got, to_unorm8(phys.final))
    assert not np.array_equal(got, to_unorm8(phys.stages["final"]))  # not the technique's frame


# ---------------------------------------------------------------------------- a mesh texture's sampler

_QUAD = """v -4 -4 0
v 4 -4 0
v 4 4 0
v -4 4 0
vt -1 -1
vt 2 -1
vt 2 2
vt -1 2
vn 0 0 1
f 1/1/1 2/2/1 3/3/1 4/4/1
"""  # uv from -1 to 2: the address mode decides two thirds of it


def _quad_scene(folder: Path, extra: str = "", texture: bool = True) -> Path:
    folder.mkdir(exist_ok=True)
    (folder / "quad.obj").write_text(_QUAD)
    Image.fromarray(np.random.default_rng(0).integers(0, 256, (4, 4, 3), dtype=np.uint8)).save(folder / "t.png")
    tex_line = 'texture = "t.png"\n' if texture else ""
    (folder / "scene.toml").write_text(
        "[objects]\nterrain = false\nsky = false\n[water]\nheight = -50\n[camera]\neye = [0, 0, -10]\n"
        "target = [0, 0, 0]\n[render]\nsize = [32, 32]\n"
        f'[[mesh]]\nfile = "quad.obj"\n{tex_line}cull = "none"\n{extra}')
    return folder / "scene.toml"


def test_a_mesh_tables_filter_and_address_reach_the_sampler_and_the_numpy_shader(tmp_path):
    import softpond
    from softpond.scene.samplers import texture_sampler
    from softpond.texture import Sampler
    from softpond.tools.export import _sampler_table

    def frame(extra):
        scene = load_scene(_quad_scene(tmp_path / "q", extra))
        return scene, softpond.render(scene, stages=None)

    default_scene, default = frame("")
    assert default.stats["shaded_by"]["main"]["quad"] == "compiled"
    finals = {}
    for extra, sampler in [('address = "wrap"\n', Sampler("trilinear", "wrap")),
                           ('address = "clamp"\n', Sampler("trilinear", "clamp")),
                           ('address = "mirror"\n', Sampler("trilinear", "mirror")),
                           ('address = ["clamp", "mirror"]\n', Sampler("trilinear", ("clamp", "mirror"))),
                           ('filter = "nearest"\n', Sampler("nearest", "wrap")),
                           ('filter = "nearest"\naddress = "clamp"\n', Sampler("nearest", "clamp"))]:
        scene, f = frame(extra)
        assert texture_sampler(scene, "quad.base_color") == sampler, extra
        entry = _sampler_table(scene)["quad.base_color"]  # the port kit's sampler of the texture
        assert (entry["filter"], entry["address"]) == (sampler.filter, list(sampler.address) if sampler.address[0]
                                                       != sampler.address[1] else sampler.address[0])
        # the kernels are built for trilinear + wrap: any other state is the NumPy shader's
        path = "compiled" if sampler == Sampler("trilinear", "wrap") else "numpy"
        assert f.stats["shaded_by"]["main"]["quad"] == path, extra
        finals[extra] = f.final.tobytes()
    assert finals['address = "wrap"\n'] == default.final.tobytes()
    assert len(set(finals.values())) == len(finals)  # every other state draws a different picture (the texture
    # is magnified here, so bilinear is trilinear's level 0: the same picture, which is why no case has it)


@pytest.mark.parametrize("extra, needle", [
    ('address = "border"\n', "[[mesh]] 1 address: expected one of 'wrap', 'clamp', 'mirror', or a list of 2 of them"),
    ('filter = "anisotropic"\n', "[[mesh]] 1 filter: expected one of 'nearest', 'bilinear', 'trilinear'"),
    ('water = true\naddress = "clamp"\n', "[[mesh]] 1 address: not with water = true"),
])
def test_a_bad_mesh_sampler_key_is_refused_naming_it(tmp_path, extra, needle):
    with pytest.raises(SceneError) as e:
        load_scene(_quad_scene(tmp_path / "q", extra, texture="water" not in extra))
    assert needle in str(e.value)
