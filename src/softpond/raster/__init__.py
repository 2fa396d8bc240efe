"""The rasterizer: homogeneous clipping, fixed-point setup and scan, interpolation.

``draw``/``rasterize`` turn clip-space triangles into a ``Visibility`` buffer (triangle id,
perspective-correct barycentrics, depth); ``interpolate`` and the derivative helpers turn that
into per-pixel attributes. Module docs: ``clip`` (clipping, guard band), ``rasterize`` (setup,
fill rule, draw order), ``interpolate`` (attributes, analytic derivatives).
"""

from .interpolate import (
    DERIVATIVES, bary_derivatives, channel_rows, interpolate, interpolate_derivatives, pixels_by_range, pixels_of,
    scatter_rows,
)
from .rasterize import CULL_MODES, DEPTH_TESTS, RasterStats, Visibility, draw, filled, rasterize

__all__ = [
    "CULL_MODES", "DEPTH_TESTS", "DERIVATIVES", "RasterStats", "Visibility", "bary_derivatives", "channel_rows", "draw", "filled",
    "interpolate", "interpolate_derivatives", "pixels_by_range", "pixels_of", "rasterize", "scatter_rows",
]
