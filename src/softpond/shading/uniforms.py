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
    """The directional light (``[light]``) as the lit materials read it."""

    to_light: np.ndarray  # (3,) world, unit: -direction / |direction| in float64, rounded to float32
    ambient: np.ndarray  # (3,)
    diffuse: np.ndarray  # (3,)
    spec: np.ndarray  # (3,)


def light_uniforms(scene) -> Light:
    light = scene.light
    d = np.asarray(light.direction, dtype=np.float64)
    to_light = (-d / np.sqrt(d[0] * d[0] + d[1] * d[1] + d[2] * d[2])).astype(F32)
    return Light(to_light, _vec(light.ambient), _vec(light.diffuse), _vec(light.spec))


class Water(NamedTuple):
    """The water shader's uniforms at the frame's time (``water.shade_water``, steps 1-8)."""

    tex_scale: np.floating  # 1: the wave maps' tiling of the mesh uv
    wave_offset0: np.ndarray  # (2,) 1: frac(wave_velocity0 t)
    wave_offset1: np.ndarray  # (2,)
    wave_trilinear: bool  # 2: the wave maps' filter is trilinear (else bilinear)
    lod_bias: np.floating  # 2: added to the wave maps' LOD
    eye: np.ndarray  # (3,) world
    to_light: np.ndarray  # (3,) tangent space: normalize(to_tangent(-light.direction)), in the record's type
    spec_power: np.floating  # 3
    specular: np.ndarray  # (3,) 3: material spec * light spec
    ripple: np.ndarray  # (2,) 5: ripple_scale
    map_trilinear: bool  # 6: the maps' filter is trilinear (else bilinear)
    map_du: np.floating  # 6: d(uv)/dx = (map_du, 0), d(uv)/dy = (0, map_dv) of a trilinear map lookup
    map_dv: np.floating
    murk: np.floating  # 6: the refracted colour's blend towards the impurity colour (0: off)
    murk_color: np.ndarray  # (3,) murk * impurity_color
    refract_bias: np.floating  # 7
    refract_power: np.floating  # 7
    bias_map: bool  # 7: a bias map adds bias_map_scale * texel to refract_bias
    bias_map_scale: np.floating
    depth_falloff: np.floating  # 7: 0 off
    height: np.floating  # 7: the water plane's height (depth falloff)
    distance_falloff: np.floating  # 7: 0 off
    luna_demo: bool  # 8: the original demo's final colour (no ambient term, diffuse not scaled by s)
    diffuse: np.ndarray  # (3,) 8: the water material's
    ambient: np.ndarray  # (3,)
    light_diffuse: np.ndarray  # (3,)
    light_ambient: np.ndarray  # (3,)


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

    tile: np.float32  # the texture repeats per unit of mesh uv
    ambient_k: np.float32  # k_a: the light's ambient is scaled by it
    lod_bias: np.float32  # the render settings' LOD bias of its trilinear lookups
    edges: np.ndarray  # (k, 3) smoothstep (e0, width, step), rows MUD, GRASS, ROCK (height), SLOPE; column (0, 3)
    mud_tint: np.ndarray  # (3,) the terrain's underwater sand tint (column: ones)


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

    horizon: np.ndarray  # (3,)
    zenith: np.ndarray  # (3,)
    cloud_color: np.ndarray  # (3,)
    haze: np.ndarray  # (3,)
    cloud_scale: np.float32  # cloud-plane uv per unit of dir.xz / dir.y
    edges: np.ndarray  # (3, 3) smoothstep (e0, width, step), rows COVER (clouds), FADE (their fade-in above the horizon), HAZE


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
