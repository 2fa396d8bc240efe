"""A physically based reference for the water (issue 18, docs/physics.md): the reflected and
Snell-refracted rays of every water pixel traced through a BVH of the scene, weighted by the
exact dielectric Fresnel reflectance, shaded with the passes' materials."""

from .optics import AIR_IOR, WATER_IOR, critical_angle_deg, fresnel, refract
from .render import COMPONENTS, STAGE_NAMES, STAGES, PhysicalFrame, physical_options, render_physical

__all__ = ["AIR_IOR", "COMPONENTS", "STAGES", "STAGE_NAMES", "WATER_IOR", "PhysicalFrame", "critical_angle_deg",
           "fresnel", "physical_options", "refract", "render_physical"]
