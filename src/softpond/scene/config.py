"""Scene files: TOML overrides of the default scene, strictly validated.

A scene file may set the tables ``[camera]``, ``[light]``, ``[water]`` (with
``[water.material]``), ``[render]``, ``[terrain]``, ``[objects]`` and ``[sky]`` (the sky's
colours and clouds, ``materialmaps.SKY_KEYS``), and place mesh files with
``[[mesh]]`` tables (``usermeshes``) and fly the camera along a ``[camera_path]``
(``camera_path``); every key is optional (but a mesh's ``file``), with its
default from ``default_scene``. docs/scenes.md lists every key with what it expects
and its default, generated from ``SCHEMA`` (``python scripts/make_reference_pages.py``), which is
itself derived from the scene model: each field of ``model.Camera``, ``Light``, ``Water`` and
``RenderSettings`` names its check (``model.setting``, ``checks.py``), and scene files,
``render()`` overrides (``OVERRIDES``) and whole ``Scene`` objects (``check_scene``) are held
to the same one.

``--set TABLE.KEY=VALUE`` (``parse_set``) sets a key as the file would, over the file's values;
``mesh.N.KEY`` or ``mesh.NAME.KEY`` sets a key of one of the file's ``[[mesh]]`` tables (N from 0,
or its name; ``_apply_mesh_set``), held to the same check. ``key_check`` gives the check of a
dotted key for sweeps.

Relative paths resolve inside the folder of the TOML file, and may not leave it (``files.confined``:
no ``..`` out, no absolute path, ``~`` or URI, unless the folder is allowed with ``allow``); a
path given with ``--set`` is the user's own and is read where it points. Any problem raises ``SceneError``
with a one-line message naming the file and the key (``scene.toml: [water] refract_power:
expected a number >= 0, got 'abc'``) or the offending image file; values and keys are shown
escaped and shortened (``checks.show_value``), so a hostile file cannot flood or garble the
terminal. The scene file and every image must be regular files (a FIFO, a device or a folder
is refused before it is opened for reading, so nothing blocks or reads without bound), the
scene file at most ``MAX_SCENE_BYTES``; TOML that nests deeper than Python's parser can
follow, or integers longer than Python converts, are refused as malformed. Render sizes whose
buffers would need more than ``MAX_BUFFER_BYTES`` (or textures whose header claims more than
``MAX_SIDE`` pixels per side) are refused before anything is allocated.
"""

from __future__ import annotations

import math
import os
import tomllib
import warnings
from dataclasses import replace
from pathlib import Path

import numpy as np

from ..texture import Texture
from . import camera_path, checks, usermeshes
from .errors import SceneError, SceneWarning
from .checks import MAX_SIDE, show_value
from .default import DEFAULT_CAMERA, default_scene
from .materialmaps import SKY_KEYS
from .files import MAX_IMAGE_BYTES, allowed_folders, confined, decode_rgb, read_regular_file, scene_reads
from .model import Camera, Light, RenderSettings, Scene, Water
from .validate import FOV_Y_DEG, SECTIONS, camera_in_ground, camera_problem, check_buffer_budget, field_checks
from .terrain import TERRAIN_EXTENT, load_heightmap, read_gray

DEFAULT_HEIGHT_RANGE = (-6.0, 40.0)  # a heightmap's [min_height, max_height] unless given


MAX_SCENE_BYTES = 1 << 20  # a scene file is a few hundred bytes; 1 MiB is generous


def _key(name: str) -> str:
    """A TOML key or table name as it can be printed: itself when plain, else escaped."""
    plain = isinstance(name, str) and 0 < len(name) <= 40 and name.isascii() and name.isprintable()
    return name if plain else show_value(name, 40)


# The scene file's tables and keys: the model's fields, plus the keys that only files have
# (the field of view in degrees; the terrain and objects a file may replace).
SCHEMA = {name: field_checks(cls, True) for name, cls in SECTIONS.items()}
SCHEMA["camera"]["fov_y_deg"] = FOV_Y_DEG
SCHEMA["terrain"] = {"heightmap": checks.path, "min_height": checks.finite, "max_height": checks.finite,
                     "textures": {name: checks.path for name in ("sand", "grass", "rock", "stone")}}
SCHEMA["objects"] = {"terrain": checks.boolean, "columns": checks.boolean, "sky": checks.boolean}
SCHEMA["sky"] = {name: check for name, (_default, check, _doc) in SKY_KEYS.items()}  # materialmaps.SKY_KEYS
SCHEMA["mesh"] = [usermeshes.SCHEMA]  # an array of tables: [[mesh]], each placing a mesh file
SCHEMA["camera_path"] = camera_path.SCHEMA  # keyframes of the camera (scene/camera_path.py)
# Defaults and meanings of the keys that only files have (the model's fields carry their own).
FILE_KEYS = {
    ("camera", "fov_y_deg"): (math.degrees(Camera().fov_y), "vertical field of view in degrees (Python: fov_y, radians)"),
    ("terrain", "heightmap"): (None, "an 8- or 16-bit grayscale PNG, mapped linearly to min_height..max_height "
                                     "over the terrain's fixed extent x, z in -128..128; image row 0 is the far "
                                     "(+z) edge, column 0 the -x edge; at least 2 and at most 2049 pixels per side"),
    ("terrain", "min_height"): (DEFAULT_HEIGHT_RANGE[0], "world height of the heightmap's 0 (only with heightmap)"),
    ("terrain", "max_height"): (DEFAULT_HEIGHT_RANGE[1], "world height of its white (only with heightmap)"),
    ("objects", "terrain"): (True, "whether the procedural (or [terrain] heightmap) terrain is drawn; without it, "
                                   "no columns, and depth_falloff has no ground to measure"),
    ("objects", "columns"): (True, "whether the stone columns stand in the pond (only with the terrain)"),
    ("objects", "sky"): (True, "whether the sky dome is drawn (without it the background is the clear colour)"),
    **{("terrain.textures", k): (None, f"the {k} texture: an 8-bit gray/RGB(A) PNG (default: generated)")
       for k in ("sand", "grass", "rock", "stone")},
}
FILE_KEYS.update({("sky", name): (default, doc) for name, (default, _check, doc) in SKY_KEYS.items()})
FILE_KEYS.update(camera_path.FILE_KEYS)
FILE_KEYS.update(usermeshes.FILE_KEYS)


def _check_array(src: str, name: str, tables, schema: dict) -> list[dict]:
    """Validated copies of an array of tables (``[[name]]``); each entry is named by its number."""
    if not isinstance(tables, list) or not all(isinstance(t, dict) for t in tables):
        raise SceneError(f"{src}: [[{name}]]: expected an array of tables ([[{name}]] ...), got {show_value(tables)}")
    return [_check_table(src, name, t, schema, label=f"[[{name}]] {i + 1}") for i, t in enumerate(tables)]


def _check_table(src: str, name: str, table, schema: dict, label: str | None = None) -> dict:
    """Validated copy of a TOML table; nested schemas (dicts) are sub-tables."""
    label = label or f"[{name}]"
    if not isinstance(table, dict):
        raise SceneError(f"{src}: {label}: expected a table, got {show_value(table)}")
    out = {}
    for key, value in table.items():
        if key not in schema:
            raise SceneError(f"{src}: {label} {_key(key)}: unknown key (known: {', '.join(schema)})")
        check = schema[key]
        if isinstance(check, dict):
            out[key] = _check_table(src, f"{name}.{key}", value, check)
            continue
        try:
            out[key] = check(value)
        except checks.Bad as e:
            raise SceneError(f"{src}: {label} {key}: expected {e.expected}, got {show_value(value)}") from None
    return out


def _read_rgb(path: Path, what: str) -> Texture:
    """An 8-bit gray/RGB(A) image file as a mipmapped RGB Texture (``files.decode_rgb``)."""
    a = decode_rgb(read_regular_file(path, what, MAX_IMAGE_BYTES), path, what)
    return Texture(a.astype(np.float32) / np.float32(255.0), mipmaps=True, name=path.stem)


def _camera(src: str, c: dict):
    cam = replace(DEFAULT_CAMERA, **{k: v for k, v in c.items() if k != "fov_y_deg"})
    if "fov_y_deg" in c:
        cam = replace(cam, fov_y=c["fov_y_deg"] * (math.pi / 180.0))
    problem = camera_problem(cam, c)
    if problem:
        raise SceneError(f"{src}: [camera] {problem[0]}: {problem[1]}")
    return cam


def key_check(key: str):
    """The check of a dotted scene key, as ``--set`` and a sweep name it: ``water.murk``, a
    sub-table's ``water.material.spec_power``, or a ``[[mesh]]`` table's ``mesh.N.KEY`` /
    ``mesh.NAME.KEY`` (the check of ``KEY`` in every mesh table); a dict for a table, None for
    no such key. Which mesh ``N`` or ``NAME`` is depends on the scene: ``load_scene`` resolves it."""
    parts = key.split(".")
    if parts[0] == "mesh":
        return usermeshes.SCHEMA.get(parts[2]) if len(parts) == 3 and parts[1] else None
    node = SCHEMA
    for part in parts:
        if not isinstance(node, dict) or part not in node:
            return None
        node = node[part]
    return node


def accepted_keys() -> str:
    """What a dotted scene key may be, for the errors of ``--set`` and sweeps."""
    tables = ", ".join(k for k in SCHEMA if k != "mesh")
    subs = ", ".join(f"{t}.{k}" for t, keys in SCHEMA.items() if isinstance(keys, dict)
                     for k, v in keys.items() if isinstance(v, dict))
    return (f"TABLE.KEY (tables: {tables}), SUBTABLE.KEY ({subs}) or, for the [[mesh]] tables, "
            f"mesh.N.KEY (N = 0 for the first) or mesh.NAME.KEY (keys: {', '.join(usermeshes.SCHEMA)}); "
            "docs/scenes.md")


def parse_set(text: str) -> dict:
    """``--set water.ripple_scale=[0.1, 0.05]`` as a one-key TOML document ({"water": {...}}).

    The value is TOML (``0.1``, ``[0.1, 0.05]``, ``true``, ``"oblique"``); for the command
    line's sake, a list may drop its brackets (``0.1,0.05``) and a word its quotes
    (``oblique``). ``mesh.N.KEY`` / ``mesh.NAME.KEY`` give ``{"mesh": {"N": {"KEY": value}}}``
    (``load_scene`` applies it to that ``[[mesh]]`` table). SceneError naming ``--set`` and the
    key when it cannot be read.
    """
    key, sep, value = text.partition("=")
    path = key.strip().split(".")
    if not sep or not all(path) or not value.strip():
        raise SceneError(f"--set {show_value(text)}: expected TABLE.KEY=VALUE, e.g. water.murk=0.3")
    if path[0] == "mesh" and len(path) != 3:
        raise SceneError(f"--set {_key(key)}: expected mesh.N.KEY (N = 0 for the first [[mesh]] table) or "
                         f"mesh.NAME.KEY (keys: {', '.join(usermeshes.SCHEMA)})")
    for candidate in (value, f"[{value}]", f'"{value.strip()}"'):
        try:
            parsed = tomllib.loads(f"v = {candidate}")["v"]
            break
        except (tomllib.TOMLDecodeError, ValueError, RecursionError):
            continue
    else:
        raise SceneError(f"--set {_key(key)}: {show_value(value)} is not a TOML value")
    if len(path) == 1:
        raise SceneError(f"--set {_key(key)}: expected {accepted_keys()}")
    doc: dict = {}
    node = doc
    for part in path[:-1]:
        node = node.setdefault(part, {})
    node[path[-1]] = parsed
    return doc


def _mesh_sets(one: dict) -> tuple[str, dict] | None:
    """The ``[[mesh]]`` part of a ``--set`` document, popped from it and checked as a mesh table
    of a file is (``usermeshes.SCHEMA``): (N or NAME, {KEY: value}), or None."""
    if "mesh" not in one:
        return None
    ((selector, table),) = one.pop("mesh").items()
    return selector, _check_table("--set", "mesh", table, usermeshes.SCHEMA, label=f"mesh.{_key(selector)}")


def _apply_mesh_set(src: str, doc: dict, selector: str, table: dict) -> None:
    """Set a ``--set mesh.N.KEY`` / ``mesh.NAME.KEY`` value in the document's ``[[mesh]]`` table
    N (from 0) or of that name (``usermeshes.entry_name``); SceneError listing the tables there are."""
    entries = _check_array(src, "mesh", doc.get("mesh", []), usermeshes.SCHEMA)
    names = [usermeshes.entry_name(i, e) for i, e in enumerate(entries)]
    where = f"--set mesh.{_key(selector)}.{_key(next(iter(table)))}"
    there = (", ".join(f"mesh.{i} = mesh.{n}" for i, n in enumerate(names)) if names
             else "none: a [[mesh]] table is added in a scene file")
    if selector.isascii() and selector.isdecimal():
        if int(selector) >= len(entries):
            raise SceneError(f"{where}: no [[mesh]] table {selector} (N counts from 0; the scene's tables: {there})")
        i = int(selector)
    elif selector in names:
        i = names.index(selector)
    else:
        raise SceneError(f"{where}: no [[mesh]] table named {show_value(selector, 40)} (the scene's tables: {there})")
    doc["mesh"][i] = {**doc["mesh"][i], **table}


def _paths_from_cwd(doc: dict, schema=None) -> dict:
    """A ``--set`` document with its file paths made absolute: a path typed on the command line
    is relative to the current folder, not to the scene file's."""
    schema = SCHEMA if schema is None else schema
    for key, value in doc.items():
        check = schema.get(key) if isinstance(schema, dict) else None
        if schema is SCHEMA and key == "mesh" and isinstance(value, dict):  # mesh.N.KEY (parse_set)
            for table in value.values():
                _paths_from_cwd(table, usermeshes.SCHEMA)
        elif isinstance(value, dict) and isinstance(check, dict):
            _paths_from_cwd(value, check)
        elif check is checks.path and isinstance(value, str) and value:
            doc[key] = str(Path(value).expanduser().absolute())
    return doc


def _merge(into: dict, doc: dict) -> dict:
    for k, v in doc.items():
        if isinstance(v, dict) and isinstance(into.get(k), dict):
            _merge(into[k], v)
        else:
            into[k] = v
    return into


def _given_paths(doc: dict) -> set[str]:
    """The (absolute) file paths a ``--set`` document names: the user's own, read where they point."""
    out = set()
    for v in doc.values():
        if isinstance(v, dict):
            out |= _given_paths(v)
        elif isinstance(v, str) and os.path.isabs(v):
            out.add(v)
    return out


def load_scene(path=None, sets=(), allow=()) -> Scene:
    """The default scene with the overrides of the TOML file at ``path`` (module docstring),
    then those of ``sets`` (``--set`` texts, ``parse_set``), each checked on its own first so
    that an error names ``--set`` rather than the file. ``allow``: folders (besides the scene
    file's own) that the files the scene names may lie in (``--allow-folder``; docs/scenes.md,
    "Files a scene names"). The load is one ``files.scene_reads`` account: the images it
    decodes share one ``MAX_SCENE_TEXELS``, and a caller that opened the account sees every
    file it read."""
    if isinstance(path, bool) or not isinstance(path, (str, os.PathLike, type(None))):
        raise TypeError(f"load_scene: path must be a scene file path (str or Path), got {type(path).__name__}")
    allow = allowed_folders(allow)
    sets = [_paths_from_cwd(parse_set(t)) for t in sets]
    given = set().union(*(_given_paths(one) for one in sets))
    mesh_sets = [m for m in map(_mesh_sets, sets) if m is not None]  # (popped from their documents)
    for one in sets:
        _check_doc("--set", one)
    with scene_reads():
        if path is None:
            doc = {}
            src, base = "--set", Path.cwd()
        else:
            path = Path(path)
            src, base = str(path), path.parent
            doc = _read_toml(path)
        for one in sets:
            _merge(doc, one)
        for selector, table in mesh_sets:
            _apply_mesh_set(src, doc, selector, table)
        return _scene_from(doc, src, base, allow, given)


def _check_doc(src: str, doc: dict) -> dict:
    for name, value in doc.items():
        if name in SCHEMA:
            continue
        where = [t for t, keys in SCHEMA.items() if name in keys]
        hint = f"; did you mean [{where[0]}] {name}?" if where else ""
        what = f"unknown table [{_key(name)}]" if isinstance(value, dict) else f"unknown top-level key {_key(name)}"
        has = f"--set takes {accepted_keys()}" if src == "--set" else f"a scene file has the tables {', '.join(SCHEMA)}"
        raise SceneError(f"{src}: {what} ({has}){hint}")
    return {name: _check_array(src, name, doc.get(name, []), schema[0]) if isinstance(schema, list)
            else _check_table(src, name, doc.get(name, {}), schema) for name, schema in SCHEMA.items()}


def _read_toml(path: Path) -> dict:
    src = str(path)
    data = read_regular_file(path, "scene", MAX_SCENE_BYTES)
    try:
        return tomllib.loads(data.decode("utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise SceneError(f"{src}: malformed TOML: {show_value(' '.join(str(e).split()), 200)}") from None
    except ValueError as e:  # an integer of more digits than Python converts (sys.int_info)
        raise SceneError(f"{src}: malformed TOML: {show_value(' '.join(str(e).split()), 200)}") from None
    except RecursionError:
        raise SceneError(f"{src}: malformed TOML: nested deeper than the parser can follow") from None


def _scene_from(doc: dict, src: str, base: Path, allow=(), given=frozenset()) -> Scene:
    """The default scene with a TOML document's values (``src`` names it in errors; relative
    paths resolve inside ``base`` or the ``allow``-ed folders, ``files.confined``; the paths in
    ``given`` came from ``--set`` and are read as they are)."""
    t = _check_doc(src, doc)

    def load(where: str, reader, p: str, *args):
        """``reader`` on the path the key names, inside the scene file's folder; an error names both."""
        q = Path(p) if p in given else confined(p, base, f"{src}: {where}", allow)
        try:
            return reader(q, *args)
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
    for k in ("wave_map0", "wave_map1"):
        if k in w:
            w[k] = load(f"[water] {k}", _read_rgb, w[k], "wave map")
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

    terrain = t["objects"].get("terrain", True)
    if t["objects"].get("columns") and not terrain:
        raise SceneError(f"{src}: [objects] columns: only valid with the terrain (they stand on it)")
    own, own_textures, own_samplers = usermeshes.build(src, t["mesh"], base, water.height, allow)
    scene = default_scene(
        camera=camera,
        light=replace(Light(), **t["light"]),
        water=water,
        render=replace(RenderSettings(), **r),
        terrain_heights=heights,
        terrain_extent=TERRAIN_EXTENT,
        textures={**textures, **own_textures},
        columns=t["objects"].get("columns", terrain),
        terrain=terrain,
        draw_sky=t["objects"].get("sky", True),
        sky=t["sky"],
        meshes=own,
    )
    scene = replace(scene, camera_path=camera_path.from_table(src, t["camera_path"]), texture_samplers=own_samplers)
    inside = camera_in_ground(scene)
    if inside is not None:
        warnings.warn(SceneWarning(f"{src}: {inside}: the camera is inside the ground and sees it from within; "
                                   "raise the eye, or turn the terrain off ([objects] terrain = false)"), stacklevel=3)
    return scene
