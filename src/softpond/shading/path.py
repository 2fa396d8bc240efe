"""Which per-pixel path shades what: the one place that decides.

``RenderSettings.shading = "compiled"`` (the default) runs the compiled kernels
(``compiled.materials``, ``compiled.water``) where they cover the settings; ``"numpy"`` runs the
vectorized reference shaders (``scene.materials``, ``water``) everywhere. Both read the same
records (``shading.uniforms``) and give the same bits (tests/test_compiled.py). A kernel that
meets a lookup coordinate that is not finite reports it, and its caller then runs the
reference, whose sampler names the problem: that fallback is the callers' (``passes.shade_pass``,
``pipeline._shade_water``), the choice is made here.
"""

from __future__ import annotations


def material(mesh, scene) -> str:
    """"compiled" or "numpy": the path that shades ``mesh``'s material in ``scene``'s passes."""
    from . import materials_kernel as kernels

    return "compiled" if scene.render.shading == "compiled" and kernels.supports(mesh.material, mesh, scene) else "numpy"


def water(scene) -> str:
    """"compiled" or "numpy": the path that shades ``scene``'s water."""
    from . import water_kernel as kernel

    return "compiled" if scene.render.shading == "compiled" and kernel.supports(scene) else "numpy"
