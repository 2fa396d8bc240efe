"""From "a port fails" to "why": the first stage beyond tolerance, and what usually causes it.

Every stage inherits the errors of the stages before it, so the stage that locates a port's bug
is the *first* one, in pipeline order (``stages.STAGES``), that is beyond the profile's
tolerance, whether it decides the verdict or is only reported (docs/porting.md, "Profiles").
``first_failing`` finds it in a report of ``compare.run`` and attaches the troubleshooting row
that matches its pattern; ``TROUBLESHOOTING`` is the one table of those rows, which
docs/porting.md shows between ``<!-- troubleshooting:begin -->`` and ``<!-- troubleshooting:end -->``
(``markdown_table``; tests/test_diagnose.py keeps the page and the table the same).

A row matches when the first stage beyond tolerance is its ``stage`` and every stage of its
``passing`` that the report compared passed (the maps right, the lookup wrong); the first row
that matches wins, and a stage with no row of its own gets ``GENERIC``.

Where a port first departs (``first_departing``): the profile's allowance (0.5% of a stage's
pixels beyond 3/255) is there for the reference ports' own noise, and a bug that spoils fewer
pixels than that passes it: black texels in 0.3% of a map pass, and the first stage beyond
tolerance is a later one, whose row then gives advice that does not fit. So compare also names
the first stage, in pipeline order, whose differences are far outside its own noise: a
``QUIET`` stage (the reference ports, on every golden case and device measured, stay within
``QUIET_NOISE``/255 there outside the edge mask: docs/porting.md's agreement tables, which
tests/test_diagnose.py reads) with any counted pixel beyond ``DEPART``/255, eight times that
noise. The other stages (the point-sampled wave normal and what follows from it, the
supersampled frame) are judged by the profile alone. When the port departs no later than its
first stage beyond tolerance, the troubleshooting row is the departure's; a departure does not
change the verdict.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

from ..stages import NAMES


@dataclass(frozen=True)
class Row:
    stage: str  # the first stage beyond tolerance this row explains
    passing: tuple[str, ...]  # stages that pass in this pattern (those compared)
    symptom: str
    look_first: str
    then: str
    cause: str

    @property
    def pattern(self) -> str:
        p = f"`{self.stage}`"
        if self.passing:
            p += " while " + ", ".join(f"`{s}`" for s in self.passing) + " pass"
        return p


TROUBLESHOOTING: tuple[Row, ...] = (
    Row("refraction_map", (), "the ground seen through the water is missing, cut in the wrong place or the wrong tint",
        "`refraction_map` against the kit's", "the refraction pass's `clip_plane`, cull modes and scissor",
        "the clip plane not set, set in world instead of clip space, or with the wrong sign; the terrain's mud tint "
        "under the water missing; a sampler's address mode or mip levels not the kit's"),
    Row("reflection_map", (), "the reflection is upside down, shifted or mirrored the wrong way; ground or column feet "
        "appear in it; it shows the insides of objects, or nothing",
        "`reflection_map` against the kit's", "the pass's `clip_plane` and cull modes in the manifest",
        "the mirror matrix applied after the view instead of before it; the clip plane not set, in world space or "
        "with the wrong sign; culling not flipped in the reflection pass"),
    Row("scene", (), "the terrain, columns or sky are wrong away from the water",
        "`scene`", "the passes' cull modes and the textures' sampler states",
        "the windings swapped (`glFrontFace(GL_CW)` for D3D data); an address mode not the kit's (clamp where it "
        "wraps); mips generated instead of the kit's levels; the LOD bias ignored"),
    Row("depth", (), "the whole frame is off by one pixel or at edges only", "`depth`, `water_mask`",
        "the edge mask (`--heatmap`)", "pixel centres not at +0.5, the fill rule, or positions not snapped like the "
        "kit's; clip-space z not remapped (`z' = 2z - w` in GL)"),
    Row("water_mask", (), "the water covers a few pixels more or less than softpond's", "`water_mask`",
        "`depth`, the edge mask (`--heatmap`)", "pixel centres not at +0.5, the fill rule, the depth test or the "
        "water drawn before the scene"),
    Row("wave_normal", (), "the wave normals differ, by a few LSB everywhere or wholly",
        "`wave_normal`", "the kit's textures' `lod_bias` and mip levels, the wave offsets",
        "the hardware's LOD instead of the spec's formula (`textureLod` with λ from `dFdx`/`dFdy`); mips generated "
        "instead of the kit's; a missing LOD bias; derivatives taken in other quads (an odd target height with a "
        "bottom-up origin); the offsets not wrapped; normals not expanded by 2n - 1"),
    Row("projected_uv", (), "the reflection and refraction slide against the scene as the camera moves",
        "`projected_uv`", "the clip position the water shader receives",
        "not divided by w per pixel; the paper's v (down) not used: `v = -0.5 y/w + 0.5`; z or y remapped before "
        "the coordinates are taken"),
    Row("perturbation", (), "the ripples are too strong, too weak or lean one way; streaks at the bottom edge of the "
        "water", "`perturbation`", "`wave_normal`, then `projected_uv` near the bottom rows",
        "ripple scale components swapped; `vPerturbMod` (1 - abs(v)^10) missing or on u"),
    Row("refract_color", ("refraction_map", "projected_uv", "perturbation"),
        "the maps and the coordinates are right, but the water shows the wrong part of the refraction map or the "
        "wrong colour", "`refract_color`", "the map lookup and the murk blend",
        "the lookup of a bottom-up render target (GL) not at `(u, 1 - v)`, or a top-down one (D3D, Vulkan, WebGPU) "
        "flipped; the maps' sampler not clamping; the murk blend missing, on the wrong map, or after the lookup "
        "instead of before `refract_color`"),
    Row("reflect_color", ("reflection_map", "projected_uv", "perturbation"),
        "the maps and the coordinates are right, but the water shows the wrong part of the reflection map",
        "`reflect_color`", "the map lookup",
        "the lookup of a bottom-up render target (GL) not at `(u, 1 - v)`, or a top-down one flipped; the maps "
        "swapped; the maps' sampler not clamping"),
    Row("fresnel", (), "the water is too reflective, or too transparent", "`fresnel`",
        "`wave_normal`, then the view vector (eye minus the interpolated world position, in tangent space: not a "
        "stage; compute it in your port and compare against `fresnel`'s formula)",
        "refract bias or power not uploaded; the to-eye vector not normalized or not in tangent space (T = (1, 0, 0), "
        "B = (0, 0, -1), N = (0, 1, 0)); `pow` of a negative dot product (clamp at 0 first); a falloff missing"),
    Row("specular", (), "the highlights are in the wrong place, too wide or missing", "`specular`",
        "`wave_normal`, the light direction", "the reflected light vector's sign; the specular power, the material's "
        "or the light's specular colour not uploaded; the term not zeroed where the light is behind the normal"),
    Row("final", (), "every intermediate stage is right but the frame is not", "`final`", "`scene` outside the water",
        "the blend of the two lookups the wrong way round; the material's ambient and diffuse terms (the `luna-demo` "
        "profile drops the ambient); no saturation before the 8-bit store; the rows written bottom-up; a supersampled "
        "frame not box-filtered"),
)
GENERIC = Row("", (), "a stage differs", "that stage (docs/stages.md says what it holds)",
              "the stages before it that the port did not write", "spec.md's formulas for that stage")

assert all(r.stage in NAMES and set(r.passing) <= set(NAMES) for r in TROUBLESHOOTING)

# The departure rule (module docstring), in 1/255 steps (a data stage's own units times 255).
QUIET_NOISE = 8  # a stage is quiet when every reference port's worst difference there is at most this
DEPART = 8 * QUIET_NOISE  # a counted pixel beyond this in a quiet stage: the port departs there
# The quiet stages, from the "max abs: worst" columns of docs/porting.md's agreement tables
# (scripts/port_agreement.py: ports/gl, ports/wgpu and ports/webgl on Mesa, SwiftShader and an
# NVIDIA GPU; the worst quiet stage is 4.5/255). Not quiet: wave_normal, fresnel, specular and
# final, which the point-sampled wave maps of wave_nearest (a GPU's conforming neighbour texels)
# and the resolve of supersample_2 move.
QUIET: tuple[str, ...] = ("refraction_map", "refraction_depth", "reflection_map", "reflection_depth", "scene",
                          "depth", "water_mask", "projected_uv", "perturbation", "refract_color", "reflect_color")
assert set(QUIET) <= set(NAMES)


def pipeline_order(names) -> list[str]:
    """Stage names in pipeline order (``stages.STAGES``), unknown names after, as given."""
    names = list(names)
    known = [n for n in NAMES if n in names]
    return known + [n for n in names if n not in NAMES]


def departs(name: str, r: dict) -> bool:
    """Whether stage ``name``'s result ``r`` (compare's) is far outside its noise (module docstring)."""
    return name in QUIET and not r["note"] and r.get("departing_pixels", 0) > 0


def matching_row(stage: str, results: dict) -> Row:
    """The troubleshooting row of the pattern: ``stage`` first beyond, ``results`` the stages'
    results; a stage of ``passing`` that departs does not pass (a map with black texels in 0.3%
    of it is not "the maps right")."""
    for row in TROUBLESHOOTING:
        if row.stage == stage and all(results[s]["passed"] and not departs(s, results[s])
                                      for s in row.passing if s in results and not results[s]["note"]):
            return row
    return GENERIC


def _hints(stage: str, results: dict) -> dict:
    """The troubleshooting fields of ``stage``'s row, with its pattern (``first_failing``'s)."""
    row = matching_row(stage, results)
    trouble = {k: v for k, v in asdict(row).items() if k not in ("stage", "passing")}
    trouble["pattern"] = row.pattern if row.stage else f"`{stage}`"
    return trouble


def first_departing(report: dict, hints: bool = True) -> dict | None:
    """The first stage, in pipeline order, where a ``compare.run`` report's port departs: a
    ``QUIET`` stage with a counted pixel beyond ``DEPART``/255, whether it passed or not; None
    when there is none. A dict: ``stage``, ``kind``, ``decides``, ``passed``, ``pixels`` (counted
    pixels beyond the limit) of ``counted``, ``worst`` (the stage's max abs difference),
    ``limit`` and ``noise`` (``DEPART``/255 and ``QUIET_NOISE``/255), ``reason`` (in words) and
    ``troubleshooting`` (its row's fields; None without ``hints``)."""
    results = report["stages"]
    for name in pipeline_order(results):
        r = results[name]
        if not departs(name, r):
            continue
        worst = f"{r['max_abs'] * 255:.1f}/255" if r["kind"] != "data" else f"{r['max_abs']:.3g}"
        reason = (f"{r['departing_pixels']} of {r['counted_pixels']} counted pixels beyond {DEPART}/255"
                  + (" (in its own units)" if r["kind"] == "data" else "")
                  + f", worst {worst}, where the reference ports stay within {QUIET_NOISE}/255")
        return dict(stage=name, kind=r["kind"], decides=bool(r["gated"]), passed=bool(r["passed"]),
                    pixels=int(r["departing_pixels"]), counted=int(r["counted_pixels"]), worst=r["max_abs"],
                    limit=DEPART / 255.0, noise=QUIET_NOISE / 255.0, reason=reason,
                    troubleshooting=_hints(name, results) if hints else None)
    return None


def hints_stage(report: dict) -> str | None:
    """The stage the troubleshooting keys on: where the port first departs when that is no later
    (pipeline order) than its first stage beyond tolerance, else that stage; None for neither."""
    results = report["stages"]
    order = pipeline_order(results)
    failing = next((n for n in order if not results[n]["passed"]), None)
    departing = next((n for n in order if departs(n, results[n])), None)
    if departing is None or (failing is not None and order.index(failing) < order.index(departing)):
        return failing
    return departing


def first_failing(report: dict, hints: bool = True) -> dict | None:
    """The first stage beyond tolerance of a ``compare.run`` report, in pipeline order, or None.

    A dict: ``stage``, ``kind``, ``decides`` (whether it decides the verdict under the profile),
    ``reasons``, ``not_compared_before`` (the stages before it that TEST lacked: the stage that
    locates the bug may be one of them), ``hints_for`` (``hints_stage``: this stage, or an earlier
    one where the port departs) and ``troubleshooting`` (that stage's row's fields; None without
    ``hints``: two of softpond's own stage folders differ by a change made on purpose, not by a
    port's bug). A stage "beyond tolerance" is one that did not pass, compared or missing while
    deciding.
    """
    results = report["stages"]
    order = pipeline_order(results)
    for i, name in enumerate(order):
        r = results[name]
        if r["passed"]:
            continue
        known = set(results) | set(report.get("missing", ()))  # the stages the comparison looked for
        before = NAMES[:NAMES.index(name)] if name in NAMES else order[:i]
        not_compared = [n for n in before if n in known and (n not in results or results[n]["note"])]
        keyed = hints_stage(report)
        return dict(stage=name, kind=r["kind"], decides=bool(r["gated"]), reasons=list(r["reasons"]) or [r["note"]],
                    not_compared_before=not_compared, hints_for=keyed,
                    troubleshooting=_hints(keyed, results) if hints else None)
    return None


def headline(first: dict | None, passed: bool, departure: dict | None = None) -> str:
    """The first stage beyond tolerance and the usual cause of the stage the hints key on; a
    second line for where the port first departs (``first_departing``) when that is another stage."""
    if first is None:
        line = "first stage beyond tolerance: none (every compared stage is within the profile)"
    else:
        how = "decides" if first["decides"] else "reported only" + ("; the deciding stages pass" if passed else "")
        line = f"first stage beyond tolerance (pipeline order): {first['stage']} ({how}): {'; '.join(first['reasons'])}"
        if departure is not None and departure["stage"] == first["stage"]:
            line += f"; the port departs here: {departure['reason']}"
        if first.get("hints_for", first["stage"]) == first["stage"]:
            line += _advice(first["troubleshooting"])
        elif first["troubleshooting"] is not None:
            line += f" (the hints are for where the port first departs, {first['hints_for']}: below)"
        if first["not_compared_before"]:
            line += f" (not in TEST, so not judged before it: {', '.join(first['not_compared_before'])})"
    if departure is None or (first is not None and departure["stage"] == first["stage"]):
        return line
    how = "decides" if departure["decides"] else "reported only"
    how += ", within the profile" if departure["passed"] else ", beyond the profile"
    second = f"where the port first departs (pipeline order): {departure['stage']} ({how}): {departure['reason']}"
    if first is None or first.get("hints_for") == departure["stage"]:
        second += _advice(departure["troubleshooting"])
    return line + "\n" + second


def _advice(t: dict | None) -> str:
    if t is None:
        return ""
    return f" -- look first at {_plain(t['look_first'])}, then {_plain(t['then'])}; usual cause: {_plain(t['cause'])}"


def _plain(text: str) -> str:
    return text.replace("`", "")


def markdown_table() -> str:
    """docs/porting.md's troubleshooting table, from ``TROUBLESHOOTING``."""
    lines = ["| symptom | compare's first stage beyond tolerance | look first at | then at | usual cause |",
             "| --- | --- | --- | --- | --- |"]
    for r in TROUBLESHOOTING:
        lines.append(f"| {r.symptom} | {r.pattern} | {r.look_first} | {r.then} | {r.cause} |")
    return "\n".join(lines)
