#!/usr/bin/env python
"""Rewrite every generated page and list of the repository, or check that none is stale.

    python scripts/regenerate.py                 # run every generator (the last two: minutes)
    python scripts/regenerate.py --check         # write nothing; exit 1 naming each stale file
    python scripts/regenerate.py --only reference_pages spec --check

A change to the code that a generated file is made from (a scene key, a stage, a record field,
a docstring, a default) leaves that file stale, and the test that holds it fails with its own
message. This script is the one command after such a change: ``GENERATORS`` names each
generator script, what it writes, and how it is run to write and to check. Each runs as a child
process whose output is this script's (a generator's error is shown, never hidden); every
generator runs even after one fails. The exit code is 0 only when every generator ran and
(with ``--check``) found nothing stale; a stale or failing generator is named on stderr with its
files and the command that rewrites them.

Measured tables (``--write-doc`` of the bench scripts, ``compile_estimates.json``) are not
here: they are measurements of a machine, rerun on purpose, not derived from the code. The
spec's fingerprints are not rewritten either (``spec_fingerprints.py --tables`` rewrites its
generated tables only): a stale fingerprint means its section is to be re-read by hand.
tests/test_regenerate.py holds this list to the scripts that have a ``--check``.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path
from typing import NamedTuple

ROOT = Path(__file__).resolve().parents[1]


class Generator(NamedTuple):
    name: str  # what --only takes
    script: str  # under scripts/
    writes: str  # the files it makes, as the messages name them
    write: tuple = ()  # its arguments to write
    check: tuple = ("--check",)  # its arguments to check (exit 0: nothing stale)


GENERATORS = (
    Generator("reference_pages", "make_reference_pages.py", "docs/scenes.md, docs/stages.md"),
    Generator("spec", "spec_fingerprints.py", "src/softpond/data/spec.md (its stage and uniform tables)",
              write=("--tables",), check=()),
    Generator("docs", "make_docs.py", "docs/api.md, docs/img/*.png, docs/walkthrough.md's numbers"),
    Generator("physics_docs", "make_physics_docs.py", "docs/physics.md's tables, docs/img/physics/*.png"),
    Generator("examples", "make_examples.py", "src/softpond/data/examples/"),
    Generator("notebook", "make_notebook.py", "src/softpond/data/examples/walkthrough.ipynb"),
    Generator("odd_textures", "make_odd_textures.py", "src/softpond/data/scenes/odd_textures/*.png"),
    Generator("extension_experiment", "extension_experiment.py", "docs/extending.md's measured table",
              write=("--write-doc", "docs/extending.md")),
    Generator("kernels", "kernel_signatures.py", "src/softpond/data/kernels.json"),
)


def command(g: Generator, check: bool) -> list[str]:
    return [sys.executable, str(ROOT / "scripts" / g.script), *(g.check if check else g.write)]


def shown(g: Generator, check: bool) -> str:
    """The command as a user types it from the repository's root."""
    return " ".join(["python", f"scripts/{g.script}", *(g.check if check else g.write)])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true", help="write nothing; exit 1 if a generated file is stale")
    ap.add_argument("--only", nargs="+", metavar="NAME", choices=[g.name for g in GENERATORS],
                    help="these generators only (default: every one)")
    args = ap.parse_args(argv)
    chosen = [g for g in GENERATORS if not args.only or g.name in args.only]
    bad = []
    for g in chosen:
        print(f"regenerate: {shown(g, args.check)}", flush=True)
        rc = subprocess.run(command(g, args.check), cwd=ROOT).returncode
        if rc:
            bad.append((g, rc))
    for g, rc in bad:
        if args.check:
            print(f"regenerate: stale or unchecked (exit {rc}): {g.writes}: run python scripts/regenerate.py "
                  f"--only {g.name} (or python {' '.join(['scripts/' + g.script, *g.write])})", file=sys.stderr)
        else:
            print(f"regenerate: {shown(g, False)} failed (exit {rc}): {g.writes} may be stale", file=sys.stderr)
    if not bad:
        print(f"regenerate: {len(chosen)} generator{'s' if len(chosen) != 1 else ''} "
              f"{'found nothing stale' if args.check else 'ran'}")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
