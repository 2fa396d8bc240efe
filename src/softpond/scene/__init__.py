"""The pond scene: data model, procedural default scene and its textures, TOML scene files.

``default_scene(**overrides)`` builds the embedded demo scene (terrain with a pond basin, stone
columns in the water, sky dome, the demo's water grid and generated wave maps);
``load_scene(path)`` overrides it from a TOML file; every invalid input raises ``SceneError``.
"""

from __future__ import annotations


from .config import load_scene
from .default import default_scene
from .errors import SceneError, SceneWarning
from .model import Camera, Light, Material, Mesh, RenderSettings, Scene, Water

__all__ = [
    "Camera",
    "Light",
    "Material",
    "Mesh",
    "RenderSettings",
    "Scene",
    "SceneError",
    "SceneWarning",
    "Water",
    "default_scene",
    "load_scene",
]
