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

from . import skips as skip_table
from . import stages as stage_table
from .framesetup import (  # noqa: F401 - the preamble, importable from here as before
    TIME_LEFT_OUT, FrameSetup, Sizes, apply_overrides, check_time, frame_scene, frame_setup, override_section, setup_of,
)
from .image import quantize_unorm8, saturate_in_place, to_unorm8
from .fragments import Fragments, fragments
from .passes import CLEAR_COLOR, PassResult, rasterize_pass, shade_pass
from .raster import buffers, filled, interpolate
from .scene.checks import show_value
from .scene.model import Scene
from .shading import path as shading_path
from .shading.water import MAP_READERS, weightless_map
from .texture import Texture, projective_uv_bounds
from .threads import start_pool


# The step of ``render`` that writes each stage (docs/stages.md, "Times"): ``stats["ms"][stage]``
# is that step's time, from ``stats["ms_by_step"]``; the stages one step writes share its time.
STAGE_STEPS = {
    s.name: {"depth": "main_raster", "scene": "main_shade", "water_mask": "water_shader", "final": "finish"}.get(
        s.name, {"refraction": "refraction_map", "reflection": "reflection_map", "water": "water_shader"}.get(s.source))
    for s in stage_table.STAGES
}


@dataclass
class Frame:
    """A rendered frame: ``final`` (H, W, 3) float32 in [0, 1], every stage, and stats.

    ``Frame.stages[name]`` (or ``frame[name]``): float32 arrays, in the order and with the
    meanings of ``softpond.stages.STAGES``; the per-water-pixel ones are zero elsewhere. With
    ``supersample = k`` the main-pass stages are at k times the output size, ``final`` is not.
    ``frame.save(stage, path)`` writes a stage; in Jupyter a frame shows its final image and a
    strip of its stages (``softpond.frametools``).
    """

    final: np.ndarray
    stages: dict[str, np.ndarray]
    stats: dict = field(default_factory=dict)
    passes: dict = field(default_factory=dict)  # name -> passes.PassResult (visibility buffers)

    def __getitem__(self, name: str) -> np.ndarray:
        return self.stages[name]

    def save(self, stage: str, path):
        """Write a stage to ``path`` by its suffix (``.png``, ``.npy``, ``.exr``), atomically.

        As ``--stages`` writes it (``frametools.save_stage``); returns the path written."""
        from .frametools import save_stage

        return save_stage(self, stage, path)

    def _repr_png_(self) -> bytes:  # Jupyter: the final image
        from .frametools import frame_png

        return frame_png(self)

    def _repr_html_(self) -> str:  # Jupyter: the final image and a strip of the stages
        from .frametools import frame_html

        return frame_html(self)

    def __repr__(self) -> str:  # one line, not the arrays (frametools.frame_repr)
        from .frametools import frame_repr

        return frame_repr(self)


def _map_scissor(uv_bounds: np.ndarray, ripple, map_size) -> tuple[int, int, int, int]:
    """The map pixels the water can sample: projected uv bounds (``projective_uv_bounds``: rows
    min, max), widened by the largest ripple offset (|normalT.xz| <= 1, so |perturb| <=
    ripple_scale) and one texel for the bilinear footprint, clamped to the map."""
    w, h = map_size
    r = np.abs(np.asarray(ripple, dtype=np.float64))
    lo = uv_bounds[0].astype(np.float64) - r
    hi = uv_bounds[1].astype(np.float64) + r
    x0 = max(0, math.floor(lo[0] * w) - 1)
    y0 = max(0, math.floor(lo[1] * h) - 1)
    x1 = min(w, math.floor(hi[0] * w) + 2)
    y1 = min(h, math.floor(hi[1] * h) + 2)
    return x0, y0, max(x0, x1), max(y0, y1)


def box_downsample(img: np.ndarray, k: int) -> np.ndarray:
    """Average k x k blocks, summing the sub-samples in a fixed order (row by row)."""
    if k == 1:
        return img
    acc = np.zeros_like(img[::k, ::k])
    for dy in range(k):
        for dx in range(k):
            acc = acc + img[dy::k, dx::k]
    return acc * img.dtype.type(1.0 / (k * k))


@dataclass
class WaterPixels:
    """What the water shader wrote into the main pass's pixels: the colour of every pixel (the
    scene's where there is no water), the water mask and the per-water-pixel stages."""

    color: np.ndarray  # (H*W, 3)
    mask: np.ndarray  # (H*W,)
    stages: dict[str, np.ndarray]  # name -> (H*W, k), zero off the water


@dataclass
class VisibleWater:
    """A water mesh's pixels in the main pass and their interpolated clip positions (for the
    maps' scissor); ``frag`` its full fragments, made only for the NumPy shader."""

    mesh: object
    pixels: np.ndarray
    clip: np.ndarray
    frag: Fragments | None = None

    def __len__(self) -> int:
        return self.pixels.shape[0]


def _visible_water(main: PassResult, setup: FrameSetup) -> list[VisibleWater]:
    """The fragments of every water mesh the main pass drew, with their clip positions."""
    out = []
    scene = setup.scene
    compiled = setup.water_path == "compiled"  # then no NumPy fragments are made
    for mesh in scene.meshes:
        if mesh.material == "water" and mesh.name in main.clip:
            if compiled:
                pixels = main.pixels(mesh.name)
                if pixels.size:
                    clip = interpolate(main.vis, main.clip[mesh.name], mesh.indices, pixels, id_offset=main.offsets[mesh.name])
                    out.append(VisibleWater(mesh, pixels, clip))
                continue
            frag = fragments(main, mesh, derivatives=scene.render.derivatives, clip=True)
            if len(frag):
                out.append(VisibleWater(mesh, frag.pixels, frag.clip, frag))
    return out


# The clear colour is a unorm8 value (255/255): stored as RGBA8 it keeps its bits, so a scissored
# map converts only its scissor (issue 15).
_CLEAR_IS_UNORM8 = bool(np.all(np.divide(to_unorm8(np.asarray(CLEAR_COLOR, np.float32)), np.float32(255.0),
                                         dtype=np.float32) == np.asarray(CLEAR_COLOR, np.float32)))


def _rasterize(setup: FrameSetup, name: str, scissor=None) -> PassResult:
    """The visibility of the pass ``name`` as its plan draws it (``setup.plans``), inside
    ``scissor`` (None: whole), without the meshes wholly outside when skipping."""
    plan, rs = setup.plans[name], setup.scene.render
    return rasterize_pass(name, plan.meshes, plan.matrix, plan.size, depth=rs.depth, clip_plane=plan.clip_plane,
                          flip_cull=plan.flip_cull, scissor=scissor, skip=rs.skip,
                          outside=plan.outside(rs.depth) if rs.skip else None)


def _render_maps(setup: FrameSetup, scissor, names=("refraction", "reflection")) -> dict[str, PassResult]:
    """The refraction and reflection maps (paper §2.1, §2.2), or those of ``names``, each stored
    as its target stores it (``map_format``: 8 bits per channel as a GPU's RGBA8 target, or float32)."""
    maps = {}
    rs = setup.scene.render
    for name in names:
        t0 = _time.perf_counter()
        result = _rasterize(setup, name, scissor)
        color = shade_pass(result, setup.plans[name].meshes, setup)
        if rs.map_format == "unorm8":
            if scissor is not None and _CLEAR_IS_UNORM8:  # outside the scissor: the clear colour, unchanged by it
                x0, y0, x1, y1 = scissor
                quantize_unorm8(color[y0:y1, x0:x1])
            else:
                quantize_unorm8(color)
        result.color = color
        result.ms["total"] = (_time.perf_counter() - t0) * 1e3
        maps[name] = result
    return maps


def _map_texture(maps: dict[str, PassResult], name: str, rs) -> Texture:
    """A map as the water shader samples it; a map left out because no pixel weighs it
    (``water.weightless_map``) is one texel of the clear colour, which step 8 multiplies by 0."""
    color = maps[name].color if name in maps else np.asarray(CLEAR_COLOR, np.float32).reshape(1, 1, 3)
    trilinear = rs.map_filter == "trilinear"
    if not trilinear and rs.map_format == "unorm8":  # k/255 values: no copy, no finiteness pass
        return Texture.of_unorm8_target(color, name=f"{name}_map")
    return Texture(color, mipmaps=trilinear, name=f"{name}_map")


def _shade_water(water: list[VisibleWater], maps: dict[str, PassResult], scene_color: np.ndarray, setup: FrameSetup,
                 main: PassResult, wanted=stage_table.WATER_STAGES, keep_scene: bool = True) -> WaterPixels:
    """The water shader (paper §2.3-§4) over the visible water, block by block, into full-frame
    stages; without water, the scene's colours and all-zero stages. The colour starts as the
    scene's, written over where the water is: into a copy when the ``scene`` stage is kept
    (``keep_scene``), else into ``scene_color`` itself, each mesh by ``shading.path.shade_water``:
    the kernel of ``shading.water_kernel`` (the same bits), or ``water.shade_water``, which also
    runs where the kernel meets a lookup coordinate that is not finite (``_visible_water`` made
    NumPy fragments ahead only for that path). Both read the setup's ``Water`` record."""
    n = scene_color.shape[0] * scene_color.shape[1]
    color = scene_color.reshape(-1, 3)
    out = WaterPixels(buffers.copy(color) if keep_scene else color, filled((n,), 0.0, np.float32),
                      {k: filled((n, stage_table.BY_NAME[k].depth), 0.0, np.float32) for k in wanted})
    if not water:
        return out
    scene = setup.scene
    refr, refl = (_map_texture(maps, name, scene.render) for name in ("refraction", "reflection"))
    for vw in water:
        main.shaded_by[vw.mesh.name] = shading_path.shade_water(
            vw.mesh, scene, main, vw.pixels, refl, refr, setup.time, out, setup.uniforms.water, via=setup.water_path,
            frag=vw.frag)
    return out


def _map_stages(name: str, result: PassResult | None, size: tuple[int, int]) -> dict[str, np.ndarray]:
    """A map and its depth; a map that was not rendered is its cleared target."""
    w, h = size
    if result is None:
        return {f"{name}_map": np.broadcast_to(np.asarray(CLEAR_COLOR, np.float32), (h, w, 3)).copy(),
                f"{name}_depth": np.ones((h, w), np.float32)}
    return {f"{name}_map": result.color, f"{name}_depth": result.vis.depth}


def check_stages(stages) -> tuple[str, ...]:
    """The stage names ``render(stages=...)`` asks for, in the table's order (``final`` always):
    ``"all"`` (every stage), None (``final`` only) or an iterable of names; ValueError naming
    an unknown one."""
    if isinstance(stages, str) and stages == "all":
        return stage_table.NAMES
    if stages is None:
        return ("final",)
    if isinstance(stages, str) or not hasattr(stages, "__iter__"):
        raise ValueError(f"stages must be 'all', None or an iterable of stage names, got {show_value(stages)}")
    names = list(stages)
    unknown = [n for n in names if not isinstance(n, str) or n not in stage_table.BY_NAME]
    if unknown:
        raise ValueError(f"stages: unknown stage {show_value(unknown[0])} (have {', '.join(stage_table.NAMES)})")
    return tuple(n for n in stage_table.NAMES if n in names or n == "final")


@dataclass
class _Maps:
    """What the maps step (paper §2.1, §2.2) drew: the maps by name, the scissor they were drawn
    in (None: whole), the map no water pixel weighs when one was left out (``weightless_map``'s
    ``(name, sure)``, None: none) and the skips of the step so far."""

    results: dict[str, PassResult]
    scissor: tuple[int, int, int, int] | None
    weightless: tuple[str, bool] | None
    skipped: list[str]


def _draw_maps(setup: FrameSetup, water: list[VisibleWater], wanted) -> _Maps:
    """Step 2: the maps, only where the visible water samples them when skipping, and not a map
    that no water pixel weighs (``water.weightless_map``) unless a kept stage reads it."""
    scene, rs = setup.scene, setup.scene.render
    weightless = weightless_map(scene.water) if rs.skip and water else None
    if weightless is not None and any(k in wanted for k in MAP_READERS[weightless[0]]):
        weightless = None
    if not water and rs.skip:
        return _Maps({}, None, weightless, list(skip_table.NO_WATER))
    scissor = None
    if rs.skip:
        per_mesh = [projective_uv_bounds(f.clip) for f in water]
        bounds = np.stack([np.min([b[0] for b in per_mesh], axis=0), np.max([b[1] for b in per_mesh], axis=0)])
        scissor = _map_scissor(bounds, scene.water.ripple_scale, setup.sizes.maps)
    names = tuple(n for n in ("refraction", "reflection") if weightless is None or n != weightless[0])
    return _Maps(_render_maps(setup, scissor, names), scissor, weightless, [])


def _water_shader(setup: FrameSetup, main: PassResult, water: list[VisibleWater], maps: _Maps, wanted,
                  ms: dict) -> tuple[np.ndarray, WaterPixels]:
    """Steps 3 and 4 (paper §2.3-§4): the main pass's materials (the water excluded), then the
    water shader over them; a map left out that a pixel weighs after all (or whose weight is NaN)
    is drawn and the water shaded again (the water overwrites its pixels, it never reads the
    scene colour under them). Records their times in ``ms``."""
    t0 = _time.perf_counter()
    scene_color = shade_pass(main, setup.plans["main"].meshes, setup)
    ms["main_shade"] = (_time.perf_counter() - t0) * 1e3
    t0 = _time.perf_counter()
    unsure = maps.weightless is not None and not maps.weightless[1]  # the fresnel stage tells
    water_stages = tuple(k for k in stage_table.WATER_STAGES if k in wanted or (unsure and k == "fresnel"))
    keep_scene = "scene" in wanted
    shaded = _shade_water(water, maps.results, scene_color, setup, main, water_stages, keep_scene=keep_scene)
    if unsure and np.any(shaded.stages["fresnel"]):
        maps.results.update(_render_maps(setup, maps.scissor, (maps.weightless[0],)))
        shaded = _shade_water(water, maps.results, scene_color, setup, main, water_stages, keep_scene=keep_scene)
        maps.weightless = None
    if maps.weightless is not None:
        maps.skipped.append(skip_table.weightless(f"{maps.weightless[0]}_map"))
    if "fresnel" not in wanted:
        shaded.stages.pop("fresnel", None)
    if "water_shader" not in maps.skipped:  # a skipped shader has no time: what ran was filling its zeros
        ms["water_shader"] = (_time.perf_counter() - t0) * 1e3
    ms.update({f"{name}_map": p.ms["total"] for name, p in maps.results.items()})
    return scene_color, shaded


def _frame_stages(setup: FrameSetup, main: PassResult, maps: _Maps, scene_color: np.ndarray, shaded: WaterPixels,
                  wanted, ms: dict) -> dict[str, np.ndarray]:
    """Step 5: the kept stages, in the table's order, ``final`` the shaded colour box-filtered
    to the output size and saturated (its time in ``ms["finish"]``)."""
    t0 = _time.perf_counter()
    sizes = setup.sizes
    w, h = sizes.main
    final = box_downsample(shaded.color.reshape(h, w, 3), setup.scene.render.supersample)
    final = saturate_in_place(final)  # in place: the shaded colour is no stage of its own
    ms["finish"] = (_time.perf_counter() - t0) * 1e3
    stages = {
        **_map_stages("refraction", maps.results.get("refraction"), sizes.maps),
        **_map_stages("reflection", maps.results.get("reflection"), sizes.maps),
        "scene": scene_color,
        "depth": main.vis.depth,
        "water_mask": shaded.mask.reshape(h, w),
        **{k: v.reshape(h, w) if v.shape[1] == 1 else v.reshape(h, w, -1) for k, v in shaded.stages.items()},
        "final": final,
    }
    assert tuple(k for k in stages if k in wanted) == wanted  # the table's order is the frame's
    return {k: stages[k] for k in wanted}


def _frame_stats(setup: FrameSetup, passes: dict[str, PassResult], maps: _Maps, shaded: WaterPixels, wanted,
                 ms: dict, total_ms: float) -> dict:
    """``Frame.stats``: the times per stage and per step, what was skipped, the passes' counts,
    the sizes, the scissor and the camera."""
    skipped = maps.skipped
    if maps.scissor is not None:
        skipped = skipped + [skip_table.scissored(f"{name}_map", maps.scissor) for name in maps.results]
    sizes = setup.sizes
    return {
        "ms": {**{k: ms.get(STAGE_STEPS[k], 0.0) for k in wanted}, "total": total_ms},  # per stage
        "ms_by_step": {**ms, "total": total_ms},  # per step (a pass, a shader): what each cost
        "skipped": skipped + [skip_table.culled(p.name, m) for p in passes.values() for m in p.skipped],
        "raster": {p.name: dataclasses.asdict(p.stats) for p in passes.values()},
        "water_pixels": int(shaded.mask.sum()),
        "size": sizes.output,
        "internal_size": sizes.main,
        "map_size": sizes.maps,
        "map_scissor": maps.scissor,  # None: the whole map
        "shaded_by": {p.name: dict(p.shaded_by) for p in passes.values()},  # RenderSettings.shading
        "camera": setup.camera_record(),  # on its path at this time, overrides applied
    }


def render(scene: Scene | FrameSetup | None = None, time: float = TIME_LEFT_OUT, *, stages="all", **overrides) -> Frame:
    """Render one frame of ``scene`` (the embedded default when None) at ``time`` seconds, or
    the frame of a ``FrameSetup`` (``frame_setup``), which has its own time and settings (then
    give neither).

    ``stages``: which of ``softpond.stages.STAGES`` the frame keeps (``check_stages``): "all"
    (the default), None (``final`` only) or names; the water shader then writes only those
    (a stage's bits never depend on which others were asked for).

    ``overrides``: fields of the scene's camera, light, water or render settings by name
    (``apply_overrides``), applied after the camera path places the camera (``frame_setup``,
    the preamble every entry point shares). The steps, in the order of the module docstring: main-pass
    visibility, the visible water, the two maps inside the water's scissor, the main pass's
    materials, the water shader, the stages.
    """
    t_start = _time.perf_counter()
    wanted = check_stages(stages)
    setup = setup_of(scene, time, overrides, stages=wanted != ("final",), caller="render")
    start_pool()  # numba's threads, with a bounded spin at the barriers (softpond.threads), once
    ms: dict[str, float] = {}
    # 1. Main-pass visibility: the scene, then the water (paper §2, last step).
    main = _rasterize(setup, "main")
    ms["main_raster"] = main.ms["raster"]
    water = _visible_water(main, setup)
    maps = _draw_maps(setup, water, wanted)  # 2. the maps
    scene_color, shaded = _water_shader(setup, main, water, maps, wanted, ms)  # 3. materials, 4. water
    stages = _frame_stages(setup, main, maps, scene_color, shaded, wanted, ms)  # 5. the stages
    passes = {"main": main, **maps.results}
    stats = _frame_stats(setup, passes, maps, shaded, wanted, ms, (_time.perf_counter() - t_start) * 1e3)
    return Frame(final=stages["final"], stages=stages, stats=stats, passes=passes)
