"""The stages of a frame: one table that the pipeline, export, compare, golden and docs read.

A stage is an array a frame keeps by name (``Frame.stages``), one step of the paper's pipeline
made visible: the two maps of paper §2.1 and §2.2, the main pass, and the water shader's
intermediate values of paper §2.3-§4. Each ``Stage`` says where it comes from, its channels,
what kind of value it holds (which decides how ``softpond compare`` treats it), its name in the
paper or the demo's shader, what it means, and how its PNG preview encodes it. The order of
``STAGES`` is the order of the pipeline and of every listing.
"""

from __future__ import annotations

from dataclasses import dataclass

# Kinds (softpond compare): "color" a colour image a GPU writes to an 8-bit target; "unit" a
# [0, 1] intermediate; "data" vectors, coordinates and depths, compared in their own units.
KINDS = ("color", "unit", "data")
# Sources: the pass whose visibility buffer the stage is read from; "water" the water shader,
# over the main pass's water pixels (zero elsewhere).
SOURCES = ("refraction", "reflection", "main", "water")
# PNG previews (image.stage_preview): how a stage's values become 8-bit pixels.
PREVIEWS = {
    "as is": "the values, clamped to [0, 1] (one channel as grey)",
    "depth": "stretched per frame: (d - min) / (largest d below 1 - min); cleared pixels white",
    "vector": "0.5 + 0.5 v per channel; black where the vector is zero (no water)",
    "signed": "0.5 + 0.5 v / m per channel, m the largest absolute value in the frame (scaled per frame)",
    "uv": "(u, v, 0) as red and green, clamped to [0, 1]",
}


@dataclass(frozen=True)
class Stage:
    name: str
    source: str  # one of SOURCES
    channels: tuple[str, ...]  # empty: a single-channel (H, W) array
    kind: str  # one of KINDS
    paper: str  # its name in the paper or the demo's shader ("" when it has none)
    meaning: str
    preview: str = "as is"  # a key of PREVIEWS

    @property
    def depth(self) -> int:
        """Channels per pixel (1 for an (H, W) stage)."""
        return max(1, len(self.channels))

    @property
    def per_water_pixel(self) -> bool:
        """Computed by the water shader for each water pixel (zero elsewhere)."""
        return self.source == "water" and self.name != "final"


RGB = ("r", "g", "b")
STAGES: tuple[Stage, ...] = (
    Stage("refraction_map", "refraction", RGB, "color", "refraction map",
          "the refraction pass's colour target: the scene below the water plane (paper §2.1)"),
    Stage("refraction_depth", "refraction", (), "data", "", "its window depth, 1 where cleared", "depth"),
    Stage("reflection_map", "reflection", RGB, "color", "reflection map",
          "the reflection pass's colour target: the scene mirrored about the water plane (paper §2.2)"),
    Stage("reflection_depth", "reflection", (), "data", "", "its window depth, 1 where cleared", "depth"),
    Stage("scene", "main", RGB, "color", "",
          "the main pass without the water's colour: the water still hides what is behind it, "
          "and its pixels hold the clear colour"),
    Stage("depth", "main", (), "data", "", "the main pass's window depth (water included)", "depth"),
    Stage("water_mask", "main", (), "unit", "", "1 where the water is visible"),
    Stage("wave_normal", "water", ("x", "y", "z"), "data", "normalT",
          "the averaged wave normal in tangent space (paper §3)", "vector"),
    Stage("projected_uv", "water", ("u", "v"), "data", "projTexC",
          "the projective texture coordinates (u, v), v down (paper §2)", "uv"),
    Stage("perturbation", "water", ("u", "v"), "data", "perturbVec",
          "the ripple offset added to projected_uv: normalT.xz times the ripple scale (paper §3)", "signed"),
    Stage("refract_color", "water", RGB, "unit", "refractColor",
          "the refraction map sampled at the perturbed coordinates, after the murk blend (paper §2.3)"),
    Stage("reflect_color", "water", RGB, "unit", "reflectColor",
          "the reflection map sampled at the perturbed coordinates"),
    Stage("fresnel", "water", (), "unit", "refractWt",
          "the refraction weight, saturate(refract bias + (toEye . normalT)^refract power) (paper §4)"),
    Stage("specular", "water", RGB, "unit", "specular",
          "the specular term t * material spec * light spec (dark: its preview is not scaled)"),
    Stage("final", "water", RGB, "color", "",
          "the frame: the scene with the shaded water, saturated (box-filtered when supersampled)"),
)

BY_NAME: dict[str, Stage] = {s.name: s for s in STAGES}
NAMES: tuple[str, ...] = tuple(BY_NAME)
# The water shader's per-pixel outputs, in table order (water.shade_water returns these).
WATER_STAGES: tuple[str, ...] = tuple(s.name for s in STAGES if s.per_water_pixel)
# Stages whose values are looked up in the maps (compare masks the maps' edges carried onto them).
MAP_SAMPLED: tuple[str, ...] = ("refract_color", "reflect_color", "final")

assert all(s.kind in KINDS and s.source in SOURCES and s.preview in PREVIEWS for s in STAGES)
assert set(MAP_SAMPLED) <= set(NAMES)
