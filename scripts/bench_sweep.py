#!/usr/bin/env python
"""Items per second of a sweep: 1 and 2 local worker processes, a 2-worker Dask LocalCluster.

    python scripts/bench_sweep.py [--rounds 2] [--sweep example:sweep] [--write-doc]

Renders the sweep (by default the example: 64 items at 256 x 256) into a fresh data set folder
for each configuration, in one run: a local pool of 1 process, a local pool of 2, and a
``distributed.LocalCluster(n_workers=2, threads_per_worker=1)`` on 127.0.0.1 (its workers as
docs/scale.md starts them: one numba thread, Dask's sampling profiler off), plus this process
alone for reference. Items per second count the items' phase only (from the first item
submitted to the last written); ``start_s`` is starting and warming the workers. Each
configuration runs ``--rounds`` times, the order alternating, and the table shows the median
round and the range. The ratios are those of runs that ran one after the other in the same
round (1 and 2 workers, 2 workers and the cluster are neighbours in either order), their median
over the rounds: on a shared machine of 2 cores, anything else running slows the 2-worker runs
most, and a paired ratio sees both sides of it slowed more alike. Every run must give the same pixel hashes (the script fails otherwise). The load average before and after is reported: the ratios mean
something only where the cores were free.

``--write-doc`` replaces the table in docs/scale.md ("Throughput").

Targets (issue 16): 2 local workers >= 1.7x the items per second of 1; the LocalCluster with 2
workers within 15 % of the local pool of 2.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))

from softpond import resources  # noqa: E402
from softpond.tools import batch  # noqa: E402
from softpond.tools.sweep import load_sweep  # noqa: E402


def run_one(items, keys, info, executor, folder: Path) -> tuple[batch.Summary, dict]:
    dataset = batch.Dataset.check(folder, "bench")
    summary = batch.run(items, dataset, executor, keys, info=info, quiet=True)
    hashes = {it.name: dataset.record(it)["sha256"] for it in items}
    return summary, hashes


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sweep", default="example:sweep")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--write-doc", action="store_true", help="write the table into docs/scale.md")
    args = ap.parse_args(argv)

    import dask
    from distributed import LocalCluster

    items, keys, _, info = load_sweep(resources.scene_arg(args.sweep), output="unused")
    sizes = sorted({tuple(it.spec["size"] or ()) for it in items})
    load_before = os.getloadavg()
    runs: dict[str, list[dict]] = {}
    reference = None
    t_cluster = time.perf_counter()
    # the workers as docs/scale.md ("On a cluster") starts them: one numba thread, Dask's sampling
    # profiler off (it wakes every 10 ms in each worker, taking CPU time from the rendering thread)
    with dask.config.set({"distributed.worker.profile.enabled": False}), \
            LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None,
                         env={"NUMBA_NUM_THREADS": "1"}) as cluster:
        cluster_start_s = time.perf_counter() - t_cluster
        configs = {
            "1 local worker": lambda: batch.LocalPool(1),
            "2 local workers": lambda: batch.LocalPool(2),
            "LocalCluster, 2 workers": lambda: batch.OnDask(cluster.scheduler_address),
            "this process (numba threads as set)": lambda: batch.InProcess(),
        }
        names = list(configs)
        for r in range(args.rounds):
            for name in (names if r % 2 == 0 else names[::-1]):
                with tempfile.TemporaryDirectory() as tmp:
                    summary, hashes = run_one(items, keys, info, configs[name](), Path(tmp) / "ds")
                if reference is None:
                    reference = hashes
                if hashes != reference:
                    print(f"bench_sweep: {name}: the hashes differ from the first run's", file=sys.stderr)
                    return 1
                rec = {"items_per_s": summary.items_per_s, "items_s": summary.items_s, "start_s": summary.start_s,
                       "client_ms": 1e3 * summary.store_s / max(1, summary.rendered),
                       "png_kb": summary.png_bytes / max(1, summary.rendered) / 1024}
                print(f"round {r + 1} {name}: {rec['items_per_s']:.2f} items/s ({summary.rendered} items in "
                      f"{summary.items_s:.2f} s; start {summary.start_s:.2f} s; client {rec['client_ms']:.1f} ms/item)",
                      flush=True)
                runs.setdefault(name, []).append(rec)
    load_after = os.getloadavg()
    best = {n: {k: statistics.median(r[k] for r in rs) for k in rs[0]} for n, rs in runs.items()}  # medians

    # the ratios of each round's runs, which ran one after the other (the order alternates, so
    # 1 and 2 workers, and 2 workers and the cluster, are neighbours in every round), then their
    # median: what other work slowed a round slows both sides of its ratio more alike
    rate = {n: [r["items_per_s"] for r in runs[n]] for n in names}
    scaling = statistics.median(b / a for a, b in zip(rate[names[0]], rate[names[1]]))
    dask_ratio = statistics.median(c / b for b, c in zip(rate[names[1]], rate[names[2]]))
    ranges = {k: (min(v), max(v)) for k, v in (
        ("scaling", [b / a for a, b in zip(rate[names[0]], rate[names[1]])]),
        ("dask", [c / b for b, c in zip(rate[names[1]], rate[names[2]])]))}
    print(f"2 local workers / 1: {scaling:.2f}x (target >= 1.7); LocalCluster / local pool: {dask_ratio:.2f} "
          f"(target >= 0.85); load average before {load_before[0]:.2f}, after {load_after[0]:.2f}")

    size = "x".join(map(str, sizes[0])) if len(sizes) == 1 and sizes[0] else "mixed sizes"
    lines = [
        f"Machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores; Python "
        f"{platform.python_version()}; {len(items)} items at {size}; medians of {args.rounds} rounds; "
        f"load average (1 min) {load_before[0]:.2f} before, {load_after[0]:.2f} after; the LocalCluster "
        f"itself started in {cluster_start_s:.1f} s.",
        "",
        "| where | items/s (median) | range of the rounds | items' phase (s) | start_s | client_ms per item "
        "| png_kb per item |",
        "| --- | --- | --- | --- | --- | --- | --- |",
    ]
    for n in names:
        b = best[n]
        lo, hi = min(r["items_per_s"] for r in runs[n]), max(r["items_per_s"] for r in runs[n])
        lines.append(f"| {n} | {b['items_per_s']:.2f} | {lo:.2f}-{hi:.2f} | {b['items_s']:.2f} | {b['start_s']:.2f} "
                     f"| {b['client_ms']:.1f} | {b['png_kb']:.0f} |")
    lines += [
        "",
        f"- 2 local workers against 1: **{scaling:.2f}x** the items per second (target: at least 1.7x; "
        f"the rounds' ratios {ranges['scaling'][0]:.2f}-{ranges['scaling'][1]:.2f}).",
        f"- The LocalCluster of 2 workers against the local pool of 2: **{dask_ratio:.2f}** "
        f"(target: within 15 %, at least 0.85; the rounds' ratios {ranges['dask'][0]:.2f}-{ranges['dask'][1]:.2f}).",
        f"- Every run gave the same {len(reference)} pixel hashes.",
    ]
    table = "\n".join(lines)
    print(table)
    if args.write_doc:
        from softpond.tools.docpage import replace_section

        replace_section(ROOT / "docs" / "scale.md", "bench_sweep", table)
        print("wrote docs/scale.md")
    return 0


if __name__ == "__main__":
    sys.exit(main())
