"""The long stress run: ``python scripts/stress.py --cases N --seed S [--max-seconds T]``.

Renders N hostile cases (``softpond.tools.stress``: cameras on and next to the water plane, extreme
parameters, world scales 1e-3..1e5, near/far up to 1e7, degenerate geometry, odd textures) and
checks every invariant. Stops early at ``--max-seconds``. Shows a progress bar on stderr
(tqdm; silent when stderr is not a terminal and with ``-q``), prints each failure with the command that reproduces it, and as the last line exactly
``stress: N cases, F failures`` (N the cases run). Exit code 1 if F > 0.

Failures of a check in ``softpond.tools.stress.KNOWN_ISSUES`` (core bugs with a strict-xfail test and
a proposed fix, docs/stability.md) are listed and counted apart, not in F; ``--strict`` counts
them too. ``--precision`` adds the float32-vs-float64 study (docs/stability.md's tables):
the largest error per stage, the case it arises in, and the largest error per decade of world
scale and of near/far ratio.
"""

from __future__ import annotations

import argparse
import collections
import math
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))

from softpond.tools import stress  # noqa: E402


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--cases", type=int, default=200, help="number of cases (default 200)")
    p.add_argument("--seed", type=int, default=0, help="seed of the case stream (default 0)")
    p.add_argument("--max-seconds", type=float, default=3600.0, help="stop after this long (default 3600)")
    p.add_argument("--index", type=int, help="run only case INDEX of the stream, verbosely (a reproduction)")
    p.add_argument("--precision", action="store_true", help="also run the float32 vs float64 study")
    p.add_argument("--strict", action="store_true", help="count known core issues as failures")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    p.add_argument("--threads", type=int, default=1,
                   help="numba threads (default 1: bits do not depend on it, and small frames run faster)")
    args = p.parse_args(argv)
    if args.cases < 0 or args.max_seconds <= 0 or args.threads < 1:
        p.error("--cases must be >= 0, --max-seconds > 0, --threads >= 1")

    import numba

    threads = numba.get_num_threads()
    numba.set_num_threads(min(args.threads, numba.config.NUMBA_NUM_THREADS))
    try:
        return _run(args)
    finally:
        numba.set_num_threads(threads)


def _run(args) -> int:
    indices = [args.index] if args.index is not None else range(args.cases)
    from tqdm import tqdm

    t0 = time.perf_counter()
    bar = tqdm(total=len(indices), desc="stress", unit="case", file=sys.stderr, leave=False,
               disable=args.quiet or args.index is not None or not sys.stderr.isatty())
    n = failures = 0
    known = collections.Counter()
    known_where: dict[str, collections.Counter] = collections.defaultdict(collections.Counter)
    folds = [0, 0]  # pixels, cases
    worst: dict[str, tuple[float, int, str]] = {}
    by_scale: dict[tuple[str, int], float] = {}
    by_ratio: dict[tuple[str, int], float] = {}
    for i in indices:
        if time.perf_counter() - t0 > args.max_seconds:
            print(f"stress: stopped at --max-seconds {args.max_seconds:g} after {n} cases", file=sys.stderr)
            break
        case = stress.random_case(args.seed, i)
        res = stress.check_case(case, precision_study=args.precision)
        n += 1
        if args.index is not None:
            print(case.describe())
            print(f"documented error: {res.error}" if res.error else "rendered")
        bad = res.failures if args.strict else res.new_failures
        if bad:
            failures += 1
            for check, msg in bad:
                bar.write(f"FAIL [{check}] {msg}\n  {case.describe()}\n  reproduce: python scripts/stress.py "
                          f"--seed {args.seed} --index {i}", file=sys.stdout)  # above the bar
        if res.folded:
            folds[0] += res.folded
            folds[1] += 1
        for check in {c for c, _ in res.known_failures}:
            known[check] += 1
        for check, msg in res.known_failures:
            known_where[check][msg.split(":")[0]] += 1  # the geometry it was met on
            if args.index is not None:
                print(f"known [{check}] {msg}")
        for stage, err in res.metrics.items():
            if not math.isfinite(err):
                continue
            if err > worst.get(stage, (-1.0,))[0]:
                worst[stage] = (err, i, case.describe())
            ks = (stage, math.floor(math.log10(case.scale) + 1e-9))
            kr = (stage, math.floor(math.log10(case.settings['far'] / case.settings['near']) + 1e-9))
            by_scale[ks] = max(by_scale.get(ks, 0.0), err)
            by_ratio[kr] = max(by_ratio.get(kr, 0.0), err)
        bar.set_postfix_str(f"{failures} failures", refresh=False)
        bar.update(1)
    bar.close()
    if args.precision and worst:
        _precision_report(worst, by_scale, by_ratio)
    for check, count in sorted(known.items()):
        where = ", ".join(f"{k} {v}" for k, v in sorted(known_where[check].items()))
        print(f"known core issue [{check}] in {count} cases ({where}): {stress.KNOWN_ISSUES[check]}")
    if folds[1]:
        print(f"snapping folds (24.8 snapping of edge-on slivers, as on a GPU; not failures): "
              f"{folds[0]} pixels in {folds[1]} cases")
    print(f"stress: {n} cases, {failures} failures")
    return 1 if failures else 0


def _precision_report(worst, by_scale, by_ratio) -> None:
    well = stress.WELL
    print("\nfloat32 vs float64, largest |error| per stage over the water pixels "
          f"(all pixels; '{well[1:]}': well-conditioned pixels only, see softpond.tools.stress.precision):")
    print(f"| stage | all pixels | {well[1:]} | case of the {well[1:]} maximum |")
    print("| --- | --- | --- | --- |")
    for stage in stress.PRECISION_STAGES:
        if stage in worst:
            good = worst.get(stage + well)
            print(f"| {stage} | {worst[stage][0]:.2g} | {good[0]:.2g} | {good[2]} |" if good else
                  f"| {stage} | {worst[stage][0]:.2g} | - | - |")
    for title, table, label in (("world scale", by_scale, "scale 1e{k}"), ("near/far ratio", by_ratio, "far/near 1e{k}")):
        keys = sorted({k for _, k in table})
        stages = [s + well for s in stress.PRECISION_STAGES if any((s + well, k) in table for k in keys)]
        print(f"\nlargest error ({well[1:]} pixels) by decade of {title}:")
        print("| stage | " + " | ".join(label.format(k=k) for k in keys) + " |")
        print("| --- " * (len(keys) + 1) + "|")
        for s in stages:
            print(f"| {s[:-len(well)]} | " + " | ".join(f"{table[(s, k)]:.2g}" if (s, k) in table else "-" for k in keys) + " |")
    print()


if __name__ == "__main__":
    sys.exit(main())
