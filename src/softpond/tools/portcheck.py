"""``softpond port-check -o DIR [--cases A,B] -- CMD ...``: one command for a port's CI.

For every golden case (or those ``--cases`` names) it writes the case's port kit (``softpond
export``; reused from ``--kits`` when one is there already: the kits are deterministic), runs the
port's command line on it, compares the port's output with the kit (``softpond compare``, the
same profile options), and writes into DIR:

- ``junit.xml``: one ``<testcase>`` per case, what CI systems show as test results: a
  ``<failure>`` when the port's output fails (its message the first stage beyond tolerance,
  ``diagnose.first_failing``, and the failing stages; its text compare's report), an
  ``<error>`` when the port exits non-zero, runs past ``--timeout`` or writes nothing that can
  be compared (compare's exit 2);
- ``index.html``: one page with a row per case linking its HTML report;
- ``reports/CASE.html`` and ``reports/CASE.json`` (compare's, or the error's JSON),
  ``logs/CASE.txt`` (the port's stdout and stderr), ``out/CASE/`` (the port's output).

The command is the port's, after ``--``: ``{kit}`` and ``{out}`` in it are replaced by the kit
and output folders, and when it names neither, ``KIT OUT`` are appended (the reference ports'
``render.py KIT OUT``). Exit 0 when every case passes, 1 when any fails or errs, 2 for bad input
(an unknown case, no command, DIR not a port-check folder), before any case is run. Every case is
run, also after one fails. docs/porting.md, "In a port's own CI".
"""

from __future__ import annotations

import html
import json
import shutil
import subprocess
import time
from dataclasses import dataclass, field
from pathlib import Path
from xml.sax.saxutils import escape, quoteattr

from .compare import CompareError, PROFILES, _json_safe, error_json, format_report, run as compare_run

MARKER = ".softpond-port-check"  # names a folder this command wrote (it replaces what is in it)


@dataclass
class CaseResult:
    case: str
    status: str  # "pass", "fail" (the output fails compare) or "error" (no comparable output)
    seconds: float = 0.0
    message: str = ""  # one line: why it fails or errs
    text: str = ""  # compare's text report, or the port's last lines
    report: dict | None = None  # compare's report (pass and fail)
    timings: dict = field(default_factory=dict)

    @property
    def passed(self) -> bool:
        return self.status == "pass"


def port_argv(command: list[str], kit: Path, out: Path) -> list[str]:
    """The port's command line for one case: ``{kit}``/``{out}`` replaced, else KIT OUT appended."""
    if any("{kit}" in a or "{out}" in a for a in command):
        return [a.replace("{kit}", str(kit)).replace("{out}", str(out)) for a in command]
    return [*command, str(kit), str(out)]


def check_folder(path, flag: str = "-o") -> Path:
    """DIR: created, or empty, or one this command wrote (its marker file); ValueError otherwise."""
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise ValueError(f"{flag}: {path} is not a folder")
    if p.is_dir() and any(p.iterdir()) and not (p / MARKER).is_file():
        raise ValueError(f"{flag}: {path} is not empty and not a port-check folder (no {MARKER}): "
                         "name a new or empty folder")
    parent = p.absolute().parent
    if not parent.is_dir():
        raise ValueError(f"{flag}: {parent} does not exist")
    p.mkdir(exist_ok=True)
    (p / MARKER).write_text("written by softpond port-check; its contents are replaced on every run\n")
    return p


def _clean(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path)
    elif path.exists() or path.is_symlink():
        path.unlink()


def _tail(text: str, n: int = 20) -> str:
    return "\n".join(text.strip().splitlines()[-n:])


def _kit_is_current(kit: Path, case: str) -> bool:
    """A cached kit is reused only when this softpond version wrote it for this case."""
    from .._version import __version__

    try:
        m = json.loads((kit / "manifest.json").read_text())
    except (OSError, ValueError):
        return False
    return isinstance(m, dict) and m.get("softpond_version") == __version__ and m.get("case") == case


def run_case(case: str, command: list[str], folder: Path, kits: Path, *, profile="gpu-8bit", gate_all=False,
             edge=True, flip=True, timeout=None, env=None, say=lambda m: None) -> CaseResult:
    """Export (or reuse) the kit of ``case``, run the port, compare; every file of DIR for it."""
    from ..image import atomic_write_bytes
    from . import export, report as html_report

    t0 = time.perf_counter()
    kit, out = kits / case, folder / "out" / case
    if not _kit_is_current(kit, case):
        scene, t, label = export.resolve_case(case)
        export.write_kit(scene, t, kit, label=label)
    t1 = time.perf_counter()
    _clean(out)  # a stage left from an earlier run must not be compared
    out.parent.mkdir(parents=True, exist_ok=True)
    argv = port_argv(command, kit, out)
    log = folder / "logs" / f"{case}.txt"
    res = CaseResult(case, "error")
    try:
        proc = subprocess.run(argv, capture_output=True, text=True, timeout=timeout, env=env)
        log_text = f"$ {' '.join(argv)}\n# exit {proc.returncode}\n--- stdout\n{proc.stdout}--- stderr\n{proc.stderr}"
        if proc.returncode != 0:
            last = (proc.stderr.strip().splitlines() or proc.stdout.strip().splitlines() or ["(no message)"])[-1]
            res.message, res.text = f"the port exited {proc.returncode}: {last}", _tail(proc.stderr or proc.stdout)
    except subprocess.TimeoutExpired as e:
        err = e.stderr.decode(errors="replace") if isinstance(e.stderr, bytes) else (e.stderr or "")
        log_text = f"$ {' '.join(argv)}\n# killed after {timeout} s\n--- stderr\n{err}"
        res.message, res.text = f"the port ran past --timeout {timeout:g} s", _tail(err)
    except OSError as e:
        log_text = f"$ {' '.join(argv)}\n# could not start: {e}\n"
        res.message = f"the port could not start: {e.strerror or e}: {argv[0]}"
    atomic_write_bytes(log, log_text.encode())
    t2 = time.perf_counter()
    reports = folder / "reports"
    if not res.message:
        arrays = {}
        try:
            rep = compare_run(kit, out, profile, gate_all=gate_all, edge=edge, flip=flip, arrays=arrays)
        except CompareError as e:
            res.message = f"compare: {str(e).splitlines()[0]}"
        else:
            res.report, res.text = rep, format_report(rep)
            res.status = "pass" if rep["passed"] else "fail"
            if not rep["passed"]:
                ff = rep["first_failing"]
                failed = [n for n, r in rep["stages"].items() if r["gated"] and not r["passed"]]
                res.message = (f"first stage beyond tolerance: {ff['stage']}; " if ff else "") + \
                              f"failing: {', '.join(failed)}"
            atomic_write_bytes(reports / f"{case}.json",
                               json.dumps(_json_safe(rep), indent=1, allow_nan=False).encode())
            atomic_write_bytes(reports / f"{case}.html", html_report.compare_html(
                rep, html_report.compare_images_for(rep, arrays),
                html_report.probe_values(arrays, str(kit), str(out))).encode())
    if res.status == "error":
        atomic_write_bytes(reports / f"{case}.json", error_json(kit, out, res.message).encode())
        _clean(reports / f"{case}.html")
    res.timings = {"export": t1 - t0, "port": t2 - t1, "compare": time.perf_counter() - t2}
    res.seconds = time.perf_counter() - t0
    say(f"softpond port-check: {case:<22} {res.status.upper() if res.status != 'pass' else 'pass'}"
        + (f": {res.message}" if res.message else "") + f" ({res.seconds:.1f} s)")
    return res


def junit_xml(results: list[CaseResult], profile: str, suite: str = "softpond port-check") -> str:
    """JUnit XML: ``<testsuites><testsuite ...><testcase ...>`` with ``<failure>`` / ``<error>``."""
    fails = sum(r.status == "fail" for r in results)
    errors = sum(r.status == "error" for r in results)
    total = sum(r.seconds for r in results)
    lines = ['<?xml version="1.0" encoding="UTF-8"?>',
             f"<testsuites name={quoteattr(suite)} tests=\"{len(results)}\" failures=\"{fails}\" errors=\"{errors}\" "
             f'time="{total:.3f}">',
             f"  <testsuite name={quoteattr(suite)} tests=\"{len(results)}\" failures=\"{fails}\" errors=\"{errors}\" "
             f'skipped="0" time="{total:.3f}">']
    for r in results:
        head = (f"    <testcase classname={quoteattr(f'softpond.port-check.{profile}')} name={quoteattr(r.case)} "
                f'time="{r.seconds:.3f}"')
        if r.passed:
            lines.append(head + f"><system-out>{escape(r.text)}</system-out></testcase>")
            continue
        tag = "failure" if r.status == "fail" else "error"
        lines.append(head + ">")
        lines.append(f"      <{tag} message={quoteattr(r.message)} type={quoteattr(tag)}>{escape(r.text)}</{tag}>")
        lines.append("    </testcase>")
    lines += ["  </testsuite>", "</testsuites>", ""]
    return "\n".join(lines)


def index_html(results: list[CaseResult], command: list[str], profile: str) -> str:
    """One page: a row per case, its result, the first stage beyond tolerance, links to its files."""
    from .report import _table, page

    rows = []
    for r in results:
        ff = (r.report or {}).get("first_failing")
        link = (f'<a href="reports/{html.escape(r.case)}.html">report</a>' if r.report is not None else "-")
        rows.append([html.escape(r.case), f'<span class="{"pass" if r.passed else "fail"}" data-case='
                                          f'"{html.escape(r.case)}" data-status="{r.status}">{r.status}</span>',
                     html.escape(ff["stage"]) if ff else "-", html.escape(r.message) or "-", link,
                     f'<a href="reports/{html.escape(r.case)}.json">json</a>',
                     f'<a href="logs/{html.escape(r.case)}.txt">log</a>', f"{r.seconds:.1f} s"])
    bad = [r.case for r in results if not r.passed]
    summary = (f"{'PASS' if not bad else 'FAIL'}: {len(results) - len(bad)} of {len(results)} cases pass "
               f"profile {profile}" + (f"; failing: {', '.join(bad)}" if bad else ""))
    body = (f"<p>port: <code>{html.escape(' '.join(command))}</code></p>"
            + _table(["case", "result", "first stage beyond tolerance", "why", "report", "json", "log", "time"], rows,
                     left=4, cls="cases"))
    return page("softpond port-check", not bad, summary, body, {"report": "port-check", "cases": len(results),
                                                                 "failed-cases": ",".join(bad)})


def check(cases: list[str], command: list[str], folder, *, kits=None, profile="gpu-8bit", gate_all=False,
          edge=True, flip=True, timeout=None, junit=None, env=None, say=lambda m: None) -> list[CaseResult]:
    """Run every case (``run_case``) and write ``junit.xml`` (or ``junit``) and ``index.html``."""
    from ..image import atomic_write_bytes

    folder = Path(folder)
    kits = Path(kits) if kits is not None else folder / "kits"
    results = [run_case(c, command, folder, kits, profile=profile, gate_all=gate_all, edge=edge, flip=flip,
                        timeout=timeout, env=env, say=say) for c in cases]
    atomic_write_bytes(Path(junit) if junit else folder / "junit.xml", junit_xml(results, profile).encode())
    atomic_write_bytes(folder / "index.html", index_html(results, command, profile).encode())
    return results


def cmd_port_check(args) -> int:
    from ..cliargs import progress
    from . import golden

    command = list(args.command)
    if command and command[0] == "--":
        command = command[1:]
    if not command:
        raise ValueError("port-check: no port command: give it after --, e.g. softpond port-check -o ci -- "
                         "softpond port gl")
    names = [c.name for c in golden.select([s.strip() for s in (args.cases or "").split(",") if s.strip()])]
    if args.timeout is not None and not args.timeout > 0:
        raise ValueError(f"--timeout: expected seconds > 0, got {args.timeout:g}")
    if args.junit is not None:
        from ..outputs import file_target

        file_target(args.junit, "--junit")
    if args.kits is not None and Path(args.kits).exists() and not Path(args.kits).is_dir():
        raise ValueError(f"--kits: {args.kits} is not a folder")
    folder = check_folder(args.output)
    say = (lambda m: None) if args.quiet else (lambda m: progress(m, False))
    results = check(names, command, folder, kits=args.kits, profile=args.profile, gate_all=args.gate_all,
                    edge=not args.no_edge_mask, flip=not args.no_flip, timeout=args.timeout, junit=args.junit,
                    say=say)
    bad = [r for r in results if not r.passed]
    junit = args.junit or folder / "junit.xml"
    print(f"softpond port-check: {len(results) - len(bad)} of {len(results)} cases pass profile {args.profile}"
          + (f"; failing: {', '.join(r.case for r in bad)}" if bad else "")
          + f" (JUnit {junit}, reports {folder / 'index.html'})")
    return 1 if bad else 0


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "port-check", help="run a port on the golden cases, compare each, write JUnit XML and an HTML index",
        description="Run a GPU port's command on every golden case (or those named), compare its output with "
                    "softpond's stages, and write DIR/junit.xml, DIR/index.html and a report per case. "
                    "Exit 0 every case passes, 1 one fails, 2 bad input.",
        epilog="{kit} and {out} in the command are replaced by the kit and output folders; without them, KIT OUT "
               "are appended. Example: softpond port-check -o ci --cases default,murk -- softpond port gl",
    )
    p.add_argument("command", nargs="*", metavar="-- CMD", help="the port's command line, after --")
    p.add_argument("-o", "--output", default="port-check", metavar="DIR",
                   help="the folder of the results (default port-check; its earlier contents are replaced)")
    p.add_argument("--cases", default=None, metavar="A,B", help="comma-separated golden cases (default: all)")
    p.add_argument("--kits", default=None, metavar="DIR",
                   help="the kits' folder: a case's kit there is reused, a missing one written (default DIR/kits)")
    p.add_argument("--junit", default=None, metavar="PATH", help="the JUnit XML file (default DIR/junit.xml)")
    p.add_argument("--profile", default="gpu-8bit", choices=sorted(PROFILES), help="tolerance profile")
    p.add_argument("--gate-all", action="store_true", help="let every stage decide, not only the profile's kinds")
    p.add_argument("--no-edge-mask", action="store_true", help="count the pixels next to geometric edges too")
    p.add_argument("--no-flip", action="store_true", help="skip FLIP even when flip-evaluator is installed")
    p.add_argument("--timeout", type=float, default=None, metavar="S", help="seconds a port may run per case")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress messages")
    p.set_defaults(func=cmd_port_check)

