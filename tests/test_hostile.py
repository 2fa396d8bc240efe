"""Hostile input through the command line: a clear one-line message and exit code 2, never a
traceback, and nothing allocated for a request the machine cannot hold.

Through ``softpond.cli.main([...])`` (in process) and, for the exit code end to end, a
subprocess. Malformed TOML, wrong types, NaN/Inf and absurd magnitudes, zero/negative/huge
sizes, files that are not images, missing files, unwritable outputs; ``render()`` overrides
last (strict xfails: render() does not validate them yet, docs/stability.md). An interrupted
golden update is tested with the goldens (tests/test_golden.py).
"""

import os
import struct
import subprocess
import sys
import zlib
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

import softpond
from softpond.cli import main as cli_main
from softpond.raster.rasterize import Visibility


class Allocated(Exception):
    """A render target was allocated (the request should have been refused before)."""


@pytest.fixture
def no_allocation(monkeypatch):
    def refuse(cls, *args, **kwargs):
        raise Allocated(f"Visibility.empty{args}")

    monkeypatch.setattr(Visibility, "empty", classmethod(refuse))


def run(argv, capsys):
    """(exit code, stderr lines) of ``softpond ARGV`` in process."""
    try:
        code = cli_main(argv)
    except SystemExit as e:  # argparse
        code = e.code
    return code, capsys.readouterr().err.strip().splitlines()


def assert_one_line_error(code, err, *needles):
    assert code == 2, err
    assert len(err) == 1 and err[0].startswith("softpond: error: "), err
    for needle in needles:
        assert needle in err[0], (needle, err[0])


def render_toml(tmp_path, text, capsys, name="scene.toml"):
    scene = tmp_path / name
    scene.write_text(text)
    return run(["render", str(scene), "-q", "-o", str(tmp_path / "out.png")], capsys)


def png_header(path, width, height, mode=2):
    """A PNG whose header claims ``width x height`` (colour type ``mode``) with no pixel data."""
    def chunk(kind, data):
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)

    ihdr = struct.pack(">IIBBBBB", width, height, 8, mode, 0, 0, 0)
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(b"")) + chunk(b"IEND", b""))
    return path


# ---------------------------------------------------------------------------- scene files


@pytest.mark.parametrize("text", [
    "[camera\neye = [0, 1, 2]\n",
    "[camera]\neye = [0, 1, 2\n",
    "[water]\nheight = 1\nheight = 2\n",
    "[water]\nheight = \n",
])
def test_malformed_toml(tmp_path, capsys, text):
    assert_one_line_error(*render_toml(tmp_path, text, capsys), "scene.toml", "malformed TOML")


def test_scene_file_that_is_not_text_or_not_a_file(tmp_path, capsys):
    (tmp_path / "scene.toml").write_bytes(b"\xff\xfe[water]\x00")
    assert_one_line_error(*run(["render", str(tmp_path / "scene.toml"), "-q"], capsys), "malformed TOML")
    assert_one_line_error(*run(["render", str(tmp_path), "-q"], capsys), "must be a regular file, got a folder")


def softpond_process(args, timeout=120, **kw):
    """``softpond ARGS`` in a real process, killed if it outlives ``timeout`` (a hang fails)."""
    env = {**os.environ, "PYTHONPATH": str(Path(softpond.__file__).resolve().parents[1])}
    return subprocess.run([sys.executable, "-m", "softpond.cli", *args], capture_output=True, text=True,
                          env=env, timeout=timeout, stdin=subprocess.DEVNULL, **kw)


def assert_process_error(p, *needles):
    lines = p.stderr.strip().splitlines()
    assert p.returncode == 2 and "Traceback" not in p.stderr and len(lines) == 1, p.stderr[-2000:]
    for needle in needles:
        assert needle in lines[0], (needle, lines[0])


@pytest.mark.parametrize("node", ["/dev/zero", "fifo"])
def test_a_scene_that_is_a_device_or_a_fifo_is_refused_without_blocking(tmp_path, node):
    # /dev/zero used to be read without bound (GBs, then MemoryError), a FIFO without a writer
    # blocked forever in open(): the process must end at once with a one-line error.
    if node == "fifo":
        node = str(tmp_path / "scene.toml")
        os.mkfifo(node)
    p = softpond_process(["render", node, "-q", "-o", str(tmp_path / "o.png")], timeout=60)
    assert_process_error(p, node, "must be a regular file")
    assert not (tmp_path / "o.png").exists()


def test_an_image_that_is_a_fifo_is_refused_without_blocking(tmp_path):
    os.mkfifo(tmp_path / "sand.png")
    (tmp_path / "scene.toml").write_text('[terrain]\ntextures = {sand = "sand.png"}\n')
    p = softpond_process(["render", str(tmp_path / "scene.toml"), "-q", "-o", str(tmp_path / "o.png")], timeout=60)
    assert_process_error(p, "scene.toml: [terrain.textures] sand", "sand.png", "FIFO")


def test_an_oversized_scene_file_is_refused_before_parsing(tmp_path, capsys):
    from softpond.scene.config import MAX_SCENE_BYTES

    big = tmp_path / "scene.toml"
    big.write_text('[water]\nprofile = "' + "a" * MAX_SCENE_BYTES + '"\n')
    assert_one_line_error(*run(["render", str(big), "-q"], capsys), "scene.toml", "bytes")


@pytest.mark.parametrize("text, needles", [
    ("[water]\nheight = 1" + "0" * 400 + "\n", ["[water] height", "magnitude at most"]),  # was OverflowError
    ("[water]\nheight = 1" + "0" * 5000 + "\n", ["scene.toml", "malformed TOML"]),  # beyond int's digits
    ("x = " + "[" * 5000 + "]" * 5000 + "\n", ["scene.toml", "malformed TOML", "nested"]),  # was RecursionError
    ("[water]\nprofile = '" + "x" * 900_000 + "'\n", ["[water] profile", "characters)"]),  # not echoed whole
    ('[water]\n"bad\\nkey\\u001b[31m" = 1\n', ["[water] 'bad\\nkey\\x1b[31m'", "unknown key"]),
    ('["\\u001b]0;pwned\\u0007"]\nx = 1\n', ["unknown table", "\\x1b"]),
    ('heightmap = "h.png"\n', ["unknown top-level key heightmap", "did you mean [terrain] heightmap"]),
    ("[camera]\nnear = 1e-15\nfar = 1e15\n", ["[camera] far", "far / near"]),  # was "matrix is singular"
    ("[camera]\nfov_y_deg = 1e-300\n", ["[camera] fov_y_deg"]),  # was "matrix is singular"
    ("[camera]\nnear = 1e-15\nfar = 1e-5\n[render]\ndepth = 'gl'\n", ["[camera] near", "raise near"]),
    ("[water]\ngrid = [1, 128]\n", ["[water] grid"]),
    ("[water]\nspacing = 0\n", ["[water] spacing"]),
])
def test_scene_files_that_used_to_crash_or_flood(tmp_path, capsys, text, needles):
    code, err = render_toml(tmp_path, text, capsys)
    assert_one_line_error(code, err, *needles)
    assert len(err[0]) < 400 and "\x1b" not in err[0] and "\x07" not in err[0], err[0][:500]
    assert not (tmp_path / "out.png").exists()


def test_a_missing_texture_names_the_scene_file_and_key(tmp_path, capsys):
    code, err = render_toml(tmp_path, '[terrain]\ntextures = {rock = "nope.png"}\n', capsys)
    assert_one_line_error(code, err, "scene.toml: [terrain.textures] rock", "nope.png", "not found")


@pytest.mark.parametrize("camera", [
    dict(near=1e-5, far=1e5), dict(near=1.0, far=1e10), dict(near=1e5, far=1e15),
    dict(fov_y_deg=5.73e-5), dict(fov_y_deg=179.999999), dict(near=1e-10, far=1.0),
])
@pytest.mark.parametrize("render", [dict(), dict(depth="gl", clip_method="oblique")])
def test_cameras_at_the_documented_bounds_render_finite_frames(camera, render):
    frame = softpond.render(size=(16, 16), **camera, **render)
    for name, stage in frame.stages.items():
        assert np.isfinite(stage).all(), name


@pytest.mark.parametrize("text, key", [
    ("[water]\nrefract_power = 'abc'\n", "[water] refract_power"),
    ("[render]\nsize = 'big'\n", "[render] size"),
    ("[camera]\neye = [1, 2]\n", "[camera] eye"),
    ("[render]\nskip = 1\n", "[render] skip"),
    ("[water]\nmurk = true\n", "[water] murk"),
    ("[camera]\nfov_y_deg = [45]\n", "[camera] fov_y_deg"),
    ("[water.material]\nspec_power = {a = 1}\n", "[water.material] spec_power"),
    ("[terrain]\ntextures = 'sand.png'\n", "[terrain.textures]"),
])
def test_wrong_types(tmp_path, capsys, text, key):
    assert_one_line_error(*render_toml(tmp_path, text, capsys), key)


@pytest.mark.parametrize("text, key", [
    ("[water]\nrefract_bias = nan\n", "[water] refract_bias"),
    ("[camera]\nfar = inf\n", "[camera] far"),
    ("[camera]\neye = [0, -inf, 0]\n", "[camera] eye"),
    ("[water]\nheight = -inf\n", "[water] height"),
    ("[water.material]\nspec_power = nan\n", "[water.material] spec_power"),
    ("[light]\nambient = inf\n", "[light] ambient"),
    ("[water]\nrefract_power = 1e400\n", "[water] refract_power"),  # TOML reads it as inf
])
def test_nan_and_inf(tmp_path, capsys, text, key):
    assert_one_line_error(*render_toml(tmp_path, text, capsys), key)


@pytest.mark.parametrize("text, key", [
    ("[water]\nheight = 1e300\n", "[water] height"),  # float32 inf: NaN frame before the bound
    ("[camera]\neye = [1e300, 0, 0]\n", "[camera] eye"),
    ("[water]\ntex_scale = 1e300\n", "[water] tex_scale"),  # uv * tex_scale = inf
    ("[water.material]\nambient = 1e300\n", "[water.material] ambient"),  # inf * 0 = NaN
    ("[light]\ndirection = [1e-300, 1e-300, 0]\n", "[light] direction"),  # length underflows to 0
    ("[camera]\nup = [0, 1e-15, 0]\n", "[camera] up"),  # fails the renderer's look-at test
    ("[terrain]\nheightmap = 'h.png'\nmin_height = -1e300\nmax_height = 1e300\n", "[terrain] min_height"),
])
def test_absurd_magnitudes(tmp_path, capsys, text, key):
    Image.fromarray(np.zeros((4, 4), np.uint8)).save(tmp_path / "h.png")
    assert_one_line_error(*render_toml(tmp_path, text, capsys), key, "expected")


@pytest.mark.parametrize("text", [
    "[water]\nheight = 1e15\n",
    "[camera]\neye = [1e15, 10, 0]\n",
    "[water]\ntex_scale = 1e15\n",
    "[water.material]\nambient = 1e15\nspec = 1e15\n",
    "[light]\ndirection = [1e-15, -1e-15, 0]\nambient = 1e15\n",
    "[terrain]\nheightmap = 'h.png'\nmin_height = -1e15\nmax_height = 1e15\n",
])
def test_values_at_the_magnitude_bounds_render_finite_frames(tmp_path, text):
    from softpond.scene import load_scene

    Image.fromarray(np.arange(16, dtype=np.uint8).reshape(4, 4) * 16).save(tmp_path / "h.png")
    (tmp_path / "scene.toml").write_text(text + "[render]\nsize = [16, 16]\n")
    frame = softpond.render(load_scene(tmp_path / "scene.toml"))
    for name, arr in frame.stages.items():
        assert np.all(np.isfinite(arr)), name


# ---------------------------------------------------------------------------- sizes


@pytest.mark.parametrize("text, key", [
    ("[render]\nsize = [0, 10]\n", "[render] size"),
    ("[render]\nsize = [-1, 5]\n", "[render] size"),
    ("[render]\nsize = [100000, 100]\n", "[render] size"),
    ("[render]\nsize = [64, 64]\nmap_size = [0, 0]\n", "[render] map_size"),
    ("[render]\nsize = [8192, 8192]\n", "GiB"),  # each side allowed, the buffers are not
    ("[render]\nsize = [6000, 6000]\nmap_size = [8192, 8192]\n", "GiB"),
])
def test_bad_sizes_in_the_scene_are_refused_before_allocating(tmp_path, capsys, no_allocation, text, key):
    assert_one_line_error(*render_toml(tmp_path, text, capsys), key)


@pytest.mark.parametrize("size", ["0x0", "-5x5", "99999x99999", "abc", "16x", "1e3x10"])
def test_bad_size_option(tmp_path, capsys, no_allocation, size):
    code, err = run(["render", f"--size={size}", "-q", "-o", str(tmp_path / "o.png")], capsys)
    assert code == 2 and err[-1].startswith("softpond render: error: argument --size:"), err
    assert size in err[-1]


def test_size_option_over_the_buffer_budget_is_refused_before_allocating(tmp_path, capsys, no_allocation):
    assert_one_line_error(*run(["render", "--size", "8192x8192", "-q", "-o", str(tmp_path / "o.png")], capsys), "GiB")
    assert not (tmp_path / "o.png").exists()


@pytest.mark.parametrize("t", ["nan", "inf", "-inf", "1e400", "soon"])
def test_bad_time_option(capsys, t):
    code, err = run(["render", "--time", t, "-q"], capsys)
    assert code == 2 and err[-1].startswith("softpond render: error: argument --time:"), err


def test_negative_numbers_are_values_of_the_option_before_them(tmp_path, capsys):
    """`--time -1e308` was argparse's "expected one argument" while `--time=-1e308` rendered
    (issue 36): a value may start with '-' when it is a number, and the option's own check
    then names it (`-inf` is not finite). One real process for the command line as typed, the
    other cases in this process (the same parser: ``cli.main``)."""
    env = {**os.environ, "PYTHONPATH": str(Path(softpond.__file__).resolve().parents[1])}
    p = subprocess.run([sys.executable, "-m", "softpond", "render", "--size", "32x24", "-q", "--time", "-1e308",
                        "-o", str(tmp_path / "process.png")], capture_output=True, text=True, env=env, timeout=300)
    assert p.returncode == 0, p.stderr

    def render(*args):
        return run(["render", "--size", "32x24", "-q", *map(str, args)], capsys)

    for t in ("-1e308", "-2.5", "-.5"):
        spaced, joined = tmp_path / f"s{t}.png", tmp_path / f"j{t}.png"
        code, err = render("--time", t, "-o", spaced)
        assert code == 0, (t, err)
        assert render(f"--time={t}", "-o", joined)[0] == 0
        assert np.array_equal(np.asarray(Image.open(spaced)), np.asarray(Image.open(joined)))
    assert np.array_equal(np.asarray(Image.open(tmp_path / "process.png")), np.asarray(Image.open(tmp_path / "s-1e308.png")))
    code, err = render("--time", "-inf", "-o", tmp_path / "inf.png")
    assert code == 2 and "--time: must be finite, got '-inf'" in "\n".join(err) and "expected one" not in "\n".join(err)
    assert not (tmp_path / "inf.png").exists()


# ---------------------------------------------------------------------------- files


TABLES = {
    "texture": "[terrain]\ntextures = {{sand = '{}'}}\n",
    "bias_map": "[water]\nbias_map = '{}'\n",
    "heightmap": "[terrain]\nheightmap = '{}'\n",
}


@pytest.mark.parametrize("key", list(TABLES))
@pytest.mark.parametrize("content", ["text", "truncated", "empty"])
def test_files_that_are_not_images(tmp_path, capsys, key, content):
    p = tmp_path / "bad.png"
    if content == "text":
        p.write_text("this is not an image\n")
    elif content == "empty":
        p.write_bytes(b"")
    else:  # a real PNG cut in half
        Image.fromarray(np.random.default_rng(0).integers(0, 255, (64, 64), np.uint8)).save(p)
        p.write_bytes(p.read_bytes()[: len(p.read_bytes()) // 2])
    assert_one_line_error(*render_toml(tmp_path, TABLES[key].format(p.name), capsys), str(p), "not a readable image")


@pytest.mark.parametrize("key", list(TABLES))
def test_missing_files(tmp_path, capsys, key):
    assert_one_line_error(*render_toml(tmp_path, TABLES[key].format("nowhere.png"), capsys), "nowhere.png", "not found")


def test_missing_scene_file(tmp_path, capsys):
    assert_one_line_error(*run(["render", str(tmp_path / "nope.toml"), "-q"], capsys), "nope.toml", "not found")


def test_a_texture_whose_header_claims_a_huge_image_is_refused_before_decoding(tmp_path, capsys, monkeypatch):
    decoded = []
    monkeypatch.setattr(Image.Image, "load", lambda self: decoded.append(self.size))
    for side in (10_000, 30_000):  # below and above PIL's own decompression-bomb limit
        png_header(tmp_path / "huge.png", side, side)
        assert_one_line_error(*render_toml(tmp_path, TABLES["texture"].format("huge.png"), capsys),
                              "huge.png", "at most 8192 pixels per side")
    assert decoded == []


@pytest.mark.parametrize("key", ["heightmap", "bias_map"])
def test_a_gray_map_whose_header_claims_a_huge_image_is_refused(tmp_path, capsys, key):
    png_header(tmp_path / "huge.png", 30_000, 30_000, mode=0)
    assert_one_line_error(*render_toml(tmp_path, TABLES[key].format("huge.png"), capsys), "huge.png")


# ---------------------------------------------------------------------------- outputs


def test_unwritable_outputs(tmp_path, capsys):
    (tmp_path / "a_file").write_text("x")
    (tmp_path / "a_dir").mkdir()
    for target, needle in ((tmp_path / "a_dir", "a_dir"), (tmp_path / "a_file" / "out.png", "a_file")):
        assert_one_line_error(*run(["render", "--size", "8x8", "-q", "-o", str(target)], capsys), needle)
    assert_one_line_error(*run(["render", "--size", "8x8", "-q", "-o", str(tmp_path / "ok.png"),
                                "--stages", str(tmp_path / "a_file")], capsys), "a_file")
    assert not list(tmp_path.rglob("*.tmp"))  # no temporary file left behind


# ---------------------------------------------------------------------------- end to end


def test_exit_codes_end_to_end(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[water]\nrefract_power = nan\n")
    env = {**os.environ, "PYTHONPATH": str(Path(softpond.__file__).resolve().parents[1])}
    for argv, needle in (([str(bad)], "[water] refract_power"), (["--size", "0x4"], "--size")):
        p = subprocess.run([sys.executable, "-m", "softpond.cli", "render", *argv, "-q", "-o", str(tmp_path / "o.png")],
                           capture_output=True, text=True, env=env, timeout=300)
        assert p.returncode == 2, p.stderr
        assert needle in p.stderr.strip().splitlines()[-1] and "Traceback" not in p.stderr
    assert not (tmp_path / "o.png").exists()


# ---------------------------------------------------------------------------- render() overrides


@pytest.mark.parametrize("overrides", [
    dict(refract_power=float("nan")),  # a NaN Fresnel weight and final colour
    dict(refract_power=-1.0),
    dict(direction=(0.0, 0.0, 0.0)),  # "data must be finite"
    dict(ripple_scale=(float("nan"), 0.0)),  # "cannot convert float NaN to integer"
    dict(eye=(float("nan"), 0.0, 0.0)),  # "cannot normalize a zero vector"
    dict(height=float("nan")),  # "matrix is singular and has no inverse"
    dict(clip_method="magic"),  # renders as "user-plane"
    dict(profile="nonsense"),  # renders as "paper"
    dict(murk=2.0),
    dict(tex_scale=0.0),
    dict(wave_velocity0=(1e300, 0.0)),  # "uv must be finite" at time 1e10
])
def test_render_overrides_are_validated_like_scene_files(overrides):
    key = next(iter(overrides))
    with pytest.raises(ValueError, match=key):
        softpond.render(size=(16, 16), time=1e10 if key == "wave_velocity0" else 0.0, **overrides)


def test_a_water_override_moves_the_drawn_water_too():
    # render(height=10) used to move the clip plane, the mirror and the shading but not the
    # water mesh (0.45 off in final); grid and spacing were accepted and ignored
    from softpond.scene import Water, default_scene

    for change in (dict(height=10.0), dict(grid=(64, 96)), dict(spacing=0.5), dict(height=3.0, spacing=2.0)):
        by_override = softpond.render(size=(48, 48), **change)
        from_file = softpond.render(default_scene(water=Water(**change)), size=(48, 48))
        assert np.array_equal(by_override.final, from_file.final), change
        assert not np.array_equal(by_override.final, softpond.render(size=(48, 48)).final), change


@pytest.mark.parametrize("overrides, error, needle", [
    (dict(grid=(-5, -5)), ValueError, "grid"),
    (dict(grid=(4, 4.5)), ValueError, "grid"),
    (dict(spacing=float("nan")), ValueError, "spacing"),
    (dict(material=5), TypeError, "material"),
    (dict(material=dict(shininess=3)), ValueError, "material"),
    (dict(material=dict(spec_power=-1)), ValueError, "material"),
    (dict(wave_map0=np.zeros((4, 4, 3))), TypeError, "wave_map0"),
    (dict(bias_map="map.png"), TypeError, "bias_map"),
    (dict(near=20000.0), ValueError, "near"),
    (dict(far=1e15), ValueError, "far"),
    (dict(up=(54.0, -21.0, 62.0)), ValueError, "up"),  # parallel to target - eye
    (dict(fov_y=1e-300), ValueError, "fov_y"),
    (dict(fov_y=0.5, fov_y_deg=30.0), ValueError, "fov_y_deg"),
    (dict(supersample=np.float64(2.0)), ValueError, "supersample"),
    (dict(skip=np.int64(1)), ValueError, "skip"),
])
def test_python_overrides_take_effect_or_are_refused_naming_the_key(overrides, error, needle):
    with pytest.raises(error, match=needle):
        softpond.render(size=(16, 16), **overrides)


@pytest.mark.parametrize("t", [10**400, 10**5000, float("inf"), "1.0", None, True], ids=["1e400", "1e5000", "inf", "str", "None", "True"])
def test_a_time_that_is_not_a_finite_number_is_refused(t):
    with pytest.raises(ValueError, match="time must be a finite number"):
        softpond.render(size=(8, 8), time=t)


def test_numpy_scalars_are_numbers():
    plain = softpond.render(size=(16, 16), refract_power=1.0, supersample=2, time=1.5, material=dict(spec_power=50.0))
    numpy = softpond.render(size=(np.int64(16), np.int64(16)), refract_power=np.float32(1.0),
                            supersample=np.int64(2), time=np.float64(1.5), material=dict(spec_power=np.int32(50)))
    assert np.array_equal(plain.final, numpy.final)
    assert np.array_equal(softpond.render(size=(16, 16), fov_y_deg=30.0).final,
                          softpond.render(size=(16, 16), fov_y=float(np.pi / 6)).final)


def test_every_settings_field_has_an_override_check():
    # one check per field: a field added to the model without one fails here, not silently
    import dataclasses

    from softpond.scene import Camera, Light, RenderSettings, Water
    from softpond.scene.validate import OVERRIDES

    for section, cls in (("camera", Camera), ("light", Light), ("water", Water), ("render", RenderSettings)):
        fields = {f.name for f in dataclasses.fields(cls)}
        assert fields <= set(OVERRIDES[section]), (section, fields - set(OVERRIDES[section]))


# ---------------------------------------------------------------------------- command line: --set, -o, --no-skip


@pytest.mark.parametrize("sets, needles", [
    (["water.ripple_scale=2"], ["--set: [water] ripple_scale", "each a number in [0, 1]"]),
    (["water.bogus=1"], ["--set: [water] bogus", "unknown key"]),
    (["ripple_scale=1"], ["--set ripple_scale", "TABLE.KEY"]),
    (["water.murk"], ["--set", "TABLE.KEY=VALUE"]),
    (["water.murk="], ["--set", "TABLE.KEY=VALUE"]),
    (["render.size=[1, 2, 3]"], ["--set: [render] size"]),
    (["camera.near=1e-15", "camera.far=1e15"], ["--set", "far / near"]),
    (["heightmap=x.png"], ["--set heightmap", "TABLE.KEY"]),
    (["water.profile=\x1b[31mred"], ["--set water.profile", "is not a TOML value", "\\x1b"]),
])
def test_set_is_validated_like_the_scene_file_and_names_itself(tmp_path, capsys, sets, needles):
    argv = ["render", "-q", "--size", "8x8", "-o", str(tmp_path / "o.png")]
    for s in sets:
        argv += ["--set", s]
    code, err = run(argv, capsys)
    assert_one_line_error(code, err, *needles)
    assert "\x1b" not in err[0] and not (tmp_path / "o.png").exists()


def test_set_takes_effect_like_the_scene_file(tmp_path, capsys):
    scene = tmp_path / "s.toml"
    scene.write_text("[water]\nripple_scale = [0.1, 0.05]\n[render]\nclip_method = 'oblique'\nsize = [40, 32]\n")
    by_file, by_set, both = (tmp_path / n for n in ("file.png", "set.png", "both.png"))
    assert run(["render", str(scene), "-q", "-o", str(by_file)], capsys)[0] == 0
    assert run(["render", "-q", "-o", str(by_set), "--set", "water.ripple_scale=0.1,0.05",
                "--set", "render.clip_method=oblique", "--set", "render.size=[40, 32]"], capsys)[0] == 0
    # --set applies over the file's values
    assert run(["render", str(scene), "-q", "-o", str(both), "--set", "water.ripple_scale=[0, 0]"], capsys)[0] == 0
    a, b, c = (np.asarray(Image.open(p)) for p in (by_file, by_set, both))
    assert a.shape == (32, 40, 3) and np.array_equal(a, b) and not np.array_equal(a, c)


@pytest.mark.parametrize("name", ["final.exr", "final.jpg", "final", "final.png.tmp"])
def test_output_must_be_named_png(tmp_path, capsys, name):
    # -o final.exr used to write PNG data under that name
    assert_one_line_error(*run(["render", "-q", "--size", "8x8", "-o", str(tmp_path / name)], capsys), "-o", ".png")
    assert not list(tmp_path.iterdir())


def test_no_skip_renders_whole_maps_and_the_same_frame(tmp_path, capsys):
    skipped, whole = tmp_path / "skipped", tmp_path / "whole"
    assert run(["render", "-q", "--size", "48x48", "-o", str(tmp_path / "a.png"), "--stages", str(skipped)], capsys)[0] == 0
    assert run(["render", "-q", "--size", "48x48", "-o", str(tmp_path / "b.png"), "--stages", str(whole),
                "--no-skip"], capsys)[0] == 0
    assert np.array_equal(np.load(skipped / "final.npy"), np.load(whole / "final.npy"))
    part, full = np.load(skipped / "refraction_map.npy"), np.load(whole / "refraction_map.npy")
    assert np.all(part == 1.0, axis=-1).sum() > np.all(full == 1.0, axis=-1).sum()  # white outside the scissor


def test_a_scene_built_in_python_is_held_to_the_same_checks():
    # RenderSettings(supersample=7) built by hand bypasses the file and the overrides
    import dataclasses

    from softpond.scene import Camera, RenderSettings, default_scene

    for scene, needle in ((default_scene(render=RenderSettings(supersample=7)), "scene.render.supersample"),
                          (default_scene(render=RenderSettings(map_filter="cubic")), "scene.render.map_filter"),
                          (default_scene(camera=Camera(near=10.0, far=5.0)), "scene.camera.far")):
        with pytest.raises(ValueError, match=needle):
            softpond.render(scene)
    scene = default_scene()
    scene = dataclasses.replace(scene, water=dataclasses.replace(scene.water, wave_map0="waves.png"))
    with pytest.raises(TypeError, match="scene.water.wave_map0"):
        softpond.render(scene)


def test_a_path_given_by_set_is_relative_to_the_current_folder(tmp_path, capsys, monkeypatch):
    # with a scene file elsewhere, a --set path must not be looked up beside the scene file
    (tmp_path / "scenes").mkdir()
    scene = tmp_path / "scenes" / "s.toml"
    scene.write_text("[render]\nsize = [16, 16]\n")
    Image.fromarray(np.full((8, 8, 3), 200, np.uint8)).save(tmp_path / "sand.png")
    monkeypatch.chdir(tmp_path)
    code, err = run(["render", str(scene), "-q", "-o", str(tmp_path / "o.png"), "--set", "terrain.textures.sand=sand.png"],
                    capsys)
    assert code == 0, err
    code, err = run(["render", str(scene), "-q", "-o", str(tmp_path / "o.png"), "--set", "terrain.textures.sand=nope.png"],
                    capsys)
    assert_one_line_error(code, err, str(tmp_path / "nope.png"), "not found")
