"""softpond: the reference implementation of the Pond Water technique.

``softpond.render(scene=None, time=0.0, **overrides)`` renders a frame and returns a ``Frame``
with the final image and every stage by name (``frame.save(stage, path)`` writes one;
``softpond.compare_frames(a, b)`` compares two as ``softpond compare`` does). The pipeline, one module per concept:
``scene`` (what is drawn) -> ``passes`` (refraction map, reflection map, main pass, each
clip -> rasterize -> interpolate -> sample -> shade) -> ``water`` (the water shader) -> ``Frame``.
"""

__version__ = "0.1.0"

from .frametools import compare_frames
from .pipeline import Frame, render

__all__ = ["Frame", "compare_frames", "render", "__version__"]
