"""What a frame skips: one table that the pipeline writes ``Frame.stats["skipped"]`` from and
docs/stages.md ("What softpond skips") is generated from.

With ``RenderSettings.skip`` on (the default) softpond leaves out work that cannot change a pixel
of ``Frame.final``; each skip that applied to a frame is one entry of ``stats["skipped"]``, in
the form its row of ``SKIPS`` gives. ``skip = false`` (``softpond render --no-skip``) turns every
one off: nothing is left out, and the list is empty. tests/test_pipeline.py checks the bits of
``final`` with skipping on and off; tests/test_own_scenes.py checks that every entry a render
writes is a row here and that every row is written by some render.
"""

from __future__ import annotations

import re
from dataclasses import dataclass


@dataclass(frozen=True)
class Skip:
    entry: str  # the stats["skipped"] entry, with its variable parts in capitals (PASS, MESH, X0, ...)
    when: str  # when it applies
    effect: str  # what is left out, and what the frame's stages then hold
    pattern: str  # a regular expression that every such entry matches in full


NO_WATER = ("refraction_map", "reflection_map", "water_shader")  # written together

SKIPS = (
    Skip("refraction_map", "no water pixel is visible (the camera below the water plane sees its culled back "
         "face; the water out of view or hidden)", "the refraction map pass: its stages are the cleared target "
         "(the clear colour, depth 1)", r"refraction_map"),
    Skip("reflection_map", "as refraction_map, with it", "the reflection map pass, likewise", r"reflection_map"),
    Skip("water_shader", "as refraction_map, with it", "the water shader: the water stages are zero, `final` is "
         "the main pass's scene", r"water_shader"),
    Skip("refraction_map:outside the scissor [X0, Y0, X1, Y1]", "water is visible: the map is rendered only "
         "inside the rectangle of map pixels (x0, y0 inclusive, x1, y1 exclusive) that the water's lookups can "
         "reach (its projected uv bounds, widened by `ripple_scale` and one texel); written whenever the water is "
         "visible, also when the rectangle is the whole map", "the map outside the "
         "rectangle: the `refraction_map` stage holds the clear colour there (`stats[\"map_scissor\"]`)",
         r"refraction_map:outside the scissor \[\d+, \d+, \d+, \d+\]"),
    Skip("reflection_map:outside the scissor [X0, Y0, X1, Y1]", "as for the refraction map (the same rectangle)",
         "the reflection map outside it, likewise", r"reflection_map:outside the scissor \[\d+, \d+, \d+, \d+\]"),
    Skip("reflection_map:weight 0 at every water pixel", "`refract_bias` >= 1 with no bias map and no "
         "fall-off, and no stage that reads the reflection map is kept (`reflection_map`, `reflection_depth`, "
         "`reflect_color`): the Fresnel weight is exactly 1 at every pixel (`water.weightless_map`)",
         "the reflection map pass: the water shader samples one texel of the clear colour instead, which "
         "step 8 multiplies by 0", r"reflection_map:weight 0 at every water pixel"),
    Skip("refraction_map:weight 0 at every water pixel", "`refract_bias` <= -1 with no bias map, no stage that "
         "reads the refraction map kept, and the water shaded first has a Fresnel weight of exactly 0 at every "
         "pixel (else the map is drawn and the water shaded again)", "the refraction map pass, likewise",
         r"refraction_map:weight 0 at every water pixel"),
    Skip("PASS:MESH", "the bounding box of mesh MESH lies wholly outside one plane of pass PASS's frustum "
         "(`main`, `refraction`, `reflection`) or outside its clip plane: `main:water` with the water out of "
         "view, `main:columns` with the camera looking away from them, `refraction:MESH` for a mesh wholly above "
         "the water (the refraction map keeps what is below it), `reflection:MESH` for one wholly below",
         "drawing the mesh in that pass (the rasterizer would reject each of its triangles); its triangle ids "
         "stay reserved, so the id buffers are the same bits", r"(main|refraction|reflection):[^:]+"),
)


def scissored(map_name: str, scissor) -> str:
    """The entry of a map rendered only inside ``scissor``."""
    return f"{map_name}:outside the scissor {list(scissor)}"


def weightless(map_name: str) -> str:
    """The entry of a map that no water pixel weighs."""
    return f"{map_name}:weight 0 at every water pixel"


def culled(pass_name: str, mesh_name: str) -> str:
    """The entry of a mesh not drawn in a pass."""
    return f"{pass_name}:{mesh_name}"


def row_of(entry: str) -> Skip | None:
    """The row of ``SKIPS`` an entry of ``stats["skipped"]`` is written by (None: none)."""
    return next((s for s in SKIPS if re.fullmatch(s.pattern, entry)), None)


def markdown() -> str:
    """The table of docs/stages.md's "What softpond skips" (scripts/make_reference_pages.py)."""
    rows = [f"| `{s.entry}` | {s.when} | {s.effect} |" for s in SKIPS]
    return "\n".join(["| `stats[\"skipped\"]` entry | when | what is left out |", "| --- | --- | --- |", *rows])
