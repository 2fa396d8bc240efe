"""The walkthrough as a notebook: walkthrough.ipynb (shipped among the examples) runs and shows
every figure of docs/walkthrough.md.

- the notebook is what scripts/make_notebook.py writes (stale: run it), and every figure the page
  shows has a cell that draws it;
- executed headless (nbclient and ipykernel, the ``test`` extra; required under CI), every cell
  runs without error, each cell that names a figure shows a picture with docs/img/FIGURE's
  pixels, and the frame shows itself (its final image among the HTML's pictures);
- it is package data: ``softpond examples DIR`` copies it (a real process), and the walkthrough
  says how to install and start Jupyter.
"""

from __future__ import annotations

import base64
import importlib.util
import io
import json
import os
import sys
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

ROOT = Path(__file__).resolve().parents[1]


def _script(name: str):
    spec = importlib.util.spec_from_file_location(name, ROOT / "scripts" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules.setdefault(name, module)
    spec.loader.exec_module(module)
    return module


make_notebook = _script("make_notebook")


def _pixels(data: bytes) -> np.ndarray:
    with Image.open(io.BytesIO(data)) as im:
        return np.asarray(im.convert("RGB"))


NOTEBOOK = make_notebook.NOTEBOOK


def test_the_notebook_is_up_to_date():
    assert NOTEBOOK.read_text() == make_notebook.notebook_text(), \
        f"{NOTEBOOK} is out of date: run python scripts/make_notebook.py"


def test_the_notebook_has_every_figure_of_the_walkthrough():
    """It lacked figure 2, the leak images, the two-sided and no-flip figures, figure 4 and the
    Fresnel plots: 13 of the page's 29 pictures."""
    import re

    page = set(re.findall(r"\]\(img/([\w.-]+\.png)\)", (ROOT / "docs" / "walkthrough.md").read_text()))
    cells = [c["metadata"]["softpond"]["figure"] for c in make_notebook.notebook()["cells"]
             if c["metadata"].get("softpond")]
    assert len(page) >= 29 and set(cells) == page, (sorted(page - set(cells)), sorted(set(cells) - page))
    assert len(cells) == len(set(cells))  # each once


def test_the_notebook_is_shipped_and_copied_by_softpond_examples(tmp_path):
    import subprocess

    from softpond import resources

    assert NOTEBOOK == resources.examples_dir() / "walkthrough.ipynb"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT / "src"), *filter(None, [os.environ.get("PYTHONPATH")])])}
    p = subprocess.run([sys.executable, "-m", "softpond", "examples", str(tmp_path / "ex")], capture_output=True,
                       text=True, env=env, timeout=120)
    assert p.returncode == 0, p.stderr
    assert (tmp_path / "ex" / "walkthrough.ipynb").read_bytes() == NOTEBOOK.read_bytes()
    assert "walkthrough.ipynb" in p.stderr  # the command says it copied the notebook too
    page = (ROOT / "docs" / "walkthrough.md").read_text()
    assert "pip install notebook" in page and "jupyter notebook" in page and "softpond examples" in page


def _nbclient():
    if os.environ.get("CI"):
        import nbclient  # noqa: F401 - CI installs the test extra: a missing package fails, never skips
        import ipykernel  # noqa: F401
    else:
        pytest.importorskip("nbclient")
        pytest.importorskip("ipykernel")
    import nbformat
    from nbclient import NotebookClient

    return nbformat, NotebookClient


def test_the_notebook_runs_and_shows_the_pages_figures(tmp_path, monkeypatch):
    nbformat, NotebookClient = _nbclient()
    src = str(ROOT / "src")
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([src, *filter(None, [os.environ.get("PYTHONPATH")])]))
    nb = nbformat.reads(NOTEBOOK.read_text(), as_version=4)
    NotebookClient(nb, kernel_name="python3", timeout=600, resources={"metadata": {"path": str(tmp_path)}}).execute()
    shown = 0
    for cell in nb.cells:
        if cell.cell_type != "code":
            continue
        assert not [o for o in cell.outputs if o.output_type == "error"], cell.source
        figure = cell.metadata.get("softpond", {}).get("figure")
        if figure is None:
            continue
        pngs = [o["data"]["image/png"] for o in cell.outputs if "image/png" in o.get("data", {})]
        assert len(pngs) == 1, (figure, cell.outputs)
        got = _pixels(base64.b64decode(pngs[0]))
        with Image.open(ROOT / "docs" / "img" / figure) as im:
            want = np.asarray(im.convert("RGB"))
        assert got.shape == want.shape and np.array_equal(got, want), figure
        shown += 1
    assert shown == sum(1 for c in nb.cells if c.metadata.get("softpond"))
    # the frame shows itself: its HTML holds the final image, docs/img/final.png's pixels
    frame_cell = next(c for c in nb.cells if c.cell_type == "code" and c.source.rstrip().endswith("\nframe"))
    html = next(o["data"]["text/html"] for o in frame_cell.outputs if "text/html" in o.get("data", {}))
    first = html.split('src="data:image/png;base64,', 1)[1].split('"', 1)[0]
    with Image.open(ROOT / "docs" / "img" / "final.png") as im:
        assert np.array_equal(_pixels(base64.b64decode(first)), np.asarray(im.convert("RGB")))
    # the ablation cell prints compare's report
    report = next(c for c in nb.cells if "compare_frames" in c.source)
    text = "".join(o.get("text", "") for o in report.outputs)
    assert "refraction_map" in text and "final" in text and "FAIL" in text


def test_a_frames_strip_frames_its_pictures_and_shows_the_specular_term():
    """The strip's thumbnails had no border (white map areas merged with the page), and the
    specular tile was black: the term is below 1/255 on nearly every water pixel, and the few
    bright highlights fell between the pixels the thumbnail kept."""
    import re

    import softpond

    frame = softpond.render(size=(256, 256))
    page = frame._repr_html_()
    imgs = re.findall(r"<img [^>]*>", page)
    assert len(imgs) == 1 + len(frame.stages) and all("border:1px solid" in i for i in imgs)
    uris = re.findall(r'src="data:image/png;base64,([^"]+)"', page)
    tile = _pixels(base64.b64decode(uris[1 + list(frame.stages).index("specular")]))
    spec = frame["specular"]
    assert tile.shape[:2] == (128, 128) and tile.max() == 255  # its brightest highlight survives, at full scale
    as_is = softpond.image.stage_preview("specular", spec)[::2, ::2]  # the tile before: every 2nd pixel, unscaled
    assert (tile > 32).sum() > 5 * (as_is > 32).sum() and as_is.max() < 128
    note = f"x1/{float(spec.max()):.3g} (its max), brightest of each 2x2"
    assert page.index(note) < page.index(">specular</figcaption>")  # said under the tile
    others = [n for n in frame.stages if n != "specular"]
    assert page.count("(its max)") == 1 and others  # only the faint stage is rescaled
