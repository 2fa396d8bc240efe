"""The compiled per-pixel path (issue 15; docs/performance.md): each material's pixel shader,
from the visibility buffer to the colour, as one numba loop over its pixels.

``RenderSettings.shading = "compiled"`` (the default) runs these; ``"numpy"`` runs the
vectorized reference shaders (``scene.materials``, ``water``), which the walkthrough teaches
from and tests hold this path to bit for bit. Settings a kernel does not cover fall back to the
reference (``materials.supports``, ``water.supports`` say which; ``shading.path`` asks them,
the one place that picks the path). The kernels take their constants as the records of
``shading.uniforms``, their textures and fragments as ``common.Tex`` and ``common.Frags``.
"""
