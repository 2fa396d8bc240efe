"""Which per-pixel path shades what, and running it: the one place that decides.

``RenderSettings.shading = "compiled"`` (the default) runs the compiled kernels
(``shading.materials_kernel``, ``shading.water_kernel``) where they cover the settings;
``"numpy"`` runs the vectorized reference shaders (``shading.materials``, ``shading.water``)
everywhere. Both read the same records (``shading.uniforms``) and give the same bits
(tests/test_compiled.py). The frame setup (``framesetup``) asks ``material`` and ``water`` once
per scene and hands the answer to ``shade_material`` / ``shade_water``. A kernel that meets a
lookup coordinate that is not finite reports it, and ``shade_material`` / ``shade_water`` then
run the reference over the same pixels, whose sampler names the problem. The callers (``passes.shade_pass``, ``pipeline._shade_water``) call
these and record the path they return.

The fragments the reference shaders take and the attribute table the kernels take are the
passes' (``passes.fragments``, ``passes.attribute_table``), one layer up: the callers hand them
in as functions, called only for the path that needs them, so no fragment is interpolated for a
kernel and no table is built for the reference.
"""

from __future__ import annotations

import numpy as np

from ..raster import scatter_rows
from ..scene.terrain import height_at
from . import materials as reference
from . import materials_kernel
from . import water as water_reference
from . import water_kernel


def material(mesh, scene) -> str:
    """"compiled" or "numpy": the path that shades ``mesh``'s material in ``scene``'s passes."""
    covered = materials_kernel.supports(mesh.material, mesh, scene)
    return "compiled" if scene.render.shading == "compiled" and covered else "numpy"


def water(scene) -> str:
    """"compiled" or "numpy": the path that shades ``scene``'s water."""
    return "compiled" if scene.render.shading == "compiled" and water_kernel.supports(scene) else "numpy"


def shade_material(mesh, scene, result, pixels, color, uniforms, *, via, table, blocks) -> str:
    """Shade ``mesh``'s ``pixels`` (flat indices) of the pass ``result`` into ``color``
    ((H*W, 3) float32) by the path ``via`` (what ``material`` picks: the frame setup asks it
    once per scene, ``FrameSetup.material_path``), and the reference where the kernel meets a
    coordinate that is not finite; returns the path that shaded them.

    ``uniforms``: the frame's ``FrameUniforms``; ``table()``: the mesh's attribute table
    (``passes.attribute_table``), for the kernel; ``blocks()``: the mesh's fragments at
    ``pixels`` in blocks (``passes.Fragments``), for the reference."""
    if via == "compiled" and (
            pixels.size == 0
            or materials_kernel.shade(mesh.material, result, mesh, table(), pixels, scene, color, uniforms)):
        return "compiled"
    for frag in blocks():
        scatter_rows(color, frag.pixels, reference.shade(mesh.material, frag, scene, mesh.texture, uniforms).T)
    return "numpy"


def shade_water(mesh, scene, main, pixels, refl, refr, time: float, out, uniforms, *, via, table, blocks) -> str:
    """The water shader (paper §2.3-§4) over ``mesh``'s ``pixels`` of the main pass ``main``,
    into ``out`` (``pipeline.WaterPixels``: the (H*W, 3) colour, the mask, the stages), by the
    path ``via`` (what ``water`` picks, once per scene: ``FrameSetup.water_path``), and the
    reference where the kernel meets a coordinate that is not finite; returns the path that
    shaded them.

    ``refl``/``refr``: the maps as Textures; ``uniforms``: the frame's ``Water`` record;
    ``table()`` and ``blocks()`` as ``shade_material``'s (the fragments with their clip
    positions). The depth falloff reads the terrain's height under each pixel."""
    if via == "compiled" and water_kernel.shade(
            main, mesh, table(), pixels, scene, refl, refr, out.color, out.mask, out.stages or None, uniforms):
        return "compiled"
    for frag in blocks():
        ground = None
        if scene.water.depth_falloff > 0.0 and scene.terrain_height is not None:
            ground = height_at(scene.terrain_height, scene.terrain_extent, frag.position[:, 0], frag.position[:, 2])
        shaded = water_reference.shade_water(frag, scene, refr, refl, time, terrain_height=ground, uniforms=uniforms)
        scatter_rows(out.color, frag.pixels, shaded["color"])
        out.mask[frag.pixels] = np.float32(1.0)
        for k, arr in out.stages.items():  # channels-first rows into the (H*W, k) stages
            scatter_rows(arr, frag.pixels, shaded[k])
    return "numpy"
