"""The pages the spec, the ports' READMEs and a kit's README point to ship with the package
(issue 39): ``softpond/data/docs`` is the documentation (a link to docs/ in a checkout, a copy
in a wheel), every relative link of a shipped README stays inside ``softpond/data`` and leads
to a file there, a kit's README links nowhere outside itself, and ``softpond docs PAGE`` prints
where a page is installed."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path, PurePosixPath

import pytest

from softpond import resources
from softpond.cli import main as cli_main
from softpond.tools import export

ROOT = Path(__file__).resolve().parents[1]
LINK = re.compile(r"\]\(([^)\s]+)\)")


def _relative_links(text: str) -> list[str]:
    """The link targets of a Markdown text that are paths (not URLs, not anchors of the page)."""
    return [t.split("#", 1)[0] for t in LINK.findall(text) if not re.match(r"[a-z]+:|#", t)]


def _shipped_readmes(data: Path) -> list[Path]:
    return [data / "spec.md", *sorted((data / "ports").glob("*/README.md"))]


def _outside(data: Path, page: Path, target: str) -> bool:
    """Whether the link leaves ``data`` (lexically: a wheel has nothing above it but site-packages)."""
    return os.path.normpath(page.parent / target).startswith(os.path.normpath(data) + os.sep) is False


def test_every_relative_link_of_a_shipped_readme_leads_to_a_file_inside_the_package_data():
    data = resources.data_dir()
    checked = 0
    for page in _shipped_readmes(data):
        for target in _relative_links(page.read_text()):
            assert not _outside(data, page, target), f"{page.relative_to(data)}: {target} leaves softpond/data"
            assert (page.parent / target).exists(), f"{page.relative_to(data)}: {target} leads nowhere"
            checked += 1
    assert checked >= 8  # spec.md and the three ports' links to one another, the spec and the docs


def test_a_kit_readme_has_no_link_out_of_the_kit():
    text = export.README + export.spec_for_kit()
    assert _relative_links(text) == [], _relative_links(text)
    assert "softpond docs porting" in text  # the spec names the page by the command that finds it


def test_softpond_docs_prints_where_the_pages_are(capsys):
    assert cli_main(["docs"]) == 0
    assert Path(capsys.readouterr().out.strip()) == resources.docs_dir()
    for page in ("porting", "porting.md"):
        assert cli_main(["docs", page]) == 0
        path = Path(capsys.readouterr().out.strip())
        assert path.read_text() == (ROOT / "docs" / "porting.md").read_text()
    assert cli_main(["docs", "portnig"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "'portnig': no such page" in err[0] and "porting" in err[0]


@pytest.mark.skipif(shutil.which("git") is None, reason="the wheel is built from the checkout's tracked files")
def test_the_wheel_carries_the_pages_the_readmes_link_to(tmp_path):
    # built as .ci/installed builds it: from a copy of the tracked files (a fresh clone's)
    src = tmp_path / "src"
    src.mkdir()
    files = subprocess.run(["git", "-C", str(ROOT), "ls-files", "-z"], capture_output=True, check=True).stdout
    tar = subprocess.run(["tar", "--null", "-T", "-", "-cf", "-"], input=files, cwd=ROOT, capture_output=True,
                         check=True).stdout
    subprocess.run(["tar", "-xf", "-", "-C", str(src)], input=tar, check=True)
    # the pure-Python wheel (no shipped kernels), in pip's own build environment of pyproject's
    # build requirements: the test's venv need not have setuptools or wheel (a fresh CI venv does not)
    built = subprocess.run([sys.executable, "-m", "pip", "wheel", str(src), "--no-deps", "-q",
                            "-w", str(tmp_path / "wheel")], capture_output=True, text=True,
                           env={k: v for k, v in os.environ.items() if k != "SOFTPOND_SHIP_KERNELS"})
    assert built.returncode == 0, built.stderr[-2000:]
    (wheel,) = (tmp_path / "wheel").glob("softpond-*.whl")
    with zipfile.ZipFile(wheel) as z:
        names = set(z.namelist())
        data = PurePosixPath("softpond/data")
        assert str(data / "docs/porting.md") in names and str(data / "docs/scenes.md") in names
        for page in ("spec.md", "ports/gl/README.md", "ports/wgpu/README.md", "ports/webgl/README.md"):
            for target in _relative_links(z.read(str(data / page)).decode()):
                resolved = os.path.normpath(str((data / page).parent / target))
                assert resolved in names or any(n.startswith(resolved + "/") for n in names), (page, target)
