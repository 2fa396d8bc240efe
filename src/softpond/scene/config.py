"""Scene files: TOML overrides of the default scene, strictly validated.

A scene file may set any of these tables (every key optional, defaults from ``default_scene``):

    [camera]   eye, target, up (3 numbers), fov_y_deg, near, far
    [light]    direction (3 numbers), ambient, diffuse, spec (a number or 3 numbers >= 0)
    [water]    height, grid (2 integers), spacing, refract_bias, refract_power,
               ripple_scale (2 numbers), tex_scale,
               wave_velocity0, wave_velocity1, profile ("paper" | "luna-demo"),
               impurity_color, murk, bias_map (grayscale PNG), bias_map_scale,
               depth_falloff, distance_falloff
    [water.material]  ambient, diffuse, spec, spec_power
    [render]   size = [W, H], map_size = [W, H], clip_refraction, clip_reflection,
               clip_method ("user-plane" | "oblique"), clip_offset, skip, map_filter,
               wave_filter, lod_bias, depth ("d3d" | "gl"), derivatives, map_format,
               supersample, precision
    [terrain]  heightmap (8/16-bit grayscale PNG), min_height, max_height,
               textures = {sand = ..., grass = ..., rock = ..., stone = ...} (PNG paths)
    [objects]  columns (bool)

Relative paths resolve against the folder of the TOML file. Any problem raises ``SceneError``
with a one-line message naming the file and the key (``scene.toml: [water] refract_power:
expected a number >= 0, got 'abc'``) or the offending image file; values and keys are shown
escaped and shortened (``_show``), so a hostile file cannot flood or garble the terminal. The
scene file and every image must be regular files (a FIFO, a device or a folder is refused before
it is opened for reading, so nothing blocks or reads without bound), the scene file at most
``MAX_SCENE_BYTES``; TOML that nests deeper than Python's parser can follow, or integers longer
than Python converts, are refused as malformed. Booleans are not numbers,
NaN and infinities are refused, so are magnitudes beyond ``MAX_MAGNITUDE`` (1e15) and
direction vectors shorter than ``MIN_LENGTH``, cameras narrower than ``MIN_FOV_Y`` or with
``far / near`` above ``MAX_FAR_NEAR`` (docs/stability.md says why), and render sizes
whose buffers would need more than ``MAX_BUFFER_BYTES`` (or textures whose header claims more
than ``MAX_SIDE`` pixels per side) are refused before anything is allocated.
"""

from __future__ import annotations

import io
import math
import tomllib
import warnings
from dataclasses import replace
from pathlib import Path

import numpy as np
from PIL import Image, UnidentifiedImageError

from .. import linalg
from ..raster import DERIVATIVES
from ..texture import Texture
from . import SceneError
from .default import DEFAULT_CAMERA, default_scene
from .files import MAX_IMAGE_BYTES, read_regular_file
from .model import Light, RenderSettings, Scene, Water
from .terrain import TERRAIN_EXTENT, load_heightmap, read_gray

MAX_SIDE = 8192
MAX_BUFFER_BYTES = 16 * 2**30  # the peak, within the 24 GiB of the machines this project runs on
# Peak memory per pixel, from ``python scripts/measure_memory.py`` (docs/stability.md, "Memory")
# with a margin of about a quarter over the measurement: a main-pass pixel (its visibility,
# attributes, shading temporaries and stages), a map pixel (each of the two maps), and what
# ``--stages`` adds per output pixel (previews, the contact sheet, the encoded files).
BYTES_PER_MAIN_PIXEL = 200  # measured 160-170
BYTES_PER_MAP_PIXEL = 100  # measured 37-83 (the maps' peak overlaps the main pass's in part)
BYTES_PER_STAGES_PIXEL = 32  # measured at most 1 (writing a stage needs less than shading it)
DEFAULT_HEIGHT_RANGE = (-6.0, 40.0)  # a heightmap's [min_height, max_height] unless given


# Numbers beyond this magnitude are refused: positions become float32 and colours are
# multiplied in float32 (1e15 squared is still finite there, 1e300 is already inf, and inf * 0
# is NaN); below MIN_LENGTH a direction's squared length underflows to 0 (docs/stability.md).
MAX_MAGNITUDE = 1e15
MIN_LENGTH = 1e-15
# The camera's lens (docs/stability.md, "Cameras"): the passes invert W·V·P in float64 to carry
# the water plane into clip space. When near/far falls towards float64's epsilon, the
# projection's z and w columns agree to the last bit and the inverse is lost to cancellation
# (near 1e-15, far 1e15 is singular); a field of view of 1e-300 rad makes 1/tan overflow.
# Inside these bounds every stress case renders finite frames (tests/test_hostile.py).
MIN_FOV_Y = 1e-6  # radians
MAX_FAR_NEAR = 1e10
MAX_SCENE_BYTES = 1 << 20  # a scene file is a few hundred bytes; 1 MiB is generous
MAX_WATER_GRID = 2049  # water grid vertices per axis, as for heightmaps


def show_value(value, limit: int = 60) -> str:
    """``repr(value)`` escaped and cut to ``limit`` characters, for one-line error messages."""
    try:
        text = repr(value)
    except ValueError:  # an int past Python's digit limit for str()
        text = f"<an integer of {value.bit_length()} bits>"
    text = text.encode("ascii", "backslashreplace").decode("ascii")
    return text if len(text) <= limit else f"{text[:limit]}... ({len(text)} characters)"


def _key(name: str) -> str:
    """A TOML key or table name as it can be printed: itself when plain, else escaped."""
    plain = isinstance(name, str) and 0 < len(name) <= 40 and name.isascii() and name.isprintable()
    return name if plain else show_value(name, 40)


class _Bad(Exception):
    """A value does not fit its key: ``expected`` says what would."""

    def __init__(self, expected: str):
        super().__init__(expected)
        self.expected = expected


class _TooBig(_Bad):
    """A finite number beyond ``MAX_MAGNITUDE``."""


class _WrongKind(_Bad):
    """An object of the wrong kind where a Python override wants one (a TypeError there)."""


def _is_num(v) -> bool:
    """A real number: Python's or NumPy's int or float, not a bool."""
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, (bool, np.bool_))


def _is_int(v) -> bool:
    return isinstance(v, (int, np.integer)) and not isinstance(v, (bool, np.bool_))


def _number(lo=None, hi=None, lo_open=False, hi_open=False):
    if lo is not None and hi is not None:
        desc = f"a number in {'(' if lo_open else '['}{lo:g}, {hi:g}{')' if hi_open else ']'}"
    elif lo is not None:
        desc = f"a number {'>' if lo_open else '>='} {lo:g}"
    else:
        desc = "a finite number"

    def check(v):
        if not _is_num(v):
            raise _Bad(desc)
        if _is_int(v) and abs(int(v)) > MAX_MAGNITUDE:  # before float(): 10**400 overflows it
            raise _TooBig(f"{desc} of magnitude at most {MAX_MAGNITUDE:g}")
        v = float(v)
        if not math.isfinite(v):
            raise _Bad(desc)
        if abs(v) > MAX_MAGNITUDE:
            raise _TooBig(f"{desc} of magnitude at most {MAX_MAGNITUDE:g}")
        if lo is not None and (v < lo or (lo_open and v == lo)):
            raise _Bad(desc)
        if hi is not None and (v > hi or (hi_open and v == hi)):
            raise _Bad(desc)
        return v

    check.desc = desc
    return check


def _vector(n: int, elem=None, nonzero=False):
    elem = elem or _number()
    desc = f"a list of {n} numbers" + ("" if elem.desc == "a finite number" else f", each {elem.desc}")
    desc += ", not all zero" if nonzero else ""

    def check(v):
        if not isinstance(v, (list, tuple)) or len(v) != n:  # TOML lists; tuples from Python
            raise _Bad(desc)
        try:
            out = tuple(elem(x) for x in v)
        except _TooBig:
            raise _TooBig(f"{desc}, each of magnitude at most {MAX_MAGNITUDE:g}") from None
        except _Bad:
            raise _Bad(desc) from None
        if nonzero and not any(out):
            raise _Bad(desc)
        if nonzero and max(abs(x) for x in out) < MIN_LENGTH:
            raise _Bad(f"{desc}, of length at least {MIN_LENGTH:g}")
        return out

    return check


def _color(v):
    """A number (gray) or 3 numbers, each >= 0."""
    elem = _number(0.0)
    try:
        return (elem(v),) * 3 if not isinstance(v, (list, tuple)) else _vector(3, elem)(v)
    except _Bad as e:
        raise _Bad("a number >= 0 or a list of 3 numbers >= 0"
                   + (f", of magnitude at most {MAX_MAGNITUDE:g}" if isinstance(e, _TooBig) else "")) from None


def _int_pair(lo: int, hi: int):
    desc = f"a list of 2 integers in {lo}..{hi}"

    def check(v):
        if not isinstance(v, (list, tuple)) or len(v) != 2:
            raise _Bad(desc)
        if not all(_is_int(x) and lo <= x <= hi for x in v):
            raise _Bad(desc)
        return (int(v[0]), int(v[1]))

    check.desc = desc
    return check


_size = _int_pair(1, MAX_SIDE)


def _choice(*options):
    desc = "one of " + ", ".join(repr(o) for o in options)

    def check(v):
        if isinstance(v, np.generic) and not isinstance(v, np.bool_):
            v = v.item()  # np.int64(2) is the integer 2
        if isinstance(v, bool) or type(v) not in {type(o) for o in options} or v not in options:
            raise _Bad(desc)
        return v

    return check


def _bool(v):
    if not isinstance(v, bool):
        raise _Bad("true or false")
    return v


def _path(v):
    if not isinstance(v, str) or not v:
        raise _Bad("a file path (a non-empty string)")
    return v


_finite, _nonneg, _unit = _number(), _number(0.0), _number(0.0, 1.0)
_MATERIAL = {"ambient": _color, "diffuse": _color, "spec": _color, "spec_power": _nonneg}
_TEXTURES = {name: _path for name in ("sand", "grass", "rock", "stone")}
SCHEMA = {
    "camera": {
        "eye": _vector(3),
        "target": _vector(3),
        "up": _vector(3, nonzero=True),
        "fov_y_deg": _number(math.degrees(MIN_FOV_Y), 180.0, hi_open=True),
        "near": _number(0.0, lo_open=True),
        "far": _number(0.0, lo_open=True),
    },
    "light": {"direction": _vector(3, nonzero=True), "ambient": _color, "diffuse": _color, "spec": _color},
    "water": {
        "height": _finite,
        "grid": _int_pair(2, MAX_WATER_GRID),
        "spacing": _number(0.0, lo_open=True),
        "refract_bias": _finite,
        "refract_power": _nonneg,
        "ripple_scale": _vector(2, _unit),
        "tex_scale": _number(0.0, lo_open=True),
        "wave_velocity0": _vector(2),
        "wave_velocity1": _vector(2),
        "profile": _choice("paper", "luna-demo"),
        "impurity_color": _vector(3, _unit),
        "murk": _unit,
        "bias_map": _path,
        "bias_map_scale": _finite,
        "depth_falloff": _nonneg,
        "distance_falloff": _nonneg,
        "material": _MATERIAL,
    },
    "render": {
        "size": _size,
        "map_size": _size,
        "clip_refraction": _bool,
        "clip_method": _choice("user-plane", "oblique"),
        "clip_offset": _finite,
        "skip": _bool,
        "map_filter": _choice("nearest", "bilinear", "trilinear"),
        "clip_reflection": _bool,
        "derivatives": _choice(*DERIVATIVES),
        "map_format": _choice("unorm8", "float32"),
        "supersample": _choice(1, 2, 3, 4),
        "precision": _choice("float32", "float64"),
        "wave_filter": _choice("nearest", "bilinear", "trilinear"),
        "lod_bias": _number(-16.0, 16.0),
        "depth": _choice("d3d", "gl"),
    },
    "terrain": {"heightmap": _path, "min_height": _finite, "max_height": _finite, "textures": _TEXTURES},
    "objects": {"columns": _bool},
}


def _texture(optional: bool):
    desc = "a softpond.texture.Texture" + (" or None" if optional else "")

    def check(v):
        if v is None and optional:
            return None
        if not isinstance(v, Texture):
            raise _WrongKind(desc)
        return v

    check.desc = desc
    return check


def _material(v):
    """A ``Material``, or a dict of its fields checked like ``[water.material]``."""
    from .model import Material

    if isinstance(v, Material):
        v = {f: getattr(v, f) for f in _MATERIAL}
    if not isinstance(v, dict):
        raise _WrongKind("a softpond.scene.Material or a dict of " + ", ".join(_MATERIAL))
    unknown = [k for k in v if k not in _MATERIAL]
    if unknown:
        raise _Bad(f"a Material's fields ({', '.join(_MATERIAL)}), not {show_value(unknown[0])}")
    return replace(Material(), **{k: _MATERIAL[k](x) for k, x in v.items()})


def _optional(check):
    def optional(v):
        return None if v is None else check(v)

    optional.desc = f"{check.desc} or None"
    return optional


# The fields of Camera, Light, Water and RenderSettings that a ``render()`` override may set,
# with the check of each: the scene file's, plus the Python-side names (``fov_y`` in radians
# beside the file's ``fov_y_deg``) and the objects a file names by path (textures, material).
# tests/test_hostile.py checks that every field of those dataclasses is here.
OVERRIDES = {
    "camera": {**SCHEMA["camera"], "fov_y": _number(MIN_FOV_Y, math.pi, hi_open=True)},
    "light": SCHEMA["light"],
    "water": {**SCHEMA["water"], "material": _material, "bias_map": _texture(True),
              "wave_map0": _texture(False), "wave_map1": _texture(False)},
    "render": {**SCHEMA["render"], "map_size": _optional(_size)},
}


def check_override(section: str, key: str, value):
    """Validate a ``render(**overrides)`` value of ``scene.<section>.<key>`` like a scene file's
    (``SceneError``, a ValueError; ``TypeError`` for an object of the wrong kind)."""
    check = OVERRIDES[section][key]
    try:
        return check(value)
    except _Bad as e:
        error = TypeError if isinstance(e, _WrongKind) else SceneError
        raise error(f"render override {key} ([{section}]): expected {e.expected}, got {show_value(value)}") from None


def check_scene(scene) -> None:
    """Hold a whole scene's settings to the same checks (``render()`` calls it: a ``Scene`` built
    in Python, ``RenderSettings(supersample=7)``, gets the scene file's message)."""
    for section, checks in OVERRIDES.items():
        part = getattr(scene, section)
        for key, check in checks.items():
            if hasattr(part, key):
                value = getattr(part, key)
                try:
                    check(value)
                except _Bad as e:
                    error = TypeError if isinstance(e, _WrongKind) else SceneError
                    raise error(f"scene.{section}.{key}: expected {e.expected}, got {show_value(value)}") from None
    problem = camera_problem(scene.camera)
    if problem:
        raise SceneError(f"scene.camera.{problem[0]}: {problem[1]}")


def _check_table(src: str, name: str, table, schema: dict) -> dict:
    """Validated copy of a TOML table; nested schemas (dicts) are sub-tables."""
    if not isinstance(table, dict):
        raise SceneError(f"{src}: [{name}]: expected a table, got {show_value(table)}")
    out = {}
    for key, value in table.items():
        if key not in schema:
            raise SceneError(f"{src}: [{name}] {_key(key)}: unknown key (known: {', '.join(schema)})")
        check = schema[key]
        if isinstance(check, dict):
            out[key] = _check_table(src, f"{name}.{key}", value, check)
            continue
        try:
            out[key] = check(value)
        except _Bad as e:
            raise SceneError(f"{src}: [{name}] {key}: expected {e.expected}, got {show_value(value)}") from None
    return out


def check_buffer_budget(size: tuple[int, int], map_size: tuple[int, int] | None, supersample: int = 1,
                        stages: bool = False) -> int:
    """Bytes a render of output ``size`` needs at its peak (main pass at ``supersample`` x
    ``supersample`` samples per pixel, two maps of ``map_size`` or the output size, ``stages``
    written too); ValueError above ``MAX_BUFFER_BYTES``, before anything is allocated."""
    mw, mh = size if map_size is None else map_size
    main_px = size[0] * size[1] * supersample * supersample
    need = main_px * BYTES_PER_MAIN_PIXEL + 2 * mw * mh * BYTES_PER_MAP_PIXEL
    need += main_px * BYTES_PER_STAGES_PIXEL if stages else 0
    if need > MAX_BUFFER_BYTES:
        ss = f" at {supersample}x{supersample} samples" if supersample > 1 else ""
        raise ValueError(
            f"output {size[0]}x{size[1]}{ss} and maps {mw}x{mh}{' with every stage' if stages else ''} "
            f"need ~{need / 2**30:.1f} GiB, more than {MAX_BUFFER_BYTES / 2**30:.0f} GiB"
        )
    return need


def _read_rgb(path: Path, what: str) -> Texture:
    """An 8-bit gray/RGB(A) image as a mipmapped RGB Texture. The size in the header is checked
    before any pixel is decoded, so a huge (or lying) header is refused without allocating."""
    data = read_regular_file(path, what, MAX_IMAGE_BYTES)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", Image.DecompressionBombWarning)  # the size is checked below
            with Image.open(io.BytesIO(data)) as im:
                mode = im.mode
                if max(im.size) > MAX_SIDE:
                    raise SceneError(f"{path}: {what} must be at most {MAX_SIDE} pixels per side, "
                                     f"got {im.size[0]}x{im.size[1]}")
                im.load()
                a = np.asarray(im.convert("RGB")) if mode in ("L", "LA", "P", "RGB", "RGBA") else None
    except Image.DecompressionBombError:  # PIL refuses headers over ~179 Mpx before we can look
        raise SceneError(f"{path}: {what} must be at most {MAX_SIDE} pixels per side") from None
    except (UnidentifiedImageError, OSError, SyntaxError, ValueError) as e:
        if isinstance(e, SceneError):
            raise
        raise SceneError(f"{path}: {what} is not a readable image ({type(e).__name__})") from None
    if a is None:
        raise SceneError(f"{path}: {what} must be an 8-bit gray/RGB(A) image, got image mode {mode!r}")
    return Texture(a.astype(np.float32) / np.float32(255.0), mipmaps=True, name=path.stem)


def camera_problem(cam, given=()) -> tuple[str, str] | None:
    """What is wrong with a camera as a whole, as (key, "expected ..."), or None.

    The checks that involve several keys (near < far and their ratio, up not parallel to the
    view); ``given`` names the keys the user set, so the message blames one of those.
    """
    def blame(*keys):
        return next((k for k in keys if k in given), keys[0])

    if not cam.near < cam.far:
        return blame("far", "near"), f"expected near < far, got near={cam.near!r}, far={cam.far!r}"
    if cam.far > MAX_FAR_NEAR * cam.near:
        return blame("far", "near"), (f"expected far / near <= {MAX_FAR_NEAR:g} (docs/stability.md), "
                                      f"got near={cam.near!r}, far={cam.far!r}")
    view = np.subtract(cam.target, cam.eye, dtype=np.float64)
    up = np.asarray(cam.up, dtype=np.float64)
    if not np.any(view):
        return blame("target", "eye"), f"expected a point different from eye, got {show_value(list(cam.target))}"
    cr = linalg.cross(up, view)
    parallel = not np.sqrt(linalg.dot3(cr, cr)) > 1e-9 * np.sqrt(linalg.dot3(up, up) * linalg.dot3(view, view))
    if not parallel:
        try:  # the renderer's own test too (absolute: a very short up vector fails it)
            linalg.look_at_lh(cam.eye, cam.target, cam.up)
        except ValueError:
            parallel = True
    if parallel:
        return "up", f"expected a vector not parallel to target - eye, got {show_value(list(cam.up))}"
    return None


def _camera(src: str, c: dict):
    cam = replace(DEFAULT_CAMERA, **{k: v for k, v in c.items() if k != "fov_y_deg"})
    if "fov_y_deg" in c:
        cam = replace(cam, fov_y=c["fov_y_deg"] * (math.pi / 180.0))
    problem = camera_problem(cam, c)
    if problem:
        raise SceneError(f"{src}: [camera] {problem[0]}: {problem[1]}")
    return cam


def load_scene(path) -> Scene:
    """The default scene with the overrides of the TOML file at ``path`` (module docstring)."""
    path = Path(path)
    src = str(path)
    data = read_regular_file(path, "scene", MAX_SCENE_BYTES)
    try:
        doc = tomllib.loads(data.decode("utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise SceneError(f"{src}: malformed TOML: {show_value(' '.join(str(e).split()), 200)}") from None
    except ValueError as e:  # an integer of more digits than Python converts (sys.int_info)
        raise SceneError(f"{src}: malformed TOML: {show_value(' '.join(str(e).split()), 200)}") from None
    except RecursionError:
        raise SceneError(f"{src}: malformed TOML: nested deeper than the parser can follow") from None
    for name, value in doc.items():
        if name in SCHEMA:
            continue
        where = [t for t, keys in SCHEMA.items() if name in keys]
        hint = f"; did you mean [{where[0]}] {name}?" if where else ""
        what = f"unknown table [{_key(name)}]" if isinstance(value, dict) else f"unknown top-level key {_key(name)}"
        raise SceneError(f"{src}: {what} (a scene file has the tables {', '.join(SCHEMA)}){hint}")
    t = {name: _check_table(src, name, doc.get(name, {}), schema) for name, schema in SCHEMA.items()}
    base = path.parent

    def load(where: str, reader, p: str, *args):
        """``reader`` on the path the key names, relative to the scene file; an error names both."""
        q = Path(p).expanduser()
        try:
            return reader(q if q.is_absolute() else base / q, *args)
        except SceneError as e:
            raise SceneError(f"{src}: {where}: {e}") from None

    r = t["render"]
    try:
        check_buffer_budget(r.get("size", RenderSettings().size), r.get("map_size"), r.get("supersample", 1))
    except ValueError as e:
        raise SceneError(f"{src}: [render] {'map_size' if 'map_size' in r else 'size'}: {e}") from None
    camera = _camera(src, t["camera"])

    w = dict(t["water"])
    material = replace(Water().material, **w.pop("material", {}))
    if "bias_map" in w:
        g = load("[water] bias_map", read_gray, w["bias_map"], "bias map", 1, MAX_SIDE)
        w["bias_map"] = Texture(g.astype(np.float32)[..., None], mipmaps=True, name="bias_map")
    water = replace(Water(), material=material, **w)

    terr = dict(t["terrain"])
    lo, hi = terr.get("min_height", DEFAULT_HEIGHT_RANGE[0]), terr.get("max_height", DEFAULT_HEIGHT_RANGE[1])
    heights = None
    if "heightmap" in terr:
        if not lo < hi:
            raise SceneError(f"{src}: [terrain] max_height: expected a number > min_height ({lo:g}), got {hi!r}")
        heights = load("[terrain] heightmap", load_heightmap, terr["heightmap"], lo, hi)
    elif "min_height" in terr or "max_height" in terr:
        key = "min_height" if "min_height" in terr else "max_height"
        raise SceneError(f"{src}: [terrain] {key}: only valid together with heightmap")
    textures = {k: load(f"[terrain.textures] {k}", _read_rgb, p, f"{k} texture")
                for k, p in terr.get("textures", {}).items()}

    return default_scene(
        camera=camera,
        light=replace(Light(), **t["light"]),
        water=water,
        render=replace(RenderSettings(), **r),
        terrain_heights=heights,
        terrain_extent=TERRAIN_EXTENT,
        textures=textures,
        columns=t["objects"].get("columns", True),
    )
