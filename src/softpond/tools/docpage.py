"""Replace one generated section of a Markdown page, atomically.

A page such as docs/performance.md is assembled from sections that scripts write; each lies
between ``<!-- NAME:begin -->`` and ``<!-- NAME:end -->`` and is replaced whole (appended if the
page has none yet), so every number on the page comes from the script that owns its section.
"""

from __future__ import annotations

from pathlib import Path

from ..image import atomic_write_bytes


def replace_section(path, name: str, body: str, title: str = "") -> None:
    path = Path(path)
    begin, end = f"<!-- {name}:begin -->", f"<!-- {name}:end -->"
    block = f"{begin}\n{body.rstrip()}\n{end}"
    text = path.read_text() if path.exists() else (f"# {title}\n\n" if title else "")
    if begin in text and end in text:
        head, rest = text.split(begin, 1)
        _, tail = rest.split(end, 1)
        text = head + block + tail
    else:
        text = text.rstrip() + "\n\n" + block + "\n"
    atomic_write_bytes(path, text.encode())


def replace_script_section(path, name: str, heading: str, intro: str, body: str, rerun: str) -> None:
    """``replace_section`` with a script's usual section: its heading, a paragraph that says
    what it measures, the script's tables, and the command that writes the section again."""
    replace_section(path, name, "\n".join([heading, "", intro, "", body, "", f"Rerun: `{rerun}`."]))
