"""Scene files: every table round-trips into the Scene, every class of error names its key or file."""

import math

import numpy as np
import pytest
from PIL import Image

from softpond.scene import SceneError, load_scene
from softpond.scene.validate import MAX_BUFFER_BYTES, check_buffer_budget
from softpond.scene.default import DEFAULT_CAMERA
from softpond.scene.materialmaps import SKY_DEFAULTS


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return f'"{v}"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k} = {_toml_value(x)}" for k, x in v.items()) + "}"
    return repr(v)


def _write(tmp_path, tables: dict, name: str = "scene.toml"):
    lines = []
    for table, keys in tables.items():
        lines.append(f"[{table}]")
        lines += [f"{k} = {_toml_value(v)}" for k, v in keys.items()]
    p = tmp_path / name
    p.write_text("\n".join(lines) + "\n")
    return p


def _gray(path, shape=(8, 8), dtype=np.uint8, value=None):
    a = np.full(shape, 0 if value is None else value, dtype)
    if value is None:
        a[:] = np.arange(shape[1], dtype=np.float64) * (np.iinfo(dtype).max / (shape[1] - 1))
    Image.fromarray(a).save(path)
    return path


# ---------------------------------------------------------------------------- round trips


def test_empty_file_is_the_default_scene(tmp_path):
    s = load_scene(_write(tmp_path, {}))
    assert s.camera == DEFAULT_CAMERA and [m.name for m in s.meshes] == ["terrain", "columns", "sky", "water"]


def test_camera_round_trip(tmp_path):
    c = {"eye": [1.0, 30.0, -2.5], "target": [0.0, 0.0, 4.0], "up": [0.0, 1.0, 0.5], "fov_y_deg": 60.0, "near": 0.5, "far": 900.0}
    cam = load_scene(_write(tmp_path, {"camera": c})).camera
    assert cam.eye == (1.0, 30.0, -2.5) and cam.target == (0.0, 0.0, 4.0) and cam.up == (0.0, 1.0, 0.5)
    assert math.isclose(cam.fov_y, math.pi / 3) and cam.near == 0.5 and cam.far == 900.0


def test_light_round_trip(tmp_path):
    light = load_scene(_write(tmp_path, {"light": {"direction": [1, -2, 0], "ambient": 0.25, "diffuse": [0.9, 0.8, 0.7], "spec": 0}})).light
    assert light.direction == (1.0, -2.0, 0.0) and light.ambient == (0.25, 0.25, 0.25)
    assert light.diffuse == (0.9, 0.8, 0.7) and light.spec == (0.0, 0.0, 0.0)


def test_water_round_trip(tmp_path):
    _gray(tmp_path / "bias.png", (4, 6))
    w = {
        "height": 1.8,
        "refract_bias": -0.2,
        "refract_power": 3,
        "ripple_scale": [0.06, 0.0],
        "tex_scale": 4.0,
        "wave_velocity0": [0.1, -0.1],
        "wave_velocity1": [0.0, 0.2],
        "profile": "luna-demo",
        "impurity_color": [0.1, 0.3, 0.2],
        "murk": 0.4,
        "bias_map": "bias.png",
        "bias_map_scale": 0.5,
        "depth_falloff": 0.1,
        "distance_falloff": 0.01,
    }
    p = _write(tmp_path, {"water": w, "water.material": {"ambient": 0.3, "diffuse": [1, 0.9, 0.8], "spec": 0.5, "spec_power": 64}})
    s = load_scene(p)
    water = s.water
    for k, v in w.items():
        if k != "bias_map":
            assert getattr(water, k) == (tuple(v) if isinstance(v, list) else v), k
    assert water.bias_map.width == 6 and water.bias_map.height == 4 and water.bias_map.channels == 1
    assert water.bias_map.levels[0][0, -1, 0] == 1.0 and water.bias_map.levels[0][0, 0, 0] == 0.0
    assert water.material.ambient == (0.3,) * 3 and water.material.diffuse == (1.0, 0.9, 0.8)
    assert water.material.spec == (0.5,) * 3 and water.material.spec_power == 64.0
    assert np.all(s.meshes[-1].positions[:, 1] == np.float32(1.8))
    assert water.wave_map0 is not None  # still gets the generated wave maps


def test_render_round_trip(tmp_path):
    r = {
        "size": [320, 200],
        "map_size": [256, 128],
        "clip_refraction": False,
        "clip_method": "oblique",
        "clip_offset": 0.05,
        "skip": False,
        "map_filter": "nearest",
        "wave_filter": "bilinear",
        "depth": "gl",
        "lod_bias": -0.5,
        "supersample": 3,
    }
    render = load_scene(_write(tmp_path, {"render": r})).render
    for k, v in r.items():
        assert getattr(render, k) == (tuple(v) if isinstance(v, list) else v), k


def test_terrain_and_objects_round_trip(tmp_path):
    (tmp_path / "maps").mkdir()
    _gray(tmp_path / "maps" / "hm.png", (9, 17), np.uint16)
    Image.fromarray(np.full((8, 8, 3), (255, 0, 0), np.uint8)).save(tmp_path / "maps" / "red.png")
    t = {"heightmap": "maps/hm.png", "min_height": -3.0, "max_height": 12.0, "textures": {"sand": "maps/red.png"}}
    s = load_scene(_write(tmp_path, {"terrain": t, "objects": {"columns": False}}))
    assert s.terrain_height.shape == (9, 17)
    assert s.terrain_height.min() == -3.0 and s.terrain_height.max() == 12.0
    assert np.all(s.terrain_height[:, -1] == 12.0)  # the heightmap's right column is +x
    assert s.meshes[0].positions.shape == (9 * 17, 3) and [m.name for m in s.meshes] == ["terrain", "sky", "water"]
    assert np.array_equal(s.textures["sand"].levels[0][0, 0], [1.0, 0.0, 0.0])
    assert s.textures["grass"].width == 256  # the others stay procedural


def test_paths_resolve_against_the_toml_folder(tmp_path, monkeypatch):
    (tmp_path / "sub").mkdir()
    _gray(tmp_path / "sub" / "hm.png")
    _write(tmp_path / "sub", {"terrain": {"heightmap": "hm.png"}})
    monkeypatch.chdir(tmp_path)
    assert load_scene("sub/scene.toml").terrain_height.shape == (8, 8)


# ---------------------------------------------------------------------------- errors


def _error(tmp_path, text: str, name: str = "scene.toml") -> str:
    p = tmp_path / name
    p.write_text(text)
    with pytest.raises(SceneError) as e:
        load_scene(p)
    msg = str(e.value)
    assert "\n" not in msg and name in msg
    return msg


def test_error_message_format(tmp_path):
    msg = _error(tmp_path, "[water]\nrefract_power = 'abc'\n")
    assert msg == f"{tmp_path / 'scene.toml'}: [water] refract_power: expected a number >= 0, got 'abc'"
    assert isinstance(SceneError("x"), ValueError)


def test_malformed_toml(tmp_path):
    assert "malformed TOML" in _error(tmp_path, "[camera\neye = 1\n")
    assert "malformed TOML" in _error(tmp_path, "[camera]\neye = [1, 2\n")


def test_missing_scene_file(tmp_path):
    with pytest.raises(SceneError, match="nope.toml: scene file not found"):
        load_scene(tmp_path / "nope.toml")


@pytest.mark.parametrize(
    "text, where",
    [
        ("[cameras]\nfov_y_deg = 40\n", "unknown table [cameras]"),
        ("title = 'pond'\n", "unknown top-level key title"),
        ("[water]\nspeed = 1\n", "[water] speed: unknown key"),
        ("[water.material]\nshininess = 3\n", "[water.material] shininess: unknown key"),
        ("[terrain]\ntextures = {moss = 'a.png'}\n", "[terrain.textures] moss: unknown key"),
        ("camera = 5\n", "[camera]: expected a table"),
    ],
)
def test_unknown_tables_and_keys(tmp_path, text, where):
    assert where in _error(tmp_path, text)


@pytest.mark.parametrize(
    "text, where",
    [
        ("[water]\nmurk = true\n", "[water] murk: expected a number in [0, 1], got True"),  # bool is no number
        ("[water]\nheight = '2'\n", "[water] height: expected a finite number"),
        ("[render]\nskip = 1\n", "[render] skip: expected true or false, got 1"),
        ("[render]\nsize = [512.0, 512]\n", "[render] size: expected a list of 2 integers"),
        ("[light]\nambient = 'bright'\n", "[light] ambient: expected a number >= 0 or a list of 3"),
        ("[water]\nprofile = 'demo'\n", "[water] profile: expected one of 'paper', 'luna-demo', got 'demo'"),
        ("[render]\nclip_method = 3\n", "[render] clip_method: expected one of"),
        ("[terrain]\nheightmap = 3\n", "[terrain] heightmap: expected a file path"),
    ],
)
def test_wrong_types(tmp_path, text, where):
    assert where in _error(tmp_path, text)


@pytest.mark.parametrize(
    "text, where",
    [
        ("[camera]\neye = [1, 2]\n", "[camera] eye: expected a list of 3 numbers, got [1, 2]"),
        ("[water]\nripple_scale = [0.1, 0.1, 0.1]\n", "[water] ripple_scale: expected a list of 2 numbers"),
        ("[render]\nmap_size = [256]\n", "[render] map_size: expected a list of 2 integers"),
        ("[light]\ndiffuse = [1, 1]\n", "[light] diffuse: expected"),
        ("[camera]\ntarget = 3\n", "[camera] target: expected a list of 3 numbers"),
    ],
)
def test_wrong_vector_lengths(tmp_path, text, where):
    assert where in _error(tmp_path, text)


@pytest.mark.parametrize(
    "text, where",
    [
        ("[water]\nrefract_bias = nan\n", "[water] refract_bias: expected a finite number, got nan"),
        ("[camera]\nfar = inf\n", "[camera] far: expected a number > 0, got inf"),
        ("[camera]\neye = [0, -inf, 0]\n", "[camera] eye: expected a list of 3 numbers"),
        ("[water]\nwave_velocity0 = [nan, 0]\n", "[water] wave_velocity0:"),
    ],
)
def test_nan_and_inf(tmp_path, text, where):
    assert where in _error(tmp_path, text)


@pytest.mark.parametrize(
    "text, where",
    [
        ("[camera]\nfov_y_deg = 180\n", "[camera] fov_y_deg: expected a number in [5.72958e-05, 180), got 180"),
        ("[camera]\nfov_y_deg = 0\n", "[camera] fov_y_deg:"),
        ("[render]\nlod_bias = -17\n", "[render] lod_bias: expected a number in [-16, 16], got -17"),
        ("[camera]\nnear = 0\n", "[camera] near: expected a number > 0"),
        ("[camera]\nnear = 10\nfar = 5\n", "[camera] far: expected near < far"),
        ("[camera]\nnear = 20000\n", "[camera] near: expected near < far"),
        ("[camera]\neye = [1, 2, 3]\ntarget = [1, 2, 3]\n", "[camera] target: expected a point different from eye"),
        ("[camera]\nup = [0, 0, 0]\n", "[camera] up: expected a list of 3 numbers, not all zero"),
        ("[camera]\neye = [0, 10, 0]\ntarget = [0, 0, 0]\n", "[camera] up: expected a vector not parallel"),
        ("[light]\ndirection = [0, 0, 0]\n", "[light] direction:"),
        ("[light]\nspec = -1\n", "[light] spec: expected a number >= 0"),
        ("[water]\nripple_scale = [0.5, 1.5]\n", "[water] ripple_scale: expected a list of 2 numbers, each a number in [0, 1]"),
        ("[water]\nmurk = 1.01\n", "[water] murk: expected a number in [0, 1], got 1.01"),
        ("[water]\nimpurity_color = [0, 2, 0]\n", "[water] impurity_color:"),
        ("[water]\ntex_scale = 0\n", "[water] tex_scale: expected a number > 0"),
        ("[water]\nrefract_power = -1\n", "[water] refract_power: expected a number >= 0"),
        ("[water]\ndepth_falloff = -0.1\n", "[water] depth_falloff:"),
        ("[water.material]\nspec_power = -5\n", "[water.material] spec_power: expected a number >= 0"),
        ("[render]\nsize = [0, 512]\n", "[render] size: expected a list of 2 integers in 1..8192"),
        ("[render]\nmap_size = [512, 8193]\n", "[render] map_size: expected a list of 2 integers in 1..8192"),
        ("[render]\nmap_filter = 'anisotropic'\n", "[render] map_filter: expected one of 'nearest', 'bilinear', 'trilinear'"),
        ("[render]\ndepth = 'vulkan'\n", "[render] depth:"),
    ],
)
def test_out_of_range(tmp_path, text, where):
    assert where in _error(tmp_path, text)


def test_buffer_budget_guard(tmp_path):
    msg = _error(tmp_path, "[render]\nsize = [8192, 8192]\nmap_size = [8192, 8192]\n")
    assert "[render] map_size:" in msg and "GiB" in msg
    assert "[render] size:" in _error(tmp_path, "[render]\nsize = [8192, 8192]\n")  # maps follow the size
    assert check_buffer_budget((8192, 8192), (512, 512)) <= MAX_BUFFER_BYTES  # big but allowed
    with pytest.raises(ValueError):
        check_buffer_budget((8192, 8192), (8192, 4200))


def test_heightmap_range_errors(tmp_path):
    _gray(tmp_path / "hm.png")
    assert "[terrain] max_height: expected a number > min_height" in _error(
        tmp_path, "[terrain]\nheightmap = 'hm.png'\nmin_height = 5\nmax_height = 5\n"
    )
    assert "[terrain] min_height: only valid together with heightmap" in _error(tmp_path, "[terrain]\nmin_height = 1\n")


@pytest.mark.parametrize("key", ["heightmap", "bias_map", "texture"])
@pytest.mark.parametrize("problem", ["missing", "not_image", "wrong_kind"])
def test_bad_image_files_name_the_file(tmp_path, key, problem):
    p = tmp_path / f"{problem}.png"
    if problem == "not_image":
        p.write_bytes(b"\x89PNG but not really")
    elif problem == "wrong_kind":
        if key == "texture":  # a 16-bit grayscale image is no colour texture
            Image.fromarray(np.zeros((4, 4), np.uint16)).save(p)
        else:  # a colour image is no grayscale map
            Image.fromarray(np.zeros((4, 4, 3), np.uint8)).save(p)
    table = {
        "heightmap": "[terrain]\nheightmap = '{}'\n",
        "bias_map": "[water]\nbias_map = '{}'\n",
        "texture": "[terrain]\ntextures = {{rock = '{}'}}\n",
    }[key]
    p_toml = tmp_path / "scene.toml"
    p_toml.write_text(table.format(p.name))
    with pytest.raises(SceneError) as e:
        load_scene(p_toml)
    msg = str(e.value)
    assert str(p) in msg and "\n" not in msg
    assert {"missing": "not found", "not_image": "not a readable image", "wrong_kind": "image mode"}[problem] in msg


def test_the_scene_file_reference_is_generated_from_the_model():
    # docs/scenes.md lists every key of SCHEMA (derived from the model's fields) and is what
    # scripts/make_reference_pages.py writes: a key added, removed or re-bounded without it fails
    import importlib.util
    from pathlib import Path

    from softpond.scene.config import SCHEMA

    script = Path(__file__).resolve().parents[1] / "scripts" / "make_reference_pages.py"
    spec = importlib.util.spec_from_file_location("make_reference_pages", script)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    assert module.main(["--check"]) == 0
    text = (script.parents[1] / "docs" / "scenes.md").read_text()
    for table, keys in SCHEMA.items():
        if isinstance(keys, list):  # an array of tables, [[table]]
            assert f"## [[{table}]]" in text
            keys = keys[0]
        for key, check in keys.items():
            if isinstance(check, dict):
                assert f"## [{table}.{key}]" in text
                continue
            assert f"| `{key}` | {check.desc} |" in text, (table, key)


# ---------------------------------------------------------------------------- [sky] and wave maps


def test_a_sky_key_of_the_scene_file_changes_the_sky_stage(tmp_path):
    import softpond

    size = {"render": {"size": [48, 32]}}
    red = load_scene(_write(tmp_path, {"sky": {"zenith": [1.0, 0.0, 0.0], "horizon": [1.0, 0.0, 0.0]}, **size}))
    assert red.sky["zenith"] == (1.0, 0.0, 0.0) and red.sky["haze"] == SKY_DEFAULTS["haze"]
    plain = load_scene(_write(tmp_path, size, name="plain.toml"))
    a, b = softpond.render(red), softpond.render(plain)
    for stage in ("scene", "reflection_map"):  # the sky seen directly, and mirrored in the water
        changed = np.abs(a[stage] - b[stage]).max(axis=-1) > 0
        assert changed.any(), stage
        redder = a[stage][..., 0] - a[stage][..., 2] > b[stage][..., 0] - b[stage][..., 2]
        assert redder[changed].all(), stage  # what changed is the sky, and it went red


@pytest.mark.parametrize(
    "text, where",
    [
        ("[sky]\nzenith = [0.1, 1.5, 0.3]\n", "[sky] zenith: expected a list of 3 numbers, each a number in [0, 1]"),
        ("[sky]\ncloud_cover = [0.8, 0.4]\n", "[sky] cloud_cover: expected a list of 2 numbers in [0, 1], the first "
                                             "at most the second, got [0.8, 0.4]"),
        ("[sky]\ncloud_scale = 0\n", "[sky] cloud_scale: expected a number > 0, got 0"),
        ("[sky]\nsun = 1\n", "[sky] sun: unknown key (known: zenith, horizon, haze, cloud_color"),
    ],
)
def test_a_bad_sky_value_names_the_key(tmp_path, text, where):
    assert where in _error(tmp_path, text)


def test_sky_keys_reach_set_sweeps_and_python_scenes(tmp_path):
    from softpond.scene import default_scene
    from softpond.scene.config import key_check
    from softpond.scene.materialmaps import SKY_KEYS
    from softpond.scene.validate import check_scene

    assert key_check("sky.cloud_cover") is SKY_KEYS["cloud_cover"][1]  # a sweep's key, held to the same check
    assert load_scene(sets=["sky.cloud_cover=0.2,0.4"]).sky["cloud_cover"] == (0.2, 0.4)
    with pytest.raises(SceneError, match=r"--set: \[sky\] haze: expected"):
        load_scene(sets=["sky.haze=2,0,0"])
    check_scene(default_scene(sky={"haze": (0.1, 0.2, 0.3)}))
    with pytest.raises(SceneError, match=r"scene\.sky\.haze: expected a list of 3 numbers"):
        check_scene(default_scene(sky={"haze": (0.1, 0.2)}))
    with pytest.raises(SceneError, match=r"scene\.sky 'sun': unknown key"):
        check_scene(default_scene(sky={"sun": 1.0}))


def test_the_dusk_of_the_sky_notes_is_a_scene(tmp_path):
    # docs/scenes.md's example of a time of day (scripts/make_reference_pages.py NOTES) loads
    from pathlib import Path

    text = (Path(__file__).resolve().parents[1] / "docs" / "scenes.md").read_text()
    dusk = text.split("## [sky]", 1)[1].split("```toml\n", 1)[1].split("```", 1)[0]
    s = load_scene(_write_text(tmp_path, dusk))
    assert s.sky["horizon"] == (0.93, 0.55, 0.32) and s.light.direction == (0.3, -0.15, -1.0)


def _write_text(tmp_path, text, name="scene.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def _normals_png(path, shape=(16, 32), seed=0):
    a = np.random.default_rng(seed).integers(0, 256, (*shape, 3), dtype=np.uint8)
    Image.fromarray(a).save(path)
    return a


@pytest.mark.parametrize("ext", ["png", "bmp", "tga", "tiff"])
def test_wave_maps_from_files_relative_to_the_scene_file(tmp_path, ext):
    (tmp_path / "maps").mkdir()
    a = _normals_png(tmp_path / "maps" / f"w0.{ext}")
    b = _normals_png(tmp_path / "maps" / f"w1.{ext}", (8, 8), seed=1)
    s = load_scene(_write_text(tmp_path, f"[water]\nwave_map0 = 'maps/w0.{ext}'\nwave_map1 = 'maps/w1.{ext}'\n"))
    assert s.water.wave_map0.levels[0].shape == (16, 32, 3) and s.water.wave_map0.nlevels > 1  # mipmapped
    assert np.array_equal(s.water.wave_map0.levels[0], a / np.float32(255.0))
    assert np.array_equal(s.water.wave_map1.levels[0], b / np.float32(255.0))
    assert load_scene(_write_text(tmp_path, "")).water.wave_map1.name == "wave1"  # none: the generated one


def test_a_wave_map_path_that_leaves_the_scene_folder_is_refused_naming_the_key(tmp_path):
    (tmp_path / "scene").mkdir()
    _normals_png(tmp_path / "outside.png")
    msg = _error(tmp_path / "scene", "[water]\nwave_map1 = '../outside.png'\n")
    assert "[water] wave_map1: '../outside.png': leads out of the folder" in msg
    msg = _error(tmp_path / "scene", f"[water]\nwave_map0 = '{tmp_path / 'outside.png'}'\n")
    assert "[water] wave_map0:" in msg and "an absolute path" in msg
    (tmp_path / "scene" / "notes.txt").write_text("not an image")
    assert "[water] wave_map0:" in _error(tmp_path / "scene", "[water]\nwave_map0 = 'notes.txt'\n")
    assert "[water] wave_map0: expected a file path" in _error(tmp_path / "scene", "[water]\nwave_map0 = 3\n")
