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

The inputs each path reads are built here, one layer below the passes and above the module
that makes them (``softpond.fragments``): the attribute table for a kernel, the fragments for
the reference, each only for the path that needs it (no fragment is interpolated for a kernel,
no table built for the reference), so the data flows one way: passes -> path -> shader.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ..fragments import SHADE_BLOCK, attribute_table, fragments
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


# The ``[water]`` settings the compiled water kernel was written for (``shading.water_kernel``).
# A scene that moves any other water setting off its default (an option added after the kernel,
# docs/extending.md) has its water shaded by the reference, which reads the record by name: the
# kernel never draws a setting it does not know as if it were not set, and a new option needs no
# edit of the kernel to be drawn right.
KERNEL_WATER_SETTINGS = frozenset((
    "height", "grid", "spacing", "tex_scale", "wave_velocity0", "wave_velocity1", "refract_bias", "refract_power",
    "ripple_scale", "material", "profile", "impurity_color", "murk", "bias_map", "bias_map_scale", "depth_falloff",
    "distance_falloff", "wave_map0", "wave_map1",
))


def unknown_to_kernel(water_settings) -> list[str]:
    """The water settings ``KERNEL_WATER_SETTINGS`` does not name that are off their defaults."""
    out = []
    for f in dataclasses.fields(water_settings):
        if f.name in KERNEL_WATER_SETTINGS:
            continue
        default = f.default if f.default_factory is dataclasses.MISSING else f.default_factory()
        if default is dataclasses.MISSING or not np.array_equal(np.asarray(getattr(water_settings, f.name)),
                                                                np.asarray(default)):
            out.append(f.name)
    return out


def water(scene) -> str:
    """"compiled" or "numpy": the path that shades ``scene``'s water (the reference also for a
    water setting the kernel does not know, ``KERNEL_WATER_SETTINGS``)."""
    covered = water_kernel.supports(scene) and not unknown_to_kernel(scene.water)
    return "compiled" if scene.render.shading == "compiled" and covered else "numpy"


def shade_material(mesh, scene, result, pixels, color, uniforms, *, via) -> str:
    """Shade ``mesh``'s ``pixels`` (flat indices) of the pass ``result`` into ``color``
    ((H*W, 3) float32) by the path ``via`` (what ``material`` picks: the frame setup asks it
    once per scene, ``FrameSetup.material_path``), and the reference where the kernel meets a
    coordinate that is not finite; returns the path that shaded them.

    ``uniforms``: the frame's ``FrameUniforms``. The kernel reads the mesh's attribute table
    (``fragments.attribute_table``), the reference its fragments at ``pixels``, interpolated
    here block by block."""
    if via == "compiled" and (
            pixels.size == 0
            or materials_kernel.shade(mesh.material, result, mesh, attribute_table(mesh)[0], pixels, scene, color,
                                      uniforms)):
        return "compiled"
    for i in range(0, pixels.shape[0], SHADE_BLOCK):
        frag = fragments(result, mesh, pixels[i:i + SHADE_BLOCK], derivatives=scene.render.derivatives)
        scatter_rows(color, frag.pixels, reference.shade(mesh.material, frag, scene, mesh.texture, uniforms).T)
    return "numpy"


def shade_water(mesh, scene, main, pixels, refl, refr, time: float, out, uniforms, *, via, frag=None) -> str:
    """The water shader (paper §2.3-§4) over ``mesh``'s ``pixels`` of the main pass ``main``,
    into ``out`` (``pipeline.WaterPixels``: the (H*W, 3) colour, the mask, the stages), by the
    path ``via`` (what ``water`` picks, once per scene: ``FrameSetup.water_path``), and the
    reference where the kernel meets a coordinate that is not finite; returns the path that
    shaded them.

    ``refl``/``refr``: the maps as Textures; ``uniforms``: the frame's ``Water`` record; the
    kernel reads the attribute table as ``shade_material``'s; ``frag``: the fragments at
    ``pixels`` with their clip positions when the caller made them for the reference (``pipeline._visible_water``), else
    made here if the reference runs. The depth falloff reads the terrain's height under each pixel."""
    if via == "compiled" and water_kernel.shade(
            main, mesh, attribute_table(mesh)[0], pixels, scene, refl, refr, out.color, out.mask, out.stages or None,
            uniforms):
        return "compiled"
    if frag is None:
        frag = fragments(main, mesh, pixels, derivatives=scene.render.derivatives, clip=True)
    for block in frag.blocks(SHADE_BLOCK):
        ground = None
        if scene.water.depth_falloff > 0.0 and scene.terrain_height is not None:
            ground = height_at(scene.terrain_height, scene.terrain_extent, block.position[:, 0], block.position[:, 2])
        shaded = water_reference.shade_water(block, scene, refr, refl, time, terrain_height=ground, uniforms=uniforms)
        scatter_rows(out.color, block.pixels, shaded["color"])
        out.mask[block.pixels] = np.float32(1.0)
        for k, arr in out.stages.items():  # channels-first rows into the (H*W, k) stages
            scatter_rows(arr, block.pixels, shaded[k])
    return "numpy"
