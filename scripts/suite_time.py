#!/usr/bin/env python
"""The whole test suite as CI runs it: README's test command, timed, from a fresh clone.

Takes the Quick start's test command from README.md (the second line of its first code block,
as .ci/run takes it), and runs its pytest part (what follows the ``pip install ... &&``: the
install is not the suite's time, and this Python must already have the test extra) in a new
clone of this checkout's committed HEAD (``git clone``: as CI's clone, an empty kernel cache and
nothing earlier runs left; uncommitted changes are not in it). Prints the wall time in minutes,
pytest's closing line, the CPU and the machine's 1-minute load average before the run (other
work on the cores makes the run slower; the table says it). ``--here`` runs in this checkout
instead (its kernel cache as it is). Exits with pytest's status; a run in which no test passed
is no figure (``--write-doc`` then writes nothing), and a failing one is written with pytest's
closing line, which names its failures.

    python scripts/suite_time.py [--here] [--json] [--write-doc docs/performance.md] [--from-json RUN.json]
"""

from __future__ import annotations

import argparse
import json
import os
import re
import resource
import shlex
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))
from cold_start import cpu_name  # noqa: E402


def readme_test_command(readme: Path = ROOT / "README.md") -> str:
    """The second line of the Quick start's first code block, as .ci/run reads it (its awk)."""
    text = readme.read_text()
    if "\n## Quick start" not in text or text.split("\n## Quick start", 1)[1].count("```") < 2:
        raise SystemExit("suite_time: README.md has no Quick start code block")
    block = text.split("\n## Quick start", 1)[1].split("```", 2)[1]
    lines = block.splitlines()[1:]  # after the fence's own line (```sh)
    if len(lines) < 2:
        raise SystemExit("suite_time: README.md's Quick start block has no second line")
    return lines[1]


def pytest_part(command: str) -> list[str]:
    """The command after its last ``&&`` (the install before it left out), with ``python`` this
    interpreter; refused unless it runs pytest."""
    argv = shlex.split(command.rsplit("&&", 1)[-1])
    if argv[:3] != ["python", "-m", "pytest"]:
        raise SystemExit(f"suite_time: README's test command does not end in 'python -m pytest ...': {command!r}")
    return [sys.executable, *argv[1:]]


def closing_line(output: str) -> str:
    """pytest's last summary line ('N passed, M skipped in S s'), without its '=' padding."""
    for line in reversed(output.splitlines()):
        if re.search(r"\b(passed|failed|error|no tests ran)\b", line):
            return line.strip("= ").strip()
    return ""


def run(here: bool) -> dict:
    command = readme_test_command()
    argv = pytest_part(command)
    with tempfile.TemporaryDirectory(prefix="suite-time-") as tmp:
        where = ROOT
        if not here:
            where = Path(tmp) / "clone"
            subprocess.run(["git", "clone", "-q", str(ROOT), str(where)], check=True)
        head = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=where, capture_output=True, text=True,
                              check=True).stdout.strip()
        load = os.getloadavg()[0]
        before = resource.getrusage(resource.RUSAGE_CHILDREN)
        t0 = time.perf_counter()
        proc = subprocess.run(argv, cwd=where, capture_output=True, text=True)
        wall = time.perf_counter() - t0
        after = resource.getrusage(resource.RUSAGE_CHILDREN)
        load_after = os.getloadavg()[0]
    # the CPU time of the suite's processes (those it waited for): what other work on the cores
    # does not add to, unlike the wall time; on N idle cores the wall time is at least CPU / N
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    sys.stderr.write(proc.stdout[-4000:])
    return {"command": command, "ran": " ".join(["python", *argv[1:]]), "commit": head, "fresh_clone": not here,
            "exit_code": proc.returncode, "closing_line": closing_line(proc.stdout), "wall_s": round(wall, 1),
            "minutes": round(wall / 60, 2), "cpu_s": round(cpu, 1), "cpu": cpu_name(), "cpus": os.cpu_count(), "load_before": round(load, 2),
            "load_after": round(load_after, 2)}


def markdown(r: dict) -> str:
    where = "a fresh clone (empty kernel cache)" if r["fresh_clone"] else "the checkout (its kernel cache as it was)"
    cpu = f"{r['cpu_s'] / 60:.1f}" if "cpu_s" in r else "–"
    return "\n".join([
        "| run (`python scripts/suite_time.py`) | minutes | CPU minutes, all its processes | pytest's closing line |",
        "| --- | ---: | ---: | --- |",
        f"| `{r['ran']}` in {where}, commit {r['commit']} | {r['minutes']:.1f} | {cpu} | {r['closing_line']} |",
        "",
        f"{r['cpu']}, {r['cpus']} CPUs; the machine's 1-minute load average before the run (other work on it): "
        f"{r['load_before']:.2f}" + (f", at its end {r['load_after']:.2f}" if "load_after" in r else "") + ". The command is README's test command less its `pip install` (target ≤ 6 min on "
        "CI's quiet 2-core machine, issue 34).",
    ])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--here", action="store_true", help="run in this checkout, not a fresh clone of HEAD")
    ap.add_argument("--json", action="store_true", help="print the result as JSON (no table)")
    ap.add_argument("--write-doc", metavar="PAGE", help="replace the page's suite_time section with the table")
    ap.add_argument("--from-json", metavar="FILE", help="the table of a run saved with --json (no new run)")
    args = ap.parse_args()
    result = json.loads(Path(args.from_json).read_text()) if args.from_json else run(args.here)
    if args.json:
        print(json.dumps(result))
    else:
        print(markdown(result))
    ran = re.search(r"\d+ passed", result["closing_line"])
    if args.write_doc and ran:  # a run that failed is written with its closing line, which says so
        sys.path.insert(0, str(ROOT / "src"))
        from softpond.tools.docpage import replace_section

        replace_section(args.write_doc, "suite_time", markdown(result))
    if result["exit_code"] != 0 or not ran:
        print(f"suite_time: the suite did not pass (exit {result['exit_code']}: {result['closing_line'] or 'no summary'})"
              + ("" if ran else "; nothing written"), file=sys.stderr)
        return result["exit_code"] or 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
