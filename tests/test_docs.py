"""docs/ is made by scripts/make_docs.py from the real pipeline: regenerate and compare.

When a test here fails after a change to the code, run `python scripts/make_docs.py` and commit
what it writes (docs/img/*.png, docs/api.md, the generated sections of docs/walkthrough.md).
"""

from __future__ import annotations

import importlib.util
import re
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
RERUN = "docs/ is out of date with the code: run `python scripts/make_docs.py`"


def _load_make_docs():
    spec = importlib.util.spec_from_file_location("make_docs", ROOT / "scripts" / "make_docs.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules.setdefault("make_docs", module)
    spec.loader.exec_module(module)
    return module


make_docs = _load_make_docs()


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    out_dir = tmp_path_factory.mktemp("docs_img")
    return make_docs.build(out_dir), out_dir


def _pixels(path: Path) -> np.ndarray:
    with Image.open(path) as im:
        return np.asarray(im.convert("RGB"))


def test_images_are_up_to_date(built):
    out, out_dir = built
    made = sorted(p.name for p in out_dir.glob("*.png"))
    have = sorted(p.name for p in (DOCS / "img").glob("*.png"))
    assert made == have, f"{RERUN} (images made: {made}, in docs/img: {have})"
    stale = [n for n in made if not np.array_equal(_pixels(out_dir / n), _pixels(DOCS / "img" / n))]
    assert not stale, f"{RERUN} (stale: {', '.join(stale)})"


@pytest.mark.parametrize("page", ["walkthrough.md", "api.md"])
def test_generated_pages_are_up_to_date(built, page):
    out, _ = built
    assert (DOCS / page).read_text() == out["texts"][page], f"{RERUN} (docs/{page})"


def test_images_are_small_pngs(built):
    out, out_dir = built
    for p in out_dir.glob("*.png"):
        with Image.open(p) as im:
            assert im.format == "PNG" and max(im.size) <= make_docs.image_side(p.name), p.name


def test_every_image_is_linked_and_every_link_has_an_image():
    linked = set()
    for md in DOCS.glob("*.md"):
        for is_image, _, target in make_docs.links(md.read_text()):
            if is_image:
                linked.add((md.parent / target).resolve())
    files = {p.resolve() for p in (DOCS / "img").rglob("*") if p.is_file()}  # img/physics/ too (physics.md)
    assert not linked - files, f"images linked but missing: {sorted(map(str, linked - files))}"
    assert not files - linked, f"images nobody links: {sorted(map(str, files - linked))}"


def test_source_links_name_existing_files_and_functions():
    problems = [p for md in sorted(DOCS.glob("*.md")) for p in make_docs.check_links(md)
                if "/src/" in p]
    assert not problems, "\n".join(problems)


@pytest.mark.parametrize("page", ["index.md", "walkthrough.md", "api.md"])
def test_every_relative_link_of_the_study_pages_resolves(page):
    problems = make_docs.check_links(DOCS / page)
    assert not problems, "\n".join(problems)


def test_link_checker_catches_a_missing_function(tmp_path):
    md = tmp_path / "docs" / "x.md"
    md.parent.mkdir()
    water = ROOT / "src" / "softpond" / "shading" / "water.py"  # absolute: the page lives in a temp dir
    md.write_text(f"[`water.fresnel_weight`]({water}) [`water.no_such_function`]({water}) [a](missing.md)\n")
    problems = make_docs.check_links(md)
    assert any("no_such_function" in p for p in problems)
    assert not any("fresnel_weight" in p for p in problems)
    assert any("missing.md" in p for p in problems)


def test_walkthrough_covers_the_papers_steps_and_figures():
    text = (DOCS / "walkthrough.md").read_text()
    heads = [h.lower() for h in re.findall(r"^## (.+)$", text, re.M)]
    for step in ("refraction map", "reflection map", "impurities and lighting", "waves and ripples",
                 "fresnel", "summary"):
        assert any(step in h for h in heads), step
    positions = [next(k for k, h in enumerate(heads) if s in h) for s in
                 ("refraction map", "reflection map", "impurities", "waves", "fresnel", "summary")]
    assert positions == sorted(positions), "the steps must follow the paper's order"
    for fig in ("fig2_projected", "fig3a_scene", "fig3b_no_clip", "fig3c_clip", "fig4_superimposed",
                "fig5_clean", "fig6_fresnel", "fig7_fresnel_pb"):
        assert f"img/{fig}.png" in text, fig


def test_worked_examples_match_the_paper():
    got = dict(make_docs.worked_examples())
    assert set(got) == {0, 45, 90}
    np.testing.assert_allclose([got[0], got[45], got[90]], [1.0, 0.707, 0.0], atol=5e-4)
    text = (DOCS / "walkthrough.md").read_text()
    block = re.search(r"<!-- fresnel-examples:begin -->(.*?)<!-- fresnel-examples:end -->",
                      text, re.S).group(1)
    # the paper: about 70 % refracted and 30 % reflected at 45 degrees
    assert re.search(r"\| 45° \| 0\.707 \| 0\.707 \| 70\.7 % \| 29\.3 % \|", block), block
    assert re.search(r"\| 0° \| 1\.000 \| 1\.000 \| 100\.0 % \| 0\.0 % \|", block), block
    assert re.search(r"\| 90° \| 0\.000 \| 0\.000 \| 0\.0 % \| 100\.0 % \|", block), block


def _curve_rows(img: np.ndarray, x: int, color) -> np.ndarray:
    return np.nonzero(np.all(img[:, x, :] == np.asarray(color, np.uint8), axis=-1))[0]


def test_fresnel_plots_draw_softponds_curves(built):
    out, _ = built
    plot = make_docs.fresnel_plot()  # the same axes as Figures 6 and 7
    fig6 = out["images"]["fig6_fresnel.png"]
    for deg, w in ((30, 0.866), (60, 0.5), (75, 0.2588)):
        rows = _curve_rows(fig6, plot.px(deg), make_docs.CURVE_COLOR)
        assert rows.size and np.min(np.abs(rows - plot.py(w))) <= 1, (deg, rows)
    fig7 = out["images"]["fig7_fresnel_pb.png"]
    curves = make_docs.FRESNEL_CURVES
    checked = 0
    for k, (_, p, b, color) in enumerate(curves):
        for deg in (20, 40, 60):
            w = min(max(b + np.cos(np.radians(deg)) ** p, 0.0), 1.0)
            later = [min(max(b2 + np.cos(np.radians(deg)) ** p2, 0.0), 1.0) for _, p2, b2, _ in curves[k + 1:]]
            if any(abs(w - w2) < 0.03 for w2 in later):
                continue  # drawn over by a later curve here
            rows = _curve_rows(fig7, plot.px(deg), color)
            assert rows.size and np.min(np.abs(rows - plot.py(w))) <= 1, (p, b, deg, rows)
            checked += 1
    assert checked >= 10


def test_figure_3b_shows_leaks_and_3c_none(built):
    out, _ = built
    frames = out["frames"]
    leaked = sum(v.size for v in make_docs.leaked_pixels(frames["no_clip"]).values())
    clipped = sum(v.size for v in make_docs.leaked_pixels(frames["default"]).values())
    assert leaked > 100 and clipped == 0
    tinted = out["images"]["fig3b_leaks.png"]
    plain = out["images"]["fig3b_no_clip.png"]
    assert np.sum(np.any(tinted != plain, axis=-1)) >= leaked // 2


def test_generated_sections_must_match_the_markers():
    text = "a\n<!-- x:begin -->\nold\n<!-- x:end -->\nb\n"
    assert make_docs.fill_sections(text, {"x": "new"}) == "a\n<!-- x:begin -->\n\nnew\n<!-- x:end -->\nb\n"
    with pytest.raises(ValueError, match="missing"):  # never appended silently
        make_docs.fill_sections(text, {"x": "new", "y": "other"})
    with pytest.raises(ValueError, match="unknown"):
        make_docs.fill_sections(text, {})


def test_api_reference_documents_the_public_api():
    text = (DOCS / "api.md").read_text()
    for name in ("softpond.render", "softpond.Frame", "softpond.shading.water.fresnel_weight",
                 "softpond.shading.water.shade_water", "softpond.raster.draw", "softpond.texture.sample",
                 "softpond.texture.Texture", "softpond.scene.default_scene", "softpond.scene.Water",
                 "softpond.passes.rasterize_pass"):
        assert f"### `{name}`" in text, name


def test_index_links_every_page_and_the_readme_links_the_index():
    index = (DOCS / "index.md").read_text()
    targets = {t for _, _, t in make_docs.links(index)}
    for page in ("walkthrough.md", "api.md", "conventions.md", "porting.md", "reproducibility.md",
                 "performance.md", "stability.md"):
        assert page in targets, page
    readme = {t for _, _, t in make_docs.links((ROOT / "README.md").read_text())}
    assert "docs/index.md" in readme


def test_the_walkthroughs_command_gives_the_walkthroughs_pictures(tmp_path):
    # the student's complaint: the page's own command gave maps scissored white where the
    # figures were whole. The command is taken from the page and run as a real process.
    import os
    import shlex
    import subprocess

    text = (DOCS / "walkthrough.md").read_text()
    block = re.search(r"```sh\n(softpond render [^\n#]*)", text)
    assert block, "walkthrough.md: no softpond render command in a sh block"
    argv = shlex.split(block.group(1))
    env = {**os.environ, "PYTHONPATH": str(ROOT / "src")}
    subprocess.run([sys.executable, "-m", "softpond.cli", *argv[1:], "-q"], cwd=tmp_path, env=env, check=True,
                   timeout=600)
    stages = tmp_path / argv[argv.index("--stages") + 1]
    shown_as = {"reflection_map": "fig3c_clip", "projected_uv": "projected_uv", "wave_normal": "wave_normal",
                "perturbation": "perturbation", "refract_color": "refract_color", "reflect_color": "reflect_color",
                "final": "final"}
    for stage, image in shown_as.items():
        assert np.array_equal(_pixels(stages / f"{stage}.png"), _pixels(DOCS / "img" / f"{image}.png")), stage


@pytest.mark.parametrize("page", ["README.md", "docs/walkthrough.md"])
def test_the_python_examples_run_and_say_what_they_return(page):
    # every ```python block of the page runs as written; a comment "(H, W, 3) float32" after an
    # expression is checked against what the expression returns
    import softpond  # noqa: F401  (the examples import it themselves)

    text = (ROOT / page).read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, re.S)
    assert blocks, f"{page}: no python example"
    for block in blocks:
        names: dict = {}
        for line in block.splitlines():
            code, _, comment = line.partition("#")
            if not code.strip():
                continue
            value = eval(code, names) if not re.match(r"\s*(import|from)\b|\w+\s*=", code) else exec(code, names)
            shape = re.match(r"\s*\((\d+), (\d+), (\d+)\) float32", comment)
            if shape:
                assert value.shape == tuple(int(v) for v in shape.groups()) and value.dtype == np.float32, line


# -- counts and lists the pages state, against the code ---------------------------------------

_NUMBER_WORDS = {w: i for i, w in enumerate("zero one two three four five six seven eight nine ten eleven twelve "
                                            "thirteen fourteen fifteen sixteen".split())}


def _pages() -> list[Path]:
    from softpond import resources

    return [ROOT / "README.md", *sorted(DOCS.glob("*.md")), resources.spec_path(),
            *sorted((resources.data_dir() / "ports").glob("*/README.md"))]


def test_the_counts_the_pages_state_are_the_codes():
    # "N golden cases", "N stages", "N ports": the number the code has, not one typed once and
    # left behind (docs/porting.md said 27 golden cases when there were 32). A count followed by
    # a colon and a list of names counts that list, each of which must be a golden case.
    from softpond import resources, stages
    from softpond.tools import golden

    truth = {"golden cases": len(golden.CASES), "stages": len(stages.STAGES),
             "reference ports": len(resources.PORTS), "ports": len(resources.PORTS)}
    problems, seen = [], 0
    for page in _pages():
        flat = " ".join(page.read_text().split())
        for m in re.finditer(r"(?<![\w.])(\d+|[A-Za-z]+) (golden cases|stages|reference ports|ports)\b(?=(.{0,200}))", flat):
            word, what, after = m.groups()
            n = int(word) if word.isdigit() else _NUMBER_WORDS.get(word.lower())
            if n is None:
                continue
            seen += 1
            listed = re.match(r"[^:.]{0,30}: ((?:`[a-z0-9_]+`(?:, | and |, and )?)+)", after)
            if listed and what == "golden cases":
                names = re.findall(r"`([a-z0-9_]+)`", listed.group(1))
                if n != len(names) or not set(names) <= set(golden.case_names()):
                    problems.append(f"{page.name}: {m.group(0)[:80]!r}: {len(names)} names, not all golden cases")
            elif n != truth[what]:
                problems.append(f"{page.name}: {word} {what}, the code has {truth[what]}")
    assert seen >= 5, "the pattern no longer finds the pages' counts"
    assert not problems, problems


def test_the_golden_suites_table_lists_every_case_once():
    from softpond.tools import golden

    text = (DOCS / "reproducibility.md").read_text().split("## The golden suite", 1)[1]
    rows = [line for line in text.split("\n\n")[2].splitlines() if line.startswith("| `")]
    named = [n for row in rows for n in re.findall(r"`([a-z0-9_]+)`", row.split("|")[1])]
    assert sorted(named) == sorted(golden.case_names()), (set(golden.case_names()) ^ set(named))


def test_the_pages_name_every_shipped_port():
    from softpond import resources

    for page in (ROOT / "README.md", DOCS / "porting.md"):
        text = page.read_text()
        assert all(f"ports/{name}" in text for name in resources.PORTS), page.name
