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
every case and stage. docs/porting.md quotes its output. Exit 0 when every case passes, 1 if
any fails.

    python scripts/port_agreement.py [CASE ...] [--port gl|wgpu|webgl|PATH] [--map-format unorm8|float32]
        [--positions matrix|clip] [--y-flip readback|projection] [--port-args ARGS] [--no-edge-mask] [--per-case]
        [--json OUT.json] [--keep DIR]

``--keep DIR`` keeps port-check's folder: the kits, the port's outputs, ``junit.xml``,
``index.html`` and a report per case.

``--map-format``, ``--positions`` and ``--y-flip`` are the GL port's options (passed on only to
it, or to PATH when given).
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "src"))

from softpond import resources  # noqa: E402
from softpond.tools import compare, export, golden, portcheck  # noqa: E402


PORTS = {name: resources.port_script(name) for name in resources.PORTS}  # shipped in the package
GL_OPTIONS = ("map_format", "positions", "y_flip")
AMBIGUITY_LIMIT = 0.03  # issue 37: the ambiguity "stays under 3 % of a stage's pixels"; the script says where not


def port_command(args) -> list[str]:
    """The port's command line up to KIT OUT, and its extra options after."""
    if args.port == "webgl":  # a page, run by softpond's harness in headless Chromium
        return [sys.executable, "-m", "softpond", "port", "webgl"]
    script = PORTS.get(args.port, Path(args.port))
    if not script.is_file():
        raise SystemExit(f"port_agreement: --port: {script} not found (gl, wgpu or a path to a port script)")
    return [sys.executable, str(script)]


def port_options(args) -> list[str]:
    opts = []
    for key in GL_OPTIONS:
        value = getattr(args, key)
        if value is not None:
            opts += ["--" + key.replace("_", "-"), value]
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
    results = portcheck.check(names, command, portcheck.check_folder(work, "--keep"), edge=not args.no_edge_mask,
                              say=say)
    reports = {}
    for r in results:
        rep = r.report if r.report is not None else failed_report(r.case, r.message)
        rep["seconds"] = r.timings
        try:
            rep["renderer"] = json.loads((work / "out" / r.case / "port.json").read_text())["renderer"]
        except (OSError, ValueError, KeyError):
            rep["renderer"] = None
        reports[r.case] = rep
    return reports


def ambiguous_share(r: dict) -> float:
    """The share of a stage's counted pixels (its domain outside the edge mask: those the
    agreement counts) where the kit marks another texel as conforming; the table's within-2/255
    share is over the rest."""
    return r["ambiguous_pixels"] / max(r["counted_pixels"], 1)


def summarize(reports: dict[str, dict]) -> dict[str, dict]:
    """Per stage: worst values over the cases (and which case)."""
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
        f"| stage | kind | decides | within 2/255: mean / worst (case) | ambiguous: worst (case) | beyond {tolerance}/255: worst (case) | FLIP mean: mean / worst (case) | max abs: worst (case) | masked: worst (case) |",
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
    ap.add_argument("--json", help="write every report here")
    ap.add_argument("--keep", help="keep port-check's folder (kits, outputs, junit.xml, index.html, reports) here")
    ap.add_argument("--troubleshooting", action="store_true",
                    help="only rewrite docs/porting.md's troubleshooting table from softpond.tools.diagnose, and exit")
    args = ap.parse_args(argv)
    if args.troubleshooting:
        from softpond.tools import diagnose
        from softpond.tools.docpage import replace_section

        replace_section(ROOT / "docs" / "porting.md", "troubleshooting", diagnose.markdown_table())
        return 0
    if args.port in ("wgpu", "webgl") and any(getattr(args, k) is not None for k in GL_OPTIONS):
        ap.error(f"--map-format, --positions and --y-flip are options of the GL port, not of ports/{args.port}")
    args.port_label = args.port if args.port in PORTS else "port"
    port_command(args)  # a bad --port is reported before any work
    names = [c.name for c in golden.select(args.cases)]
    os.environ.setdefault("EGL_PLATFORM", "surfaceless")
    with tempfile.TemporaryDirectory(prefix="port-agreement-") as tmp:
        work = Path(args.keep) if args.keep else Path(tmp) / "port-check"
        t0 = time.perf_counter()
        reports = run_cases(names, work, args)
        elapsed = time.perf_counter() - t0
    table = summarize(reports)
    renderer = next((r["renderer"] for r in reports.values() if r.get("renderer")), "-")
    tol = compare.PROFILES["gpu-8bit"].tolerance
    opts = " ".join(port_options(args)) or "its defaults"
    print(f"port {args.port} on {renderer}, options: {opts}, "
          f"edge mask {'off' if args.no_edge_mask else 'on'}, {len(reports)} cases, "
          f"FLIP {'on' if compare._flip_available() else 'not installed'} ({elapsed:.0f} s)\n")
    print(markdown(table, tol))
    if args.per_case:
        print()
        print(per_case_markdown(reports))
    failed = [n for n, r in reports.items() if not r["passed"]]
    print(f"\ncases failing gpu-8bit: {', '.join(failed) if failed else 'none'}")
    info = {s: r["failed"] for s, r in table.items() if not r["gated"] and r["failed"]}
    for s, cases in info.items():
        print(f"intermediate stage {s} beyond the tolerance (reported, does not decide) in: {', '.join(cases)}")
    over = [f"{s} {100 * r['ambiguous'][0]:.2f}% ({r['ambiguous'][1]})" for s, r in table.items()
            if r["ambiguous"][0] >= AMBIGUITY_LIMIT]
    if over:
        print(f"ambiguity at or above {100 * AMBIGUITY_LIMIT:.0f}% of a stage's counted pixels: {', '.join(over)}")
    if args.json:
        Path(args.json).write_text(json.dumps(compare._json_safe(dict(
            renderer=renderer, options=vars(args), summary=table, reports=reports)), indent=1, default=str))
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
