#!/usr/bin/env python
"""Add a water option end to end in a copy of the tree, and count the files it took.

    python scripts/extension_experiment.py                         # run it, print what changed
    python scripts/extension_experiment.py --write-doc docs/extending.md   # ... and write the page's table
    python scripts/extension_experiment.py --check                 # exit 1 if the page's table is not this run's
    python scripts/extension_experiment.py --kernels               # also regenerate kernels.json (minutes)

docs/extending.md lists the files a new water option touches. This is that change made, so the
list is a measurement, not a recollection (the last one said "about 10" where adding one took 14
hand-edited and 7 regenerated files, three of them found only by grep). The option: a sun glint
(``[water] sun_glint``, in [0, 1]) that scales the water's specular term by ``1 + sun_glint``.

In a copy of the checkout's tracked files (a git repository of its own, so that ``git status``
says what changed; the kernel caches come along, so only kernels whose sources change compile),
the script

1. makes each hand edit of ``RECIPE`` (the scene key, the record field, the formula, the NumPy
   shader, the stage table's words, the float64 oracle, the spec's formula, the three ports),
   each at a named anchor: a missing anchor is an error naming the file and what it looked for.
   What one source drives is not edited: the kernel leaves a water setting it does not know to
   the NumPy shader (``shading.path.KERNEL_WATER_SETTINGS``), the probe's row reads the stage
   table's words, the formulas' test makes a case of every formula from its signature;
2. runs ``spec_fingerprints.py --update`` (the spec's sections re-read after the recipe's edit of
   the formula: it stamps the fingerprints) and the generators (``scripts/regenerate.py``: the
   reference pages, the spec's tables, the API page);
3. checks the option end to end in the copy: a scene file's key and its refusal of a bad value,
   ``render(sun_glint=...)`` changing the ``specular`` and ``final`` stages (the NumPy shader,
   which ``shading.path.water`` sends a setting the kernel does not know to) and nothing at 0,
   the kit's ``water`` and ``uniforms`` tables, the probe's words, the formula's compiled bits
   against its rows', the checks the test suite holds the change to (every formula has a
   case, the spec and its tables, the readers of the water's record, ``kernels.json`` named
   stale with its command), and ``regenerate.py --check``;
4. counts the files ``git status`` names: those ``RECIPE`` edited by hand and those the
   generators wrote; any other changed file, or a check that fails, fails the experiment.

The ports are edited, not run here (they need a GPU or a software one: tests/test_gl_port.py,
test_wgpu_port.py and test_webgl_port.py run them on the golden cases, which leave the option
at 0). tests/test_extension_experiment.py runs ``--check``.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import NamedTuple

ROOT = Path(__file__).resolve().parents[1]
BEGIN, END = "<!-- extension-experiment:begin -->", "<!-- extension-experiment:end -->"
PAGE = ROOT / "docs" / "extending.md"


class Edit(NamedTuple):
    """One hand edit: in ``path``, ``old`` (exactly once) becomes ``new``; ``why`` for the table."""

    path: str
    old: str
    new: str
    why: str


GLINT_FORMULA = '''@register_jitable
def sun_glint(specular, amount):
    """The sun glint (docs/extending.md's experiment): the specular term times ``1 + amount``."""
    return specular * (_ONE + amount)


@register_jitable
def projected_u('''

RECIPE = (
    Edit("src/softpond/scene/model.py",
         '    murk: float = setting(',
         '    sun_glint: float = setting(0.0, checks.unit, "how much brighter the sun\'s glint makes the specular term")\n'
         '    murk: float = setting(',
         "the scene key, its check and default (the file schema, `--set`, `render()`'s override, docs/scenes.md follow)"),
    Edit("src/softpond/shading/uniforms.py",
         "    refract_bias: np.floating  # scalar: `water.refract_bias` (step 7)\n",
         "    sun_glint: np.floating  # scalar: `water.sun_glint`; the stage `specular` is `t · specular · (1 + sun_glint)`\n"
         "    refract_bias: np.floating  # scalar: `water.refract_bias` (step 7)\n",
         "the water record's field, with its definition (the spec's uniform table follows)"),
    Edit("src/softpond/shading/uniforms.py",
         "        refract_bias=F(w.refract_bias), refract_power=F(w.refract_power),",
         "        sun_glint=F(w.sun_glint), refract_bias=F(w.refract_bias), refract_power=F(w.refract_power),",
         "its value, in the record's builder"),
    Edit("src/softpond/shading/formulas.py",
         "@register_jitable\ndef projected_u(",
         GLINT_FORMULA,
         "the formula, once"),
    Edit("src/softpond/shading/water.py",
         "    specular = formulas.specular(s, spec_t, c3(u.specular))\n",
         "    specular = formulas.sun_glint(formulas.specular(s, spec_t, c3(u.specular)), u.sun_glint)\n",
         "the NumPy shader calls it"),
    Edit("src/softpond/stages.py",
         '"the specular term t * material spec * light spec (dark',
         '"the specular term t * material spec * light spec * (1 + sun glint) (dark',
         "the stage table's meaning (docs/stages.md and the spec's stage table follow)"),
    Edit("src/softpond/tools/stress.py",
         "    terminator_ok = study.well & (np.abs(ln) > 1e-4)",
         "    specular = specular * (1.0 + wp.sun_glint)\n    terminator_ok = study.well & (np.abs(ln) > 1e-4)",
         "the float64 oracle restates it (on purpose: an independent reference)"),
    Edit("src/softpond/data/spec.md",
         "    specular = t · (mtrl.spec · light.spec)                       # stage specular",
         "    specular = t · (mtrl.spec · light.spec) · (1 + sun_glint)     # stage specular",
         "the spec's formula (then its fingerprints, `spec_fingerprints.py --update`, once re-read)"),
    Edit("src/softpond/data/spec.md",
         "<!-- spec-of: softpond.shading.formulas.specular sha256:",
         "<!-- spec-of: softpond.shading.formulas.sun_glint sha256:0 -->\n"
         "<!-- spec-of: softpond.shading.formulas.specular sha256:",
         "its marker"),
    Edit("src/softpond/data/ports/gl/water.frag",
         "uniform float u_murk;\n", "uniform float u_murk;\nuniform float u_sun_glint;\n", "the GL port's uniform"),
    Edit("src/softpond/data/ports/gl/water.frag",
         "    vec3 specular = spec_t * (u_mtrl_spec * u_light_spec);",
         "    vec3 specular = (spec_t * (u_mtrl_spec * u_light_spec)) * (1.0 + u_sun_glint);",
         "and formula"),
    Edit("src/softpond/data/ports/gl/render.py",
         '("u_murk", w["murk"]),', '("u_murk", w["murk"]), ("u_sun_glint", w["sun_glint"]),',
         "its upload from the kit"),
    Edit("src/softpond/data/ports/wgpu/water.wgsl",
         "    murk: f32,\n", "    murk: f32,\n    sun_glint: f32,\n", "the WebGPU port's struct member"),
    Edit("src/softpond/data/ports/wgpu/water.wgsl",
         "    let specular = spec_t * (wat.mtrl_spec.xyz * wat.light_spec.xyz);",
         "    let specular = (spec_t * (wat.mtrl_spec.xyz * wat.light_spec.xyz)) * (1.0 + wat.sun_glint);",
         "and formula"),
    Edit("src/softpond/data/ports/wgpu/render.py",
         'murk=w["murk"],', 'murk=w["murk"], sun_glint=w["sun_glint"],', "its value by name"),
    Edit("src/softpond/data/ports/webgl/water.frag",
         "uniform float u_murk;\n", "uniform float u_murk;\nuniform float u_sun_glint;\n", "the WebGL port's uniform"),
    Edit("src/softpond/data/ports/webgl/water.frag",
         "    vec3 specular = t * (u_mtrl_spec * u_light_spec);",
         "    vec3 specular = (t * (u_mtrl_spec * u_light_spec)) * (1.0 + u_sun_glint);",
         "and formula"),
    Edit("src/softpond/data/ports/webgl/port.js",
         "u_murk: w.murk,", "u_murk: w.murk, u_sun_glint: w.sun_glint,", "its upload from the kit"),
)

# What the generators write, and the command of each (scripts/regenerate.py's names)
GENERATED = {
    "docs/scenes.md": "python scripts/regenerate.py (make_reference_pages.py)",
    "docs/stages.md": "python scripts/regenerate.py (make_reference_pages.py)",
    "docs/api.md": "python scripts/regenerate.py (make_docs.py)",
    "src/softpond/data/spec.md": "python scripts/regenerate.py (its tables); spec_fingerprints.py --update (its fingerprints)",
    "src/softpond/data/kernels.json": "python scripts/regenerate.py (kernel_signatures.py)",
}

# In the copy: the option end to end, and the checks the test suite holds the change to.
END_TO_END = r'''
import json, sys, tempfile, traceback
from pathlib import Path
import numpy as np
import softpond
from softpond.pipeline import frame_setup, render
from softpond.scene import default_scene, load_scene
from softpond.tools import export

failures = []

def check(what, ok):
    if not ok:
        failures.append(what)

scene = default_scene()
plain = render(scene, size=(48, 36), stages="all")
glint = render(scene, size=(48, 36), sun_glint=0.5, stages="all")
zero = render(scene, size=(48, 36), sun_glint=0.0, stages="all")
water = plain.stages["water_mask"] > 0
check("a glint of 0.5 brightens the specular stage on the water",
      bool((glint.stages["specular"][water] > plain.stages["specular"][water]).any()))
check("... and the frame", not np.array_equal(glint.final, plain.final))
check("a glint of 0 changes no bit", all(np.array_equal(zero.stages[n], plain.stages[n]) for n in plain.stages))
check("a glinting scene's water is shaded by the NumPy shader (shading.path.KERNEL_WATER_SETTINGS)",
      frame_setup(scene, 0.0, size=(48, 36), sun_glint=0.5).water_path == "numpy")
check("... and a scene at 0 by the kernel", frame_setup(scene, 0.0, size=(48, 36)).water_path == "compiled")
from softpond.probe import probe
y, x = (int(v[0]) for v in np.nonzero(water))
rows = probe(frame_setup(scene, 0.0, size=(48, 36), sun_glint=0.5), (x, y)).rows
check("the probe's specular row names the glint", any("sun glint" in r[3] for r in rows if r[1] == "specular"))
with tempfile.TemporaryDirectory() as tmp:
    (Path(tmp) / "glint.toml").write_text("[water]\nsun_glint = 0.25\n")
    check("the scene file key", load_scene(Path(tmp) / "glint.toml").water.sun_glint == 0.25)
    (Path(tmp) / "bad.toml").write_text("[water]\nsun_glint = 2\n")
    try:
        load_scene(Path(tmp) / "bad.toml")
        check("a bad value is refused", False)
    except Exception as e:
        check(f"a bad value is refused naming the key ({e})", "sun_glint" in str(e))
    m = export.write_kit(softpond.pipeline.apply_overrides(scene, size=(32, 24), sun_glint=0.5), 0.0,
                         Path(tmp) / "kit")
    check("the kit's water table", m["water"].get("sun_glint") == 0.5)
    check("the kit's uniforms", m["uniforms"]["water"].get("sun_glint") == 0.5)

sys.path.insert(0, "tests")
sys.path.insert(0, "scripts")
import test_formulas, test_extending, spec_fingerprints
suite = [test_formulas.test_every_boolean_argument_is_a_formulas_parameter,
         lambda: test_formulas.test_the_compiled_formula_gives_the_rows_bits("sun_glint"),
         test_extending.test_the_page_lists_the_files_that_read_the_water_record,
         test_extending.test_every_field_is_read_where_its_formula_is,
         test_extending.test_the_blends_are_written_once]
suite += [lambda m=m: test_extending.test_every_record_field_is_combined_only_in_the_formulas(m)
          for m in test_extending.SHADING_MODULES]
for run in suite:
    try:
        run()
    except Exception:
        check(f"tests: {traceback.format_exc(limit=2)}", False)
problems = spec_fingerprints.problems(Path("src/softpond/data/spec.md").read_text())
check(f"the spec matches the code ({problems})", not problems)
print(json.dumps(failures))
'''


def _tracked(root: Path) -> list[str]:
    out = subprocess.run(["git", "ls-files", "-z"], cwd=root, capture_output=True, check=True).stdout
    return [p for p in out.decode().split("\0") if p]


def copy_tree(dest: Path) -> None:
    """The checkout's tracked files as they are in the work tree, with the kernel caches (their
    entries are keyed to the sources' contents, not their paths), in a git repository of its own."""
    for rel in _tracked(ROOT):
        src = ROOT / rel
        if src.is_file():
            (dest / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dest / rel)
    for cache in (ROOT / "src" / "softpond").rglob("__pycache__"):
        shutil.copytree(cache, dest / cache.relative_to(ROOT), dirs_exist_ok=True,
                        ignore=shutil.ignore_patterns("*.pyc"))
    git = ["git", "-c", "user.name=experiment", "-c", "user.email=experiment@localhost", "-c", "commit.gpgsign=false"]
    subprocess.run(["git", "init", "-q"], cwd=dest, check=True)
    (dest / ".git" / "info" / "exclude").write_text("__pycache__/\n")
    subprocess.run(["git", "add", "-A"], cwd=dest, check=True)
    subprocess.run(git + ["commit", "-q", "-m", "the checkout"], cwd=dest, check=True)


def apply(dest: Path) -> None:
    for e in RECIPE:
        path = dest / e.path
        text = path.read_text()
        n = text.count(e.old)
        if n != 1:
            raise SystemExit(f"extension_experiment: {e.path}: expected {e.old!r} once, found it {n} times: "
                             "the file changed; update RECIPE (scripts/extension_experiment.py)")
        path.write_text(text.replace(e.old, e.new))


def _run(dest: Path, *cmd, check=True) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(dest / "src")}
    proc = subprocess.run([sys.executable, *cmd], cwd=dest, env=env, capture_output=True, text=True)
    if check and proc.returncode:
        raise SystemExit(f"extension_experiment: {' '.join(cmd)} failed (exit {proc.returncode}):\n"
                         f"{proc.stdout[-3000:]}{proc.stderr[-3000:]}")
    return proc


def experiment(dest: Path, kernels: bool) -> dict:
    """The experiment in ``dest`` (an empty folder): what changed, and what failed."""
    copy_tree(dest)
    apply(dest)
    failures = []
    _run(dest, "scripts/spec_fingerprints.py", "--update")  # the sections re-read: the recipe's spec edit
    _run(dest, "scripts/regenerate.py", "--only", "reference_pages", "spec", "docs")
    stale = _run(dest, "scripts/kernel_signatures.py", "--check", check=False)
    if not (stale.returncode == 1 and "kernels.json is stale: softpond.shading.uniforms.Water has new field "
                                      "sun_glint" in stale.stderr and "run python scripts/kernel_signatures.py" in stale.stderr):
        failures.append(f"kernels.json is not named stale with its command: {stale.stderr[-500:]}")
    if kernels:
        _run(dest, "scripts/kernel_signatures.py")
    failures += json.loads(_run(dest, "-c", END_TO_END).stdout.splitlines()[-1])
    quick = ["reference_pages", "spec", "docs", "examples", "notebook", "odd_textures"] + (["kernels"] if kernels else [])
    if (proc := _run(dest, "scripts/regenerate.py", "--check", "--only", *quick, check=False)).returncode:
        failures.append(f"regenerate.py --check: {proc.stderr[-1000:]}")
    status = subprocess.run(["git", "status", "--porcelain", "--untracked-files=all"], cwd=dest,
                            capture_output=True, text=True, check=True).stdout
    changed = sorted(line[3:] for line in status.splitlines())
    by_hand = sorted({e.path for e in RECIPE})
    generated = sorted(p for p in changed if p not in by_hand)
    failures += [f"{p} changed and is neither a hand edit nor a generated file" for p in generated if p not in GENERATED]
    failures += [f"{p} was to be edited and is unchanged" for p in by_hand if p not in changed]
    if not kernels:
        generated = sorted(set(generated) | {"src/softpond/data/kernels.json"})  # named stale above
    return dict(by_hand=by_hand, generated=generated, failures=failures)


def table(result: dict) -> str:
    """The page's generated block: the files a water option takes, by hand and regenerated."""
    why: dict[str, list[str]] = {}
    for e in RECIPE:
        why.setdefault(e.path, []).append(e.why)
    ports = [p for p in result["by_hand"] if "/data/ports/" in p]
    lines = [BEGIN,
             f"Measured by `python scripts/extension_experiment.py` (a sun glint, `[water] sun_glint`, added end to end "
             f"in a copy of the tree): **{len(result['by_hand'])} files by hand** ({len(ports)} of them the three "
             f"ports'), **{len(result['generated'])} regenerated** by `python scripts/regenerate.py`.", "",
             "| file | by hand: what |", "| --- | --- |"]
    lines += [f"| `{p}` | {'; '.join(why[p])} |" for p in result["by_hand"]]
    lines += ["", "| file | regenerated by |", "| --- | --- |"]
    lines += [f"| `{p}` | {GENERATED[p]} |" for p in result["generated"]]
    return "\n".join(lines + [END])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true", help="exit 1 if the page's table is not this run's")
    ap.add_argument("--write-doc", metavar="MD", help="write the table into this page's block")
    ap.add_argument("--kernels", action="store_true", help="regenerate kernels.json in the copy too (minutes)")
    ap.add_argument("--keep", metavar="DIR", help="run in DIR (an empty or new folder) and keep it")
    args = ap.parse_args(argv)
    if args.keep:
        dest = Path(args.keep)
        dest.mkdir(parents=True, exist_ok=True)
        result = experiment(dest, args.kernels)
    else:
        with tempfile.TemporaryDirectory(prefix="softpond-experiment-") as tmp:
            result = experiment(Path(tmp), args.kernels)
    block = table(result)
    print(block)
    for f in result["failures"]:
        print(f"extension_experiment: {f}", file=sys.stderr)
    if result["failures"]:
        return 1
    page = Path(args.write_doc or PAGE)
    text = page.read_text()
    if BEGIN not in text or END not in text:
        print(f"extension_experiment: {page} has no {BEGIN} ... {END} block", file=sys.stderr)
        return 1
    now = text[:text.index(BEGIN)] + block + text[text.index(END) + len(END):]
    if args.write_doc:
        from importlib import import_module

        sys.path.insert(0, str(ROOT / "src"))
        import_module("softpond.outputs").write_file(page, now.encode())
        print(f"wrote {page}")
    elif args.check and now != text:
        print(f"extension_experiment: {page.relative_to(ROOT)}'s table is not this run's: run python "
              f"scripts/extension_experiment.py --write-doc {page.relative_to(ROOT)}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
