"""``softpond examples`` and ``softpond port``: the shipped example scenes and reference ports
(``softpond.resources``), reachable the same way from a checkout and from an installed wheel.

``softpond examples`` lists the examples (``example:NAME`` works wherever a scene file does);
``softpond examples DIR`` copies them into the new folder DIR to read and edit (their meshes and
textures beside them), with ``EXAMPLES_MARKER``: the hash of every file it wrote. Run again on
that folder it replaces it as a whole (the examples of this softpond) while nothing in it has
changed; once a file was edited, added or removed it refuses, naming them, and says what to do.
``softpond docs`` prints where the documentation pages are (shipped with the package, so the
links of the spec, the ports' READMEs and a kit's README lead somewhere from an install);
``softpond docs PAGE`` where that page is (``porting`` or ``porting.md``);
``softpond port NAME`` prints where the port's render.py is;
``softpond port NAME KIT OUT [ARGS...]`` runs it with this Python (the ports are standalone
scripts: they import moderngl or wgpu, never softpond) and ends with its exit code; when this
Python lacks the port's package, with the port's code for "no device" (3) and the extra to
install, before the port starts.
"""

from __future__ import annotations

import argparse
import importlib
import subprocess
import sys

NOTEBOOK = "walkthrough.ipynb"  # among the examples: docs/walkthrough.md as a notebook (scripts/make_notebook.py)

# port -> (the package it renders through, the softpond extra that installs it)
PORT_PACKAGES = {"gl": ("moderngl", "gl"), "wgpu": ("wgpu", "wgpu")}
NO_DEVICE = 3  # the ports' exit code for no context or adapter (their docstrings)


EXAMPLES_MARKER = ".softpond-examples.json"  # in a folder softpond examples wrote: its files' hashes


def _sha256(data: bytes) -> str:
    import hashlib

    return hashlib.sha256(data).hexdigest()


def _own_examples_folder(folder, shown: str) -> bool:
    """``set_target``'s test of a non-empty DIR: True for a folder ``softpond examples`` wrote
    (its ``EXAMPLES_MARKER``) in which nothing changed, so replacing it loses nothing; CliError
    naming the changed files for one whose files were edited, added or removed since."""
    import json
    from pathlib import Path

    from ..cliargs import CliError

    folder = Path(folder)
    try:
        recorded = json.loads((folder / EXAMPLES_MARKER).read_text())["files"]
    except (OSError, ValueError, KeyError, TypeError):
        recorded = None
    if not isinstance(recorded, dict):
        return False  # no marker (or not ours): set_target refuses a folder it did not make
    present = {p.relative_to(folder).as_posix(): p for p in folder.rglob("*")
               if (p.is_file() or p.is_symlink()) and p.name != EXAMPLES_MARKER}
    changed = sorted(rel for rel in present.keys() | recorded.keys()
                     if rel not in present or rel not in recorded or present[rel].is_symlink()
                     or _sha256(present[rel].read_bytes()) != recorded[rel])
    if changed:
        listed = ", ".join(changed[:3]) + (f" and {len(changed) - 3} more" if len(changed) > 3 else "")
        raise CliError(f"DIR: {shown} holds examples you changed ({listed}); it is not replaced: name a new "
                       f"folder, or move it away first to copy the examples afresh")
    return True


def _cmd_examples(args) -> int:
    import json

    from .. import resources
    from .._version import __version__
    from ..outputs import AtomicSet, set_target

    root = resources.examples_dir()
    if args.dir is None:
        for name, rel in resources.EXAMPLES.items():
            print(f"{resources.EXAMPLE_PREFIX}{name}\t{root / rel}")
        return 0
    # a new or empty folder, or one this command wrote and nobody changed: checked first
    target = set_target(args.dir, "DIR", recognise=lambda f: _own_examples_folder(f, args.dir), what="softpond examples")
    files = sorted(p for p in root.rglob("*") if p.is_file() and "__pycache__" not in p.parts)
    hashes = {}
    with AtomicSet(target) as out:  # switched in whole: a replaced folder is the old one or the new one
        for f in files:
            data = f.read_bytes()
            hashes[f.relative_to(root).as_posix()] = _sha256(data)
            out.write(f.relative_to(root).as_posix(), data)
        out.write(EXAMPLES_MARKER, (json.dumps(dict(made_by="softpond examples", softpond_version=__version__,
                                                     files=hashes), indent=1) + "\n").encode())
    if not args.quiet:
        notebook = (f"; {NOTEBOOK}, the walkthrough as a notebook: pip install notebook, then jupyter notebook "
                    f"{args.dir}/{NOTEBOOK}") if (root / NOTEBOOK).is_file() else ""
        print(f"softpond: wrote {len(files)} example files to {args.dir} "
              f"({', '.join(resources.EXAMPLES.values())}{notebook})", file=sys.stderr)
    return 0


def _cmd_port(args) -> int:
    from .. import resources

    script = resources.port_script(args.name)
    if not args.args:
        print(script)
        return 0
    if args.name == "webgl":  # a page: softpond's harness serves it and runs it in headless Chromium
        from . import webport

        return webport.main(args.args)
    package, extra = PORT_PACKAGES[args.name]
    try:
        importlib.import_module(package)
    except ImportError as e:
        print(f"softpond: error: port {args.name} renders through the {package} package, which this Python "
              f"cannot import ({e}): pip install 'softpond[{extra}]'", file=sys.stderr)
        return NO_DEVICE
    return subprocess.call([sys.executable, str(script), *args.args])


def _cmd_docs(args) -> int:
    from ..cliargs import CliError
    from ..resources import docs_dir

    folder = docs_dir()
    if args.page is None:
        print(folder)
        return 0
    name = args.page if args.page.endswith(".md") else f"{args.page}.md"
    page = folder / name
    if "/" in name or "\\" in name or not page.is_file():
        pages = ", ".join(sorted(p.stem for p in folder.glob("*.md")))
        raise CliError(f"docs: {args.page!r}: no such page (the pages: {pages})")
    print(page)
    return 0


def register(subparsers) -> None:
    from .. import resources

    e = subparsers.add_parser("examples", help="list the shipped example scenes, or copy them into DIR",
                              description="Without DIR: the example scenes (example:NAME names one "
                                          "wherever a scene file goes). With DIR: copy them there.")
    e.add_argument("dir", nargs="?", metavar="DIR", help="a new (or empty) folder to copy the examples into")
    e.add_argument("-q", "--quiet", action="store_true", help="no progress messages")
    e.set_defaults(func=_cmd_examples)
    p = subparsers.add_parser("port", help="run a shipped reference GPU port (gl, wgpu, webgl) on a kit",
                              description="Without KIT OUT: print the path of the port's render.py (webgl: its "
                                          "index.html). With them: run it with this Python (gl, wgpu) or in headless "
                                          "Chromium (webgl, whose --page PATH runs your own page); its options follow.")
    p.add_argument("name", choices=sorted(resources.PORTS), help="the port")
    p.add_argument("args", nargs=argparse.REMAINDER, metavar="KIT OUT ...",
                   help="the port's arguments (python render.py --help lists them)")
    p.set_defaults(func=_cmd_port)
    d = subparsers.add_parser("docs", help="print where the documentation pages (or one of them) are installed",
                              description="Without PAGE: the folder of softpond's documentation pages, shipped with "
                                          "it. With PAGE (porting, or porting.md): that page's path.")
    d.add_argument("page", nargs="?", metavar="PAGE", help="a page of the documentation, e.g. porting")
    d.set_defaults(func=_cmd_docs)
