"""Holding a scene to its checks: ``render()`` overrides, whole ``Scene`` objects, cameras,
and the memory a render needs.

Each field of the settings (``model.Camera``, ``Light``, ``Water``, ``RenderSettings``) names its
check (``model.setting``; the checks are ``checks.py``). This module applies them to what Python
passes (``check_override``, ``check_scene``), adds the checks that involve several keys
(``camera_problem``), and refuses a render whose peak memory would not fit
(``check_buffer_budget``). Scene files (``config.py``) are held to the same checks.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from .. import linalg
from . import checks, samplers
from .errors import SceneError
from .checks import show_value
from .materialmaps import SKY_KEYS
from .model import OWN_TEXTURE_MATERIALS, Camera, Light, Material, RenderSettings, Water

MAX_BUFFER_BYTES = 16 * 2**30  # the peak, within the 24 GiB of the machines this project runs on
# Peak memory per pixel, from ``python scripts/measure_memory.py`` (docs/stability.md, "Memory")
# with a margin of about a quarter over the measurement: a main-pass pixel (its visibility,
# attributes, shading temporaries and stages), a map pixel (each of the two maps), and what
# keeping every stage adds per output pixel (with ``--stages``: previews, the contact sheet,
# the encoded files).
BYTES_PER_MAIN_PIXEL = 200  # measured 160-170 on the NumPy shading path, 85 on the compiled one
BYTES_PER_MAP_PIXEL = 100  # measured 28-83 (the maps' peak overlaps the main pass's in part)
BYTES_PER_STAGES_PIXEL = 140  # measured 107: every stage kept, previewed and written


# The settings sections of a Scene and their classes; every field names its check (model.setting).
SECTIONS = {"camera": Camera, "light": Light, "water": Water, "render": RenderSettings}


def field_checks(cls, in_file: bool) -> dict:
    """name -> check of ``cls``'s fields: as Python passes them, or as a scene file gives them."""
    out = {}
    for f in dataclasses.fields(cls):
        check, file = f.metadata["check"], f.metadata["file"]
        if not in_file:
            out[f.name] = check
        elif file is True:
            out[f.name] = field_checks(Material, True) if f.name == "material" else check
        elif file is not False:
            out[f.name] = file
    return out


# What ``render(**overrides)`` and a Python-built Scene are held to: every field's own check.
OVERRIDES = {name: field_checks(cls, False) for name, cls in SECTIONS.items()}
# The field of view in degrees, as scene files give it (``render(fov_y_deg=...)`` too).
FOV_Y_DEG = checks.number(float(np.degrees(checks.MIN_FOV_Y)), 180.0, hi_open=True)
OVERRIDES["camera"]["fov_y_deg"] = FOV_Y_DEG


def check_override(section: str, key: str, value):
    """Validate a ``render(**overrides)`` value of ``scene.<section>.<key>`` like a scene file's
    (``SceneError``, a ValueError; ``TypeError`` for an object of the wrong kind)."""
    check = OVERRIDES[section][key]
    try:
        return check(value)
    except checks.Bad as e:
        error = TypeError if isinstance(e, checks.WrongKind) else SceneError
        raise error(f"render override {key} ([{section}]): expected {e.expected}, got {show_value(value)}") from None


def check_scene_argument(scene) -> None:
    """``render(scene)`` takes a ``Scene`` (or None): a path or anything else is a TypeError
    naming ``scene``, not an AttributeError from deep inside (a file: ``load_scene(path)``)."""
    from .model import Scene

    if isinstance(scene, Scene):
        return
    import os

    hint = (f"; load a scene file with softpond.scene.load_scene({os.fspath(scene)!r})"
            if isinstance(scene, (str, os.PathLike)) else "")
    raise TypeError(f"render: scene must be a softpond.scene.Scene or None, got {type(scene).__name__}{hint}")


def check_scene(scene) -> None:
    """Hold a whole scene's settings to the same checks (``render()`` calls it: a ``Scene`` built
    in Python, ``RenderSettings(supersample=7)``, gets the scene file's message)."""
    for section, section_checks in OVERRIDES.items():
        part = getattr(scene, section)
        for key, check in section_checks.items():
            if hasattr(part, key):
                value = getattr(part, key)
                try:
                    check(value)
                except checks.Bad as e:
                    error = TypeError if isinstance(e, checks.WrongKind) else SceneError
                    raise error(f"scene.{section}.{key}: expected {e.expected}, got {show_value(value)}") from None
    problem = camera_problem(scene.camera)
    if problem:
        raise SceneError(f"scene.camera.{problem[0]}: {problem[1]}")
    _check_sky(scene.sky)
    for name, state in scene.texture_samplers.items():
        try:
            ok = isinstance(state, tuple) and len(state) == 2 and samplers.MESH_FILTER(state[0]) and samplers.MESH_ADDRESS(state[1])
        except checks.Bad:
            ok = False
        if not ok:
            raise SceneError(f"scene.texture_samplers[{show_value(name, 40)}]: expected (filter, address): "
                             f"{samplers.MESH_FILTER.desc}; {samplers.MESH_ADDRESS.desc}, got {show_value(state)}")
    for mesh in scene.meshes:
        if mesh.material not in OWN_TEXTURE_MATERIALS:
            continue
        tex = scene.textures.get(mesh.texture) if isinstance(mesh.texture, str) else None
        if tex is None or tex.channels < 3:
            raise SceneError(f"scene.meshes {show_value(mesh.name)}: material {mesh.material!r} needs Mesh.texture "
                             f"to name an RGB texture of scene.textures, got {show_value(mesh.texture)}")
        reads = ("uv",) if mesh.material == "unlit" else ("normal", "uv")  # unlit: no light, no normal
        missing = [k for k in reads if k not in mesh.attributes]
        if missing:
            raise SceneError(f"scene.meshes {show_value(mesh.name)}: material {mesh.material!r} needs the attribute "
                             f"{missing[0]}")


def _check_sky(sky) -> None:
    """A scene's ``sky`` dict held to ``materialmaps.SKY_KEYS``, key by key, as ``[sky]`` is."""
    if not isinstance(sky, dict):
        raise TypeError(f"scene.sky: expected a dict of the sky's keys ({', '.join(SKY_KEYS)}), "
                        f"got {type(sky).__name__}")
    for key, value in sky.items():
        if key not in SKY_KEYS:
            raise SceneError(f"scene.sky {show_value(key, 40)}: unknown key (known: {', '.join(SKY_KEYS)})")
        try:
            SKY_KEYS[key][1](value)
        except checks.Bad as e:
            error = TypeError if isinstance(e, checks.WrongKind) else SceneError
            raise error(f"scene.sky.{key}: expected {e.expected}, got {show_value(value)}") from None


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


PATH_SAMPLES = 32  # points per keyframe interval at which a camera path's eye is held to the ground


def eye_in_ground(scene, eye) -> float | None:
    """How far ``eye`` lies below the surface of ``scene``'s terrain (``terrain.height_at``,
    bilinear between its heights), or None: above it, outside the terrain's extent, or no
    terrain drawn. A camera there sees the ground from inside; it decides a warning only."""
    from .terrain import height_at

    if scene.terrain_height is None:
        return None
    x0, z0, x1, z1 = scene.terrain_extent
    x, y, z = (float(v) for v in eye)
    if not (x0 <= x <= x1 and z0 <= z <= z1):
        return None
    ground = float(height_at(scene.terrain_height, scene.terrain_extent, x, z))
    return ground - y if y < ground else None


def camera_in_ground(scene) -> str | None:
    """Where the camera of ``scene`` is inside its terrain, as the words of a warning: the
    ``[camera]`` eye, or the first point of the camera path's eye (its keyframes and
    ``PATH_SAMPLES`` points between each two) that is; None when none is."""
    path = scene.camera_path
    if path is None or path.eye is None:
        depth = eye_in_ground(scene, scene.camera.eye)
        shown = ", ".join(f"{v:g}" for v in scene.camera.eye)
        return None if depth is None else f"[camera] eye ({shown}) is {depth:.3g} below the terrain's surface"
    times = list(path.times)
    samples = [times[0]] + [a + (b - a) * k / PATH_SAMPLES for a, b in zip(times, times[1:])
                            for k in range(1, PATH_SAMPLES + 1)]
    for t in samples:
        eye = path.at(t)[0]
        depth = eye_in_ground(scene, eye)
        if depth is not None:
            shown = ", ".join(f"{v:.4g}" for v in eye)
            return f"[camera_path] eye at t={t:g} ({shown}) is {depth:.3g} below the terrain's surface"
    return None


def camera_problem(cam, given=()) -> tuple[str, str] | None:
    """What is wrong with a camera as a whole, as (key, "expected ..."), or None.

    The checks that involve several keys (near < far and their ratio, up not parallel to the
    view); ``given`` names the keys the user set, so the message blames one of those.
    """
    def blame(*keys):
        return next((k for k in keys if k in given), keys[0])

    if not cam.near < cam.far:
        return blame("far", "near"), f"expected near < far, got near={cam.near!r}, far={cam.far!r}"
    if cam.far > checks.MAX_FAR_NEAR * cam.near:
        return blame("far", "near"), (f"expected far / near <= {checks.MAX_FAR_NEAR:g} (docs/stability.md), "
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


