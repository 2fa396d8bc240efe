#!/usr/bin/env python
"""Measure how closely a GPU port (ports/gl, ports/wgpu, ports/webgl or another) agrees with softpond, per stage.

For every golden case (or those named), through ``softpond port-check``'s own functions
(``softpond.tools.portcheck``): ``softpond export CASE`` into a temporary folder, run the port on it (``--port gl``: ports/gl on Mesa llvmpipe through EGL; ``--port wgpu``:
ports/wgpu on the Vulkan adapter, lavapipe here; ``--port webgl``: ports/webgl in headless
Chromium on SwiftShader, ``softpond port webgl``; ``--port PATH``: any script that takes ``KIT
OUT``), and ``softpond compare`` it under the ``gpu-8bit`` profile. Every case is run, also
after one fails (a port that crashes counts as a failing case). Prints a line per case (pass
or the failing stages), then per stage over all cases the mean and worst share of counted
pixels within 2/255 outside the conforming-lookup ambiguity (issue 37's measure: the pixels outside
the edge mask and the ambiguity), the worst share of counted pixels that the ambiguity takes out
(``ambiguous``: where the kit marks another texel as conforming, spec.md "Conforming nearest
lookups"), the worst share beyond the profile's tolerance, the mean and largest FLIP
mean (colour stages, when flip-evaluator is installed), the largest max abs difference and the
share of pixels the edge mask removes; then the cases that fail. ``--per-case`` adds a table of
every case and stage. Exit 0 when every case passes, 1 if any fails, 2 for bad input.

    python scripts/port_agreement.py [CASE ...] [--port gl|wgpu|webgl|PATH] [--map-format unorm8|float32]
        [--positions matrix|clip] [--y-flip readback|projection] [--port-args ARGS] [--no-edge-mask] [--per-case]
        [--json RUN.json] [--keep DIR] [--kits DIR] [--write-doc docs/porting.md [--section NAME]]
    python scripts/port_agreement.py --from-json RUN.json [--per-case] [--write-doc docs/porting.md --section NAME]
    python scripts/port_agreement.py --runs-table RUN.json ... [--write-doc docs/porting.md]

``--json`` writes the run's record: where it ran (date, CPU, versions, the GPU and driver that
``nvidia-smi`` names), the port's renderer, the options and, per case and stage, the figures the
tables use. ``--from-json`` prints (and writes) the tables of such a record without a run: a run
made on another machine, the NVIDIA GPU of docs/porting.md. ``--write-doc PAGE`` replaces the
page's section ``NAME`` (default ``agreement-PORT``; ``softpond.tools.docpage``) with the
table, what the run was and the command that writes it again; ``--runs-table`` writes one row a
record (section ``agreement-runs``): the variants and ports side by side. docs/porting.md's
agreement tables are these sections.

``--keep DIR`` keeps port-check's folder: the kits, the port's outputs, ``junit.xml``,
``index.html`` and a report per case. ``--kits DIR`` keeps the kits between runs
(port-check's ``--kits``: reused while softpond's code is the same).

``--map-format``, ``--positions`` and ``--y-flip`` are the GL port's options (passed on only to
it, or to PATH when given).
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import shlex
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "src"))

from softpond import __version__, resources  # noqa: E402
from softpond.image import atomic_write_bytes  # noqa: E402
from softpond.tools import compare, golden, portcheck  # noqa: E402
from softpond.tools.bench import _cpu_name  # noqa: E402


PORTS = {name: resources.port_script(name) for name in resources.PORTS}  # shipped in the package
GL_OPTIONS = ("map_format", "positions", "y_flip")
AMBIGUITY_LIMIT = 0.03  # issue 37: the ambiguity "stays under 3 % of a stage's pixels"; the script says where not
# what the record keeps of compare's report of a stage: the figures the tables use
STAGE_FIELDS = ("note", "kind", "gated", "passed", "domain_pixels", "masked_pixels", "counted_pixels",
                "ambiguous_pixels", "ambiguous_accepted", "share_within_2", "share_within_2_unambiguous",
                "share_beyond", "flip_mean", "max_abs")


def bad_input(message: str):
    """Exit 2 with the message, naming the option or file, before any work."""
    print(f"port_agreement: {message}", file=sys.stderr)
    raise SystemExit(2)


def port_command(args) -> list[str]:
    """The port's command line up to KIT OUT, and its extra options after."""
    if args.port == "webgl":  # a page, run by softpond's harness in headless Chromium
        return [sys.executable, "-m", "softpond", "port", "webgl"]
    script = PORTS.get(args.port, Path(args.port))
    if not script.is_file():
        bad_input(f"--port: {script} not found (gl, wgpu or a path to a port script)")
    return [sys.executable, str(script)]


def port_options(args, quoted: bool = False) -> list[str]:
    """The port's own options; ``quoted``: as this script takes them (``--port-args`` one word)."""
    opts = []
    for key in GL_OPTIONS:
        value = getattr(args, key)
        if value is not None:
            opts += ["--" + key.replace("_", "-"), value]
    if quoted:
        return opts + (["--port-args", shlex.quote(args.port_args)] if args.port_args else [])
    return opts + shlex.split(args.port_args or "")


def failed_report(name: str, why: str) -> dict:
    return {"passed": False, "stages": {}, "error": why, "seconds": {"export": 0.0, "port": 0.0, "compare": 0.0},
            "renderer": None}


def run_cases(names: list[str], work: Path, args) -> dict[str, dict]:
    """Every case through ``softpond port-check``'s functions (``portcheck.check``: kit, port,
    compare, JUnit XML and HTML index in ``work``) -> compare's report per case, with timings
    and the port's renderer (its ``port.json``)."""
    command = port_command(args) + ["{kit}", "{out}"] + port_options(args)
    say = lambda m: print(m, file=sys.stderr)  # noqa: E731
    results = portcheck.check(names, command, portcheck.check_folder(work, "--keep"), kits=args.kits,
                              edge=not args.no_edge_mask, say=say)
    reports = {}
    for r in results:
        rep = r.report if r.report is not None else failed_report(r.case, r.message)
        rep["seconds"] = r.timings
        rep["renderer"], rep["renderer_version"] = port_renderer(work / "out" / r.case / "port.json")
        reports[r.case] = rep
    return reports


def port_renderer(port_json: Path) -> tuple[str | None, str | None]:
    """What the port ran on, from its ``port.json``: the renderer (GL_RENDERER, the WebGPU
    adapter) and its version (GL_VERSION, which names the driver; the adapter's description;
    the browser's, for a page)."""
    try:
        info = json.loads(port_json.read_text())
    except (OSError, ValueError):
        return None, None
    if not isinstance(info, dict):
        return None, None
    adapter = info.get("adapter") if isinstance(info.get("adapter"), dict) else {}
    version = ", ".join(v for v in (info.get("gl_version") or adapter.get("description"), info.get("browser"))
                        if isinstance(v, str) and v)
    return info.get("renderer"), version or None


def machine() -> dict:
    """Where the run ran: the date (UTC), the CPU, the versions, and the GPU with its driver
    where ``nvidia-smi`` names one."""
    import numba
    import numpy

    gpu = None
    if shutil.which("nvidia-smi"):
        try:
            out = subprocess.run(["nvidia-smi", "--query-gpu=name,driver_version", "--format=csv,noheader"],
                                 capture_output=True, text=True, timeout=30, check=True).stdout
            gpu = [dict(zip(("name", "driver"), (x.strip() for x in line.split(",", 1)))) for line in out.splitlines()
                   if line.strip()] or None
        except (OSError, subprocess.SubprocessError):
            gpu = None
    return dict(date=datetime.datetime.now(datetime.timezone.utc).date().isoformat(), cpu=_cpu_name(),
                cores=os.cpu_count(), python=platform.python_version(), numpy=numpy.__version__,
                numba=numba.__version__, softpond=__version__, gpu=gpu)


def record(reports: dict[str, dict]) -> dict[str, dict]:
    """Per case what the tables use: the verdict, the error, the timings, the renderer, and per
    stage ``STAGE_FIELDS`` of compare's report."""
    def short(v):  # six significant digits: the tables show fewer
        return float(f"{v:.6g}") if isinstance(v, float) else v

    return {case: dict(passed=rep["passed"], error=rep.get("error"),
                       seconds={k: short(v) for k, v in (rep.get("seconds") or {}).items()},
                       renderer=rep.get("renderer"), renderer_version=rep.get("renderer_version"),
                       stages={s: {k: short(r.get(k)) for k in STAGE_FIELDS} for s, r in rep["stages"].items()})
            for case, rep in reports.items()}


def rerun_command(args) -> str:
    """The command line that makes the same run (its cases and the port's options)."""
    words = ["python", "scripts/port_agreement.py", *args.cases, "--port", args.port, *port_options(args, quoted=True)]
    if args.no_edge_mask:
        words.append("--no-edge-mask")
    return " ".join(words)


def ambiguous_share(r: dict) -> float:
    """The share of a stage's counted pixels (its domain outside the edge mask: those the
    agreement counts) where the kit marks another texel as conforming; the table's within-2/255
    share is over the rest."""
    return r["ambiguous_pixels"] / max(r["counted_pixels"], 1)


def summarize(reports: dict[str, dict]) -> dict[str, dict]:
    """Per stage: worst values over the cases (and which case); ``reports``: compare's reports
    or a record's cases (``record``)."""
    table: dict[str, dict] = {}
    for case, rep in reports.items():
        for stage, r in rep["stages"].items():
            if r["note"]:
                continue
            row = table.setdefault(stage, dict(kind=r["kind"], gated=r["gated"], cases=0, counted_cases=0, within2=(2.0, ""), beyond=(-1.0, ""),
                                               ambiguous=(-1.0, ""), flip=(-1.0, ""), max_abs=(-1.0, ""), masked=(-1.0, ""),
                                               within2_mean=0.0, flip_mean_mean=0.0, flip_n=0, failed=[]))
            row["cases"] += 1
            masked = r["masked_pixels"] / max(r["domain_pixels"], 1)
            if r["counted_pixels"]:
                row["counted_cases"] += 1
                within2 = r["share_within_2_unambiguous"]
                row["within2_mean"] += within2
                if within2 < row["within2"][0]:
                    row["within2"] = (within2, case)
            if ambiguous_share(r) > row["ambiguous"][0]:
                row["ambiguous"] = (ambiguous_share(r), case)
            if r["share_beyond"] > row["beyond"][0]:
                row["beyond"] = (r["share_beyond"], case)
            if r["flip_mean"] is not None:
                row["flip_mean_mean"] += r["flip_mean"]
                row["flip_n"] += 1
                if r["flip_mean"] > row["flip"][0]:
                    row["flip"] = (r["flip_mean"], case)
            if r["max_abs"] > row["max_abs"][0]:
                row["max_abs"] = (r["max_abs"], case)
            if masked > row["masked"][0]:
                row["masked"] = (masked, case)
            if not r["passed"]:
                row["failed"].append(case)
    for row in table.values():
        row["within2_mean"] /= max(row["counted_cases"], 1)
        row["flip_mean_mean"] = row["flip_mean_mean"] / row["flip_n"] if row["flip_n"] else None
    return table


def markdown(table: dict[str, dict], tolerance: int) -> str:
    lines = [
        f"| stage | kind | decides | within 2/255 outside the ambiguity: mean / worst (case) | ambiguous: worst (case) | beyond {tolerance}/255: worst (case) | FLIP mean: mean / worst (case) | max abs: worst (case) | masked: worst (case) |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for stage, r in table.items():
        flip = "-" if r["flip_mean_mean"] is None else f"{r['flip_mean_mean']:.4f} / {r['flip'][0]:.4f} ({r['flip'][1]})"
        ma = r["max_abs"][0]
        maxd = f"{ma * 255:.1f}/255" if r["kind"] != "data" else f"{ma:.2g}"
        ambiguous = "-" if r["ambiguous"][0] <= 0 else f"{100 * r['ambiguous'][0]:.2f}% ({r['ambiguous'][1]})"
        lines.append(
            f"| `{stage}` | {r['kind']} | {'yes' if r['gated'] else 'no'} | "
            f"{100 * r['within2_mean']:.3f}% / {100 * r['within2'][0]:.2f}% ({r['within2'][1]}) | "
            f"{ambiguous} | "
            f"{100 * r['beyond'][0]:.3f}% ({r['beyond'][1]}) | {flip} | {maxd} ({r['max_abs'][1]}) | "
            f"{100 * r['masked'][0]:.1f}% ({r['masked'][1]}) |"
        )
    return "\n".join(lines)


def per_case_markdown(reports: dict[str, dict]) -> str:
    """Every case and stage: within 2/255, beyond the tolerance, FLIP mean (colour stages), pass."""
    stages = []
    for rep in reports.values():
        stages += [s for s in rep["stages"] if s not in stages]
    lines = ["| case | " + " | ".join(f"`{s}`" for s in stages) + " |", "| --- |" + " --- |" * len(stages)]
    for case, rep in reports.items():
        cells = []
        for s in stages:
            r = rep["stages"].get(s)
            if r is None or r["note"]:
                cells.append("-" if r is None else r["note"])
                continue
            flip = "" if r["flip_mean"] is None else f", FLIP {r['flip_mean']:.4f}"
            mark = "" if r["passed"] else (" **fail**" if r["gated"] else " (beyond)")
            amb = f", ambiguous {100 * ambiguous_share(r):.2f}%" if r["ambiguous_pixels"] else ""
            cells.append(f"{100 * r['share_within_2_unambiguous']:.2f}% / {100 * r['share_beyond']:.3f}%{amb}{flip}{mark}")
        lines.append(f"| {case}{'' if rep['passed'] else ' (' + (rep.get('error') or 'fails') + ')'} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def run_label(result: dict) -> str:
    """A run in words: the port, what it ran on, its options."""
    port = f"ports/{result['port']}" if result["port"] in PORTS or result["port"] == "webgl" else result["port"]
    opts = result["options"] or "its defaults"
    edge = "" if result["edge_mask"] else ", edge mask off"
    return f"{port} on {result['renderer']}, {opts}{edge}"


def where(result: dict) -> str:
    """Where and when a run ran, from its record's ``machine``."""
    m = result["machine"]
    gpus = "; ".join(f"{g['name']}, driver {g['driver']}" for g in m.get("gpu") or [])
    v = result.get("renderer_version")
    version = f"; version {v}" if v and v not in result["renderer"] else ""  # a WebGPU adapter's name holds it
    return (f"{m['date']}{version}{'; GPU ' + gpus if gpus else ''}; CPU {m['cpu']} ({m['cores']} cores); "
            f"Python {m['python']}, numpy {m['numpy']}, numba {m['numba']}, softpond {m['softpond']}")


def verdict_lines(result: dict, table: dict[str, dict]) -> list[str]:
    """The cases that fail, the intermediate stages beyond the tolerance, the ambiguity over its limit."""
    cases = result["cases"]
    failed = [n for n, r in cases.items() if not r["passed"]]
    lines = [f"cases failing gpu-8bit: {', '.join(failed) if failed else 'none'}"]
    for s, r in table.items():
        if not r["gated"] and r["failed"]:
            lines.append(f"intermediate stage {s} beyond the tolerance (reported, does not decide) in: {', '.join(r['failed'])}")
    over = [f"{s} {100 * r['ambiguous'][0]:.2f}% ({r['ambiguous'][1]})" for s, r in table.items()
            if r["ambiguous"][0] >= AMBIGUITY_LIMIT]
    if over:
        lines.append(f"ambiguity at or above {100 * AMBIGUITY_LIMIT:.0f}% of a stage's counted pixels: {', '.join(over)}")
    return lines


def section(result: dict, table: dict[str, dict], rerun: str) -> str:
    """A run's section of docs/porting.md: what ran where, the table, the verdict, the command."""
    cases = result["cases"]
    passing = sum(r["passed"] for r in cases.values())
    tol = compare.PROFILES["gpu-8bit"].tolerance
    return "\n".join([
        f"`{result['command']}`: {run_label(result)}; {len(cases)} cases, {passing} pass `gpu-8bit`; edge mask "
        f"{'on' if result['edge_mask'] else 'off'}, FLIP {'on' if result['flip'] else 'not installed'}. "
        f"Measured {where(result)}.", "", markdown(table, tol), "",
        *(f"- {line}" for line in verdict_lines(result, table)), "", f"Rerun: `{rerun}`."])


def _worst_row(table: dict[str, dict], key: str, stages) -> tuple:
    """(value, stage, case) of the worst ``key`` over ``stages`` (the largest; ``within2``: the smallest)."""
    rows = [(table[s][key][0], s, table[s][key][1]) for s in stages if s in table]
    if not rows:
        return None
    return min(rows) if key == "within2" else max(rows)


def runs_table(results: list[dict]) -> str:
    """One row a run: cases passing, the worst stage, ``final``'s figures, the colour stages'
    largest difference and the ambiguity's largest share."""
    lines = ["| run (`python scripts/port_agreement.py ...`) | on | cases passing `gpu-8bit` | "
             "worst stage within 2/255 outside the ambiguity | `final` beyond 3/255: worst | `final` FLIP mean: worst | "
             "colour stages' largest difference | ambiguity: largest share |",
             "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for res in results:
        table = summarize(res["cases"])
        colour = [s for s, r in table.items() if r["kind"] == "color"]
        w = _worst_row(table, "within2", table)
        m = _worst_row(table, "max_abs", colour)
        a = _worst_row(table, "ambiguous", table)
        f = table.get("final")
        flip = "-" if not f or f["flip_mean_mean"] is None else f"{f['flip'][0]:.4f} ({f['flip'][1]})"
        passing = sum(r["passed"] for r in res["cases"].values())
        lines.append(
            f"| `{res['command'].removeprefix('python scripts/port_agreement.py ')}` | {res['renderer']} | "
            f"{passing} / {len(res['cases'])} | "
            + ("every stage 100.00%" if w[0] >= 0.99995 else f"`{w[1]}` {100 * w[0]:.2f}% ({w[2]})") + " | "
            + (f"{100 * f['beyond'][0]:.3f}% ({f['beyond'][1]})" if f else "-") + f" | {flip} | "
            f"{m[0] * 255:.1f}/255 (`{m[1]}`, {m[2]}) | "
            + ("-" if a is None or a[0] <= 0 else f"{100 * a[0]:.2f}% (`{a[1]}`, {a[2]})") + " |")
    return "\n".join(lines)


def load_record(path: str, option: str) -> dict:
    """A run's record written by ``--json``; exit 2 naming the file when it is not one."""
    def numbers(obj: dict) -> dict:  # compare._json_safe wrote infinite figures as strings
        return {k: float(v) if v in ("inf", "-inf") and k in STAGE_FIELDS else v for k, v in obj.items()}

    try:
        result = json.loads(Path(path).read_text(), object_hook=numbers)
        result["cases"], result["machine"], result["port"]  # noqa: B018 -- the keys every table needs
    except (OSError, ValueError, KeyError, TypeError) as e:
        bad_input(f"{option}: {path}: not a record of this script's --json ({type(e).__name__}: {e})")
    return result


def measure(args) -> dict:
    """Run the port on the cases (``run_cases``) -> the run's record."""
    args.port_label = args.port if args.port in PORTS else "port"
    names = [c.name for c in golden.select(args.cases)]
    os.environ.setdefault("EGL_PLATFORM", "surfaceless")
    with tempfile.TemporaryDirectory(prefix="port-agreement-") as tmp:
        work = Path(args.keep) if args.keep else Path(tmp) / "port-check"
        t0 = time.perf_counter()
        reports = run_cases(names, work, args)
        elapsed = time.perf_counter() - t0
    renderer = next((r["renderer"] for r in reports.values() if r.get("renderer")), "-")
    version = next((r["renderer_version"] for r in reports.values() if r.get("renderer_version")), None)
    return dict(command=rerun_command(args), port=args.port, renderer=renderer, renderer_version=version,
                options=" ".join(port_options(args)), edge_mask=not args.no_edge_mask, flip=compare._flip_available(),
                elapsed_s=round(elapsed, 1), machine=machine(), cases=record(reports))


def in_repo(path: str) -> str | None:
    """``path`` relative to the repository, or None when it lies outside."""
    try:
        return Path(path).resolve().relative_to(ROOT).as_posix()
    except ValueError:
        return None


def rerun_doc(args, result: dict, name: str, default: str) -> str:
    """The command that writes the section again: from the record when the repository holds it
    (a run on another machine: docs/agreement/), else the run itself."""
    page = in_repo(args.write_doc) or args.write_doc
    record = in_repo(args.from_json) if args.from_json else None
    if record:
        line = f"python scripts/port_agreement.py --from-json {record} --write-doc {page}"
    else:
        line = f"{result['command']} --write-doc {page}"
    return line + ("" if name == default else f" --section {name}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("cases", nargs="*", help="golden case names (default: all)")
    ap.add_argument("--port", default="gl", help="gl, wgpu, webgl, or the path of a port script taking KIT OUT (default gl)")
    ap.add_argument("--map-format", choices=("unorm8", "float32"), help="GL port option (its default: as the kit stores the maps)")
    ap.add_argument("--positions", choices=("matrix", "clip"), help="GL port option (its default: matrix)")
    ap.add_argument("--y-flip", choices=("readback", "projection"), help="GL port option (its default: readback)")
    ap.add_argument("--port-args", help="more options for the port, one string (e.g. '--clip discard' for ports/wgpu, "
                                        "'--param clip=discard' for ports/webgl)")
    ap.add_argument("--no-edge-mask", action="store_true")
    ap.add_argument("--per-case", action="store_true", help="also print a table of every case and stage")
    ap.add_argument("--json", help="write the run's record here (what --from-json and --runs-table read)")
    ap.add_argument("--keep", help="keep port-check's folder (kits, outputs, junit.xml, index.html, reports) here")
    ap.add_argument("--kits", help="keep the kits here between runs (port-check's --kits)")
    ap.add_argument("--from-json", metavar="RUN.json", help="the tables of a saved record, without a run")
    ap.add_argument("--runs-table", nargs="+", metavar="RUN.json", help="one row a saved record, without a run")
    ap.add_argument("--write-doc", metavar="PAGE", help="replace the page's section with the table (docs/porting.md)")
    ap.add_argument("--section", help="the section --write-doc replaces (default agreement-PORT; "
                                      "agreement-runs with --runs-table)")
    ap.add_argument("--troubleshooting", action="store_true",
                    help="only rewrite docs/porting.md's troubleshooting table from softpond.tools.diagnose, and exit")
    args = ap.parse_args(argv)
    from softpond.tools.docpage import replace_section

    if args.troubleshooting:
        from softpond.tools import diagnose

        replace_section(ROOT / "docs" / "porting.md", "troubleshooting", diagnose.markdown_table())
        return 0
    if args.section is not None and not args.write_doc:
        ap.error("--section names the section --write-doc replaces: give --write-doc PAGE too")
    if args.runs_table:
        if args.from_json or args.cases:
            ap.error("--runs-table reads saved records: no cases, no --from-json")
        text = runs_table([load_record(f, "--runs-table") for f in args.runs_table])
        print(text)
        if args.write_doc:
            names = " ".join(Path(f).name for f in args.runs_table)
            rerun = (f"each row's run with `--json NAME.json`, then `python scripts/port_agreement.py --runs-table "
                     f"{names} --write-doc {in_repo(args.write_doc) or args.write_doc}`")
            replace_section(args.write_doc, args.section or "agreement-runs", f"{text}\n\nRerun: {rerun}.")
        return 0
    if args.from_json:
        if args.cases:
            ap.error("--from-json: the cases are the saved run's")
        result = load_record(args.from_json, "--from-json")
    else:
        if args.port in ("wgpu", "webgl") and any(getattr(args, k) is not None for k in GL_OPTIONS):
            ap.error(f"--map-format, --positions and --y-flip are options of the GL port, not of ports/{args.port}")
        port_command(args)  # a bad --port is reported before any work
        try:
            golden.select(args.cases)  # so is an unknown case
        except ValueError as e:
            ap.error(str(e))
        result = measure(args)
        if args.json:
            atomic_write_bytes(Path(args.json), json.dumps(compare._json_safe(result), separators=(",", ":")).encode() + b"\n")
    table = summarize(result["cases"])
    print(f"{run_label(result)}, edge mask {'on' if result['edge_mask'] else 'off'}, {len(result['cases'])} cases, "
          f"FLIP {'on' if result['flip'] else 'not installed'} ({result.get('elapsed_s', 0):.0f} s); {where(result)}\n")
    print(markdown(table, compare.PROFILES["gpu-8bit"].tolerance))
    if args.per_case:
        print()
        print(per_case_markdown(result["cases"]))
    print()
    print("\n".join(verdict_lines(result, table)))
    if args.write_doc:
        default = f"agreement-{result['port'] if result['port'] in PORTS or result['port'] == 'webgl' else 'port'}"
        name = args.section or default
        replace_section(args.write_doc, name, section(result, table, rerun_doc(args, result, name, default)))
    return 1 if any(not r["passed"] for r in result["cases"].values()) else 0


if __name__ == "__main__":
    sys.exit(main())
