"""A mesh's fragments in a pass: its per-vertex inputs interpolated at the pixels it covers.

The inputs of a pixel shader (paper §2: transform -> clip -> rasterize -> interpolate -> shade):
``attribute_table`` lays a mesh's per-vertex inputs out as one table (which the compiled shaders
read as it is), ``fragments`` interpolates it, with the screen derivatives of the texture
coordinates and, for the water, the clip position, at a pass's pixels (the NumPy shaders read
``Fragments``). Below both the passes (``passes``, which draw) and the shading paths
(``shading.path``, which build what the path they run needs, and nothing for the other): the
data flows one way, from the passes through the paths to the shaders.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .raster import bary_derivatives, interpolate, interpolate_derivatives
from .scene.model import Mesh


@dataclass
class Fragments:
    """A mesh's interpolated attributes at the pixels it covers in a pass: the inputs of its
    pixel shader (``materials.shade``, ``water.shade_water``). Per-pixel arrays are (P, k).

    ``position``: world position, unmirrored (a reflection is lit as the real object is);
    ``attributes``: the mesh's per-vertex attributes by name (``uv``, ``normal``, ...);
    ``dx``/``dy``: the screen derivatives of the 2-component attributes (for the texture LOD);
    ``clip``: the interpolated clip position, the demo's ``projTexC = posH`` (water only);
    ``size``: the pass's target (W, H).
    """

    pixels: np.ndarray  # (P,) flat pixel indices in the pass's target
    position: np.ndarray
    attributes: dict[str, np.ndarray]
    dx: dict[str, np.ndarray]
    dy: dict[str, np.ndarray]
    size: tuple[int, int]
    clip: np.ndarray | None = None

    def __len__(self) -> int:
        return self.pixels.shape[0]

    def blocks(self, n: int) -> list[Fragments]:
        """Consecutive blocks of at most ``n`` pixels (views). Shading is elementwise per
        pixel, so shading the blocks gives the bits of shading the whole."""
        if len(self) <= n:
            return [self]

        def cut(d, i):
            return {k: v[i:i + n] for k, v in d.items()}

        return [Fragments(self.pixels[i:i + n], self.position[i:i + n], cut(self.attributes, i), cut(self.dx, i),
                          cut(self.dy, i), self.size, None if self.clip is None else self.clip[i:i + n])
                for i in range(0, len(self), n)]


def attribute_table(mesh: Mesh) -> tuple[np.ndarray, list[int]]:
    """The mesh's per-vertex inputs as one (N, K) float32 table — positions, then each
    attribute's columns in order — and the column counts; the compiled shaders read the same table.

    A mesh whose arrays are all read-only (the default scene's, a scene file's) keeps its table
    for the next pass and frame (``Mesh.frozen_cache``); any other is built anew each time."""
    def build():
        columns = [mesh.positions.astype(np.float32)] + [
            np.asarray(a, dtype=np.float32).reshape(a.shape[0], -1) for a in mesh.attributes.values()
        ]
        table = np.ascontiguousarray(np.concatenate(columns, axis=1))
        table.flags.writeable = False
        return table, [c.shape[1] for c in columns]

    return mesh.frozen_cache("attribute_table", build)


def fragments(result, mesh: Mesh, pixels: np.ndarray | None = None,
              derivatives: str = "quad", clip: bool = False) -> Fragments:
    """``mesh``'s fragments in a pass: all the pixels it covers, or ``pixels`` (flat indices).

    ``result``: the pass whose buffers are read (a ``passes.PassResult``; not imported here:
    passes imports this module, and an import back, even for type checkers, is a circle).

    ``clip``: also interpolate the clip position (the water's projective texture coordinate).
    """
    off = result.offsets[mesh.name]
    if pixels is None:
        pixels = result.pixels(mesh.name)
    # One interpolation over all attributes at once (a (N, K) table), then split by name.
    names = list(mesh.attributes)
    table, widths = attribute_table(mesh)
    values = interpolate(result.vis, table, mesh.indices, pixels, id_offset=off)
    attributes, uv_like, col = {}, [], 3
    for name, width in zip(names, widths[1:]):
        attributes[name] = values[:, col:col + width]
        if width == 2:
            uv_like.append((name, col))
        col += width
    dx, dy = {}, {}
    if uv_like and pixels.size:
        db = bary_derivatives(result.vis, result.clip[mesh.name], mesh.indices, pixels, id_offset=off,
                              mode=derivatives)
        sel = np.concatenate([table[:, c:c + 2] for _, c in uv_like], axis=1)
        ddx, ddy = interpolate_derivatives(result.vis, sel, mesh.indices, pixels, db, id_offset=off)
        for j, (name, _) in enumerate(uv_like):
            dx[name], dy[name] = ddx[:, 2 * j:2 * j + 2], ddy[:, 2 * j:2 * j + 2]
    else:
        for name, _ in uv_like:
            dx[name] = dy[name] = np.zeros((0, 2), np.float32)
    clip_pos = None
    if clip:
        clip_pos = interpolate(result.vis, result.clip[mesh.name], mesh.indices, pixels, id_offset=off)
    return Fragments(pixels, values[:, 0:3], attributes, dx, dy, (result.vis.width, result.vis.height), clip_pos)


# Pixels per shading call. Shading is elementwise per pixel, so blocks give the same bits as
# one call over all pixels; at this size a block's NumPy temporaries stay in the L2 cache
# (about 20 % faster at 512², and the time stays linear in the pixels at larger sizes).
SHADE_BLOCK = 32768
