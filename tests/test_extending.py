"""docs/extending.md against the code: what a new water option touches.

The page lists the source files that read the water's record (``shading.uniforms.Water``) by
field name; the test finds them in the code and compares, so the page's count of files a new
water option touches cannot drift from what the code needs. It also holds the kernels to
named fields: no numbered slot of a constants array is read in a kernel (``shading/*_kernel.py``)."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

from softpond.shading.uniforms import Water

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "src" / "softpond"
PAGE = ROOT / "docs" / "extending.md"
RECORD_NAMES = ("u", "uniforms", "records")  # how the code names a frame's records


def _reads(tree: ast.AST, fields: set[str]) -> set[str]:
    """The fields of the water record read in ``tree``: ``u.<field>`` or ``<records>.water.<field>``."""
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute) and node.attr in fields:
            v = node.value
            if isinstance(v, ast.Name) and v.id == "u":
                out.add(node.attr)
            elif (isinstance(v, ast.Attribute) and v.attr == "water" and isinstance(v.value, ast.Name)
                  and v.value.id in RECORD_NAMES):
                out.add(node.attr)
    return out


def readers() -> dict[str, set[str]]:
    """Source file (relative to the repository) -> the water record's fields it reads."""
    fields = set(Water._fields)
    found = {}
    for path in sorted(SRC.rglob("*.py")):
        got = _reads(ast.parse(path.read_text()), fields)
        if got:
            found[str(path.relative_to(ROOT))] = got
    return found


def page_list() -> list[str]:
    text = PAGE.read_text()
    block = re.search(r"<!-- water-record-readers:begin -->\n(.*?)<!-- water-record-readers:end -->", text, re.S)
    assert block, "docs/extending.md: the water-record-readers block is missing"
    return re.findall(r"^- `([^`]+)`", block.group(1), re.M)


def test_the_page_lists_the_files_that_read_the_water_record():
    found = readers()
    assert sorted(page_list()) == sorted(found), (
        f"docs/extending.md lists {sorted(page_list())}, the code reads the water record in {sorted(found)}")


def test_every_field_is_read_where_its_formula_is():
    """Each field is read by the NumPy shader or its kernel (a field nobody reads is dead, one
    read elsewhere only would be a formula outside the shader's two files)."""
    found = readers()
    shaders = found.get("src/softpond/shading/water.py", set()) | found.get("src/softpond/shading/water_kernel.py", set())
    assert set(Water._fields) == shaders, sorted(set(Water._fields) - shaders)


def test_the_scan_sees_a_new_reader(tmp_path):
    """The scan is not vacuous: a module that reads a field is found, one that reads the
    scene's setting of the same name is not."""
    fields = set(Water._fields)
    assert _reads(ast.parse("def f(u):\n    return u.murk * 2\n"), fields) == {"murk"}
    assert _reads(ast.parse("def f(uniforms):\n    return uniforms.water.tex_scale\n"), fields) == {"tex_scale"}
    assert _reads(ast.parse("def f(scene):\n    return scene.water.murk\n"), fields) == set()


def test_no_kernel_reads_a_numbered_constant():
    """The kernels read their constants by name (``u.refract_bias``), not as ``k[12]``/``v3[4, 0]``."""
    bad = []
    for path in sorted((SRC / "shading").glob("*kernel*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if not isinstance(node, ast.Subscript):
                continue
            v, index = node.value, node.slice.elts[0] if isinstance(node.slice, ast.Tuple) else node.slice
            table = ((isinstance(v, ast.Name) and v.id in ("k", "v3", "consts", "lit", "ss", "edges"))
                     or (isinstance(v, ast.Attribute) and v.attr == "edges"))
            if table and isinstance(index, ast.Constant):  # a row by number, not by its name (MUD, ...)
                bad.append(f"{path.name}:{node.lineno}: {ast.unparse(node)}")
    assert not bad, bad


def test_the_kit_carries_every_field_of_every_record(tmp_path):
    """A new record field reaches the port kit by itself: the manifest's ``uniforms`` holds the
    frame's records field by field, with the values the shaders read."""
    import json

    import numpy as np

    from softpond.pipeline import frame_scene
    from softpond.shading.uniforms import frame_uniforms
    from softpond.tools.export import write_kit

    scene, t = frame_scene(None, 1.25, size=(24, 16), murk=0.25)
    write_kit(scene, t, tmp_path / "kit")
    kit = json.loads((tmp_path / "kit" / "manifest.json").read_text())["uniforms"]
    records = frame_uniforms(scene, t, (24, 16))
    assert set(kit) == set(records._fields)
    for name, record in records._asdict().items():
        assert set(kit[name]) == set(record._fields), name
        for field, value in record._asdict().items():
            got, want = np.asarray(kit[name][field], np.float64), np.asarray(value, np.float64)
            assert np.array_equal(got.ravel(), want.ravel()), (name, field)  # (0, 3) is [] in JSON
    assert kit["water"]["murk_color"] == [float(np.float32(0.25) * np.float32(c))
                                          for c in scene.water.impurity_color]


# The per-pixel formulas: written once, in shading/formulas.py, which the kernels compile. Every
# field of every shader record is combined only there: elsewhere it is an argument of a formula
# (or of a function that hands it to one, or of a lookup or pow), a switch, or a comparison.
def _formula_names() -> set[str]:
    import inspect

    from softpond.shading import formulas

    return {n for n, f in vars(formulas).items() if inspect.isfunction(f) and f.__module__ == formulas.__name__
            and not n.startswith("_")}


BLENDS = ("murk_mix", "final_mix")
BLEND_FIELDS = {"murk", "murk_color", "diffuse", "ambient", "light_diffuse", "light_ambient", "luna_demo"}
BLEND_CALLERS = {"murk_mix", "final_mix", "_murk_mix", "_final_mix"}
# How the shaders name a record: the water's (and the frame's) ``u``, the terrain's ``t``, the
# column's ``c``, the sky's ``p``, the light's ``light``.
RECORD_HOLDERS = ("u", "t", "c", "p", "light")
# What takes a field whole without combining it: the reference's thin wrappers of a formula
# (``_dot3``, ``_smoothstep``, ``_lit``, ``fresnel_weight``, ``c3``; the kernels' ``_n_dot_l``), the probe's row (``add``), the lookups and the pow, ``type`` and ``np.full``.
CONSUMERS = {"type", "c3", "full", "add", "_dot3", "_dot", "fresnel_weight", "_smoothstep", "_lit", "_tex", "_terrain_layers", "pow",
             "pow_s32_block", "lod", "lookup", "lookup_pair", "smoothstep", "normalize", "_n_dot_l"}
# Fields that are texture coordinates' scale and offset or the eye, which the sampler's footprint
# and the to-eye vector take as plain coordinates (no shading formula of the paper).
COORDINATE_FIELDS = {"tex_scale", "wave_offset0", "wave_offset1", "tile", "eye", "map_du", "map_dv", "lod_bias"}


def record_fields() -> set[str]:
    from softpond.shading.uniforms import Light, Sky, Surface

    return (set(Water._fields) | set(Light._fields) | set(Surface._fields) | set(Sky._fields)) - COORDINATE_FIELDS


def _blend_restatements(tree: ast.AST, fields=frozenset(BLEND_FIELDS), holders=("u",),
                        callers=frozenset(BLEND_CALLERS)) -> list[str]:
    """Where ``tree`` uses a field of ``fields`` (``<holder>.<field>``, ``<holder>.<field>[i]``,
    or a name bound to one) other than as an argument of a call of ``callers``, a switch
    (``if u.bias_map``, ``u.murk > 0``) or ``type(u.murk)``: the places that would restate a formula."""
    parent = {child: node for node in ast.walk(tree) for child in ast.iter_child_nodes(node)}
    callers = set(callers) | {"type"}

    def outer(node):  # climb u.field[...] / u.field[:, None] / [u.field, 0.0] to the whole expression
        while (isinstance(parent.get(node), ast.Subscript) and parent[node].value is node) or isinstance(
                parent.get(node), ast.List):
            node = parent[node]
        return node

    def allowed(node):
        up = parent.get(node)
        if isinstance(up, ast.Call) and node in up.args:
            return isinstance(up.func, ast.Name) and up.func.id in callers or (
                isinstance(up.func, ast.Attribute) and up.func.attr in callers)
        if isinstance(up, (ast.If, ast.IfExp, ast.While)) and up.test is node:
            return True
        return isinstance(up, (ast.Compare, ast.BoolOp)) or (isinstance(up, ast.UnaryOp) and isinstance(up.op, ast.Not))

    def names(target):
        return [e.id for e in target.elts] if isinstance(target, ast.Tuple) else [target.id]

    bad = []
    for scope in [n for n in ast.walk(tree) if isinstance(n, ast.FunctionDef)]:  # a name is bound per function
        aliases = set()
        for node in ast.walk(scope):
            if not (isinstance(node, ast.Attribute) and node.attr in fields and isinstance(node.value, ast.Name)
                    and node.value.id in holders):
                continue
            expr = outer(node)
            up = parent.get(expr)
            if isinstance(up, ast.Tuple) and isinstance(parent.get(up), ast.Assign):  # d, a = u.diffuse, u.ambient
                aliases.add(parent[up].targets[0].elts[up.elts.index(expr)].id)
            elif isinstance(up, ast.Assign):  # to_light = light.to_light; mud_e, grass_e = t.edges
                aliases.update(names(up.targets[0]))
            elif not allowed(expr):
                bad.append(f"{node.lineno}: {ast.unparse(parent.get(expr, expr))}")
        for node in ast.walk(scope):
            if isinstance(node, ast.Name) and node.id in aliases and isinstance(node.ctx, ast.Load):
                expr = outer(node)
                if not allowed(expr):
                    bad.append(f"{node.lineno}: {ast.unparse(parent.get(expr, expr))}")
    return bad


def _record_restatements(path: Path) -> list[str]:
    callers = _formula_names() | {"_" + n for n in _formula_names()} | CONSUMERS
    return _blend_restatements(ast.parse(path.read_text()), record_fields(), RECORD_HOLDERS, callers)


# The modules that shade: the NumPy reference, the physical reference, the probe; the kernels
# (``*_kernel.py``), which compile the formulas themselves.
SHADING_MODULES = ["shading/water.py", "shading/materials.py", "shading/path.py", "physical/render.py", "probe.py",
                   "stages.py"]
KERNEL_MODULES = ["shading/water_kernel.py", "shading/materials_kernel.py"]


@pytest.mark.parametrize("module", SHADING_MODULES)
def test_every_record_field_is_combined_only_in_the_formulas(module):
    assert _record_restatements(SRC / module) == []


@pytest.mark.parametrize("module", KERNEL_MODULES)
def test_the_kernels_combine_record_fields_only_in_the_formulas(module):
    assert _record_restatements(SRC / module) == []


def test_the_record_scan_sees_a_restatement():
    """The scan is not vacuous: the materials' former lighting and the probe's former Fresnel
    weight (each a formula written out) are found, today's calls are not."""
    old_lit = ("def _lit(color, n, light, k_a):\n    lit = light.diffuse[:, None] * n[0]\n"
               "    return color * (light.ambient[:, None] * k_a + lit)\n")
    old_fresnel = ("def f(u, c):\n    bias = u.refract_bias + u.bias_map_scale * 0.5\n"
                   "    return min(max(bias + max(c, 0.0) ** u.refract_power, 0.0), 1.0)\n")
    callers = _formula_names() | CONSUMERS
    got = [_blend_restatements(ast.parse(src), record_fields(), RECORD_HOLDERS, callers) for src in (old_lit, old_fresnel)]
    assert [len(g) for g in got] == [2, 3], got
    now = ("def f(u, c, t):\n    if u.bias_map:\n        c = formulas.fresnel_bias(u.refract_bias, u.bias_map_scale, t)\n"
           "    return formulas.refract_weight(c, detmath.pow(c, u.refract_power))\n")
    assert _blend_restatements(ast.parse(now), record_fields(), RECORD_HOLDERS, callers) == []


def test_the_blends_are_written_once():
    """The murk blend and step 8 are defined in one module (``shading/formulas.py``; ``shading.water``
    names them), the kernel compiles those very functions and calls them, and no module combines
    their fields itself."""
    from softpond.shading import water, water_kernel

    defined = {}
    for path in sorted(SRC.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.FunctionDef) and node.name in BLENDS:
                defined.setdefault(node.name, []).append(str(path.relative_to(ROOT)))
    assert defined == {name: ["src/softpond/shading/formulas.py"] for name in BLENDS}, defined
    assert water_kernel.formulas.murk_mix is water.murk_mix and water_kernel.formulas.final_mix is water.final_mix
    shade = ast.unparse(next(n for n in ast.walk(ast.parse((SRC / "shading" / "water_kernel.py").read_text()))
                             if isinstance(n, ast.FunctionDef) and n.name == "_shade"))  # the chunk's steps 6-8
    assert "formulas.murk_mix(" in shade and "formulas.final_mix(" in shade
    restated = {str(p.relative_to(ROOT)): _blend_restatements(ast.parse(p.read_text())) for p in sorted(SRC.rglob("*.py"))}
    assert not {k: v for k, v in restated.items() if v}


def test_the_blend_scan_sees_a_restatement():
    """The scan is not vacuous: the kernel's former step 8 (the formula written out) is found,
    the calls of today's kernel are not."""
    old = ("def f(u, cr, s, sr):\n    ld, la, ma = u.light_diffuse, u.light_ambient, u.ambient\n"
           "    return ((ma[0] * cr) * la[0] + (u.diffuse[0] * cr * s) * ld[0]) + sr\n")
    assert len(_blend_restatements(ast.parse(old))) == 4
    now = ("def f(u, t, fr, wt, s, sr):\n    d, a = u.diffuse, u.ambient\n    if u.murk > 0:\n"
           "        fr = _murk_mix(fr, u.murk, u.murk_color[0])\n"
           "    return _final_mix(t, fr, wt, s, sr, d[0], a[0], u.light_diffuse[0], u.light_ambient[0], u.luna_demo)\n")
    assert _blend_restatements(ast.parse(now)) == []
