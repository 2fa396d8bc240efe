"""One frame's setup, the preamble of every entry point: ``frame_setup(scene, time, **overrides)``.

A ``FrameSetup`` is everything a frame is drawn from, settled before anything is allocated: the
scene after the camera path and the overrides (checked), the time, the targets' sizes, the
three pass plans (``passes.plan_passes``), every shader's record (``shading.uniforms``) and the
per-pixel path of each mesh (``shading.path``). ``render``, ``physical.render_physical``,
``export.write_kit``, the batch and the probe each take one (or build it from a scene with
this module's one preamble), so the frame they draw, trace, write or read is the same frame.

What does not change between the frames of one scene is built once and kept: per scene (every
part of it but the camera) the sizes, the records that do not depend on the time or the eye
and the per-pixel paths; per view (the scene and its camera) the checks passed, the plans and
the camera's record. Only the water's record, which moves with the time, is built per frame.
They are kept under a key of the scene's content (``scene_key``): every setting by value and
type, each array and texture by identity, which is safe because a scene's arrays are read-only
(``Mesh.frozen_cache``'s rule; a texture's levels are read-only): a changed setting, a new array
or a new texture is a new key, and a scene holding a writeable array has no key and gets a
setup built whole, every frame, as before. A kept setup holds its arrays, so an identity is
never that of another array; a few scenes, and a few views of each, are kept (``KEPT_SCENES``,
``KEPT_VIEWS``), the oldest dropped first.
"""

from __future__ import annotations

import dataclasses
import math
import threading
from collections import OrderedDict
from dataclasses import dataclass
from types import MappingProxyType

import numpy as np

from .passes import camera_record, plan_passes
from .scene.camera_path import place_camera
from .scene.checks import show_value
from .scene.mesh import WATER_GRID_NAME, water_mesh
from .scene.model import Scene, _frozen
from .scene.validate import (
    SECTIONS, camera_problem, check_buffer_budget, check_override, check_scene, check_scene_argument,
)
from .shading import path as shading_path
from .shading.uniforms import FrameUniforms, frame_uniforms
from .texture import Texture

_SECTIONS = ("render", "water", "camera", "light")
_FIELDS = {name: frozenset(f.name for f in dataclasses.fields(SECTIONS[name])) for name in _SECTIONS}
# Water fields the water mesh is built from (scene.mesh.water_mesh): an override of one of them
# rebuilds the mesh, so the plane that is clipped, mirrored and shaded is the plane that is drawn.
_WATER_MESH_FIELDS = ("height", "grid", "spacing")


def override_section(key: str) -> str:
    """The section of the scene (``render``, ``water``, ``camera``, ``light``) whose field a
    ``render()`` override names; ValueError when no section, or more than one, has it."""
    owners = [n for n in _SECTIONS if key in _FIELDS[n]]
    if not owners:
        raise ValueError(f"unknown render override {show_value(key)}")
    if len(owners) > 1:
        raise ValueError(f"ambiguous render override {key!r} (in {', '.join(owners)})")
    return owners[0]


def apply_overrides(scene: Scene, **overrides) -> Scene:
    """A copy of ``scene`` with fields of its render/water/camera/light settings replaced.

    ``render(size=(256, 256), ripple_scale=(0, 0))``: each key must name exactly one field, and
    each value is checked as the scene file's (``scene.validate.OVERRIDES``; NumPy scalars are
    numbers): every override takes full effect or is refused with a ValueError/TypeError that
    names it. ``fov_y_deg`` is accepted beside ``fov_y`` (radians), as in scene files.
    """
    if not overrides:
        return scene
    if "fov_y_deg" in overrides:
        if "fov_y" in overrides:
            raise ValueError("render overrides fov_y and fov_y_deg: give one of them")
        deg = check_override("camera", "fov_y_deg", overrides.pop("fov_y_deg"))
        overrides["fov_y"] = deg * (math.pi / 180.0)
    parts = {name: getattr(scene, name) for name in _SECTIONS}
    changes: dict[str, dict] = {name: {} for name in _SECTIONS}
    for key, value in overrides.items():
        owner = override_section(key)
        changes[owner][key] = check_override(owner, key, value)
    new = {n: dataclasses.replace(parts[n], **changes[n]) for n in _SECTIONS if changes[n]}
    if changes["camera"]:
        problem = camera_problem(new["camera"], changes["camera"])
        if problem:
            raise ValueError(f"render override {problem[0]} ([camera]): {problem[1]}")
    meshes = scene.meshes
    rebuilt = [k for k in _WATER_MESH_FIELDS if k in changes["water"]]
    if rebuilt:
        own = [m.name for m in scene.meshes if m.material == "water" and m.name != WATER_GRID_NAME]
        if own:  # a scene file's [[mesh]] water = true: its plane and extent are the file's
            raise ValueError(f"render override {rebuilt[0]} ([water]): the water is the mesh {own[0]!r} of the "
                             "scene file, not the grid these settings build; change the scene file instead")
        meshes = [water_mesh(new["water"]) if m.material == "water" else m for m in scene.meshes]
    return dataclasses.replace(scene, meshes=meshes, **new)


def check_time(time) -> float:
    """``time`` as a float of seconds; ValueError naming it unless a finite real number (NumPy
    scalars too; an integer too large for a float, such as 10**400, is refused, not overflowed)."""
    ok = isinstance(time, (int, float, np.integer, np.floating)) and not isinstance(time, (bool, np.bool_))
    try:
        t = float(time) if ok else math.nan
    except OverflowError:
        t = math.nan
    if not math.isfinite(t):
        raise ValueError(f"time must be a finite number of seconds, got {show_value(time)}")
    return t


@dataclass(frozen=True)
class Sizes:
    """The frame's targets: ``output`` (W, H), the main pass at ``supersample`` samples per
    output pixel and axis, the two maps (their own size, or the output's)."""

    output: tuple[int, int]
    main: tuple[int, int]
    maps: tuple[int, int]

    @staticmethod
    def of(rs) -> Sizes:
        k = rs.supersample
        return Sizes(tuple(rs.size), (rs.size[0] * k, rs.size[1] * k), tuple(rs.map_size or rs.size))


def _placed(scene: Scene | None, time, overrides: dict) -> tuple[Scene, float]:
    """The scene and time of the frame, in this one order: the embedded default scene when
    ``scene`` is None, the camera on the scene's camera path at ``time`` (``place_camera``, which
    leaves no path), then the overrides (``apply_overrides``: a camera override wins over the
    path). Unchecked as a whole: ``frame_setup`` checks it."""
    time = check_time(time)
    if scene is None:
        from .scene import default_scene  # the procedural scene is built only when asked for

        scene = default_scene()
    check_scene_argument(scene)  # a path or another type: TypeError naming scene
    return apply_overrides(place_camera(scene, time), **overrides), time


# -- the key of a scene's content ------------------------------------------------------------------

class _Unkeyed(Exception):
    """A part of the scene that could change in place unseen (a writeable array, an object of
    unknown kind): no key, so nothing is kept for it."""


_FIELD_NAMES: dict[type, tuple[str, ...] | None] = {}


def _field_names(t: type) -> tuple[str, ...] | None:
    """The names of a dataclass's fields; None for another type (each found once)."""
    try:
        return _FIELD_NAMES[t]
    except KeyError:
        names = _FIELD_NAMES[t] = tuple(f.name for f in dataclasses.fields(t)) if dataclasses.is_dataclass(t) else None
        return names


def _atom_list(values, held: list) -> tuple:
    """``_atoms`` of each value, the floats' inline (a key is made every frame: most are floats)."""
    return tuple([(float, x.hex()) if type(x) is float else _atoms(x, held) for x in values])


def _atoms(v, held: list):
    """A hashable image of ``v``: settings by type and value (a float by its exact bits, so -0.0
    is not 0.0 and a float32 is not a float), arrays and textures by identity (held)."""
    t = type(v)
    if t is float:  # the common types first, by their exact type
        return t, v.hex()
    if t is tuple or t is list:
        return t, _atom_list(v, held)
    if t is str or t is bool or t is int or v is None:
        return t, v
    names = _field_names(t)
    if names is not None:
        return t, _atom_list([getattr(v, n) for n in names], held)
    if t is dict:
        return t, _atom_list(v.keys(), held), _atom_list(v.values(), held)
    if isinstance(v, Texture):  # its levels are read-only (Texture._hold)
        held.append(v)
        return Texture, id(v)
    if isinstance(v, np.ndarray):
        if not _frozen(v):
            raise _Unkeyed
        held.append(v)
        return np.ndarray, id(v)
    if isinstance(v, np.bool_):
        return t, bool(v)
    if isinstance(v, np.integer):
        return t, int(v)
    if isinstance(v, np.floating):
        return t, float(v).hex()
    raise _Unkeyed


def scene_key(scene: Scene) -> tuple | None:
    """``(key of everything but the camera, key of the camera, held objects)``, or None when the
    scene holds a part that could change in place (module docstring)."""
    held: list = []
    try:
        cam = _atoms(scene.camera, held)
        rest = type(scene), _atom_list([getattr(scene, n) for n in _field_names(type(scene)) if n != "camera"], held)
    except _Unkeyed:
        return None
    return rest, cam, held


class _Kept:
    """A few values by key, the oldest dropped first; shared by threads that render at once."""

    def __init__(self, size: int):
        self.size, self.items, self.lock = size, OrderedDict(), threading.Lock()

    def get(self, key):
        with self.lock:
            hit = self.items.get(key)
            if hit is not None:
                self.items.move_to_end(key)
            return hit

    def put(self, key, value) -> None:
        with self.lock:
            self.items[key] = value
            while len(self.items) > self.size:
                self.items.popitem(last=False)

    def clear(self) -> None:
        with self.lock:
            self.items.clear()


# How many scenes are kept, and views per scene: a kept scene holds its meshes and textures
# alive, so few; a flyover makes a view per frame, and the physical frame below the water a
# second scene (the two-sided water's).
KEPT_SCENES, KEPT_VIEWS = 2, 4


@dataclass
class _ScenePart:
    """What a scene's frames share whatever the camera: sizes, the per-pixel path of each mesh
    and of the water, the records the settings alone make (``records``: the first frame's, set
    by ``frame_setup``; its water record is not reused), its kept views by camera; ``held``: the
    objects the key names."""

    sizes: Sizes
    paths: dict  # mesh name -> (its index in the scene's meshes, "compiled" or "numpy")
    water_path: str
    held: tuple
    records: FrameUniforms | None = None
    views: _Kept = dataclasses.field(default_factory=lambda: _Kept(KEPT_VIEWS))


@dataclass(frozen=True)
class _ViewPart:
    """What a view (the scene and its camera) keeps: its scene part, its plans and the camera's
    record; made only for a scene that passed ``check_scene``."""

    scene: _ScenePart
    plans: MappingProxyType
    camera: dict


_SCENES = _Kept(KEPT_SCENES)


def forget() -> None:
    """Drop every kept scene and view (a test's clean start; never needed for correct frames)."""
    _SCENES.clear()


def _kept_view(key) -> _ViewPart | None:
    """The view kept under a scene's ``key`` (None: none, or no key)."""
    part = _SCENES.get(key[0]) if key is not None else None
    return part.views.get(key[1]) if part is not None else None


def _new_view(scene: Scene, key) -> _ViewPart:
    """The view of a checked ``scene``, on its kept scene part when there is one; kept under
    ``key`` (None: nothing is kept)."""
    part = _SCENES.get(key[0]) if key is not None else None
    if part is None:
        paths = {m.name: (i, shading_path.material(m, scene)) for i, m in enumerate(scene.meshes)}
        part = _ScenePart(Sizes.of(scene.render), paths, shading_path.water(scene), tuple(key[2]) if key else ())
        if key is not None:
            _SCENES.put(key[0], part)
    # the plans' arrays stay writeable, as the kernels were compiled for (a read-only array is
    # another numba type: another compile, and not the signatures data/kernels.json lists)
    plans = plan_passes(scene, part.sizes.main, part.sizes.maps)
    view = _ViewPart(part, MappingProxyType(plans), camera_record(scene, part.sizes.main))
    if key is not None:
        part.views.put(key[1], view)
    return view


@dataclass(frozen=True)
class FrameSetup:
    """Everything one frame is drawn from (module docstring); ``frame_setup`` builds it.

    ``scene``: after the camera path and the overrides, checked (it draws the same frame with
    no overrides); ``time`` in seconds; ``sizes``; ``plans``: pass name -> ``passes.PassPlan``
    (the frames of a view share them: never to be changed); ``uniforms``: every shader's record;
    ``stages``: whether the memory budget was checked with every stage kept."""

    scene: Scene
    time: float
    sizes: Sizes
    plans: MappingProxyType
    uniforms: FrameUniforms
    stages: bool
    view: _ViewPart = dataclasses.field(repr=False)

    def material_path(self, mesh) -> str:
        """"compiled" or "numpy": the per-pixel path of ``mesh``'s material (``shading.path.material``),
        decided once per scene for the scene's own meshes (those of every scene of its key, which
        are alike), and here for another."""
        hit = self.view.scene.paths.get(mesh.name)
        own = hit is not None and self.scene.meshes[hit[0]] is mesh
        return hit[1] if own else shading_path.material(mesh, self.scene)

    @property
    def water_path(self) -> str:
        """"compiled" or "numpy": the water's per-pixel path (``shading.path.water``)."""
        return self.view.scene.water_path

    def camera_record(self) -> dict:
        """The camera the frame is drawn with (``passes.camera_record``), a copy of its own (its
        values are floats and lists of floats or of rows of them)."""
        return {k: [list(r) if isinstance(r, list) else r for r in v] if isinstance(v, list) else v
                for k, v in self.view.camera.items()}

    def check_budget(self, stages: bool) -> None:
        """The memory budget with kept ``stages`` too, when the setup was checked without them."""
        if stages and not self.stages:
            rs = self.scene.render
            check_buffer_budget(tuple(rs.size), rs.map_size, rs.supersample, stages=True)


def frame_setup(scene: Scene | None = None, time: float = 0.0, *, stages: bool = False,
                **overrides) -> FrameSetup:
    """The setup of the frame ``render(scene, time, **overrides)`` draws: the embedded default
    scene when ``scene`` is None, the camera on the scene's camera path at ``time``
    (``place_camera``, which leaves no path), then the overrides (``apply_overrides``: a camera
    override wins over the path), then the checks (``check_scene``, and the memory budget with or without
    kept ``stages``) before anything is allocated, the sizes, plans, records and paths (kept per
    scene and view: module docstring)."""
    scene, time = _placed(scene, time, overrides)
    key = scene_key(scene)
    view = _kept_view(key)
    if view is None:  # a kept view passed the checks (its key is all that they read)
        check_scene(scene)
    rs = scene.render
    # before allocating anything; kept stages cost memory of their own (docs/stability.md, "Memory")
    check_buffer_budget(tuple(rs.size), rs.map_size, rs.supersample, stages=bool(stages))
    if view is None:
        view = _new_view(scene, key)
    part = view.scene
    uniforms = frame_uniforms(scene, time, part.sizes.main, like=part.records)  # the frame's records: here only
    if part.records is None:
        part.records = uniforms  # (two threads may both set it: the same records)
    return FrameSetup(scene, time, part.sizes, view.plans, uniforms, bool(stages), view)


def frame_scene(scene: Scene | None = None, time: float = 0.0, *, stages: bool = False,
                **overrides) -> tuple[Scene, float]:
    """``(scene, time)`` of ``frame_setup``'s setup, for a caller that needs only those (a golden
    case's scene): the returned scene draws the same frame with no overrides."""
    setup = frame_setup(scene, time, stages=stages, **overrides)
    return setup.scene, setup.time


class _TimeLeftOut(float):
    """The type of ``TIME_LEFT_OUT``."""


# The default ``time`` of ``render`` and ``render_physical``: 0 seconds for a scene; for a
# FrameSetup, the setup's own (a time given beside one is refused). A float, so that the
# signatures read ``time=0.0``, and not None, which is no time (refused, as any other).
TIME_LEFT_OUT = _TimeLeftOut(0.0)


def setup_of(scene, time, overrides: dict, *, stages: bool, caller: str, left_out=TIME_LEFT_OUT) -> FrameSetup:
    """The setup ``caller(scene, time, **overrides)`` draws: ``scene`` itself when it is a
    ``FrameSetup`` (which has its time and overrides: giving others beside it, ``time`` not
    ``left_out``, is a ValueError naming them), else ``frame_setup`` of them."""
    if isinstance(scene, FrameSetup):
        given = (["time"] if time is not left_out else []) + sorted(overrides)
        if given:
            raise ValueError(f"{caller}: a FrameSetup has its own time and settings; got {', '.join(given)} beside it "
                             "(frame_setup(scene, time, **overrides) builds the setup of others)")
        scene.check_budget(stages)
        return scene
    return frame_setup(scene, time, stages=stages, **overrides)

