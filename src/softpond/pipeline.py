"""``render()``: one Pond Water frame, every stage kept by name (paper §2-§5 in order).

Order of work: the main pass is rasterized first (only its visibility, no shading), because it
tells which water pixels are visible and which texels of the maps they sample; then the
refraction and reflection maps are rendered (only inside that rectangle when skipping); then
the main pass is shaded and the water shader combines everything. None of the skipping changes
a pixel of ``Frame.final`` (tests/test_pipeline.py checks the bits with skipping on and off).

A camera below the water plane sees the water's back face, which is culled like any back
face: the water is not drawn, both maps and the water shader are skipped, and the frame shows
the scene directly (defined, finite, documented in docs/conventions.md).
"""

from __future__ import annotations

import dataclasses
import math
import time as _time
from dataclasses import dataclass, field

import numpy as np

from . import stages as stage_table
from .passes import CLEAR_COLOR, PassResult, fragment_blocks, fragments, plan_passes, rasterize_pass, shade_pass
from .image import to_unorm8
from .raster import DERIVATIVES, interpolate, scatter_rows
from .scene.config import camera_problem, check_buffer_budget, check_override, show_value
from .scene.mesh import water_mesh
from .scene.model import Scene
from .scene.terrain import height_at
from .texture import Texture, projective_uv
from .water import saturate, shade_water

@dataclass
class Frame:
    """A rendered frame: ``final`` (H, W, 3) float32 in [0, 1], every stage, and stats.

    ``Frame.stages[name]`` (or ``frame[name]``): float32 arrays, in the order and with the
    meanings of ``softpond.stages.STAGES``; the per-water-pixel ones are zero elsewhere. With
    ``supersample = k`` the main-pass stages are at k times the output size, ``final`` is not.
    """

    final: np.ndarray
    stages: dict[str, np.ndarray]
    stats: dict = field(default_factory=dict)
    passes: dict = field(default_factory=dict)  # name -> passes.PassResult (visibility buffers)

    def __getitem__(self, name: str) -> np.ndarray:
        return self.stages[name]


_SECTIONS = ("render", "water", "camera", "light")
# Water fields the water mesh is built from (scene.mesh.water_mesh): an override of one of them
# rebuilds the mesh, so the plane that is clipped, mirrored and shaded is the plane that is drawn.
_WATER_MESH_FIELDS = ("height", "grid", "spacing")


def apply_overrides(scene: Scene, **overrides) -> Scene:
    """A copy of ``scene`` with fields of its render/water/camera/light settings replaced.

    ``render(size=(256, 256), ripple_scale=(0, 0))``: each key must name exactly one field, and
    each value is checked as the scene file's (``scene.config.OVERRIDES``; NumPy scalars are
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
        owners = [n for n in _SECTIONS if key in {f.name for f in dataclasses.fields(parts[n])}]
        if not owners:
            raise ValueError(f"unknown render override {key!r}")
        if len(owners) > 1:
            raise ValueError(f"ambiguous render override {key!r} (in {', '.join(owners)})")
        changes[owners[0]][key] = check_override(owners[0], key, value)
    new = {n: dataclasses.replace(parts[n], **changes[n]) for n in _SECTIONS if changes[n]}
    if changes["camera"]:
        problem = camera_problem(new["camera"], changes["camera"])
        if problem:
            raise ValueError(f"render override {problem[0]} ([camera]): {problem[1]}")
    meshes = scene.meshes
    if any(k in changes["water"] for k in _WATER_MESH_FIELDS):
        meshes = [water_mesh(new["water"]) if m.material == "water" else m for m in scene.meshes]
    return dataclasses.replace(scene, meshes=meshes, **new)


def _map_scissor(proj_uv: np.ndarray, ripple, map_size) -> tuple[int, int, int, int]:
    """The map pixels the water can sample: projected uv bounds, widened by the largest ripple
    offset (|normalT.xz| <= 1, so |perturb| <= ripple_scale) and one texel for the bilinear
    footprint, clamped to the map."""
    w, h = map_size
    r = np.abs(np.asarray(ripple, dtype=np.float64))
    # per column: NumPy's min over axis 0 of an (P, 2) array is ten times slower
    lo = np.array([proj_uv[:, 0].min(), proj_uv[:, 1].min()], dtype=np.float64) - r
    hi = np.array([proj_uv[:, 0].max(), proj_uv[:, 1].max()], dtype=np.float64) + r
    x0 = max(0, math.floor(lo[0] * w) - 1)
    y0 = max(0, math.floor(lo[1] * h) - 1)
    x1 = min(w, math.floor(hi[0] * w) + 2)
    y1 = min(h, math.floor(hi[1] * h) + 2)
    return x0, y0, max(x0, x1), max(y0, y1)


def _check_size(name: str, value) -> tuple[int, int]:
    ok = isinstance(value, (tuple, list)) and len(value) == 2 and all(
        isinstance(v, (int, np.integer)) and not isinstance(v, bool) and 1 <= v <= 8192 for v in value)
    if not ok:
        raise ValueError(f"{name} must be (width, height) with integers in 1..8192, got {value!r}")
    return int(value[0]), int(value[1])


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


def box_downsample(img: np.ndarray, k: int) -> np.ndarray:
    """Average k x k blocks, summing the sub-samples in a fixed order (row by row)."""
    if k == 1:
        return img
    acc = np.zeros_like(img[::k, ::k])
    for dy in range(k):
        for dx in range(k):
            acc = acc + img[dy::k, dx::k]
    return acc * img.dtype.type(1.0 / (k * k))


def _map_pass(name, scene, meshes, matrix, map_size, clip_plane, flip_cull, scissor, skip) -> PassResult:
    result = rasterize_pass(name, meshes, matrix, map_size, depth=scene.render.depth,
                            clip_plane=clip_plane, flip_cull=flip_cull, scissor=scissor, skip=skip)
    shade_pass(result, meshes, scene)
    if scene.render.map_format == "unorm8":  # stored as a GPU's RGBA8 target stores it
        result.color = np.divide(to_unorm8(result.color), np.float32(255.0), dtype=np.float32)
    return result


def render(scene: Scene | None = None, time: float = 0.0, **overrides) -> Frame:
    """Render one frame of ``scene`` (the embedded default when None) at ``time`` seconds."""
    t_start = _time.perf_counter()
    if scene is None:
        from .scene import default_scene

        scene = default_scene()
    scene = apply_overrides(scene, **overrides)
    time = check_time(time)
    rs = scene.render
    if rs.supersample not in (1, 2, 3, 4):
        raise ValueError(f"supersample must be 1, 2, 3 or 4, got {rs.supersample!r}")
    if rs.derivatives not in DERIVATIVES:
        raise ValueError(f"derivatives must be one of {DERIVATIVES}, got {rs.derivatives!r}")
    if rs.map_format not in ("unorm8", "float32"):
        raise ValueError(f"map_format must be 'unorm8' or 'float32', got {rs.map_format!r}")
    if rs.precision not in ("float32", "float64"):
        raise ValueError(f"precision must be 'float32' or 'float64', got {rs.precision!r}")
    out_size = _check_size("size", rs.size)
    size = (out_size[0] * rs.supersample, out_size[1] * rs.supersample)  # the main pass
    map_size = _check_size("map_size", rs.map_size or rs.size)
    check_buffer_budget(out_size, map_size, rs.supersample)  # refuse before allocating what the machine can't hold
    skip = rs.skip
    ms: dict[str, float] = {}
    skipped: list[str] = []

    plans = plan_passes(scene, size, map_size)
    scene_meshes = plans["refraction"].meshes
    water_meshes = [m for m in plans["main"].meshes if m.material == "water"]

    # Main pass visibility: the scene, then the water (paper §2, last step).
    main = rasterize_pass("main", plans["main"].meshes, plans["main"].matrix, size, depth=rs.depth, skip=skip)
    ms["main_raster"] = main.ms["raster"]
    water_frags = []
    for mesh in water_meshes:
        if mesh.name in main.clip:
            frag = fragments(main, mesh, derivatives=rs.derivatives)
            if frag["pixels"].size:
                frag["clip"] = interpolate(main.vis, main.clip[mesh.name], mesh.indices, frag["pixels"],
                                           id_offset=main.offsets[mesh.name])
                frag["size"] = size
                water_frags.append(frag)
    water_visible = bool(water_frags)

    # The maps (paper §2.1, §2.2), only where the visible water samples them.
    maps: dict[str, PassResult | None] = {"refraction": None, "reflection": None}
    scissor = None
    if water_visible or not skip:
        if skip:
            uv_all = np.concatenate([projective_uv(f["clip"]) for f in water_frags])
            scissor = _map_scissor(uv_all, scene.water.ripple_scale, map_size)
        for name in ("refraction", "reflection"):
            plan = plans[name]
            t0 = _time.perf_counter()
            maps[name] = _map_pass(name, scene, plan.meshes, plan.matrix, map_size, plan.clip_plane,
                                   plan.flip_cull, scissor, skip)
            ms[name + "_map"] = (_time.perf_counter() - t0) * 1e3
    else:
        skipped += ["refraction_map", "reflection_map", "water_shader"]

    # Main pass shading and the water shader (paper §2.3-§4).
    t0 = _time.perf_counter()
    scene_color = shade_pass(main, scene_meshes, scene)
    ms["main_shade"] = (_time.perf_counter() - t0) * 1e3
    h, w = size[1], size[0]
    color = scene_color.reshape(-1, 3).copy()
    per_pixel = {k: np.zeros((h * w, stage_table.BY_NAME[k].depth), np.float32) for k in stage_table.WATER_STAGES}
    mask = np.zeros(h * w, np.float32)
    t0 = _time.perf_counter()
    if water_visible:
        refr = Texture(maps["refraction"].color, mipmaps=rs.map_filter == "trilinear", name="refraction_map")
        refl = Texture(maps["reflection"].color, mipmaps=rs.map_filter == "trilinear", name="reflection_map")
        for frag in (block for f in water_frags for block in fragment_blocks(f)):
            ground = None
            if scene.water.depth_falloff > 0.0 and scene.terrain_height is not None:
                pos = frag["position"]
                ground = height_at(scene.terrain_height, scene.terrain_extent, pos[:, 0], pos[:, 2])
            out = shade_water(frag, scene, refr, refl, time, terrain_height=ground)
            pix = frag["pixels"]
            scatter_rows(color, pix, out["color"])
            mask[pix] = 1.0
            for k, arr in per_pixel.items():  # channels-first rows into the (H*W, k) stages
                scatter_rows(arr, pix, out[k])
    ms["water_shader"] = (_time.perf_counter() - t0) * 1e3

    def map_stage(res: PassResult | None, kind: str):
        if res is None:
            if kind == "color":
                return np.broadcast_to(np.asarray(CLEAR_COLOR, np.float32), (map_size[1], map_size[0], 3)).copy()
            return np.ones((map_size[1], map_size[0]), np.float32)
        return res.color if kind == "color" else res.vis.depth

    final = saturate(box_downsample(color.reshape(h, w, 3), rs.supersample))
    stages = {
        "refraction_map": map_stage(maps["refraction"], "color"),
        "refraction_depth": map_stage(maps["refraction"], "depth"),
        "reflection_map": map_stage(maps["reflection"], "color"),
        "reflection_depth": map_stage(maps["reflection"], "depth"),
        "scene": scene_color,
        "depth": main.vis.depth,
        "water_mask": mask.reshape(h, w),
        **{k: (v.reshape(h, w) if v.shape[1] == 1 else v.reshape(h, w, -1)) for k, v in per_pixel.items()},
        "final": final,
    }
    assert tuple(stages) == stage_table.NAMES  # the table's order is the frame's
    passes = {"main": main, **{k: v for k, v in maps.items() if v is not None}}
    stats = {
        "ms": {**ms, "total": (_time.perf_counter() - t_start) * 1e3},
        "skipped": skipped + [f"{p.name}:{m}" for p in passes.values() for m in p.skipped],
        "raster": {p.name: dataclasses.asdict(p.stats) for p in passes.values()},
        "water_pixels": int(mask.sum()),
        "size": out_size,
        "internal_size": size,
        "map_size": map_size,
        "map_scissor": scissor,  # None: the whole map
    }
    return Frame(final=final, stages=stages, stats=stats, passes=passes)
