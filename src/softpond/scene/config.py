"""Scene files: TOML overrides of the default scene, strictly validated.

A scene file may set any of these tables (every key optional, defaults from ``default_scene``):

    [camera]   eye, target, up (3 numbers), fov_y_deg, near, far
    [light]    direction (3 numbers), ambient, diffuse, spec (a number or 3 numbers >= 0)
    [water]    height, refract_bias, refract_power, ripple_scale (2 numbers), tex_scale,
               wave_velocity0, wave_velocity1, profile ("paper" | "luna-demo"),
               impurity_color, murk, bias_map (grayscale PNG), bias_map_scale,
               depth_falloff, distance_falloff
    [water.material]  ambient, diffuse, spec, spec_power
    [render]   size = [W, H], map_size = [W, H], clip_refraction, clip_method
               ("user-plane" | "oblique"), clip_offset, skip, map_filter, wave_filter,
               depth ("d3d" | "gl")
    [terrain]  heightmap (8/16-bit grayscale PNG), min_height, max_height,
               textures = {sand = ..., grass = ..., rock = ..., stone = ...} (PNG paths)
    [objects]  columns (bool)

Relative paths resolve against the folder of the TOML file. Any problem raises ``SceneError``
with a one-line message naming the file and the key (``scene.toml: [water] refract_power:
expected a number >= 0, got 'abc'``) or the offending image file. Booleans are not numbers,
NaN and infinities are refused, so are magnitudes beyond ``MAX_MAGNITUDE`` (1e15) and
direction vectors shorter than ``MIN_LENGTH`` (docs/stability.md says why), and render sizes
whose buffers would need more than ``MAX_BUFFER_BYTES`` (or textures whose header claims more
than ``MAX_SIDE`` pixels per side) are refused before anything is allocated.
"""

from __future__ import annotations

import math
import tomllib
import warnings
from dataclasses import replace
from pathlib import Path

import numpy as np
from PIL import Image, UnidentifiedImageError

from .. import linalg
from ..texture import Texture
from . import SceneError
from .default import DEFAULT_CAMERA, default_scene
from .model import Light, RenderSettings, Scene, Water
from .terrain import TERRAIN_EXTENT, load_heightmap, read_gray

MAX_SIDE = 8192
MAX_BUFFER_BYTES = 8 * 2**30
BYTES_PER_PIXEL = 64  # estimate: colour, depth and per-pixel attribute buffers of one target
DEFAULT_HEIGHT_RANGE = (-6.0, 40.0)  # a heightmap's [min_height, max_height] unless given


# Numbers beyond this magnitude are refused: positions become float32 and colours are
# multiplied in float32 (1e15 squared is still finite there, 1e300 is already inf, and inf * 0
# is NaN); below MIN_LENGTH a direction's squared length underflows to 0 (docs/stability.md).
MAX_MAGNITUDE = 1e15
MIN_LENGTH = 1e-15


class _Bad(Exception):
    """A value does not fit its key: ``expected`` says what would."""

    def __init__(self, expected: str):
        super().__init__(expected)
        self.expected = expected


class _TooBig(_Bad):
    """A finite number beyond ``MAX_MAGNITUDE``."""


def _is_num(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _number(lo=None, hi=None, lo_open=False, hi_open=False):
    if lo is not None and hi is not None:
        desc = f"a number in {'(' if lo_open else '['}{lo:g}, {hi:g}{')' if hi_open else ']'}"
    elif lo is not None:
        desc = f"a number {'>' if lo_open else '>='} {lo:g}"
    else:
        desc = "a finite number"

    def check(v):
        if not _is_num(v) or not math.isfinite(v):
            raise _Bad(desc)
        v = float(v)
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


def _size(v):
    desc = f"a list of 2 integers in 1..{MAX_SIDE}"
    if not isinstance(v, (list, tuple)) or len(v) != 2:
        raise _Bad(desc)
    if not all(isinstance(x, int) and not isinstance(x, bool) and 1 <= x <= MAX_SIDE for x in v):
        raise _Bad(desc)
    return (v[0], v[1])


def _choice(*options):
    desc = "one of " + ", ".join(repr(o) for o in options)

    def check(v):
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
        "fov_y_deg": _number(0.0, 180.0, lo_open=True, hi_open=True),
        "near": _number(0.0, lo_open=True),
        "far": _number(0.0, lo_open=True),
    },
    "light": {"direction": _vector(3, nonzero=True), "ambient": _color, "diffuse": _color, "spec": _color},
    "water": {
        "height": _finite,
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
        "derivatives": _choice("quad", "analytic"),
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


# Python-side names that differ from the scene file's (render() overrides, see check_override)
_OVERRIDE_ONLY = {"camera": {"fov_y": _number(0.0, 3.141592653589793, lo_open=True, hi_open=True)}}


def check_override(section: str, key: str, value):
    """Validate a ``render(**overrides)`` value of ``scene.<section>.<key>`` like a scene file's.

    Keys without a scene-file check (objects such as textures and materials) pass as they are.
    """
    check = _OVERRIDE_ONLY.get(section, {}).get(key) or SCHEMA.get(section, {}).get(key)
    if check is None or isinstance(check, dict) or check is _path:
        return value
    try:
        return check(value)
    except _Bad as e:
        raise SceneError(f"render override {key} ([{section}]): expected {e.expected}, got {value!r}") from None


def _check_table(src: str, name: str, table, schema: dict) -> dict:
    """Validated copy of a TOML table; nested schemas (dicts) are sub-tables."""
    if not isinstance(table, dict):
        raise SceneError(f"{src}: [{name}]: expected a table, got {table!r}")
    out = {}
    for key, value in table.items():
        if key not in schema:
            raise SceneError(f"{src}: [{name}] {key}: unknown key (known: {', '.join(schema)})")
        check = schema[key]
        if isinstance(check, dict):
            out[key] = _check_table(src, f"{name}.{key}", value, check)
            continue
        try:
            out[key] = check(value)
        except _Bad as e:
            raise SceneError(f"{src}: [{name}] {key}: expected {e.expected}, got {value!r}") from None
    return out


def check_buffer_budget(size: tuple[int, int], map_size: tuple[int, int] | None) -> int:
    """Estimated bytes of the output and the two map targets; ValueError above MAX_BUFFER_BYTES."""
    mw, mh = size if map_size is None else map_size
    need = (size[0] * size[1] + 2 * mw * mh) * BYTES_PER_PIXEL
    if need > MAX_BUFFER_BYTES:
        raise ValueError(
            f"output {size[0]}x{size[1]} and maps {mw}x{mh} need ~{need / 2**30:.1f} GiB of buffers, "
            f"more than {MAX_BUFFER_BYTES / 2**30:.0f} GiB"
        )
    return need


def _read_rgb(path: Path, what: str) -> Texture:
    """An 8-bit gray/RGB(A) image as a mipmapped RGB Texture. The size in the header is checked
    before any pixel is decoded, so a huge (or lying) header is refused without allocating."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", Image.DecompressionBombWarning)  # the size is checked below
            with Image.open(path) as im:
                mode = im.mode
                if max(im.size) > MAX_SIDE:
                    raise SceneError(f"{path}: {what} must be at most {MAX_SIDE} pixels per side, "
                                     f"got {im.size[0]}x{im.size[1]}")
                im.load()
                a = np.asarray(im.convert("RGB")) if mode in ("L", "LA", "P", "RGB", "RGBA") else None
    except FileNotFoundError:
        raise SceneError(f"{path}: {what} file not found") from None
    except Image.DecompressionBombError:  # PIL refuses headers over ~179 Mpx before we can look
        raise SceneError(f"{path}: {what} must be at most {MAX_SIDE} pixels per side") from None
    except (UnidentifiedImageError, OSError, SyntaxError, ValueError) as e:
        if isinstance(e, SceneError):
            raise
        raise SceneError(f"{path}: {what} is not a readable image ({type(e).__name__})") from None
    if a is None:
        raise SceneError(f"{path}: {what} must be an 8-bit gray/RGB(A) image, got image mode {mode!r}")
    return Texture(a.astype(np.float32) / np.float32(255.0), mipmaps=True, name=path.stem)


def _camera(src: str, c: dict):
    cam = replace(DEFAULT_CAMERA, **{k: v for k, v in c.items() if k != "fov_y_deg"})
    if "fov_y_deg" in c:
        cam = replace(cam, fov_y=c["fov_y_deg"] * (math.pi / 180.0))
    if not cam.near < cam.far:
        key = "far" if "far" in c else "near"
        raise SceneError(f"{src}: [camera] {key}: expected near < far, got near={cam.near!r}, far={cam.far!r}")
    view = np.subtract(cam.target, cam.eye, dtype=np.float64)
    up = np.asarray(cam.up, dtype=np.float64)
    if not np.any(view):
        raise SceneError(f"{src}: [camera] target: expected a point different from eye, got {list(cam.target)!r}")
    cr = linalg.cross(up, view)
    parallel = not np.sqrt(linalg.dot3(cr, cr)) > 1e-9 * np.sqrt(linalg.dot3(up, up) * linalg.dot3(view, view))
    if not parallel:
        try:  # the renderer's own test too (absolute: a very short up vector fails it)
            linalg.look_at_lh(cam.eye, cam.target, cam.up)
        except ValueError:
            parallel = True
    if parallel:
        raise SceneError(f"{src}: [camera] up: expected a vector not parallel to target - eye, got {list(cam.up)!r}")
    return cam


def load_scene(path) -> Scene:
    """The default scene with the overrides of the TOML file at ``path`` (module docstring)."""
    path = Path(path)
    src = str(path)
    try:
        with open(path, "rb") as f:
            doc = tomllib.load(f)
    except FileNotFoundError:
        raise SceneError(f"{src}: scene file not found") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise SceneError(f"{src}: malformed TOML: {' '.join(str(e).split())}") from None
    except OSError as e:
        raise SceneError(f"{src}: cannot read the scene file ({e.strerror or type(e).__name__})") from None
    for name in doc:
        if name not in SCHEMA:
            raise SceneError(f"{src}: unknown table [{name}] (known: {', '.join(SCHEMA)})")
    t = {name: _check_table(src, name, doc.get(name, {}), schema) for name, schema in SCHEMA.items()}
    base = path.parent

    def resolve(p: str) -> Path:
        q = Path(p).expanduser()
        return q if q.is_absolute() else base / q

    r = t["render"]
    try:
        check_buffer_budget(r.get("size", RenderSettings().size), r.get("map_size"))
    except ValueError as e:
        raise SceneError(f"{src}: [render] {'map_size' if 'map_size' in r else 'size'}: {e}") from None
    camera = _camera(src, t["camera"])

    w = dict(t["water"])
    material = replace(Water().material, **w.pop("material", {}))
    if "bias_map" in w:
        g = read_gray(resolve(w["bias_map"]), "bias map", max_side=MAX_SIDE)
        w["bias_map"] = Texture(g.astype(np.float32)[..., None], mipmaps=True, name="bias_map")
    water = replace(Water(), material=material, **w)

    terr = dict(t["terrain"])
    lo, hi = terr.get("min_height", DEFAULT_HEIGHT_RANGE[0]), terr.get("max_height", DEFAULT_HEIGHT_RANGE[1])
    heights = None
    if "heightmap" in terr:
        if not lo < hi:
            raise SceneError(f"{src}: [terrain] max_height: expected a number > min_height ({lo:g}), got {hi!r}")
        heights = load_heightmap(resolve(terr["heightmap"]), lo, hi)
    elif "min_height" in terr or "max_height" in terr:
        key = "min_height" if "min_height" in terr else "max_height"
        raise SceneError(f"{src}: [terrain] {key}: only valid together with heightmap")
    textures = {k: _read_rgb(resolve(p), f"{k} texture") for k, p in terr.get("textures", {}).items()}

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
