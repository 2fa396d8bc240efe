"""The walkthrough as a notebook (issue 29): docs/walkthrough.ipynb runs and shows the page's figures.

- the notebook is what scripts/make_notebook.py writes (stale: run it), in the settings that
  scripts/make_docs.py renders the page's figures with;
- executed headless (nbclient and ipykernel, the ``test`` extra; required under CI), every cell
  runs without error, each cell that names a figure shows a picture with docs/img/FIGURE's
  pixels, and the frame shows itself (its final image among the HTML's pictures).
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


def test_the_notebook_is_up_to_date_and_in_the_pages_settings():
    assert (ROOT / "docs" / "walkthrough.ipynb").read_text() == make_notebook.notebook_text(), \
        "docs/walkthrough.ipynb is out of date: run python scripts/make_notebook.py"
    make_docs = _script("make_docs")
    assert (make_notebook.SIZE, make_notebook.TIME) == (make_docs.SIZE, make_docs.TIME)
    figures = [c["metadata"]["softpond"]["figure"] for c in make_notebook.notebook()["cells"]
               if c["metadata"].get("softpond")]
    assert len(figures) >= 10 and all((ROOT / "docs" / "img" / f).is_file() for f in figures), figures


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
    nb = nbformat.reads((ROOT / "docs" / "walkthrough.ipynb").read_text(), as_version=4)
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
