"""Conforming sub-pixel precision: the pixels whose colour a conforming GPU may move by snapping.

softpond snaps vertices to 1/256 pixel (D3D11's 8 sub-pixel bits) and interpolates a triangle's
attributes as the unsnapped triangle has them at the pixel centre. Vulkan requires only 4
sub-pixel bits (``subPixelPrecisionBits``, its required limits), and a GPU interpolates over the
triangle it snapped: with vertices rounded to 1/16 pixel, each up to 1/32 pixel off per axis, the
attributes at a pixel centre are those the unsnapped triangle has at a point up to 1/32 pixel
away (a convex blend of the vertices' offsets). SwiftShader does exactly this (ports/webgl,
docs/porting.md). Where a stage's colour changes by more than an 8-bit step within that
distance (a lookup at level 0 with many texels a pixel, as the sky's clouds in a small map),
either colour is a conforming answer, just as a pixel next to a geometric edge is.

The kit marks those pixels (``export``: a pass's ``subpixel_mask``): the frame is drawn again with
every pass's image moved by each corner of the ``±2^-(SUBPIXEL_BITS + 1)`` pixel box (a clip-space
translation of its world -> clip matrix, so no rasterizer changes), and a pixel of a pass's colour
stage whose 8-bit value moves by more than ``STEP`` is marked. ``softpond compare`` adds the mark
to the pass's edge mask (``compare.kit_masks``), and the stages sampled from the maps inherit it
as they inherit the edge mask. The water's own stages are not marked: its attributes are a
plane's, which a port computes at the pixel centre (ports/webgl's ``WATER_AT_PIXEL``).
"""

from __future__ import annotations

import dataclasses
from types import MappingProxyType

import numpy as np

from .. import linalg
from ..image import to_unorm8

SUBPIXEL_BITS = 4  # the sub-pixel precision a conforming GPU may have (Vulkan's minimum; D3D11: 8)
STEP = 1  # an 8-bit value that moves by more than this many 1/255 steps is marked
PASS_STAGES = {"refraction": "refraction_map", "reflection": "reflection_map", "main": "scene"}


def reach() -> float:
    """How far (pixels, per axis) a conforming GPU's interpolation point may lie from the centre."""
    return 2.0 ** -(SUBPIXEL_BITS + 1)


def shifted(setup, dx: float, dy: float):
    """``setup`` with every pass's image moved by (dx, dy) pixels (x right, y down): its matrix
    followed by that clip-space translation, its clip plane carried along; the setup's own plans,
    which the frames of a view share, are left as they are."""
    plans = {}
    for name, plan in setup.plans.items():
        w, h = plan.size
        t = np.eye(4)
        t[3, 0], t[3, 1] = 2.0 * dx / w, -2.0 * dy / h  # row vectors: x' = x + w 2dx/W; NDC y is up
        plane = None if plan.clip_plane is None else linalg.transform_plane(plan.clip_plane, t).reshape(-1)
        plans[name] = dataclasses.replace(plan, matrix=linalg.mul(plan.matrix, t), clip_plane=plane)
    return dataclasses.replace(setup, plans=MappingProxyType(plans))


def masks(setup, frame) -> dict[str, np.ndarray]:
    """pass name -> (H, W) bool: the pixels of the pass's colour stage (``PASS_STAGES``; the main
    pass's ``scene`` off the water) whose 8-bit value moves by more than ``STEP`` when the pass's
    image moves by a corner of the conforming box (module docstring)."""
    from ..pipeline import render

    names = {p: s for p, s in PASS_STAGES.items() if s in frame.stages}
    if not names:
        return {}
    ref = {s: to_unorm8(np.asarray(frame.stages[s])).astype(np.int16) for s in names.values()}
    moved = {p: np.zeros(ref[s].shape[:2], bool) for p, s in names.items()}
    r = reach()
    for dx, dy in ((-r, -r), (r, -r), (-r, r), (r, r)):
        other = render(shifted(setup, dx, dy))
        for p, s in names.items():
            d = np.abs(to_unorm8(np.asarray(other.stages[s])).astype(np.int16) - ref[s])
            moved[p] |= (d.max(axis=2) if d.ndim == 3 else d) > STEP
    if "main" in moved and "water_mask" in frame.stages:
        moved["main"] &= ~(np.asarray(frame.stages["water_mask"]) > 0).reshape(moved["main"].shape)
    return moved
