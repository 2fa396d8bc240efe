"""softpond: the reference implementation of the Pond Water technique.

``softpond.render(scene=None, time=0.0, **overrides)`` renders a frame and returns a ``Frame``
with the final image and every stage by name (``frame.save(stage, path)`` writes one;
``softpond.compare_frames(a, b)`` compares two as ``softpond compare`` does). The pipeline, one module per concept:
``scene`` (what is drawn) -> ``passes`` (refraction map, reflection map, main pass, each
clip -> rasterize -> interpolate -> sample -> shade) -> ``water`` (the water shader) -> ``Frame``.
"""

from ._version import __version__
from .pipeline import Frame, render


def __getattr__(name: str):
    """``softpond.compare_frames`` (``tools.compare``), imported on first use: ``import softpond``
    stays as light as the renderer."""
    if name == "compare_frames":
        from .tools.compare import compare_frames

        return compare_frames
    raise AttributeError(f"module 'softpond' has no attribute {name!r}")

__all__ = ["Frame", "compare_frames", "render", "__version__"]
