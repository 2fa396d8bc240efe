"""The default scene's material textures and the sky's default colours (paper §2.1, §2.2: what
the reflection and refraction maps capture around the water).

``material_textures`` generates the tileable, mipmapped layer textures of the terrain (sand,
grass, rock), the columns' stone and the sky's cloud density, each an fBm blend of two colours
(``noise.fbm_image``), pure and cached as the wave maps are (``wavemaps``). ``SKY_KEYS``
defines the sky's colours, cloud scale and cover (``SKY_DEFAULTS``: their defaults), which a
scene's ``[sky]`` table overrides key by key. They are the scene's content, so they live in ``scene``, below the shaders that read them
(``shading.materials``, through ``shading.uniforms.sky_uniforms``).
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from ..texture import Texture
from . import checks
from .noise import fbm_image

F32 = np.float32

@checks.described("a list of 2 numbers in [0, 1], the first at most the second")
def _cover(v):
    """The cloud cover's smoothstep edges (e0, e1): e0 <= e1 (equal: a hard edge)."""
    try:
        e0, e1 = checks.vector(2, checks.unit)(v)
    except checks.Bad:
        raise checks.Bad(_cover.desc) from None
    if e0 > e1:
        raise checks.Bad(_cover.desc)
    return e0, e1


# The sky's keys, each once: default, check and meaning. The scene file's ``[sky]`` table
# (config.SCHEMA, docs/scenes.md), ``default_scene(sky=...)`` and ``validate.check_scene`` read
# them; ``SKY_DEFAULTS`` is their defaults. Colours are linear RGB texel values.
SKY_KEYS = {
    "zenith": ((0.20, 0.42, 0.80), checks.vector(3, checks.unit), "the sky's colour straight up"),
    "horizon": ((0.72, 0.82, 0.93), checks.vector(3, checks.unit),
                "the sky's colour at the horizon (blended towards zenith as the view rises)"),
    "haze": ((0.62, 0.66, 0.68), checks.vector(3, checks.unit), "the colour below the horizon (the haze)"),
    "cloud_color": ((0.97, 0.97, 0.98), checks.vector(3, checks.unit), "the clouds' colour"),
    "cloud_scale": (0.18, checks.positive, "the clouds' size: cloud-texture repeats per unit of the view's "
                                           "xz / y (a cloud plane one unit above the eye); larger: smaller clouds"),
    "cloud_cover": ((0.52, 0.78), _cover, "the cloud texture's densities (0..1) where clouds start and where "
                                          "they are full (a smoothstep between them): lower, more cloud"),
}
SKY_DEFAULTS = {name: default for name, (default, _check, _doc) in SKY_KEYS.items()}


def _layer(size: int, seed: int, dark, light, cells: int = 8, octaves: int = 5) -> np.ndarray:
    """(size, size, 3) float32 tileable texture: fBm blends two colours."""
    g = np.clip(fbm_image(size, size, cells, seed, octaves) * 0.5 + 0.5, 0.0, 1.0)[..., None]
    dark, light = np.asarray(dark, dtype=np.float64), np.asarray(light, dtype=np.float64)
    return (dark + (light - dark) * g).astype(F32)


@lru_cache(maxsize=2)
def material_textures(size: int = 256) -> dict[str, Texture]:
    """The procedural, tileable, mipmapped textures: sand, grass, rock, stone (RGB), clouds (1 channel)."""
    clouds = np.clip(fbm_image(size, size, 4, 505, 6) * 0.5 + 0.5, 0.0, 1.0)[..., None].astype(F32)
    data = {
        "sand": _layer(size, 101, (0.62, 0.55, 0.38), (0.86, 0.79, 0.60), cells=16),
        "grass": _layer(size, 202, (0.17, 0.30, 0.09), (0.42, 0.56, 0.22), cells=8),
        "rock": _layer(size, 303, (0.30, 0.28, 0.26), (0.62, 0.59, 0.54), cells=6),
        "stone": _layer(size, 404, (0.45, 0.43, 0.40), (0.80, 0.78, 0.73), cells=4),
        "clouds": clouds,
    }
    return {k: Texture(v, mipmaps=True, name=k) for k, v in data.items()}
