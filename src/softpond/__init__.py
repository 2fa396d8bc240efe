"""softpond: the reference implementation of the Pond Water technique.

``softpond.render(scene=None, time=0.0, **overrides)`` renders a frame and returns a ``Frame``
with the final image and every stage by name. The pipeline, one module per concept:
``scene`` (what is drawn) -> ``passes`` (refraction map, reflection map, main pass, each
clip -> rasterize -> interpolate -> sample -> shade) -> ``water`` (the water shader) -> ``Frame``.
"""

__version__ = "0.1.0"

import os as _os

# numba's OpenMP thread pool spins at the end of each parallel kernel by default; a frame runs
# dozens of short kernels, and on a machine whose cores are shared the spinning threads take
# the cores from the ones still working: 2 threads ran the main pass's rasterization 5x slower
# than 1 (docs/performance.md, "Threads"). Sleeping at the barrier instead changes no bit (no
# kernel's result depends on the thread count). Set before numba loads OpenMP; a user's value wins.
_os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

from .pipeline import Frame, render  # noqa: E402

__all__ = ["Frame", "render", "__version__"]
