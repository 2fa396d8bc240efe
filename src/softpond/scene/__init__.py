"""The pond scene: data model, procedural default scene, TOML scene files, material shaders.

``default_scene(**overrides)`` builds the embedded demo scene (terrain with a pond basin, stone
columns in the water, sky dome, the demo's water grid and generated wave maps);
``load_scene(path)`` overrides it from a TOML file; every invalid input raises ``SceneError``.
"""

from __future__ import annotations


class SceneError(ValueError):
    """A scene cannot be built from its inputs (config file, image, value); one-line message."""


class SceneWarning(UserWarning):
    """A scene that renders but likely not as meant (a closed mesh facing inward); the command
    line prints it as one line, ``softpond: warning: ...``."""


# Submodules import SceneError from here, so it is defined before them.
from .config import load_scene  # noqa: E402
from .default import default_scene  # noqa: E402
from .model import Camera, Light, Material, Mesh, RenderSettings, Scene, Water  # noqa: E402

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
