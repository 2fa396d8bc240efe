"""``render_physical``: the Pond Water frame with its water ray traced (docs/physics.md).

The technique (``softpond.render``) renders the frame; then, for every water pixel of its main
pass, the same surface point (the fragment's interpolated position) and the same perturbed
normal (its ``wave_normal`` stage, brought from tangent to world space) start two rays: the
mirror reflection and the Snell refraction (index of refraction ``ior``), weighted by the exact
unpolarized Fresnel reflectance R. Each ray's closest hit in a BVH of the scene's triangles
(terrain, columns, sky dome) is shaded with the material shaders of the passes
(``shading.materials.shade``) on a ``passes.Fragments`` built from the hit triangle's
barycentrics, with texture derivatives from ray differentials. The water colour is then the
water shader's own step 8 (``water.water_color``, and its murk blend ``water.murk_blend`` for
the traced refraction) with the traced colours and ``1 - R`` in place of the maps and the
refraction weight, so the only differences from the technique are the three approximations the
study separates (``components``): with none, the physical frame is the technique's bit for bit.

A camera below the water plane: the technique culls the water's back face; the physical
frame draws it (the water mesh two-sided) and looks up through it from index ``ior`` into air,
with total internal reflection beyond the critical angle.

Bit-reproducible: the rays in float64 without fastmath, per pixel (``physical.trace``); the
shading in the float32 NumPy of the passes.
"""

from __future__ import annotations

import dataclasses
import math
import time as _time
from dataclasses import dataclass, field

import numpy as np

from ..framesetup import TIME_LEFT_OUT, FrameSetup, frame_setup, setup_of
from ..passes import CLEAR_COLOR, Fragments, attribute_table, camera_matrices, fragments
from ..pipeline import box_downsample, render
from ..scene.model import Scene
from ..shading import materials
from ..shading.formulas import saturate
from ..shading.water import light_term, murk_blend, water_color
from . import bvh as bvh_mod
from .optics import WATER_IOR
from .trace import trace_water

F32 = np.float32
COMPONENTS = ("reflect", "refract", "fresnel")
# name, channels, meaning (docs/physics.md, "The physical frame")
STAGES = (
    ("physical_reflect", 3, "the colour the reflected ray hits (sky, terrain, columns)"),
    ("physical_refract", 3, "the colour the Snell-refracted ray hits, after the murk blend"),
    ("physical_fresnel", 1, "the refraction weight 1 - R, R the exact dielectric Fresnel reflectance"),
    ("physical_final", 3, "the frame with the physical water (the components chosen), saturated"),
    ("error_reflect", 1, "max over channels |physical_reflect - reflect_color| on the water"),
    ("error_refract", 1, "max over channels |physical_refract - refract_color| on the water"),
    ("error_fresnel", 1, "|physical_fresnel - fresnel| on the water"),
    ("error_final", 1, "max over channels |physical_final - final|"),
)
STAGE_NAMES = tuple(s[0] for s in STAGES)


@dataclass
class PhysicalFrame:
    """What ``render_physical`` returns: the frame with its water ray traced, beside the
    technique's frame of the same scene, time and settings.

    ``frame[name]`` is ``frame.stages[name]``. ``stats["physical"]`` holds the options used
    (``ior``, ``components``, ``normal_scale``), ``camera_below_water``, ``water_pixels``,
    ``total_internal_reflection`` (refracted rays that do not exist), ``flat_normal_used``
    (pixels whose normal faced away from the eye, traced with the plane's), ``missed`` (reflected,
    refracted rays that hit nothing and see the sky), the BVH's size and the times in ms.

    ``rays``: one row per water pixel P of the main pass (float64 unless said), the two
    secondary rays in the order (reflected, refracted) along the second axis:

    - ``pixels`` (P,) int64: the pixel's flat index in the main pass, ``y * width + x`` (the
      main pass is ``supersample`` times the output size per axis);
    - ``points`` (P, 3): the water surface point the rays start from (world space);
    - ``normals`` (P, 3): the world normal they were bent by, up (+y), ``normal_scale``
      applied, before normalization (from below the water the kernel turns it down);
    - ``dirs`` (P, 2, 3): the unit directions, zero where there is no ray;
    - ``hit`` (P, 2) int64: the hit triangle's index in the BVH, -1 where the ray left the
      scene (it sees the sky, or the clear colour), -2 where there is no ray (total internal
      reflection);
    - ``t`` (P, 2): the distance to the hit along the unit direction; ``bary`` (P, 2, 2): the
      hit's barycentrics b1, b2 on its triangle;
    - ``reflectance`` (P,): the exact Fresnel reflectance R (1 on total internal reflection);
      the ``physical_fresnel`` stage is 1 - R.
    """

    final: np.ndarray  # (H, W, 3) float32: the physical_final stage, the frame with the physical water
    stages: dict[str, np.ndarray]  # the technique's stages (softpond.stages order), then STAGE_NAMES
    stats: dict = field(default_factory=dict)  # the technique's stats, with a "physical" entry
    technique: object = None  # the technique's softpond.Frame of the same scene and settings
    rays: dict = field(default_factory=dict)  # per water pixel: see the class docstring
    passes: dict = field(default_factory=dict)  # the pass records the rays came from (two-sided water below it)

    def __getitem__(self, name: str) -> np.ndarray:
        return self.stages[name]


def _check_ior(ior) -> float:
    ok = isinstance(ior, (int, float, np.integer, np.floating)) and not isinstance(ior, (bool, np.bool_))
    v = float(ior) if ok else math.nan
    if not (math.isfinite(v) and 1.0 <= v <= 4.0):
        raise ValueError(f"ior must be a number in [1, 4] (water 1.333), got {ior!r}")
    return v


def _check_components(components) -> tuple[str, ...]:
    if isinstance(components, str):
        components = (components,)
    try:
        comps = tuple(components)
    except TypeError:
        raise ValueError(f"components must be a subset of {list(COMPONENTS)}, got {components!r}") from None
    bad = [c for c in comps if c not in COMPONENTS]
    if bad:
        raise ValueError(f"components: unknown component {bad[0]!r} (have {', '.join(COMPONENTS)})")
    return tuple(c for c in COMPONENTS if c in comps)


def _check_normal_scale(s) -> float | None:
    if s is None:
        return None
    ok = isinstance(s, (int, float, np.integer, np.floating)) and not isinstance(s, (bool, np.bool_))
    v = float(s) if ok else math.nan
    if not (math.isfinite(v) and 0.0 <= v <= 100.0):
        raise ValueError(f"normal_scale must be None or a number in [0, 100], got {s!r}")
    return v


def physical_options(ior=WATER_IOR, components=COMPONENTS, normal_scale=None) -> dict:
    """``render_physical``'s own keywords checked and normalized (``ior`` a float in [1, 4],
    ``components`` a tuple in ``COMPONENTS``' order, ``normal_scale`` None or a float in
    [0, 100]): ValueError naming the argument. ``softpond render --physical`` checks its
    ``--ior``, ``--physical-components`` and ``--normal-scale``/``--flat`` with it before any work."""
    return {"ior": _check_ior(ior), "components": _check_components(components),
            "normal_scale": _check_normal_scale(normal_scale)}


def _interp(table: np.ndarray, tri: np.ndarray, b1: np.ndarray, b2: np.ndarray) -> np.ndarray:
    """(S, K) float64 attributes at barycentrics, as (b0 f0 + b1 f1) + b2 f2."""
    t = table.astype(np.float64)
    b0 = (1.0 - b1) - b2
    return (b0[:, None] * t[tri[:, 0]] + b1[:, None] * t[tri[:, 1]]) + b2[:, None] * t[tri[:, 2]]


def _shade_rays(scene: Scene, meshes, offsets, tree, hit, tb, dirs, diff_b, diff_ok, size, uniforms) -> np.ndarray:
    """(P, 3) float32: each ray's hit shaded by its mesh's material shader; a ray that leaves
    the scene sees the sky in its direction (or the clear colour without a sky); no ray (total
    internal reflection) black."""
    p = hit.shape[0]
    color = np.zeros((p, 3), F32)
    gid = np.where(hit >= 0, tree.tri_id[np.maximum(hit, 0)], -1)
    for mesh in meshes:
        off, n_t = offsets[mesh.name], mesh.indices.shape[0]
        sel = np.nonzero((gid >= off) & (gid < off + n_t))[0]
        if sel.size == 0:
            continue
        tri = mesh.indices[gid[sel] - off].astype(np.int64)
        table, widths = attribute_table(mesh)
        vals = _interp(table, tri, tb[sel, 1], tb[sel, 2]).astype(F32)
        attributes, dx, dy, col = {}, {}, {}, 3
        for name, width in zip(mesh.attributes, widths[1:]):
            attributes[name] = vals[:, col:col + width]
            if width == 2:  # ray differentials: the attribute at the half-pixel offsets
                at = [_interp(table[:, col:col + 2], tri, diff_b[sel, k, 0], diff_b[sel, k, 1]) for k in range(4)]
                okx = (diff_ok[sel, 0] & diff_ok[sel, 1])[:, None]
                oky = (diff_ok[sel, 2] & diff_ok[sel, 3])[:, None]
                dx[name] = np.where(okx, at[0] - at[1], 0.0).astype(F32)
                dy[name] = np.where(oky, at[2] - at[3], 0.0).astype(F32)
            col += width
        frag = Fragments(sel, vals[:, 0:3], attributes, dx, dy, size)
        color[sel] = materials.shade(mesh.material, frag, scene, mesh.texture, uniforms)
    miss = np.nonzero(hit == -1)[0]
    if miss.size:
        if any(m.material == "sky" for m in meshes):
            d = dirs[miss].astype(F32)
            frag = Fragments(miss, d, {"direction": d}, {}, {}, size)
            color[miss] = materials.shade("sky", frag, scene, None, uniforms)
        else:
            color[miss] = np.asarray(CLEAR_COLOR, F32)
    return color


def _two_sided_water(scene: Scene) -> Scene:
    meshes = [dataclasses.replace(m, cull="none") if m.material == "water" else m for m in scene.meshes]
    return dataclasses.replace(scene, meshes=meshes)


def render_physical(scene: Scene | FrameSetup | None = None, time: float = TIME_LEFT_OUT, *, ior: float = WATER_IOR,
                    components=COMPONENTS, normal_scale: float | None = None, **overrides) -> PhysicalFrame:
    """The frame of ``softpond.render(scene, time, **overrides)`` with its water ray traced
    (``scene`` a ``FrameSetup`` too, as ``render`` takes).

    ``ior``: the water's index of refraction (air is 1). ``components``: which of the
    technique's approximations are replaced by physics in ``physical_final`` (all by default;
    the study switches one at a time): ``"reflect"`` the reflection map lookup by the traced
    reflected ray, ``"refract"`` the offset refraction map lookup by the Snell ray,
    ``"fresnel"`` ``bias + cos^power`` by ``1 - R``. The physical_reflect/refract/fresnel
    stages are always the physical ones. ``normal_scale``: None (the technique's normal as it
    is) or s, the normal's horizontal part scaled by s and renormalized (0: the flat water
    plane's normal, whatever the ripple). ``softpond render --physical`` sets the three with
    ``--ior``, ``--physical-components`` and ``--normal-scale`` (``--flat``: 0).

    Radiance, as the technique's: the colour a ray brings back is the hit's shaded colour,
    weighted by R or 1 - R and nothing else: no 1/n² for radiance crossing the surface
    (docs/physics.md, "Radiance convention", says how to compare with a renderer that has it).
    Bad options: ValueError naming the argument (``physical_options``), before any work.
    """
    t_start = _time.perf_counter()
    opts = physical_options(ior, components, normal_scale)
    ior, comps, nscale = opts["ior"], opts["components"], opts["normal_scale"]
    # render()'s own preamble: the rays start from the camera render() draws from
    setup = setup_of(scene, time, overrides, stages=True, caller="render_physical")
    scene, time = setup.scene, setup.time
    frame = render(setup)
    below = scene.camera.eye[1] < scene.water.height
    wsetup = frame_setup(_two_sided_water(scene), time, stages=True) if below else setup
    wframe = render(wsetup) if below else frame
    t_rays = _time.perf_counter()
    pixels, points, normal_t, n_world = _water_surface(wframe, wsetup.scene, nscale)
    traced = _trace(scene, wsetup.scene, wframe.passes["main"], points, n_world, ior, below)
    ms_trace = (_time.perf_counter() - t_rays) * 1e3
    t_shade = _time.perf_counter()
    # float32, as the blends below: the water record of the same frame in float32 (the frame's may be float64)
    u = setup.uniforms.water if scene.render.precision == "float32" else frame_setup(
        scene, time, precision="float32").uniforms.water
    phys = _shade_traced(wsetup, wframe.passes["main"], traced, u)
    final = _physical_final(scene, frame, wframe, pixels, normal_t, phys, comps, below, u)
    stages = _physical_stages(frame, wframe.passes["main"], pixels, phys, final, below)
    ms = (_time.perf_counter() - t_shade) * 1e3
    hit, tree = traced["hit"], traced["tree"]
    stats = dict(frame.stats)
    stats["physical"] = {
        "ior": ior, "components": list(comps), "normal_scale": nscale, "camera_below_water": below,
        "water_pixels": int(pixels.shape[0]), "total_internal_reflection": int(np.count_nonzero(hit[:, 1] == -2)),
        "flat_normal_used": int(np.count_nonzero(traced["flags"])),
        "missed": [int(np.count_nonzero(hit[:, j] == -1)) for j in range(2)],
        "bvh_nodes": int(tree.lo.shape[0]), "triangles": int(tree.tris.shape[0]),
        "ms": {"trace": ms_trace, "shade": ms, "total": (_time.perf_counter() - t_start) * 1e3},
    }
    tb = traced["tb"]
    rays = {"pixels": pixels, "points": points, "normals": n_world, "hit": hit, "t": tb[:, :, 0],
            "bary": tb[:, :, 1:], "dirs": traced["dirs"], "reflectance": traced["refl"]}
    return PhysicalFrame(final, stages, stats, frame, rays, wframe.passes)


def _water_surface(wframe, wscene: Scene, nscale):
    """The water's pixels of the main pass, their world points, the technique's tangent-space
    normal there and the same normal in world space (its horizontal part scaled by ``nscale``
    where given), the rays' starting points and surface normals."""
    main = wframe.passes["main"]
    pixels, points = [], []
    for mesh in wscene.meshes:
        if mesh.material == "water" and mesh.name in main.clip:
            frag = fragments(main, mesh, derivatives=wscene.render.derivatives)
            pixels.append(frag.pixels)
            points.append(frag.position)
    pixels = np.concatenate(pixels) if pixels else np.zeros(0, np.int64)
    points = np.concatenate(points).astype(np.float64) if len(pixels) else np.zeros((0, 3))
    normal_t = np.ascontiguousarray(wframe.stages["wave_normal"].reshape(-1, 3)[pixels])
    n_world = np.stack([normal_t[:, 0], normal_t[:, 2], -normal_t[:, 1]], axis=1).astype(np.float64)
    if nscale is not None:
        n_world[:, 0] *= nscale
        n_world[:, 2] *= nscale
    return pixels, points, normal_t, n_world


def _trace(scene: Scene, wscene: Scene, main, points, n_world, ior: float, below: bool) -> dict:
    """Every water pixel's two rays, reflected and refracted by Snell's law (``trace_water``)
    through the scene's other meshes (a BVH): each ray's hit (-1 missed, -2 total internal
    reflection), its distance and barycentrics, direction, the pixel's reflectance R, and the
    ray differentials of its screen neighbours; with the BVH and the meshes it holds."""
    mw, mh = main.vis.width, main.vis.height
    view, proj = camera_matrices(scene, (mw, mh))
    eye = np.asarray(scene.camera.eye, np.float64)
    fwd, right, up = view[:3, 2].copy(), view[:3, 0].copy(), view[:3, 1].copy()
    rel = points - eye
    depth = (rel[:, 0] * fwd[0] + rel[:, 1] * fwd[1]) + rel[:, 2] * fwd[2]
    centre = rel / np.where(depth > 0.0, depth, 1.0)[:, None]
    step_x = right * ((2.0 / mw) / proj[0, 0])
    step_y = up * (-(2.0 / mh) / proj[1, 1])
    n1, n2 = (ior, 1.0) if below else (1.0, ior)
    side = -1.0 if below else 1.0
    others = [m for m in wscene.meshes if m.material != "water"]
    tree = bvh_mod.build(others, main.offsets)
    p = points.shape[0]
    out = dict(hit=np.empty((p, 2), np.int64), tb=np.empty((p, 2, 3)), dirs=np.empty((p, 2, 3)), refl=np.empty(p),
               flags=np.empty(p, np.int64), diff_b=np.empty((p, 2, 4, 2)), diff_ok=np.empty((p, 2, 4), np.bool_))
    if p:
        trace_water((np.ascontiguousarray(points), eye, np.ascontiguousarray(centre), step_x, step_y,
                     np.ascontiguousarray(n_world)), (n1, n2, float(scene.water.height), side), tree.arrays(),
                    tuple(out[k] for k in ("hit", "tb", "dirs", "refl", "flags", "diff_b", "diff_ok")))
    return dict(out, tree=tree, others=others)


def _shade_traced(wsetup, main, traced: dict, u) -> dict:
    """The colours the two rays bring back (each hit shaded by the technique's own records, the
    murk blend on the refraction) and the physical refraction weight 1 - R, per water pixel."""
    size = (main.vis.width, main.vis.height)
    t = traced
    cols = [_shade_rays(wsetup.scene, t["others"], main.offsets, t["tree"], t["hit"][:, j], t["tb"][:, j],
                        t["dirs"][:, j], t["diff_b"][:, j], t["diff_ok"][:, j], size, wsetup.uniforms)
            for j in range(2)]  # the technique's records
    reflect, refract = cols
    return dict(reflect=reflect, refract=np.ascontiguousarray(murk_blend(refract.T, u).T),
                fresnel=(1.0 - t["refl"]).astype(F32))


def _physical_final(scene: Scene, frame, wframe, pixels, normal_t, phys: dict, comps, below: bool, u):
    """``physical_final``: step 8 of the water shader itself (``water.water_color``) on the
    physical components chosen (the technique's stage for the others; none under the water),
    over the scene's colour, box-filtered and saturated as the frame's final."""
    main = wframe.passes["main"]
    mw, mh = main.vis.width, main.vis.height
    n_all, p = mw * mh, pixels.shape[0]

    def at(name, k):
        return frame.stages[name].reshape(n_all, k)[pixels] if not below else np.zeros((p, k), F32)

    reflect_col = phys["reflect"] if "reflect" in comps else at("reflect_color", 3)
    refract_col = phys["refract"] if "refract" in comps else at("refract_color", 3)
    wt = phys["fresnel"] if "fresnel" in comps else at("fresnel", 1)[:, 0]
    specular = wframe.stages["specular"].reshape(n_all, 3)[pixels]
    # channels first, as water_color works
    water_col = water_color(reflect_col.T, refract_col.T, wt, light_term(normal_t.T, u), specular.T, u).T
    color = wframe.stages["scene"].reshape(n_all, 3).copy()
    color[pixels] = water_col
    return saturate(box_downsample(color.reshape(mh, mw, 3), scene.render.supersample)).astype(F32)


def _physical_stages(frame, main, pixels, phys: dict, final, below: bool) -> dict:
    """The technique's stages with the physical ones beside them and their differences."""
    mw, mh = main.vis.width, main.vis.height
    n_all, p = mw * mh, pixels.shape[0]
    tech = frame.stages

    def full(rows, k):
        out = np.zeros((n_all, k), F32)
        out[pixels] = rows.reshape(p, k)
        return out.reshape(mh, mw, k) if k > 1 else out.reshape(mh, mw)

    stages = dict(tech)
    stages["physical_reflect"] = full(phys["reflect"], 3)
    stages["physical_refract"] = full(phys["refract"], 3)
    stages["physical_fresnel"] = full(phys["fresnel"], 1)
    stages["physical_final"] = final
    stages["error_reflect"] = np.abs(stages["physical_reflect"] - tech["reflect_color"]).max(axis=2)
    stages["error_refract"] = np.abs(stages["physical_refract"] - tech["refract_color"]).max(axis=2)
    err_f = np.abs(stages["physical_fresnel"] - tech["fresnel"])
    if not below:
        err_f[tech["water_mask"] == 0] = 0.0
    stages["error_fresnel"] = err_f.astype(F32)
    stages["error_final"] = np.abs(final - tech["final"]).max(axis=2)
    return stages
