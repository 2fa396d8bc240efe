"""softpond: the reference implementation of the Pond Water technique.

``softpond.render(scene=None, time=0.0, **overrides)`` renders a frame and returns a ``Frame``
with the final image and every stage by name. The pipeline, one module per concept:
``scene`` (what is drawn) -> ``passes`` (refraction map, reflection map, main pass, each
clip -> rasterize -> interpolate -> sample -> shade) -> ``water`` (the water shader) -> ``Frame``.
"""

__version__ = "0.1.0"

from .pipeline import Frame, render

__all__ = ["Frame", "render", "__version__"]
