"""softpond: the reference implementation of the Pond Water technique.

``softpond.render(scene=None, time=0.0, **overrides)`` renders a frame and returns a ``Frame``
with the final image and every stage by name (``frame.save(stage, path)`` writes one;
``softpond.compare_frames(a, b)`` compares two as ``softpond compare`` does). The pipeline, one module per concept:
``scene`` (what is drawn) -> ``passes`` (refraction map, reflection map, main pass, each
clip -> rasterize -> interpolate -> sample -> shade) -> ``water`` (the water shader) -> ``Frame``.

Every name but ``__version__`` is imported on first use (``__getattr__``): the pipeline brings
numba with it (a third of a second before anything else), and ``import softpond.cli`` or any
other submodule imports this package first, so ``softpond --help``, a usage error and the tools
that run no kernel stay free of it.
"""

from ._version import __version__


def __getattr__(name: str):
    """``softpond.render``, ``softpond.Frame``, ``softpond.compare_frames``, imported on first use
    (the module docstring says why); each is then a plain attribute of the package."""
    if name in ("render", "Frame"):
        from . import pipeline

        value = getattr(pipeline, name)
    elif name == "compare_frames":
        from .tools.compare import compare_frames as value
    else:
        raise AttributeError(f"module 'softpond' has no attribute {name!r}")
    globals()[name] = value
    return value


__all__ = ["Frame", "compare_frames", "render", "__version__"]


def __dir__():
    return sorted({*globals(), *__all__})
