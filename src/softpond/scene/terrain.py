"""The terrain around the pond: a procedural height field, or a user heightmap (PNG).

The pond needs land that crosses the water plane: a basin below the water (what the refraction
map of paper §2.1 shows through the surface), shores rising above it (the water grid of the demo
is a 127 x 127 square, so its edges must be buried under land), and hills further out that the
reflection map of §2.2 mirrors in the water. Figure 3 of the paper is about exactly this
geometry: reflected terrain from below the water must be clipped.

Height fields are ``heights[j, i]`` float32 with i along +x and j along +z, spanning
``extent = (x0, z0, x1, z1)`` with the first and last vertex on the extent's edges
(``Scene.terrain_height``/``Scene.terrain_extent``). A heightmap image is shown as seen from
above with +z up the image: image row 0 is the far (+z) edge.

The procedural profile (default water height 2): with d the distance beyond a noisy shore
radius R(x, z) in [~40, ~55], ``h = W + 0.35 d / sqrt(1 + (d/20)^2)`` (a soft S: a floor ~6
below the water, an embankment ~6 above, slope 0.35 at the waterline) plus hills growing from
d = 35 outwards and fBm detail growing with distance from the water line.
"""

from __future__ import annotations

import io
import warnings
from functools import lru_cache
from pathlib import Path

import numpy as np
from PIL import Image, UnidentifiedImageError

from .errors import SceneError
from .files import MAX_IMAGE_BYTES, charge_texels, read_regular_file
from .mesh import grid_mesh
from .model import Mesh
from .noise import fbm

TERRAIN_SEED = 20020  # Vlachos 2002
TERRAIN_VERTICES = 129
TERRAIN_EXTENT = (-128.0, -128.0, 128.0, 128.0)
MAX_HEIGHTMAP_SIDE = 2049


def _smoothstep(e0: float, e1: float, x: np.ndarray) -> np.ndarray:
    t = np.clip((x - e0) / (e1 - e0), 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


@lru_cache(maxsize=4)
def procedural_heights(
    n: int = TERRAIN_VERTICES,
    extent: tuple[float, float, float, float] = TERRAIN_EXTENT,
    water_height: float = 2.0,
    seed: int = TERRAIN_SEED,
) -> np.ndarray:
    """(n, n) float32 read-only heights of the default pond landscape (module docstring)."""
    x0, z0, x1, z1 = extent
    t = np.arange(n, dtype=np.float64) / (n - 1)
    x = (x0 + t * (x1 - x0))[None, :]
    z = (z0 + t * (z1 - z0))[:, None]
    u, v = t[None, :] * 4.0, t[:, None] * 4.0  # 4 lattice cells across the extent
    shore = 47.0 + 8.0 * fbm(u, v, (4, 4), seed, octaves=2)
    d = np.sqrt(x * x + z * z) - shore
    base = water_height + 0.35 * d / np.sqrt(1.0 + (d / 20.0) * (d / 20.0))
    hills = 34.0 * _smoothstep(35.0, 90.0, d) * (0.75 + 0.5 * fbm(u, v, (4, 4), seed + 1, octaves=3))
    detail_amp = 0.5 + 0.02 * np.abs(d) + 4.0 * _smoothstep(35.0, 90.0, d)
    detail = detail_amp * fbm(u * 4.0, v * 4.0, (16, 16), seed + 2, octaves=4)
    h = (base + hills + detail).astype(np.float32)
    h.flags.writeable = False
    return h


def read_gray(path, what: str, min_side: int = 1, max_side: int = MAX_HEIGHTMAP_SIDE) -> np.ndarray:
    """(H, W) float64 in [0, 1] from an 8- or 16-bit grayscale image, rows in image order.

    Raises SceneError naming the file (and ``what`` it is for) when it is missing, not an
    image, not 8/16-bit grayscale, or not ``min_side``..``max_side`` pixels per side.
    """
    path = Path(path)
    too_big = f"{path}: {what} must be {min_side}..{max_side} pixels per side"
    data = read_regular_file(path, what, MAX_IMAGE_BYTES)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", Image.DecompressionBombWarning)  # the size is checked below
            with Image.open(io.BytesIO(data)) as im:
                if max(im.size) > max_side:  # from the header, before decoding anything
                    raise SceneError(f"{too_big}, got {im.size[0]}x{im.size[1]}")
                charge_texels(im.size[0], im.size[1], path, what)  # files.MAX_SCENE_TEXELS
                im.load()
                mode = im.mode
                a = np.asarray(im)
    except Image.DecompressionBombError:  # PIL refuses huge headers before we can look
        raise SceneError(too_big) from None
    except (UnidentifiedImageError, OSError, SyntaxError, ValueError) as e:
        raise SceneError(f"{path}: {what} is not a readable image ({type(e).__name__})") from None
    if mode == "L":
        full = 255.0
    elif mode.startswith("I;16"):
        full = 65535.0
    else:
        raise SceneError(f"{path}: {what} must be an 8- or 16-bit grayscale image, got image mode {mode!r}")
    if a.ndim != 2 or min(a.shape) < min_side or max(a.shape) > max_side:
        size = f"{a.shape[1]}x{a.shape[0]}" if a.ndim == 2 else str(a.shape)
        raise SceneError(f"{path}: {what} must be {min_side}..{max_side} pixels per side, got {size}")
    return a.astype(np.float64) / full


def load_heightmap(path, min_height: float, max_height: float) -> np.ndarray:
    """(H, W) float32 heights from an 8/16-bit grayscale image scaled to [min_height, max_height];
    image row 0 is the +z edge (bad files: SceneError naming the file, see ``read_gray``)."""
    g = read_gray(path, "heightmap", min_side=2)[::-1]
    return (min_height + g * (max_height - min_height)).astype(np.float32)


def height_at(heights: np.ndarray, extent, x, z) -> np.ndarray:
    """Bilinear height of the field at world (x, z) (clamped to the extent), float64."""
    x0, z0, x1, z1 = extent
    nz, nx = heights.shape
    fx = np.clip((np.asarray(x, dtype=np.float64) - x0) / (x1 - x0) * (nx - 1), 0.0, nx - 1.0)
    fz = np.clip((np.asarray(z, dtype=np.float64) - z0) / (z1 - z0) * (nz - 1), 0.0, nz - 1.0)
    i = np.minimum(np.floor(fx).astype(np.int64), nx - 2)
    j = np.minimum(np.floor(fz).astype(np.int64), nz - 2)
    tx, tz = fx - i, fz - j
    h = heights.astype(np.float64)
    a = h[j, i] + (h[j, i + 1] - h[j, i]) * tx
    b = h[j + 1, i] + (h[j + 1, i + 1] - h[j + 1, i]) * tx
    return a + (b - a) * tz


def terrain_mesh(heights: np.ndarray, extent=TERRAIN_EXTENT) -> Mesh:
    """The height field as a grid mesh (material "terrain"; attributes normal, uv in [0, 1])."""
    x0, z0, x1, z1 = extent
    nz, nx = heights.shape
    return grid_mesh(nx, nz, x0, z0, (x1 - x0) / (nx - 1), (z1 - z0) / (nz - 1), heights, name="terrain")
