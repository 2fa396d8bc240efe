#!/usr/bin/env python
"""A map that no water pixel weighs is not drawn (issue 27): the default frame at refract_bias = +1
and -1, with skipping on and off, against the target "the frame minus the unused map's pass".

For each bias: the median frame time (``render(stages=None)``, compiled path, skipping on), and
the same frame as it was before this skip, both maps drawn (``pipeline.weightless_map`` answering
None for it), with that frame's time of the unused map's pass (``stats["ms_by_step"]``). The frames take
turns, ``--repeats`` times after a warm-up; final's bits are compared (skipping never changes
them). Exits 1 when they differ.

    python scripts/bench_weightless.py [--size 512] [--repeats 7] [--write-doc docs/performance.md]
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "src"))

from softpond import pipeline  # noqa: E402
from softpond.pipeline import apply_overrides, render  # noqa: E402
from softpond.scene import default_scene  # noqa: E402


def both_maps(scene, bias):
    """The frame with both maps drawn, as before the weightless-map skip (every other skip on)."""
    keep = pipeline.weightless_map
    pipeline.weightless_map = lambda water: None
    try:
        return render(scene, 1.25, stages=None, refract_bias=bias)
    finally:
        pipeline.weightless_map = keep


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--size", type=int, default=512)
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--write-doc", metavar="MD", help="also write the table into this page's bench_weightless section")
    args = ap.parse_args(argv)
    scene = apply_overrides(default_scene(), size=(args.size, args.size))
    lines = [f"Default frame {args.size}², compiled path, median of {args.repeats} alternating frames after a "
             "warm-up (ms).", "",
             "| refract_bias | skipped | frame | both maps drawn | unused map's pass there | target: both minus the pass | same final |",
             "| ---: | --- | ---: | ---: | ---: | ---: | --- |"]
    ok = True
    for bias, unused in ((1.0, "reflection"), (-1.0, "refraction")):
        on, off, pass_ms = [], [], []
        for i in range(args.repeats + 1):
            a = render(scene, 1.25, stages=None, refract_bias=bias)
            b = both_maps(scene, bias)
            if i:  # the first round warms up
                on.append(a.stats["ms"]["total"])
                off.append(b.stats["ms"]["total"])
                pass_ms.append(b.stats["ms_by_step"][f"{unused}_map"])
        same = a.final.tobytes() == b.final.tobytes()
        ok &= same
        entry = [e for e in a.stats["skipped"] if "weight 0" in e]
        m_on, m_off, m_pass = (statistics.median(x) for x in (on, off, pass_ms))
        lines.append(f"| {bias:+g} | {entry[0] if entry else '-'} | {m_on:.1f} | {m_off:.1f} | {m_pass:.1f} | "
                     f"{m_off - m_pass:.1f} | {same} |")
    print("\n".join(lines))
    if args.write_doc:
        from softpond.tools.docpage import replace_script_section

        replace_script_section(
            args.write_doc, "bench_weightless", "## A map that no water pixel weighs (`scripts/bench_weightless.py`)",
            "With `refract_bias = +1` every water pixel's refraction weight is 1 and the reflection map weighs "
            "nothing; with `-1` the refraction map weighs nothing. softpond then does not draw that map "
            "(`stats[\"skipped\"]` says so). The target is the frame with both maps drawn, less the unused map's "
            "pass.", "\n".join(lines), "python scripts/bench_weightless.py --write-doc docs/performance.md")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
