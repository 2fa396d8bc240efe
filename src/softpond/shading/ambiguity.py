"""Conforming nearest lookups: where a GPU may as rightly read the neighbouring texel.

A nearest (point-sampled) lookup reads texel ``floor(u W)``. A GPU computes ``u W`` in fixed
point after its own interpolation, with as few as 4 sub-texel bits (Vulkan's minimum
``subTexelPrecisionBits``; D3D11 requires 8), so where ``u W`` lies within the hardware's
precision of a texel boundary either neighbour is a conforming answer (dEQP's texture lookup
verifier bounds the texel coordinate by ``2^-bits`` either way and accepts any texel in that
range). softpond's spec (spec.md, "Conforming nearest lookups") states the precision a port is
held to: ``SUBTEXEL_BITS``, 8 as D3D11 (and NVIDIA's drivers); Vulkan's 4 would mark about 41%
of evenly spread lookups of the four nearest coordinates a water pixel has, 8 marks 3.09%.

The reference marks those lookups and computes what the other texel gives: inside
``alternatives``, a render of the frame moves every marked lookup of the point-sampled wave
maps to the texel across its boundary (``select``, which ``water.shade_water`` calls for each
nearest wave lookup), and the block gets the marked main-pass pixels. The NumPy shader runs for nearest wave maps
(``water_kernel.supports`` leaves them to it), so the hook lives in that shader only. The port
kit carries the mask and each stage's alternative values (``export``), and ``softpond compare``
judges a marked pixel by the difference to the nearer of the two values, counting it as
ambiguous only where the other texel can decide: its value beyond the tolerance of softpond's
(``compare._judge_alternatives``, "ambiguous, accepted").
"""

from __future__ import annotations

import threading
from contextlib import contextmanager
from dataclasses import dataclass

import numpy as np

SUBTEXEL_BITS = 8  # the sub-texel precision a conforming GPU is held to (D3D11's; Vulkan allows 4)


@dataclass
class _Alternative:
    bits: int | None  # None: every lookup moves across its nearer boundary (how tests make a wrong port)
    marked: np.ndarray  # (H*W,) bool over the main pass: a lookup of the pixel was moved


_active: _Alternative | None = None  # set only inside ``alternatives``
_lock = threading.Lock()  # one alternative render at a time: ``select`` reads the module's state


def neighbour(coord: np.ndarray, width: int, height: int, bits: int | None = SUBTEXEL_BITS):
    """(coordinates (P, 2) float32, ambiguous (P,) bool): each lookup coordinate whose texel
    coordinate ``u W`` (or ``v H``) lies within ``2^-bits`` texel of a texel boundary moved to
    the centre of the texel across that boundary (per axis; both where both are near one);
    ``bits`` None moves every lookup across its nearer boundary."""
    c = np.asarray(coord, np.float64)
    out = c.copy()
    ambiguous = np.zeros(c.shape[0], bool)
    for axis, size in ((0, width), (1, height)):
        s = c[:, axis] * size
        b = np.round(s)  # the nearer boundary
        near = np.ones(s.shape, bool) if bits is None else np.abs(s - b) < 2.0 ** -bits
        across = np.where(s >= b, b - 0.5, b + 0.5)  # the centre of the texel on the boundary's other side
        out[near, axis] = across[near] / size
        ambiguous |= near
    return out.astype(np.float32), ambiguous


def select(coord: np.ndarray, tex, pixels: np.ndarray) -> np.ndarray:
    """A nearest lookup's coordinates (P, 2) at the main pass's ``pixels``: unchanged, or inside
    ``alternatives`` the alternative texel's where the lookup is ambiguous (marked)."""
    alt = _active
    if alt is None:
        return coord
    moved, ambiguous = neighbour(coord, tex.width, tex.height, alt.bits)
    alt.marked[np.asarray(pixels)[ambiguous]] = True
    return moved


@contextmanager
def alternatives(size, bits: int | None = SUBTEXEL_BITS):
    """While the block renders one frame whose main pass is ``size`` (w, h), every ambiguous
    nearest wave lookup reads the texel across its boundary (module docstring); yields the (H, W)
    bool mask of the main-pass pixels so moved, filled as the frame renders. The caller renders
    (``tools.export``: ``with alternatives(setup.sizes.main) as marked: alt = render(setup)``):
    the shading package never imports the pipeline that runs it."""
    global _active
    w, h = size
    with _lock:
        _active = _Alternative(bits, np.zeros(w * h, bool))
        try:
            yield _active.marked.reshape(h, w)
        finally:
            _active = None
