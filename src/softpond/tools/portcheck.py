"""``softpond port-check -o DIR [--cases A,B] -- CMD ...``: one command for a port's CI.

For every golden case (or those ``--cases`` names) it writes the case's port kit (``softpond
export``; reused from ``--kits`` when one is there already and checked whole: the kits are
deterministic), runs the port's command line on it, compares the port's output with the kit
(``softpond compare``, the same profile options), and writes into DIR:

- ``junit.xml``: one ``<testcase>`` per case, what CI systems show as test results: a
  ``<failure>`` when the port's output fails (its message the first stage beyond tolerance,
  ``diagnose.first_failing``, and the failing stages; its text compare's report), an
  ``<error>`` when the case could not be checked: its kit could not be written (a missing
  optional extra: the message says what to install), the port exits non-zero, runs past
  ``--timeout``, writes nothing that can be compared (compare's exit 2) or changes its kit,
  or port-check could not write the case's files;
- ``index.html``: one page with a row per case linking its HTML report;
- ``reports/CASE.html`` and ``reports/CASE.json`` (compare's, or the error's JSON; both with the
  case's ``status`` and the ``exit_code`` port-check gives that outcome), ``logs/CASE.txt`` (the
  port's stdout and stderr, bounded: ``portrun``), ``out/CASE/`` (the port's output).

The report never says more than the run did: ``junit.xml`` and ``index.html`` are replaced at
the start by a report of one erring testcase ("port-check did not finish") and at the end by
the results, each in one step (a temporary beside it, then a rename), so a killed run leaves a
report CI reads as an error, never the previous run's. Every byte a port prints reaches the
reports decoded (not UTF-8: U+FFFD), its terminal escapes dropped and the characters XML 1.0
forbids written as escapes (``report_text``).

The command is the port's, after ``--``: ``{kit}`` and ``{out}`` in it are replaced by the kit
and output folders, and when it names neither, ``KIT OUT`` are appended (the reference ports'
``render.py KIT OUT``); it runs in a process group of its own, ended whole (``portrun``).
Exit 0 when every case passes, 1 when any fails or errs, 2 for bad input (an unknown case, no
command, DIR not a port-check folder, overlapping folders), before any case is run, or when the
report itself cannot be written (a full disk). Every case is run, also after one fails.
docs/porting.md, "In a port's own CI".
"""

from __future__ import annotations

import html
import json
import os
import re
import shutil
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from xml.sax.saxutils import escape, quoteattr

from ..cliargs import error_text, one_line
from . import portrun
from .compare import CompareError, PROFILES, _json_safe, error_json, format_report, run as compare_run

MARKER = ".softpond-port-check"  # names a folder this command wrote (it replaces what is in it)
UNFINISHED = "port-check did not finish"  # the one testcase of the report a run starts with
REPLACED = ("out", "reports", "logs")  # DIR's folders whose contents a run replaces


class ReportError(ValueError):
    """junit.xml or index.html could not be written (a full disk): one line, exit 2."""


@dataclass
class CaseResult:
    case: str
    status: str  # "pass", "fail" (the output fails compare) or "error" (the case could not be checked)
    seconds: float = 0.0
    message: str = ""  # one line: why it fails or errs
    text: str = ""  # compare's text report, or the port's last lines
    report: dict | None = None  # compare's report (pass and fail)
    html: bool = False  # reports/CASE.html written (not for an error, nor a pass with --lean)
    timings: dict = field(default_factory=dict)

    @property
    def passed(self) -> bool:
        return self.status == "pass"

    @property
    def exit_code(self) -> int:
        """The exit code of port-check for this outcome (a run's is the worst of its cases')."""
        return 0 if self.passed else 1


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


def check_overlap(output, kits=None, junit=None) -> None:
    """Refuse, before any work, folders that would destroy each other's files: ``--kits`` that is
    DIR or lies in DIR's out/, reports/ or logs/ (emptied or replaced per case), DIR in ``--kits``
    (each kit folder there is replaced whole), ``--junit`` in DIR/out or in ``--kits``."""
    folder = Path(output).resolve()

    def within(p: Path, d: Path) -> bool:
        return p == d or d in p.parents

    k = None if kits is None else Path(kits).resolve()
    if k is not None:
        hit = next((name for name in REPLACED if within(k, folder / name)), None)
        if k == folder or hit is not None:
            where = "is -o DIR itself" if k == folder else f"lies in -o DIR's {hit}/, which port-check empties for every case"
            raise ValueError(f"--kits {kits}: {where} (-o {output}); name a folder outside them "
                             "(or leave --kits out: DIR/kits)")
        if within(folder, k):
            raise ValueError(f"-o {output}: lies in --kits {kits}, whose kit folders port-check replaces whole; "
                             "name two folders side by side")
    if junit is not None:
        j = Path(junit).resolve()
        if within(j, folder / "out") or (k is not None and within(j, k)):
            raise ValueError(f"--junit {junit}: lies in " + (f"-o {output}'s out/, emptied for every case"
                             if within(j, folder / "out") else f"--kits {kits}, whose kit folders are replaced whole")
                             + "; name a file outside it")


def _clean(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path)
    elif path.exists() or path.is_symlink():
        path.unlink()


# A terminal escape (ECMA-48): CSI (colours, cursor), OSC (titles, links) up to its terminator,
# or ESC with its intermediate and final bytes; dropped from the reports (a lone ESC is escaped).
_ESCAPE = re.compile(r"\x1b(?:\[[0-?]*[ -/]*[@-~]|\][^\x07\x1b]*(?:\x07|\x1b\\)?|[ -/]*[0-~])")
# What XML 1.0 cannot hold (C0 controls but tab and newlines, lone surrogates, U+FFFE/F), and
# the C1 controls (allowed, but a terminal obeys them).
_NOT_TEXT = re.compile("[^\t\n\r\x20-\x7e\xa0-\ud7ff\ue000-\ufffd\U00010000-\U0010ffff]")


def report_text(text: str) -> str:
    """Text as the reports hold it: terminal escapes dropped, and every character that XML 1.0
    forbids (or a terminal would obey) written as its Python escape (``\\x00``, ``\\udce4``)."""
    return _NOT_TEXT.sub(lambda m: m.group().encode("unicode_escape").decode("ascii"), _ESCAPE.sub("", text))


def _tail(text: str, n: int = 20, chars: int = 4000) -> str:
    return "\n".join(text.strip().splitlines()[-n:])[-chars:]


def _kit(case: str, kit: Path, say) -> dict[str, str]:
    """The kit of ``case`` in the kits' folder: reused when ``export.check_kit`` finds it whole and
    this softpond's, else written again (with a note saying why). Its files' digests."""
    from ..outputs import remove_debris
    from . import export

    remove_debris(kit)  # a killed export's temporaries beside it
    if kit.exists():
        try:
            return export.check_kit(kit, case)
        except ValueError as e:
            say(f"softpond port-check: {case}: not reusing the kit {kit}: {one_line(str(e))}; writing it again")
    scene, t, label = export.resolve_case(case)
    export.write_kit(scene, t, kit, label=label)
    return export.kit_digests(kit)


def _kit_changes(kit: Path, before: dict[str, str]) -> list[str]:
    """The files of the kit that differ from ``before`` (changed, added, removed)."""
    from . import export

    try:
        after = export.kit_digests(kit)
    except (ValueError, OSError) as e:
        return [str(e)]
    return sorted(k for k in before.keys() | after.keys() if before.get(k) != after.get(k))


def _port_outcome(run: portrun.PortRun, timeout) -> tuple[str, str]:
    """(message, text) of a port's run: an empty message when it ended with exit 0."""
    err, out = run.stderr.text(), run.stdout.text()
    text = _tail(err if err.strip() else out)
    if run.start_error is not None:
        return f"the port could not start: {run.start_error.strerror or run.start_error}: {run.argv[0]}", ""
    if run.timed_out:
        return f"the port ran past --timeout {timeout:g} s (its processes were ended)", text
    if run.returncode != 0:
        last = (err.strip().splitlines() or out.strip().splitlines() or ["(no message)"])[-1][-500:]
        rc = run.returncode
        how = f"exited {rc}" if rc > 0 else f"was killed by {portrun._signal_name(-rc)}"
        return f"the port {how}: {last}", text
    return "", ""


def run_case(case: str, command: list[str], folder: Path, kits: Path, *, profile="gpu-8bit", gate_all=False,
             edge=True, flip=True, timeout=None, env=None, lean=False, say=lambda m: None) -> CaseResult:
    """Export (or reuse) the kit of ``case``, run the port, compare; every file of DIR for it.
    ``lean``: a passing case keeps no HTML report and no out/ folder."""
    from ..image import atomic_write_bytes
    from . import report as html_report

    t0 = time.perf_counter()
    kit, out = kits / case, folder / "out" / case
    reports = folder / "reports"
    res = CaseResult(case, "error")
    unwritten: list[str] = []

    def write(path: Path, data: bytes) -> None:  # a file of the case; a failure makes the case err
        try:
            atomic_write_bytes(path, data)
        except OSError as e:
            unwritten.append(f"{path.relative_to(folder) if folder in path.parents else path}: "
                             f"{e.strerror or type(e).__name__}")

    digests = None
    try:
        digests = _kit(case, kit, say)
    except (ValueError, OSError, ImportError, MemoryError) as e:  # a missing extra: its install line
        res.message = f"its kit could not be written: {error_text(e)}"
    t1 = time.perf_counter()
    if digests is not None:
        try:
            _clean(out)  # a stage left from an earlier run must not be compared
            out.parent.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            res.message = f"port-check could not empty {out}: {error_text(e)}"
    if not res.message:
        run = portrun.run(port_argv(command, kit, out), timeout=timeout, env=env)
        res.message, res.text = _port_outcome(run, timeout)
        write(folder / "logs" / f"{case}.txt", run.log())
        changed = _kit_changes(kit, digests)
        if changed:  # compared against nothing it touched; the next use writes the kit anew
            _clean(kit)
            res.message = (f"the port changed its kit (a port only reads {{kit}}): {', '.join(changed[:3])}"
                           + (", ..." if len(changed) > 3 else "") + "; the kit is written again at its next use")
    t2 = time.perf_counter()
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
                ff, fd = rep["first_failing"], rep["first_departing"]
                failed = [n for n, r in rep["stages"].items() if r["gated"] and not r["passed"]]
                departs = fd is not None and fd["stage"] != (ff or {}).get("stage")  # where the hints key
                res.message = (f"first stage beyond tolerance: {ff['stage']}; " if ff else "") + \
                              (f"first departs at: {fd['stage']}; " if departs else "") + \
                              f"failing: {', '.join(failed)}"
            if not (lean and res.passed):
                n = len(unwritten)
                write(reports / f"{case}.html", html_report.compare_html(
                    rep, html_report.compare_images_for(rep, arrays),
                    html_report.probe_values(arrays, f"softpond compare {kit} {out} --probe X,Y")).encode())
                res.html = len(unwritten) == n
    if res.status == "error" or (lean and res.passed):
        _clean(reports / f"{case}.html")
    if lean and res.passed:
        _clean(out)
    why, res.text = report_text(res.message), report_text(res.text)

    def outcome() -> None:  # a case whose files are not all written errs, saying which
        res.message = why
        if unwritten:
            res.status = "error"
            res.message = f"port-check could not write {'; '.join(unwritten)}" + (f" ({why})" if why else "")

    outcome()
    write(reports / f"{case}.json", case_json(res, kit, out))
    outcome()  # the JSON's own failure too: the outcome is in junit.xml
    res.timings = {"export": t1 - t0, "port": t2 - t1, "compare": time.perf_counter() - t2}
    res.seconds = time.perf_counter() - t0
    say(f"softpond port-check: {case:<22} {res.status.upper() if res.status != 'pass' else 'pass'}"
        + (f": {one_line(res.message)}" if res.message else "") + f" ({res.seconds:.1f} s)")
    return res


def case_json(res: CaseResult, kit, out) -> bytes:
    """reports/CASE.json: compare's report (pass, fail) or the error's object, with the case, its
    ``status`` and ``exit_code``, the code port-check gives that outcome (0 pass, 1 fail or error)."""
    rep = _json_safe(res.report) if res.report is not None else json.loads(error_json(kit, out, res.message))
    if res.status == "error":  # also a case whose files could not all be written
        rep.update(passed=False, error=res.message)
    rep.update(case=res.case, status=res.status, exit_code=res.exit_code)
    return json.dumps(rep, indent=1, allow_nan=False).encode()


def junit_xml(results: list[CaseResult], profile: str, suite: str = "softpond port-check", brief: bool = False) -> str:
    """JUnit XML: ``<testsuites><testsuite ...><testcase ...>`` with ``<failure>`` / ``<error>``;
    every text through ``report_text`` (the file always parses). ``brief``: messages only."""
    fails = sum(r.status == "fail" for r in results)
    errors = sum(r.status == "error" for r in results)
    total = sum(r.seconds for r in results)
    counts = f'tests="{len(results)}" failures="{fails}" errors="{errors}"'
    lines = ['<?xml version="1.0" encoding="UTF-8"?>',
             f'<testsuites name={quoteattr(suite)} {counts} time="{total:.3f}">',
             f'  <testsuite name={quoteattr(suite)} {counts} skipped="0" time="{total:.3f}">']
    for r in results:
        text = "" if brief else escape(report_text(r.text))
        head = (f"    <testcase classname={quoteattr(report_text(f'softpond.port-check.{profile}'))} "
                f'name={quoteattr(report_text(r.case))} time="{r.seconds:.3f}"')
        if r.passed:
            lines.append(head + f"><system-out>{text}</system-out></testcase>")
            continue
        tag = "failure" if r.status == "fail" else "error"
        lines.append(head + ">")
        lines.append(f"      <{tag} message={quoteattr(report_text(r.message))} type={quoteattr(tag)}>{text}</{tag}>")
        lines.append("    </testcase>")
    lines += ["  </testsuite>", "</testsuites>", ""]
    return "\n".join(lines)


def index_html(results: list[CaseResult], command: list[str], profile: str, summary: str | None = None) -> str:
    """One page: a row per case, its result, the first stage beyond tolerance, links to its files."""
    from .report import _table, page

    def h(s: str) -> str:
        return html.escape(report_text(s))

    rows = []
    for r in results:
        ff = (r.report or {}).get("first_failing")
        files = r.case != UNFINISHED  # a case's files; the report a run starts with has none
        rows.append([h(r.case), f'<span class="{"pass" if r.passed else "fail"}" data-case='
                                f'"{h(r.case)}" data-status="{r.status}">{r.status}</span>',
                     h(ff["stage"]) if ff else "-", h(r.message) or "-",
                     f'<a href="reports/{h(r.case)}.html">report</a>' if r.html else "-",
                     f'<a href="reports/{h(r.case)}.json">json</a>' if files else "-",
                     f'<a href="logs/{h(r.case)}.txt">log</a>' if files else "-", f"{r.seconds:.1f} s"])
    bad = [r.case for r in results if not r.passed]
    if summary is None:
        summary = (f"{'PASS' if not bad else 'FAIL'}: {len(results) - len(bad)} of {len(results)} cases pass "
                   f"profile {profile}" + (f"; failing: {', '.join(bad)}" if bad else ""))
    body = (f"<p>port: <code>{h(' '.join(command))}</code></p>"
            + _table(["case", "result", "first stage beyond tolerance", "why", "report", "json", "log", "time"], rows,
                     left=4, cls="cases"))
    return page("softpond port-check", not bad, report_text(summary), body,
                {"report": "port-check", "cases": len(results), "failed-cases": report_text(",".join(bad))})


def unfinished(cases: list[str]) -> CaseResult:
    """The one erring testcase of the report a run starts with: CI reads it as failed until the
    run's own report replaces it, and a killed run leaves it."""
    return CaseResult(UNFINISHED, "error", message=(
        f"port-check (process {os.getpid()}) started at {time.strftime('%Y-%m-%d %H:%M:%S')} and has not "
        f"written its results; if it is not running, it was killed or failed"),
        text=f"cases: {', '.join(cases)}")


def check(cases: list[str], command: list[str], folder, *, kits=None, profile="gpu-8bit", gate_all=False,
          edge=True, flip=True, timeout=None, junit=None, env=None, lean=False, say=lambda m: None) -> list[CaseResult]:
    """Run every case (``run_case``) and write ``junit.xml`` (or ``junit``) and ``index.html``:
    first a report of one erring testcase (``unfinished``), then the results; each write replaces
    the file in one step. ReportError when the results cannot be written."""
    from ..image import atomic_write_bytes
    from ..outputs import remove_debris, remove_debris_in

    folder = Path(folder)
    kits = Path(kits) if kits is not None else folder / "kits"
    junit_path = Path(junit) if junit else folder / "junit.xml"
    for d in (folder, *(folder / name for name in REPLACED)):  # what killed runs left
        remove_debris_in(d)
    remove_debris(junit_path)
    start = unfinished(cases)
    atomic_write_bytes(folder / "index.html", index_html([start], command, profile, summary=start.message).encode())
    atomic_write_bytes(junit_path, junit_xml([start], profile).encode())
    results = [run_case(c, command, folder, kits, profile=profile, gate_all=gate_all, edge=edge, flip=flip,
                        timeout=timeout, env=env, lean=lean, say=say) for c in cases]
    try:  # the index first: until junit.xml is replaced, both say the run did not finish
        atomic_write_bytes(folder / "index.html", index_html(results, command, profile).encode())
    except OSError as e:
        raise ReportError(f"port-check could not write its report: {error_text(e)}; {folder / 'index.html'} and "
                          f"{junit_path} still say it did not finish") from None
    try:
        atomic_write_bytes(junit_path, junit_xml(results, profile).encode())
    except OSError as e:
        try:  # the cases' outcomes without their texts: a few hundred bytes a case
            atomic_write_bytes(junit_path, junit_xml(results, profile, brief=True).encode())
        except OSError:
            raise ReportError(f"port-check could not write its JUnit file: {error_text(e)}; it still says "
                              "port-check did not finish") from None
        print(f"softpond port-check: {error_text(e)}: written without the cases' texts (see reports/)",
              file=sys.stderr)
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
    check_overlap(args.output, args.kits, args.junit)
    folder = check_folder(args.output)
    say = (lambda m: None) if args.quiet else (lambda m: progress(m, False))
    results = check(names, command, folder, kits=args.kits, profile=args.profile, gate_all=args.gate_all,
                    edge=not args.no_edge_mask, flip=not args.no_flip, timeout=args.timeout, junit=args.junit,
                    lean=args.lean, say=say)
    bad = [r for r in results if not r.passed]
    junit = args.junit or folder / "junit.xml"
    print(f"softpond port-check: {len(results) - len(bad)} of {len(results)} cases pass profile {args.profile}"
          + (f"; failing: {', '.join(r.case for r in bad)}" if bad else "")
          + f" (JUnit {junit}, reports {folder / 'index.html'})")
    return max((r.exit_code for r in results), default=0)


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "port-check", help="run a port on the golden cases, compare each, write JUnit XML and an HTML index",
        description="Run a GPU port's command on every golden case (or those named), compare its output with "
                    "softpond's stages, and write DIR/junit.xml, DIR/index.html and a report per case. "
                    "Exit 0 every case passes, 1 one fails or errs, 2 bad input (nothing run) or the report "
                    "could not be written.",
        epilog="{kit} and {out} in the command are replaced by the kit and output folders; without them, KIT OUT "
               "are appended. Example: softpond port-check -o ci --cases default,murk -- softpond port gl",
    )
    p.add_argument("command", nargs="*", metavar="-- CMD", help="the port's command line, after --")
    p.add_argument("-o", "--output", default="port-check", metavar="DIR",
                   help="the folder of the results (default port-check; its earlier contents are replaced)")
    p.add_argument("--cases", default=None, metavar="A,B", help="comma-separated golden cases (default: all)")
    p.add_argument("--kits", default=None, metavar="DIR",
                   help="the kits' folder: a case's kit there is reused when it is whole and this softpond's, "
                        "else written (default DIR/kits)")
    p.add_argument("--junit", default=None, metavar="PATH", help="the JUnit XML file (default DIR/junit.xml)")
    p.add_argument("--profile", default="gpu-8bit", choices=sorted(PROFILES), help="tolerance profile")
    p.add_argument("--gate-all", action="store_true", help="let every stage decide, not only the profile's kinds")
    p.add_argument("--no-edge-mask", action="store_true", help="count the pixels next to geometric edges too")
    p.add_argument("--no-flip", action="store_true", help="skip FLIP even when flip-evaluator is installed")
    p.add_argument("--timeout", type=float, default=None, metavar="S",
                   help="seconds a port may run per case (then its process group is ended)")
    p.add_argument("--lean", action="store_true",
                   help="keep less: a passing case gets its JSON, log and JUnit testcase, no HTML report and no "
                        "out/ folder")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress messages")
    p.set_defaults(func=cmd_port_check)
