"""Named uniforms: the constants each shader reads, one record per shader, built once per frame.

A GPU shader reads its constants from a uniform block with named fields (the WGSL port's
``struct Water { ... }``); softpond's shaders do the same. ``frame_uniforms(scene, time, size)``
builds, from the scene, one record per shader (its one caller is the frame setup,
``framesetup.frame_setup``, whose records every shader, the kit and the probe read):

- ``light`` (``Light``): the directional light as the lit materials read it;
- ``water`` (``Water``): everything the water shader reads that is not a texture or a fragment;
- ``terrain``, ``column``, ``textured`` (``Surface``): the lit materials' tile, ambient factor
  and, for the terrain, its layer edges and mud tint;
- ``sky`` (``Sky``): the sky's colours, cloud scale and edges.

Each record is a flat ``NamedTuple`` of NumPy scalars and arrays: the NumPy reference shaders
read its fields by name, the compiled kernels get the same record as an argument (numba takes
a flat namedtuple of scalars and arrays, and compiles one specialization per record type), the
port kit writes it (``softpond export``, manifest ``uniforms``), and the physical reference
blends with the water's. Every value is computed here, once, with the expressions the shaders
used to restate: the bits of every stage are those of the literal expressions.

Float32 throughout, except the water record of a ``precision = "float64"`` frame (the NumPy
shader's accuracy reference), whose values are computed in float64.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

F32 = np.float32


def _vec(c, dtype=F32) -> np.ndarray:
    """A constant colour or vector as a (3,) array (one number: three times), each value as
    float64 rounded once to ``dtype`` (a record is built every frame: no broadcast for a vector)."""
    a = np.array(c, dtype=np.float64)
    return (a if a.shape == (3,) else np.broadcast_to(a, (3,))).astype(dtype)  # a contiguous copy


def edge(e0, e1) -> tuple:
    """A smoothstep's constants ``(e0, e1 - e0, step)`` as float32, with the shaders' own
    expressions (``F32(e0)``, ``F32(e1 - e0)`` in the edges' own types); ``step`` where float32
    cannot tell the edges apart (then the width is 1, unused)."""
    width = F32(e1 - e0)
    return F32(e0), width if width != 0 else F32(1.0), F32(width == 0)


# The rows of a record's ``edges``, in the order of ``materials.terrain_edges`` / ``sky_edges``.
MUD, GRASS, ROCK, SLOPE = range(4)
COVER, FADE, HAZE = range(3)


def _edges(*pairs) -> np.ndarray:
    return np.array([edge(e0, e1) for e0, e1 in pairs], dtype=F32).reshape(len(pairs), 3)


class Light(NamedTuple):
    """The directional light (``[light]``) as the lit materials read it.

    The comment of each field of these records is its definition in the port specification
    (spec.md, "Uniform records", generated from them by ``scripts/spec_fingerprints.py``): its
    shape, space or units, and the formula from scene keys, in the spec's notation."""

    to_light: np.ndarray  # (3,), world space, unit length: `−light.direction / length(light.direction)` computed in
    # float64 and rounded to float32 once (the lit materials' `to_light`, Lighting)
    ambient: np.ndarray  # (3,), linear RGB: `light.ambient` (the lit materials scale it by `k_a`)
    diffuse: np.ndarray  # (3,), linear RGB: `light.diffuse`
    spec: np.ndarray  # (3,), linear RGB: `light.spec` (no material shader reads it; the water's is in `water.specular`)


def light_uniforms(scene) -> Light:
    light = scene.light
    d = np.asarray(light.direction, dtype=np.float64)
    to_light = (-d / np.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])).astype(F32)
    return Light(to_light, _vec(light.ambient), _vec(light.diffuse), _vec(light.spec))


class Water(NamedTuple):
    """The water shader's uniforms at the frame's time (``water.shade_water``, steps 1-8).

    Every number in the record's type: float32, or float64 for ``precision = "float64"``; a
    scene key is rounded to it once before any arithmetic here."""

    tex_scale: np.floating  # scalar, wave-map repeats per unit of the mesh uv: `water.tex_scale` (step 2: the
    # wave maps' uv and its derivatives are the mesh uv times it)
    wave_offset0: np.ndarray  # (2,), wave-map uv: `frac(water.wave_velocity0 · time)` per axis, in float64, then
    # rounded (step 1)
    wave_offset1: np.ndarray  # (2,), wave-map uv: `frac(water.wave_velocity1 · time)` per axis, as `wave_offset0`
    wave_trilinear: bool  # `render.wave_filter == "trilinear"` (step 2); `nearest` and `bilinear` are told apart
    # by `textures.wave_map0.sampler.filter` only
    lod_bias: np.floating  # scalar, mip levels: `render.lod_bias`, added to λ of the wave maps' trilinear
    # lookups (Samplers)
    eye: np.ndarray  # (3,), world space: `camera.eye` at the frame's time (on the camera path, if any)
    to_light: np.ndarray  # (3,), tangent space, unit length: `normalize30(tangent(−light.direction))` in the
    # record's type (`light.direction` rounded first; not `light.to_light`, which is world space and
    # normalized in float64): step 2's `L`
    spec_power: np.floating  # scalar: `water.material.spec_power`, the Phong exponent (step 3)
    specular: np.ndarray  # (3,), linear RGB: `water.material.spec · light.spec` per channel, one product of the
    # two rounded colours (step 3: the stage `specular` is `t · specular`)
    ripple: np.ndarray  # (2,), map uv per unit of normal component: `water.ripple_scale` (step 5:
    # `perturb = (normal.x · ripple.x, (normal.z · ripple.y) · vmod)`)
    map_trilinear: bool  # `render.map_filter == "trilinear"` (step 6); the maps' `nearest` and `bilinear` are
    # told apart by `map_samplers.<map>.filter` only
    map_du: np.floating  # scalar, map uv per pixel: `1 / W` (in float64, then rounded), `W` the main pass's
    # target width (output width · `render.supersample`); a trilinear map lookup's `d(uv)/dx = (map_du, 0)`
    map_dv: np.floating  # scalar, map uv per pixel: `1 / H`, `H` the main pass's target height;
    # `d(uv)/dy = (0, map_dv)`
    murk: np.floating  # scalar in [0, 1]: `water.murk`, the refracted colour's blend towards the impurity
    # colour (step 6; 0: no blend)
    murk_color: np.ndarray  # (3,), linear RGB: `murk · water.impurity_color` per channel, one product of the
    # rounded values (step 6: `refract = (1 − murk) · refract + murk_color`)
    refract_bias: np.floating  # scalar: `water.refract_bias` (step 7)
    refract_power: np.floating  # scalar: `water.refract_power` (step 7)
    bias_map: bool  # the scene has a bias map, `water.bias_map` (the kit's texture `bias_map`; step 7)
    bias_map_scale: np.floating  # scalar: `water.bias_map_scale`, the bias map texel's weight in the bias (step 7)
    depth_falloff: np.floating  # scalar, per world unit of depth: `water.depth_falloff` (step 7; 0: off, and off
    # whatever its value when the kit has no `terrain_height`)
    height: np.floating  # scalar, world y: `water.height`, the water plane's height (step 7, depth fall-off)
    distance_falloff: np.floating  # scalar, per world unit of distance: `water.distance_falloff` (step 7; 0: off)
    luna_demo: bool  # `water.profile == "luna-demo"`: step 8's original-demo colour (no ambient term, the
    # diffuse term not scaled by `s`)
    diffuse: np.ndarray  # (3,), linear RGB: `water.material.diffuse` (step 8, `mtrl.diffuse`)
    ambient: np.ndarray  # (3,), linear RGB: `water.material.ambient` (step 8, `mtrl.ambient`)
    light_diffuse: np.ndarray  # (3,), linear RGB: `light.diffuse` (step 8)
    light_ambient: np.ndarray  # (3,), linear RGB: `light.ambient` (step 8)


def water_uniforms(scene, time: float, size, dtype=F32) -> Water:
    """The water's record at ``time`` for a main pass of ``size`` (W, H), in ``dtype``."""
    from .water import _normalize, to_tangent, wave_offsets

    F = np.dtype(dtype).type
    w, rs, light, mtrl = scene.water, scene.render, scene.light, scene.water.material
    off0, off1 = (o.astype(F) for o in wave_offsets(w.wave_velocity0, w.wave_velocity1, time))
    to_light = np.ascontiguousarray(_normalize(to_tangent(-np.asarray(light.direction, dtype=F).reshape(3, 1)))[:, 0])
    murk = F(w.murk)
    out_w, out_h = size
    return Water(
        tex_scale=F(w.tex_scale), wave_offset0=off0, wave_offset1=off1,
        wave_trilinear=rs.wave_filter == "trilinear", lod_bias=F(rs.lod_bias),
        eye=_vec(scene.camera.eye, F), to_light=to_light, spec_power=F(mtrl.spec_power),
        specular=_vec(mtrl.spec, F) * _vec(light.spec, F), ripple=np.asarray(w.ripple_scale, dtype=F),
        map_trilinear=rs.map_filter == "trilinear", map_du=F(1.0 / out_w), map_dv=F(1.0 / out_h),
        murk=murk, murk_color=murk * _vec(w.impurity_color, F),
        refract_bias=F(w.refract_bias), refract_power=F(w.refract_power),
        bias_map=w.bias_map is not None, bias_map_scale=F(w.bias_map_scale),
        depth_falloff=F(w.depth_falloff), height=F(w.height), distance_falloff=F(w.distance_falloff),
        luna_demo=w.profile == "luna-demo", diffuse=_vec(mtrl.diffuse, F), ambient=_vec(mtrl.ambient, F),
        light_diffuse=_vec(light.diffuse, F), light_ambient=_vec(light.ambient, F),
    )


class Surface(NamedTuple):
    """A lit material's uniforms (terrain, column, textured: ``materials._lit`` and the layers)."""

    tile: np.float32  # scalar, texture repeats per unit of the mesh uv: `TERRAIN_TILE`, `COLUMN_TILE` or
    # `TEXTURED_TILE` (the texture's uv and its derivatives are the mesh uv times it)
    ambient_k: np.float32  # scalar: `k_a` of the lighting, `TERRAIN_AMBIENT`, `COLUMN_AMBIENT` or
    # `TEXTURED_AMBIENT`
    lod_bias: np.float32  # scalar, mip levels: `render.lod_bias`, added to λ of the material's trilinear lookups
    edges: np.ndarray  # (k, 3): one row `(e0, width, step)` per smoothstep of the shader, `e0` its first edge,
    # `width = e1 − e0` in float32 (1 where that is 0), `step` 1 where it is 0 (then the smoothstep is
    # `x >= e0 ? 1 : 0`), else 0 (Notation); the terrain's 4 rows in the order mud, grass, rock by height,
    # rock by slope (its shader's edges, `w` = `water.height` in float32), the column's and the textured
    # material's none: shape (0, 3)
    mud_tint: np.ndarray  # (3,), linear RGB: the terrain's `MUD_TINT`; ones for the column and textured
    # material (unused)


def surface_uniforms(scene, material: str) -> Surface:
    from . import materials as m

    bias = F32(scene.render.lod_bias)
    if material == "terrain":
        edges = _edges(*m.terrain_edges(F32(scene.water.height)))
        return Surface(m.TERRAIN_TILE, m.TERRAIN_AMBIENT, bias, edges, _vec(m.MUD_TINT))
    tile, k_a = (m.COLUMN_TILE, m.COLUMN_AMBIENT) if material == "column" else (m.TEXTURED_TILE, m.TEXTURED_AMBIENT)
    return Surface(tile, k_a, bias, np.zeros((0, 3), F32), np.ones(3, F32))


class Sky(NamedTuple):
    """The sky's uniforms (``materials._sky``; ``[sky]`` over ``scene.materialmaps.SKY_DEFAULTS``)."""

    horizon: np.ndarray  # (3,), linear RGB: `sky.horizon` (default `SKY_DEFAULTS.horizon`)
    zenith: np.ndarray  # (3,), linear RGB: `sky.zenith` (default `SKY_DEFAULTS.zenith`)
    cloud_color: np.ndarray  # (3,), linear RGB: `sky.cloud_color` (default `SKY_DEFAULTS.cloud_color`)
    haze: np.ndarray  # (3,), linear RGB: `sky.haze` (default `SKY_DEFAULTS.haze`)
    cloud_scale: np.float32  # scalar, cloud-plane uv per unit of `d.xz / d.y`: `sky.cloud_scale` (default
    # `SKY_DEFAULTS.cloud_scale`)
    edges: np.ndarray  # (3, 3): rows `(e0, width, step)` as a surface's `edges`, in the order cloud cover
    # (`sky.cloud_cover`), the clouds' fade-in above the horizon, the haze below it (the sky shader's edges)


def sky_uniforms(scene) -> Sky:
    from ..scene.materialmaps import SKY_DEFAULTS
    from . import materials as m

    p = {**SKY_DEFAULTS, **scene.sky}
    return Sky(_vec(p["horizon"]), _vec(p["zenith"]), _vec(p["cloud_color"]), _vec(p["haze"]),
               F32(p["cloud_scale"]), _edges(*m.sky_edges(p["cloud_cover"])))


class FrameUniforms(NamedTuple):
    """Every shader's record of one frame (``frame_uniforms``)."""

    light: Light
    water: Water
    terrain: Surface
    column: Surface
    textured: Surface
    sky: Sky

    def of(self, material: str):
        """The record of a material's shader."""
        return getattr(self, material)


def frame_uniforms(scene, time: float, size, like: FrameUniforms | None = None) -> FrameUniforms:
    """Every shader's record for the frame of ``scene`` at ``time``, main pass ``size`` (W, H).

    ``like``: the records of another frame of the same scene (the same settings, whatever the
    camera and time: ``framesetup`` keeps them per scene); its records that only the settings
    make (light, surfaces, sky) are reused, the water's, which moves with the time and the eye,
    is built anew."""
    dtype = np.float64 if scene.render.precision == "float64" else F32
    water = water_uniforms(scene, time, size, dtype)
    if like is not None:
        return like._replace(water=water)
    return FrameUniforms(light_uniforms(scene), water, surface_uniforms(scene, "terrain"),
                         surface_uniforms(scene, "column"), surface_uniforms(scene, "textured"), sky_uniforms(scene))


def as_plain(record) -> dict:
    """A record as JSON-ready data (the kit's manifest): exact numbers, booleans, nested records."""
    out = {}
    for name, v in record._asdict().items():
        if hasattr(v, "_asdict"):
            out[name] = as_plain(v)
        elif isinstance(v, (bool, np.bool_)):
            out[name] = bool(v)
        else:
            a = np.asarray(v, dtype=np.float64)
            out[name] = float(a) if a.ndim == 0 else a.tolist()
    return out
