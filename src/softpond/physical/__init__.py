"""A physically based reference for the water (docs/physics.md): the reflected and
Snell-refracted rays of every water pixel traced through a BVH of the scene, weighted by the
exact dielectric Fresnel reflectance, shaded with the passes' materials.

``render_physical(scene, time, ior=..., components=..., normal_scale=...)`` returns a
``PhysicalFrame`` (its stages, and per water pixel the ``rays``); ``softpond render --physical``
on the command line. ``fresnel``, ``refract`` and ``critical_angle_deg`` are the optics the rays
use, for checks of your own; ``transmitted_radiance_scale`` converts the refracted term to the
radiance convention of renderers that scale it by 1/n² (Mitsuba 3: tests/test_mitsuba.py)."""

from .optics import AIR_IOR, WATER_IOR, critical_angle_deg, fresnel, refract, transmitted_radiance_scale
from .render import COMPONENTS, STAGE_NAMES, STAGES, PhysicalFrame, physical_options, render_physical

__all__ = ["AIR_IOR", "COMPONENTS", "STAGES", "STAGE_NAMES", "WATER_IOR", "PhysicalFrame", "critical_angle_deg",
           "fresnel", "physical_options", "refract", "render_physical", "transmitted_radiance_scale"]
