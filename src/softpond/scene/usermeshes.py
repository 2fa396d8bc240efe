"""A scene file's own meshes: the ``[[mesh]]`` tables, each a glTF or OBJ file placed in the world.

Each ``[[mesh]]`` table (docs/scenes.md) names a mesh ``file`` (``scene.meshfile`` reads it) and
where it goes (``scale``, then ``rotate_y_deg`` about +y, then ``translate``: ``meshfile.place``;
with ``parent``, in the frame of another table, whose placement then applies: ``_placements``),
how it is drawn (``material``: ``textured``, lit; ``unlit``, its colour as it is; ``column``;
and ``cull``) and what colours it (``texture`` and ``color`` replace the file's base-colour
texture and factor; ``color`` as a table, by the name of each part's material in the file); or,
with ``water = true``, that it is the water surface instead of the ``[water]`` grid. A closed mesh that faces mostly inward (its winding reversed),
or a mesh whose file's normals mostly point against its faces' fronts (lit from behind), is
warned of (``SceneWarning``) unless ``warn_inward = false``. ``SCHEMA`` and ``FILE_KEYS``
declare the keys for ``config.SCHEMA`` and the reference page; ``build`` turns the checked
tables into ``Mesh`` objects and their textures.

A file of several parts (glTF primitives, OBJ ``usemtl`` groups) gives one mesh per part,
named ``NAME.0``, ``NAME.1``, ... (just ``NAME`` for one). A ``textured`` or ``unlit`` mesh samples its own
texture, ``NAME.base_color`` in ``Scene.textures``: the base-colour texture's 8-bit values / 255
(as the terrain's textures: no sRGB decoding) times the colour factor, in float32, mipmapped;
a part without a texture gets a 1 x 1 texture of its factor. The file's own sampler settings
are not read: a mesh texture is sampled trilinear and wrapped unless its table gives ``filter`` or
``address`` (``scene.samplers.texture_sampler``). An image
is decoded only for a mesh drawn ``textured`` with it (``files.EncodedImage``: not for the
``column`` material, the water, or a file's texture that ``texture`` replaces), and each such
mesh's texture counts towards the scene's ``files.MAX_SCENE_TEXELS``.
"""

from __future__ import annotations

import re
import warnings
from pathlib import Path

import numpy as np

from .. import linalg
from ..texture import Texture
from . import checks, samplers
from .errors import SceneError, SceneWarning
from .checks import show_value
from .files import EncodedImage, confined
from .meshfile import MAX_MESH_VERTICES, MAX_PARTS, place, placement_matrix, read_mesh_file
from .model import OWN_TEXTURE_MATERIALS, Mesh

MAX_ENTRIES = 64  # [[mesh]] tables in one scene file
MAX_MESHES = MAX_PARTS  # the meshes they add together (a file of several parts adds one per part)
RESERVED = ("terrain", "columns", "sky", "water")  # the embedded scene's mesh names
WATER_TOLERANCE = 1e-4  # how far (relative to max(1, |height|)) a water mesh may lie off the plane
_NAME = re.compile(r"[A-Za-z0-9_-]{1,40}")


@checks.described("a name of 1 to 40 letters, digits, '_' or '-'")
def _name(v):
    if not isinstance(v, str) or not _NAME.fullmatch(v):
        raise checks.Bad(_name.desc)
    return v


@checks.described("a number > 0 or a list of 3 numbers > 0 (a number: the same on every axis)")
def _scale(v):
    try:
        return checks.positive(v) if not isinstance(v, (list, tuple)) else checks.vector(3, checks.positive)(v)
    except checks.Bad:
        raise checks.Bad(_scale.desc) from None


_RGB = checks.vector(3, checks.unit)


@checks.described(f"{_RGB.desc}, or a table of them by the file's material names (OBJ usemtl, glTF material "
                  "name, else materials[k])")
def _color(v):
    """One colour for every part, or a table: material name -> the colour of the parts of that
    material (``meshfile.Part.material``; ``build`` holds the names to the file's)."""
    if not isinstance(v, dict):
        try:
            return _RGB(v)
        except checks.Bad:
            raise checks.Bad(_color.desc) from None
    if not v or len(v) > MAX_MESHES:
        raise checks.Bad(_color.desc)
    try:
        return {name: _RGB(c) for name, c in v.items()}
    except checks.Bad:
        raise checks.Bad(_color.desc) from None


SCHEMA = {
    "file": checks.path,
    "name": _name,
    "scale": _scale,
    "rotate_y_deg": checks.finite,
    "translate": checks.vector(3),
    "material": checks.choice("textured", "column", "unlit"),
    "texture": checks.path,
    "color": _color,
    "cull": checks.choice("ccw", "cw", "none"),
    "filter": samplers.MESH_FILTER,
    "address": samplers.MESH_ADDRESS,
    "water": checks.boolean,
    "warn_inward": checks.boolean,
    "parent": _name,
}
REQUIRED = ("file",)
FILE_KEYS = {
    ("mesh", "file"): (None, "required: a glTF 2.0 (.gltf, .glb; needs softpond[gltf]) or Wavefront OBJ (.obj) "
                             "file, relative to the scene file (Mesh files, below)"),
    ("mesh", "name"): (None, "the mesh's name (default: the file's stem, else meshN); a file of several parts "
                             "gives NAME.0, NAME.1, ..."),
    ("mesh", "scale"): (1.0, "scale, applied first (the file's units to world units)"),
    ("mesh", "rotate_y_deg"): (0.0, "then a rotation about +y in degrees, as D3DXMatrixRotationY: "
                                    "x' = x cos + z sin, z' = z cos - x sin"),
    ("mesh", "translate"): ((0.0, 0.0, 0.0), "then a translation, world units"),
    ("mesh", "material"): ("textured", "textured: the mesh's base-colour texture times its colour, lit as the "
                                       "columns; column: the columns' stone; unlit: the base-colour texture times "
                                       "its colour as it is, no light (emissive: signs, screens, known content)"),
    ("mesh", "texture"): (None, "an 8-bit PNG replacing the file's base-colour texture (textured and unlit only)"),
    ("mesh", "color"): (None, "the base-colour factor, replacing the file's baseColorFactor or Kd (default: "
                              "the file's, else white; textured and unlit only); a table colours the parts of "
                              "each material it names, the others keep the file's (`color = { sail = [0.9, 0.1, "
                              "0.1] }`)"),
    ("mesh", "cull"): ("ccw", "the winding culled after the conversion to softpond's clockwise front faces: "
                              "ccw (back faces), cw, or none (two-sided)"),
    ("mesh", "filter"): (samplers.TEXTURED_FILTER, "the texture's filter: nearest, bilinear, or trilinear "
                                                   "(mipmapped; textured and unlit only)"),
    ("mesh", "address"): (samplers.TEXTURED_ADDRESS, "the texture's address mode where its uv leave 0..1: wrap "
                                                     "(repeat), clamp (the edge texel) or mirror (textured and "
                                                     "unlit only)"),
    ("mesh", "water"): (False, "this mesh is the water surface instead of the [water] grid: it must lie on the "
                               "plane y = [water] height and face up; its uv (or, without uv, x and z "
                               "stretched over its bounds) carry the wave maps"),
    ("mesh", "parent"): (None, "the name of another [[mesh]] table this one moves with: its scale, rotate_y_deg "
                               "and translate place it in the parent's frame, then the parent's placement "
                               "applies (a sail that moves with its boat); parents may chain, never loop"),
    ("mesh", "warn_inward"): (True, "warn when the mesh is closed and most of it faces inward (a file with its "
                                    "winding reversed: its inside would show), or when most of the file's normals "
                                    "point against its faces' fronts (it would be lit from behind); false silences "
                                    "both warnings"),
}
INWARD_WARN_SHARE = 0.5  # more than this inward (mesh.inward_share), or lit from behind (normals_against_share): warned


def entry_name(i: int, entry: dict) -> str:
    """The name of the ``i``-th (from 0) checked ``[[mesh]]`` table: its ``name``, else the file's
    stem when that is a valid name, else ``meshN`` (N from 1, as errors count the tables)."""
    stem = Path(entry["file"]).stem if isinstance(entry.get("file"), str) else ""
    return entry.get("name", stem if _NAME.fullmatch(stem) else f"mesh{i + 1}")


def texture_name(mesh_name: str) -> str:
    """The name in ``Scene.textures`` of a textured mesh's own texture."""
    return f"{mesh_name}.base_color"


def _base_color(image, color) -> np.ndarray:
    """(H, W, 3) float32: the 8-bit texture / 255 times the factor (1 x 1 of the factor without one)."""
    rgb = np.ones((1, 1, 3), np.float32) if image is None else image.astype(np.float32) / np.float32(255.0)
    return np.ascontiguousarray(rgb * np.asarray(color, dtype=np.float32))


def _water_surface(src: str, where: str, mesh: Mesh, height: float, planar: bool) -> Mesh:
    """A placed mesh as the water: on the plane (snapped to its float32 height), facing up,
    with a normal of +y and uv from the file or stretched over its x, z bounds."""
    from .mesh import face_normals

    pos = mesh.positions.copy()
    off = np.abs(pos[:, 1].astype(np.float64) - height).max()
    if not off <= WATER_TOLERANCE * max(1.0, abs(height)):
        raise SceneError(f"{src}: {where} water: the mesh must lie on the water plane y = [water] height "
                         f"({height:g}); a vertex is {off:g} off it")
    pos[:, 1] = np.float32(height)
    if (face_normals(pos, mesh.indices)[:, 1] < 0.0).any():
        raise SceneError(f"{src}: {where} water: every triangle must face up (+y) after the conversion "
                         "(docs/conventions.md, \"Mesh files\")")
    uv = mesh.attributes["uv"]
    if planar:  # the file has no uv
        lo, hi = pos.astype(np.float64).min(axis=0), pos.astype(np.float64).max(axis=0)
        span = np.where(hi - lo > 0.0, hi - lo, 1.0)
        p = pos.astype(np.float64)
        uv = np.stack([(p[:, 0] - lo[0]) / span[0], (hi[2] - p[:, 2]) / span[2]], axis=1).astype(np.float32)
    normal = np.zeros_like(pos)
    normal[:, 1] = 1.0
    return Mesh(mesh.name, pos, mesh.indices, {"normal": normal, "uv": uv}, "water", mesh.cull)


def _merged(meshes: list[Mesh]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(positions, indices, normals) of several meshes as one."""
    offsets = np.cumsum([0] + [len(m.positions) for m in meshes[:-1]])
    return (np.concatenate([m.positions for m in meshes]),
            np.concatenate([m.indices + o for m, o in zip(meshes, offsets)]),
            np.concatenate([m.attributes["normal"] for m in meshes]))


def _warn_if_inward(src: str, where: str, name: str, placed: list[Mesh], own_normals: list[bool]) -> None:
    """The ``SceneWarning`` of a closed mesh facing mostly inward (its parts together: a file's
    parts may close only as a whole); else, of the parts with the file's own normals
    (``own_normals``), when those mostly point against the faces' fronts (a reversed winding
    shows as both: the first warning says what to do)."""
    from .mesh import inward_share, normals_against_share

    share = inward_share(*_merged(placed)[:2])
    if share is not None and share > INWARD_WARN_SHARE:
        warnings.warn(SceneWarning(
            f"{src}: {where} ({name}): the mesh is closed and {share:.0%} of it faces inward, so its inside shows; "
            "reverse the file's winding (docs/conventions.md, \"Mesh files\"), or set warn_inward = false"),
            stacklevel=4)
        return
    given = [m for m, own in zip(placed, own_normals) if own]
    share = normals_against_share(*_merged(given)) if given else None
    if share is not None and share > INWARD_WARN_SHARE:
        warnings.warn(SceneWarning(
            f"{src}: {where} ({name}): the file's normals point against the faces' fronts on {share:.0%} of the "
            "mesh, so it is lit from behind; flip the normals in the file (docs/conventions.md, \"Mesh files\"), "
            "or set warn_inward = false"), stacklevel=4)



def _placements(src: str, entries: list[dict]) -> list[np.ndarray]:
    """Each table's world placement (row vectors): its own ``scale``, ``rotate_y_deg`` and
    ``translate`` (``meshfile.placement_matrix``), then its ``parent``'s world placement, up the
    chain. A parent that names no table, or a chain that comes back to a table, is refused
    naming the table's key."""
    names = {}
    for i, e in enumerate(entries):
        names.setdefault(entry_name(i, e), i)  # a name given twice is refused by build ("is taken")
    local = [placement_matrix(e.get("scale", 1.0), e.get("rotate_y_deg", 0.0), e.get("translate", (0.0,) * 3))
             for e in entries]
    world: dict[int, np.ndarray] = {}
    for i in range(len(entries)):
        chain = [i]  # i, its parent, the parent's parent, ... up to a table placed already or one without
        while chain[-1] not in world and entries[chain[-1]].get("parent") is not None:
            k = chain[-1]
            parent = entries[k]["parent"]
            where = f"{src}: [[mesh]] {k + 1} parent: {show_value(parent)}"
            if parent not in names:
                raise SceneError(f"{where}: no [[mesh]] table of that name (the tables: {', '.join(names)})")
            j = names[parent]
            if j in chain:
                loop = " -> ".join(entry_name(x, entries[x]) for x in (*chain[chain.index(j):], j))
                raise SceneError(f"{where}: the parents loop ({loop}); a chain of parents ends at a table without one")
            chain.append(j)
        m = world.setdefault(chain[-1], local[chain[-1]])
        for k in reversed(chain[:-1]):
            m = world[k] = linalg.mul(local[k], m)
    return [world[i] for i in range(len(entries))]


def _part_colors(where: str, path, parts, given) -> list[tuple]:
    """Each part's base-colour factor: the table's ``color`` for all (a colour), or by the
    part's material name (a table: every name must be a material of the file's parts, else
    SceneError naming it and listing theirs), else the file's own."""
    if given is None:
        return [p.color for p in parts]
    if not isinstance(given, dict):
        return [given] * len(parts)
    known = sorted({p.material for p in parts if p.material is not None})
    unknown = [k for k in given if k not in known]
    if unknown:
        raise SceneError(f"{where}: {show_value(unknown[0], 40)}: no part of {path} has that material (its "
                         f"parts' materials: {', '.join(map(show_value, known)) if known else 'none'})")
    return [given.get(p.material, p.color) for p in parts]


def _textures(wanted: list[tuple[str, str, EncodedImage | None, tuple]]) -> dict[str, Texture]:
    """The textures of the textured meshes, ``wanted`` as (texture name, the table's key that
    names the image, for errors, the image or None, the colour factor): every image counted
    against the scene's ``files.MAX_SCENE_TEXELS`` from its header first, each mesh's texture
    once, so a scene over the limit is refused before any pixel is decoded; then each image
    decoded (once, however many meshes it textures)."""
    def named(where: str, get):
        try:
            return get()
        except SceneError as err:
            raise SceneError(f"{where}: {err}") from None

    for _, where, image, _ in wanted:
        if image is not None:
            named(where, image.charge)
    return {name: Texture(_base_color(None if image is None else named(where, image.pixels), color), mipmaps=True,
                          name=name)
            for name, where, image, color in wanted}


def build(src: str, entries: list[dict], base: Path, water_height: float,
          allow=()) -> tuple[list[Mesh], dict[str, Texture], dict[str, tuple]]:
    """The meshes, textures and texture samplers (``Scene.texture_samplers``: the tables that
    give ``filter`` or ``address``) of a scene file's checked ``[[mesh]]`` tables (module docstring);
    ``src`` names the scene file in errors, ``base`` is its folder: every file lies inside it
    or an ``allow``-ed folder (``files.confined``), and so do the files the mesh files name."""
    from .mesh import merge_meshes

    if len(entries) > MAX_ENTRIES:
        raise SceneError(f"{src}: {len(entries)} [[mesh]] tables, more than {MAX_ENTRIES}")
    meshes, wanted, names, vertices, sampled = [], [], set(RESERVED), 0, {}
    waters = [i for i, e in enumerate(entries) if e.get("water")]
    if len(waters) > 1:
        raise SceneError(f"{src}: [[mesh]] {waters[1] + 1} water: only one mesh can be the water")
    placements = _placements(src, entries)


    for i, e in enumerate(entries):
        where = f"[[mesh]] {i + 1}"
        for key in REQUIRED:
            if key not in e:
                raise SceneError(f"{src}: {where}: {key} is required")
        water = e.get("water", False)
        given = [k for k in ("material", "texture", "color", "filter", "address") if k in e]
        if water and given:
            raise SceneError(f"{src}: {where} {given[0]}: not with water = true (the water has its own shader)")
        mesh_path = confined(e["file"], base, f"{src}: {where} file", allow)
        try:
            parts = read_mesh_file(mesh_path, allow)
        except SceneError as err:
            raise SceneError(f"{src}: {where} file: {err}") from None
        image = None
        if "texture" in e:
            p = confined(e["texture"], base, f"{src}: {where} texture", allow)
            image = EncodedImage(p, "texture", path=p)
        if len(meshes) + len(parts) > MAX_MESHES:
            raise SceneError(f"{src}: {where} file: more than {MAX_MESHES} meshes in the scene's [[mesh]] "
                             f"tables ({len(parts)} parts in this one)")
        vertices += sum(len(p.positions) for p in parts)
        if vertices > MAX_MESH_VERTICES:
            raise SceneError(f"{src}: {where}: more than {MAX_MESH_VERTICES} vertices in the scene's meshes")
        colors = _part_colors(f"{src}: {where} color", mesh_path, parts, e.get("color"))
        name = entry_name(i, e)
        own = [name] if len(parts) == 1 else [f"{name}.{k}" for k in range(len(parts))]
        taken = [n for n in own if n in names]
        if taken:
            raise SceneError(f"{src}: {where} name: {show_value(taken[0])} is taken (by another mesh, or one of "
                             f"{', '.join(RESERVED)}); give a name")
        names.update(own)
        placement = placements[i]
        material = "water" if water else e.get("material", "textured")
        placed = []
        for mesh_name, part, color in zip(own, parts, colors):
            pos, idx, normal, uv = place(part, placement, f"{src}: {where} file: {mesh_path}")
            tex = None
            if material in OWN_TEXTURE_MATERIALS:
                tex = texture_name(mesh_name)
                wanted.append((tex, f"{src}: {where} texture" if image is not None else f"{src}: {where} file",
                               image if image is not None else part.image, color))
                if "filter" in e or "address" in e:
                    sampled[tex] = (e.get("filter", samplers.TEXTURED_FILTER), e.get("address", samplers.TEXTURED_ADDRESS))
            placed.append(Mesh(mesh_name, pos, idx, {"normal": normal, "uv": uv}, material, e.get("cull", "ccw"), tex))
        if not water and e.get("warn_inward", True):
            _warn_if_inward(src, where, name, placed, [p.normal is not None for p in parts])
        if water:
            merged = placed[0] if len(placed) == 1 else merge_meshes(placed, name)
            meshes.append(_water_surface(src, where, merged, water_height, any(p.uv is None for p in parts)))
        else:
            meshes.extend(placed)
    return meshes, _textures(wanted), sampled
