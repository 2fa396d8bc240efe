"""The NumPy reference shaders of the scene's non-water materials (their kernels:
``shading.materials_kernel``; their textures: ``scene.materialmaps``).

These colour what the reflection and refraction maps capture (paper §2.1, §2.2) and the frame
around the water: ``terrain`` (sand / grass / rock layers by height and slope, a darker muddy
floor under the water so the refraction is visible), ``column`` (stone), ``textured`` (the
column's shader with a mesh's own base-colour texture, for the meshes of scene files),
``unlit`` (that texture as it is, no lighting: emissive content) and ``sky`` (gradient, fBm
clouds, haze below the horizon). The water itself is shaded by ``shading.water``.

``unlit`` has no compiled kernel (``materials_kernel.supports`` covers terrain, column,
textured and sky), so it is always shaded here; the physical reference (``softpond.physical``)
shades its ray hits with these shaders too, so there an unlit mesh emits its colour.

Lit materials use per-pixel diffuse lighting of the directional light (as in [Luna06]):
``colour * (light.ambient * k_a + light.diffuse * max(n . -L, 0))`` with n the renormalized
interpolated normal. Layer weights are smoothstep polynomials; everything is float32 with
+, -, *, /, sqrt only (no transcendental functions), so the bits are machine independent.

``shade(material, frag, scene)`` gets ``frag``, a ``passes.Fragments``: the interpolated mesh
attributes by name (P, k), ``position`` (P, 3), and the screen derivatives ``dx``/``dy`` of the
2-component ones. Reads: terrain: position, normal, uv and its derivatives; column and
textured: normal, uv and its derivatives; unlit: uv and its derivatives; sky: direction.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from ..raster import channel_rows
from ..scene.model import OWN_TEXTURE_MATERIALS, Scene
from ..scene.samplers import TERRAIN_LAYERS, samplers, texture_sampler
from ..texture import Texture
from . import formulas

F32 = np.float32
TERRAIN_TILE = F32(16.0)  # layer textures repeat 16 times over the terrain
COLUMN_TILE = F32(1.0)
TERRAIN_AMBIENT = F32(0.45)  # k_a of the lit materials
COLUMN_AMBIENT = F32(0.45)
TEXTURED_TILE = F32(1.0)  # a mesh's uv as its file gives them
TEXTURED_AMBIENT = F32(0.45)
MUD_TINT = (0.50, 0.45, 0.36)  # the underwater floor: sand darkened towards mud


def terrain_edges(w) -> tuple:
    """The terrain's smoothstep edges (e0, e1) at water height ``w`` (float32): mud below the
    water, grass above the beach, rock by height, then rock by slope (the normal's y)."""
    return (w - 0.3, w - 3.0), (w + 1.0, w + 3.0), (w + 24.0, w + 38.0), (0.82, 0.66)


def sky_edges(cloud_cover) -> tuple:
    """The sky's smoothstep edges (e0, e1): cloud cover of the fBm, the clouds' fade-in above
    the horizon (dir.y), the haze below it."""
    return tuple(cloud_cover), (0.03, 0.3), (0.0, -0.12)


# In-place ops on the temporaries below save passes over memory; each still computes the same
# float32 values in the same order as the plain expression in its comment.


def _smoothstep(edge, x):
    """``formulas.smoothstep`` of ``x`` between a record's edge ``(e0, e1 - e0, step)`` (``uniforms.edge``)."""
    e0, width, step = edge
    return formulas.smoothstep(x, e0, width, step)


# The shaders work channels first: a colour or vector is a (3, P) array of contiguous rows, a
# weight a (P,) row, a constant colour a (3, 1) column. Whole-row ufuncs on contiguous memory
# are several times faster than (P, 3) arrays broadcast against (P, 1) weights or strided
# v[:, 0] columns, and the elementwise float32 results (hence the bits) are the same.


def _normalize(v: np.ndarray) -> np.ndarray:
    """(3, P) vectors scaled to unit length (a zero vector stays zero)."""
    n = v[0] * v[0]  # sqrt(v0 v0 + v1 v1 + v2 v2), at least 1e-20
    n += v[1] * v[1]
    n += v[2] * v[2]
    np.sqrt(n, out=n)
    np.maximum(n, F32(1e-20), out=n)
    return v / n


def _vec3(c) -> np.ndarray:
    """A constant colour (3 numbers or 1) as a (3, 1) float32 column, broadcast along P."""
    return np.asarray(np.broadcast_to(np.asarray(c, dtype=np.float64), (3,)), dtype=F32)[:, None]


def _rows(p: int) -> np.ndarray:
    """The (P, 3) float32 result; its transpose takes the last (3, P) op's output, so the
    layout goes back to one row per fragment without an extra copy."""
    return np.empty((p, 3), dtype=F32)


def _lit(color: np.ndarray, normal: np.ndarray, light, k_a) -> np.ndarray:
    """(P, 3) ``color * (ambient * k_a + diffuse * max(n . -L, 0))`` of (3, P) colour and
    normal, ``light`` the frame's ``Light`` record (its ``to_light`` = -direction, unit)."""
    n = _normalize(normal)
    to_light = light.to_light
    ndl = formulas.dot3(n[0], n[1], n[2], to_light[0], to_light[1], to_light[2])
    out = _rows(ndl.shape[0])
    out.T[...] = formulas.lit(color, ndl, light.ambient[:, None], k_a, light.diffuse[:, None])
    return out


def _tex(scene: Scene, name: str, frag, attr: str, tile, sampler=None) -> np.ndarray:
    """``scene.textures[name]`` through the sampler of its use (``scene.samplers``; ``sampler``
    defaults to the table's entry for ``name``: trilinear, wrapped) at ``frag.attributes[attr] *
    tile``, RGB (3, P)."""
    c = (sampler or samplers(scene.render)[name]).sample(
        scene.textures[name], frag.attributes[attr] * tile, uv_dx=frag.dx[attr] * tile, uv_dy=frag.dy[attr] * tile)
    return c[:, :3].astype(F32, copy=False).T


@lru_cache(maxsize=8)
def _stacked(*textures: Texture) -> Texture:
    """One texture holding the RGB channels of several same-sized ones, side by side.

    The box mip filter and the bilinear weights act per channel, so sampling the stack gives
    the same bits as sampling each texture, while the footprint and LOD are computed once.
    """
    return Texture(np.concatenate([t.levels[0][..., :3] for t in textures], axis=-1), mipmaps=True, name="stack")


def _terrain_layers(scene: Scene, frag, tile):
    """The sand, grass and rock samples (trilinear, wrapped, uv * ``tile``) of a terrain fragment, (3, P)."""
    texs = [scene.textures[k] for k in TERRAIN_LAYERS]
    layer_samplers = {samplers(scene.render)[k] for k in TERRAIN_LAYERS}
    same_size = len({(x.width, x.height, x.nlevels) for x in texs}) == 1 and min(x.channels for x in texs) >= 3
    if same_size and len(layer_samplers) == 1:
        uv = frag.attributes["uv"] * tile
        c = layer_samplers.pop().sample(_stacked(*texs), uv, uv_dx=frag.dx["uv"] * tile,
                                        uv_dy=frag.dy["uv"] * tile).T
        return c[0:3], c[3:6], c[6:9]
    return tuple(_tex(scene, k, frag, "uv", tile) for k in TERRAIN_LAYERS)


def _terrain(frag, scene: Scene, u) -> np.ndarray:
    """``u``: the frame's uniforms (``shading.uniforms.FrameUniforms``): its ``terrain`` and ``light``."""
    t = u.terrain
    y = np.ascontiguousarray(frag.position[:, 1])
    n = _normalize(channel_rows(frag.attributes["normal"]))
    sand, grass, rock = _terrain_layers(scene, frag, t.tile)
    mud_e, grass_e, rock_e, slope_e = t.edges  # rows MUD, GRASS, ROCK, SLOPE (terrain_edges)
    mud = _smoothstep(mud_e, y)
    sand = formulas.mud_tinted(sand, t.mud_tint[:, None], mud)
    grass_w = _smoothstep(grass_e, y)
    rock_w = formulas.rock_weight(_smoothstep(rock_e, y), _smoothstep(slope_e, n[1]), mud)
    color = formulas.terrain_color(sand, grass, rock, grass_w, rock_w)
    return _lit(color, n, u.light, t.ambient_k)


def _column(frag, scene: Scene, u) -> np.ndarray:
    c = u.column
    return _lit(_tex(scene, "stone", frag, "uv", c.tile), channel_rows(frag.attributes["normal"]), u.light,
                c.ambient_k)


def _textured(frag, scene: Scene, u, texture: str) -> np.ndarray:
    """The column's shader with the mesh's own texture ``scene.textures[texture]`` (its base
    colour, the file's texture times its colour factor, ``scene.meshfile``)."""
    c = u.textured
    return _lit(_tex(scene, texture, frag, "uv", c.tile, sampler=texture_sampler(scene, texture)),
                channel_rows(frag.attributes["normal"]), u.light, c.ambient_k)


def _unlit(frag, scene: Scene, u, texture: str) -> np.ndarray:
    """The mesh's own texture ``scene.textures[texture]`` (its base colour) as it is, at the
    textured material's tile and through its sampler: no light term, so the colour a file or a
    table's ``color`` gives is the colour shown (the textured material's is scaled by
    ``light.ambient * TEXTURED_AMBIENT + light.diffuse * max(n . L, 0)``)."""
    out = _rows(len(frag))
    out.T[...] = _tex(scene, texture, frag, "uv", u.textured.tile, sampler=texture_sampler(scene, texture))
    return out


def _sky(frag, scene: Scene, u) -> np.ndarray:
    p = u.sky
    d = _normalize(channel_rows(frag.attributes["direction"]))
    up = d[1]
    uv = np.empty((up.shape[0], 2), dtype=F32)  # the sampler's (P, 2), filled column by column
    uv[:, 0] = formulas.cloud_coord(d[0], up, p.cloud_scale)
    uv[:, 1] = formulas.cloud_coord(d[2], up, p.cloud_scale)
    density = samplers(scene.render)["clouds"].sample(scene.textures["clouds"], uv)[:, 0]
    cover_e, fade_e, haze_e = p.edges  # rows COVER, FADE, HAZE (sky_edges)
    cover = formulas.cloud_cover(_smoothstep(cover_e, density), _smoothstep(fade_e, up))
    out = _rows(up.shape[0])
    out.T[...] = formulas.sky_color(p.horizon[:, None], p.zenith[:, None], p.cloud_color[:, None], p.haze[:, None],
                                    formulas.sky_rise(up), cover, _smoothstep(haze_e, up))
    return out


SHADERS = {"terrain": _terrain, "column": _column, "textured": _textured, "unlit": _unlit, "sky": _sky}


def shade(material: str, frag, scene: Scene, texture: str | None, uniforms) -> np.ndarray:
    """(P, 3) float32 linear RGB of ``material`` at P fragments (``passes.Fragments``);
    ``texture``: the mesh's texture (``Mesh.texture``), which ``textured`` and ``unlit`` sample;
    ``uniforms``: the frame's ``shading.uniforms.FrameUniforms`` (``frame_uniforms``; the
    materials read no time or size). The frame builds the records, the shader only reads them."""
    try:
        shader = SHADERS[material]
    except KeyError:
        raise ValueError(f"no shader for material {material!r} (have {sorted(SHADERS)})") from None
    own = material in OWN_TEXTURE_MATERIALS
    if own and texture is None:
        raise ValueError(f"material {material!r} needs the mesh's texture (Mesh.texture)")
    if len(frag) == 0:
        return np.zeros((0, 3), dtype=F32)
    return shader(frag, scene, uniforms, texture) if own else shader(frag, scene, uniforms)
