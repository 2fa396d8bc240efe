"""The files softpond ships inside its package (``softpond/data/``), found the same way in a
source checkout and in an installed wheel.

What a command needs at run time is package data, listed under ``[tool.setuptools.package-data]``
and found through ``importlib.resources``, never through paths that lead out of the package into
a source tree (an installed wheel has none):

- ``spec.md``: the port specification; every port kit's README.md carries it whole;
- ``examples/``: the example scenes (glTF and OBJ meshes, an animation, a sweep), which golden
  cases and the docs use; on the command line ``example:NAME`` names one (``scene_arg``) and
  ``softpond examples DIR`` copies them out to edit;
- ``golden/``: the golden records that ``softpond golden check`` compares against;
- ``ports/gl``, ``ports/wgpu``: the reference GPU ports, standalone scripts that do not import
  softpond (``softpond port NAME KIT OUT`` runs one; ``bench`` and scripts/port_agreement.py
  find them here);
- ``docs/``: the documentation pages, which the spec and the ports' READMEs link to as
  ``docs/PAGE`` relative to ``data/`` (``softpond docs PAGE`` prints where one is). In a checkout
  ``data/docs`` is a symbolic link to the checkout's ``docs/``; a wheel holds a copy (setuptools
  follows the link), so the same relative links lead to the pages in both.
"""

from __future__ import annotations

from importlib.resources import files
from pathlib import Path

# example name -> its scene (or sweep) file under examples/; ``example:NAME`` on the command line
EXAMPLES = {
    "gltf_scene": "gltf_scene/scene.toml",
    "obj_scene": "obj_scene/scene.toml",
    "animation": "animation/flyover.toml",
    "sweep": "sweep/sweep.toml",
}
EXAMPLE_PREFIX = "example:"
PORTS = {"gl": "ports/gl/render.py", "wgpu": "ports/wgpu/render.py", "webgl": "ports/webgl/index.html"}


def data_dir() -> Path:
    """The package's data folder on disk (a wheel installs it as plain files)."""
    return Path(str(files("softpond") / "data"))


def docs_dir() -> Path:
    """The documentation pages (module docstring: a link in a checkout, a copy in a wheel)."""
    return data_dir() / "docs"


def spec_path() -> Path:
    return data_dir() / "spec.md"


def golden_dir() -> Path:
    return data_dir() / "golden"


def examples_dir() -> Path:
    return data_dir() / "examples"


def port_script(name: str) -> Path:
    """The entry file of a shipped port: ``render.py`` of ``gl`` and ``wgpu``, ``index.html`` of
    ``webgl`` (a page, which ``softpond port webgl`` runs in headless Chromium)."""
    if name not in PORTS:
        raise ValueError(f"port: unknown port {name!r} (shipped: {', '.join(PORTS)})")
    return data_dir() / PORTS[name]


def example_path(name: str) -> Path:
    if name not in EXAMPLES:
        raise ValueError(f"{EXAMPLE_PREFIX}{name}: no such example (examples: {', '.join(EXAMPLES)})")
    return examples_dir() / EXAMPLES[name]


def scene_arg(text: str | None) -> str | None:
    """A scene argument as given, or the shipped file that ``example:NAME`` names."""
    if text is not None and text.startswith(EXAMPLE_PREFIX):
        return str(example_path(text[len(EXAMPLE_PREFIX):]))
    return text


def source_tree() -> Path | None:
    """The checkout softpond runs from (``src/softpond`` in a folder with softpond's
    pyproject.toml), or None for an installed package: only a checkout's data may be rewritten
    in place (``softpond golden update`` without ``--golden-dir``)."""
    pkg = Path(str(files("softpond")))
    root = pkg.parent.parent
    if pkg.parent.name != "src" or not (root / "pyproject.toml").is_file():
        return None
    try:
        return root if 'name = "softpond"' in (root / "pyproject.toml").read_text() else None
    except OSError:
        return None
