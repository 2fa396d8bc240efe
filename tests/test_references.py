"""Every reference the project makes resolves to something in the project.

The code and the docs cite pages (``docs/porting.md``), headings (``docs/stability.md,
"Cameras"``), the paper's sections (``paper §2.2``, or ``§2.2``), scripts, tests and modules by
path. A reference that names nothing is worse than none: the reader goes looking and the text
drifts from the code unnoticed. Nothing cites a file outside the repository.
"""

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PORTS = "src/softpond/data/ports"  # the reference ports, package data, cited by their name ports/NAME/...
SOURCES = sorted(
    p for pattern in ("src/**/*.py", "docs/*.md", "README.md", "scripts/*.py", "tests/*.py", "src/softpond/data/**/*.md",
                      f"{PORTS}/**/*.wgsl", f"{PORTS}/**/*.frag", f"{PORTS}/**/*.vert", f"{PORTS}/**/*.glsl",
                      ".ci/run", ".ci/installed")
    for p in ROOT.glob(pattern) if p.is_file() and p.name != "test_references.py"
)


def headings(page: Path) -> list[str]:
    """A page's headings, the first cells of its tables' rows and its run-in headings (a
    paragraph that starts with ``**Threads.**``): each can be cited."""
    lines = page.read_text().splitlines()
    return ([line.lstrip("#").strip() for line in lines if line.startswith("#")]
            + [line.split("|")[1].strip() for line in lines if line.startswith("|") and line.count("|") > 2]
            + [m.group(1) for line in lines for m in [re.match(r"\*\*([^*]+?)\.?\*\*", line)] if m])


def paper_sections() -> set[str]:
    """The paper's section numbers, from the table in docs/reference.md ("The paper")."""
    return set(re.findall(r"^\| paper §([0-9.]+) \|", (ROOT / "docs/reference.md").read_text(), re.M))


def test_the_paper_table_lists_the_papers_sections():
    assert paper_sections() == {"1", "2", "2.1", "2.2", "2.3", "3", "4", "5"}


@pytest.mark.parametrize("path", SOURCES, ids=lambda p: str(p.relative_to(ROOT)))
def test_references_resolve(path):
    text = path.read_text()
    flat = " ".join(text.split())  # a citation may be broken over lines
    flat = re.sub(r'\s*(?:"""|#|\*)\s*', " ", flat)  # ... and over comment markers
    problems = []
    if re.search(r"\bFACTS\b|\.\./shared|\bshared/(seed|reference|design|hooks)\b", text):
        problems.append("cites a file outside the repository")
    for page in set(re.findall(r"\bdocs/([a-z_]+\.md)", text)):
        if not (ROOT / "docs" / page).is_file():
            problems.append(f"docs/{page} does not exist")
    for page, heading in re.findall(r"\bdocs/([a-z_]+\.md),? \(?[\"'“]([^\"'”]+)[\"'”]", flat):
        file = ROOT / "docs" / page
        heading = heading.replace('\\"', "").strip()
        if file.is_file() and not any(h == heading or h.startswith(heading) for h in headings(file)):
            problems.append(f'docs/{page} has no heading "{heading}"')
    sections = paper_sections()
    for m in re.finditer(r"§ ?([0-9]+(?:\.[0-9]+)*)", flat):
        if "spec" in flat[max(0, m.start() - 30):m.start()]:  # another document's section (D3D11.3 §7.18)
            continue
        if m.group(1) not in sections:
            problems.append(f"§{m.group(1)} is not a section of the paper")
    for ref in set(re.findall(r"\b((?:scripts|tests)/[a-z_]+\.py|ports/[a-z]+/[A-Za-z_.]+\.[a-z]+)\b", text)):
        if not (ROOT / ref if not ref.startswith("ports/") else ROOT / "src/softpond/data" / ref).is_file():
            problems.append(f"{ref} does not exist")
    for ref in set(re.findall(r"\b(?:src/)?softpond/([a-z_/]+\.py)\b", text)):
        if not (ROOT / "src/softpond" / ref).is_file():
            problems.append(f"softpond/{ref} does not exist")
    if path.suffix == ".md":
        for target in re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", text):
            if not re.match(r"[a-z]+:", target) and not (path.parent / target).exists():
                problems.append(f"link to {target} does not resolve")
    assert not problems, problems
