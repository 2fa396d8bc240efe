"""Textures and their box-filtered mip chains.

Conventions (the whole ``softpond.texture`` package follows them):

- texel data is ``(H, W, C)``, ``C`` in 1..16 (1..4 for images); row 0 is the top of the image, so ``v = 0`` is the
  top edge and ``v`` grows downward along rows (y); ``u`` runs along columns (x);
- ``uv (0, 0)`` is the top-left corner of texel ``(0, 0)``; texel ``(i, j)`` (column ``i``, row
  ``j``) has its centre at ``u = (i + 0.5) / W``, ``v = (j + 0.5) / H`` (D3D10+ convention, no
  half-texel offset as in D3D9);
- ``uint8`` input is UNORM: ``value / 255`` rounded once to float32 (D3D11 functional spec,
  "Data Conversion", UNORM -> FLOAT is ``c / (2^n - 1)``); float input is used as float32.
  Every level is stored as float32 ``(h, w, C)`` C-contiguous.

Mip chain (D3D11 leaves the filter used to build mips to the application; we fix one so the
bits are reproducible): level ``k + 1`` has size ``max(1, w // 2) x max(1, h // 2)`` of level
``k`` (the D3D11 functional spec's mip size rule: each dimension halves, rounding down, and
never goes below 1), down to 1x1. Filtering is a separable box that covers the source
exactly, per axis of source size ``n`` and output size ``m``:

- ``n`` even: output ``i`` is ``(s[2i] + s[2i+1]) / 2``;
- ``n`` odd, ``n >= 3`` (``m = (n - 1) / 2``): output ``i`` is the 3-tap "polyphase box"
  ``((m - i) s[2i] + m s[2i+1] + (i + 1) s[2i+2]) / n``, i.e. the average of the source
  interval ``[i n/m, (i+1) n/m)`` measured in texels. Example ``5 -> 2``:
  ``out0 = (2 s0 + 2 s1 + s2) / 5``, ``out1 = (s2 + 2 s3 + 2 s4) / 5``. Every source texel gets
  total weight ``m / n``, so the mean of the level is preserved exactly (up to the final float32
  rounding), which a plain "drop the last texel" 2x2 box does not do;
- ``n == 1`` (one axis already 1 while the other is not): copied.

The 2D weight is the product of the two axis weights. Each output texel is computed in float64
in a fixed order (x taps within a row, then rows) and rounded to float32 once, so for
power-of-two sizes it is exactly ``float32(((a + b) + (c + d)) / 4)`` of its 2x2 block.
"""

from __future__ import annotations

import numpy as np
from ..jit import njit

_MAX_CHANNELS = 16  # images use 1..4; more lets materials sample same-sized layers in one pass


def _axis_taps(n: int) -> tuple[np.ndarray, np.ndarray, int]:
    """Source indices (m, 3) int64, weights (m, 3) float64 and tap count for one axis n -> m.

    Weights are exact ratios of small integers, each a single IEEE division (reproducible).
    """
    if n == 1:
        idx = np.zeros((1, 3), dtype=np.int64)
        wt = np.zeros((1, 3), dtype=np.float64)
        wt[0, 0] = 1.0
        return idx, wt, 1
    m = n // 2
    idx = np.zeros((m, 3), dtype=np.int64)
    wt = np.zeros((m, 3), dtype=np.float64)
    if n % 2 == 0:
        for i in range(m):
            idx[i, 0], idx[i, 1] = 2 * i, 2 * i + 1
            wt[i, 0] = wt[i, 1] = 0.5
        return idx, wt, 2
    for i in range(m):
        idx[i, 0], idx[i, 1], idx[i, 2] = 2 * i, 2 * i + 1, 2 * i + 2
        wt[i, 0] = (m - i) / n
        wt[i, 1] = m / n
        wt[i, 2] = (i + 1) / n
    return idx, wt, 3


@njit
def _downsample(src, ix, wx, ntx, iy, wy, nty):
    """One mip step: separable box with per-axis tap tables, float64 accumulate, float32 out."""
    h_out = iy.shape[0]
    w_out = ix.shape[0]
    nc = src.shape[2]
    out = np.empty((h_out, w_out, nc), dtype=np.float32)
    for y in range(h_out):
        for x in range(w_out):
            for c in range(nc):
                acc = 0.0
                for ty in range(nty):
                    row = 0.0
                    sy = iy[y, ty]
                    for tx in range(ntx):
                        row += wx[x, tx] * np.float64(src[sy, ix[x, tx], c])
                    acc += wy[y, ty] * row
                out[y, x, c] = np.float32(acc)
    return out


def _as_level0(data, name: str = "data") -> np.ndarray:
    """Validate texel data and convert it to float32 (H, W, C) C-contiguous.

    (H, W) is accepted as one channel. uint8 is UNORM (/255); float16/32/64 are cast to float32.
    """
    if isinstance(data, Texture):
        return data.levels[0]
    a = np.asarray(data)
    if a.ndim == 2:
        a = a[:, :, None]
    if a.ndim != 3 or not (1 <= a.shape[2] <= _MAX_CHANNELS):
        raise ValueError(f"{name} must have shape (H, W, C) with C in 1..{_MAX_CHANNELS}, got {np.shape(data)}")
    if a.shape[0] < 1 or a.shape[1] < 1:
        raise ValueError(f"{name} must be at least 1x1, got {a.shape}")
    if a.dtype == np.uint8:
        # UNORM: correctly rounded float32 division, one rounding.
        return np.ascontiguousarray(a.astype(np.float32) / np.float32(255.0))
    if a.dtype.kind != "f":
        raise ValueError(f"{name} must be uint8 (UNORM) or float, got dtype {a.dtype}")
    a = np.ascontiguousarray(a, dtype=np.float32)
    if not np.isfinite(a).all():
        raise ValueError(f"{name} must be finite")
    return a


def mip_chain(data) -> list[np.ndarray]:
    """All levels of ``data`` (see the module docstring for the filter), level 0 first, to 1x1.

    Returns fresh float32 (h, w, C) C-contiguous arrays.
    """
    level = _as_level0(data).copy()
    levels = [level]
    while level.shape[0] > 1 or level.shape[1] > 1:
        iy, wy, nty = _axis_taps(level.shape[0])
        ix, wx, ntx = _axis_taps(level.shape[1])
        level = _downsample(level, ix, wx, ntx, iy, wy, nty)
        levels.append(level)
    return levels


class Texture:
    """An immutable 2D texture: float32 levels (mip chain or level 0 only).

    ``levels`` are read-only views into one packed buffer (``packed``, with ``offsets``,
    ``widths``, ``heights``) that the numba sampler reads directly, so sampling any level of
    any texture is one kernel with no per-call copies. To change the data, build a new Texture:
    that way the mips can never go stale.

    Parameters
    ----------
    data: (H, W, C) or (H, W) array, uint8 (UNORM) or float; C in 1..16.
    mipmaps: build the full chain down to 1x1 (True) or keep level 0 only (False).
    name: for messages and debugging.
    """

    def __init__(self, data, mipmaps: bool = True, name: str = "texture"):
        if not isinstance(name, str):
            raise ValueError(f"name must be a str, got {type(name).__name__}")
        if not isinstance(mipmaps, (bool, np.bool_)):
            raise ValueError(f"mipmaps must be a bool, got {mipmaps!r}")
        levels = mip_chain(data) if mipmaps else [_as_level0(data)]  # copied into `packed` below
        sizes = [lv.size for lv in levels]
        packed = np.empty(int(sum(sizes)), dtype=np.float32)
        at = 0
        for lv in levels:
            packed[at : at + lv.size] = lv.ravel()
            at += lv.size
        self._hold(packed, [lv.shape for lv in levels], name)

    def _hold(self, packed: np.ndarray, shapes, name: str) -> None:
        """Take ``packed`` (the levels of ``shapes``, one after the other) read-only, with the
        offsets, sizes and level views the sampler and the callers read."""
        packed.flags.writeable = False
        offsets = np.zeros(len(shapes), dtype=np.int64)
        if len(shapes) > 1:
            offsets[1:] = np.cumsum([int(np.prod(sh)) for sh in shapes[:-1]])
        self.packed = packed
        self.offsets = offsets
        self.heights = np.array([sh[0] for sh in shapes], dtype=np.int64)
        self.widths = np.array([sh[1] for sh in shapes], dtype=np.int64)
        self.channels = int(shapes[0][2])
        self.levels = [packed[off : off + int(np.prod(sh))].reshape(sh) for sh, off in zip(shapes, offsets)]
        self.height = int(self.heights[0])
        self.width = int(self.widths[0])
        self.name = name
        for a in (self.offsets, self.heights, self.widths):
            a.flags.writeable = False

    @classmethod
    def of_unorm8_target(cls, target: np.ndarray, name: str = "target") -> Texture:
        """A one-level texture over a render target that ``image.quantize_unorm8`` stored (the
        maps): its values are k/255, finite by construction, so neither the finiteness pass nor
        the copy into a packed buffer is needed; the texture reads the target itself (C
        contiguous (H, W, C) float32), which must not change while the texture is in use."""
        a = target
        if not (isinstance(a, np.ndarray) and a.dtype == np.float32 and a.ndim == 3 and a.flags.c_contiguous
                and 1 <= a.shape[2] <= _MAX_CHANNELS and min(a.shape[:2]) >= 1):
            raise ValueError(f"target must be a C-contiguous (H, W, C) float32 array, got {getattr(a, 'shape', a)!r}")
        tex = cls.__new__(cls)
        tex._hold(a.reshape(-1)[:], [a.shape], name)  # a view: read-only for the texture, the target keeps its flags
        return tex

    @property
    def nlevels(self) -> int:
        """Number of stored levels (1 without mipmaps)."""
        return len(self.levels)

    def __repr__(self) -> str:
        return (
            f"Texture(name={self.name!r}, {self.width}x{self.height}x{self.channels}, "
            f"levels={self.nlevels})"
        )
