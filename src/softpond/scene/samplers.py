"""The sampler of every texture use in a frame: one table, read by the shaders and the port kit.

A texture is sampled the same way wherever it is used, and a port must set its samplers to the
same state; so the state lives here once, derived from the render settings (``wave_filter``,
``wave_address``, ``wave_border_color``, ``map_filter``, ``lod_bias``) and the demo's choices
(docs/reference.md, "The original demo": the maps clamp, the wave maps wrap):

| use | filter | address | LOD bias |
| --- | --- | --- | --- |
| sand, grass, rock (terrain), stone (columns) | trilinear | wrap | ``lod_bias`` |
| textured (every mesh texture of the ``textured`` material) | ``[[mesh]] filter`` (trilinear) | ``[[mesh]] address`` (wrap) | ``lod_bias`` |
| clouds (sky) | bilinear, level 0 | wrap | - |
| wave_map0, wave_map1 (paper §3) | ``wave_filter`` | ``wave_address`` (wrap by default; border: ``wave_border_color``) | ``lod_bias`` |
| bias_map | bilinear, level 0 | clamp | - |
| refraction_map, reflection_map (paper §2.1, §2.2) | ``map_filter`` | clamp | 0 |
"""

from __future__ import annotations

import math
from functools import lru_cache

from ..texture import Sampler
from . import checks

TERRAIN_LAYERS = ("sand", "grass", "rock")
# A mesh texture's own sampler state: a [[mesh]] table's ``filter`` and ``address`` (each held to
# its check here, read by usermeshes.SCHEMA and docs/scenes.md), kept by texture name in
# ``Scene.texture_samplers``; a texture without one samples as the table's ``textured`` entry.
TEXTURED_FILTER, TEXTURED_ADDRESS = "trilinear", "wrap"
MESH_FILTER = checks.choice("nearest", "bilinear", "trilinear")
MESH_ADDRESS = checks.address_mode(("wrap", "clamp", "mirror"))


def samplers(render) -> dict[str, Sampler]:
    """Texture use -> its ``Sampler``, for a scene's ``RenderSettings`` (module docstring); a
    use is a texture's name, or ``textured`` for the meshes' own textures."""
    # the sign in the key too: -0.0 == 0.0 would otherwise share the table of the first one seen
    return dict(_table(render.lod_bias, math.copysign(1.0, render.lod_bias), render.wave_filter, render.map_filter,
                       render.wave_address, tuple(render.wave_border_color)))


@lru_cache
def _table(lod_bias, sign, wave_filter, map_filter, wave_address, wave_border) -> dict[str, Sampler]:
    """The table for these settings, built once (a frame reads it a dozen times; the Samplers
    are immutable, and ``samplers`` hands out a copy of the dict)."""
    textured = Sampler(TEXTURED_FILTER, TEXTURED_ADDRESS, lod_bias)
    wave = Sampler(wave_filter, wave_address, lod_bias, wave_border)
    the_map = Sampler(map_filter, "clamp")
    return {
        **{name: textured for name in (*TERRAIN_LAYERS, "stone", "textured")},
        "clouds": Sampler("bilinear", "wrap"),
        "wave_map0": wave,
        "wave_map1": wave,
        "bias_map": Sampler("bilinear", "clamp"),
        "refraction_map": the_map,
        "reflection_map": the_map,
    }


def texture_sampler(scene, texture: str) -> Sampler:
    """The ``Sampler`` of a ``textured`` mesh's texture ``scene.textures[texture]``: its own
    (filter, address) in ``scene.texture_samplers`` with the settings' LOD bias, else the
    table's ``textured`` entry."""
    own = scene.texture_samplers.get(texture)
    if own is None:
        return samplers(scene.render)["textured"]
    return Sampler(own[0], own[1], scene.render.lod_bias)
