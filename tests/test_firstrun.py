"""A first run says what it does (issue 34; softpond.firstrun): one line with how many kernels it
compiles and about how long that takes, a progress bar where stderr is a terminal (a real pty
here), that one line alone in a log, a summary at the end; nothing with -q or on a warm cache.

The runs are real processes on a cache of their own, with two small kernels of their own and
estimates of their own (``firstrun.estimates``), so that they compile in a second, not the
renderer's minute.
"""

import os
import pty
import re
import subprocess
import sys
import textwrap

import pytest

from softpond import firstrun

ENV = {k: v for k, v in os.environ.items() if not k.startswith("NUMBA_")}

_FIRST_RUN = textwrap.dedent("""
    import argparse, sys
    from softpond import cli, firstrun, jit

    @jit.njit
    def plus_one(x):
        return x + 1

    @jit.njit
    def twice(x):
        return plus_one(x) + plus_one(x)   # a callee: compiled inside its caller, not counted

    @jit.njit
    def before(x):
        return x * 2

    before(1)  # compiled (or loaded) before the command: not one of its kernels
    # estimates for this script's kernels (the shipped ones are the renderer's)
    firstrun.estimates = lambda: {{"__main__.twice": 3.0, "__main__.plus_one": 2.0, "__main__.before": 50.0}}
    firstrun.load_factor = lambda: 1.0

    def command(args):
        twice(1); twice(2); plus_one(3.5)
        return 0

    sys.exit(cli._run(argparse.Namespace(command="render", quiet={quiet}, func=command)))
""")

FIRST_LINE = ("softpond: compiling 2 kernels for this CPU, about 5 s (first run only; later runs load them "
              "from the cache)")


def _script(tmp_path, quiet=False):
    script = tmp_path / "first.py"
    script.write_text(_FIRST_RUN.format(quiet=quiet))
    return [sys.executable, str(script)], {**ENV, "NUMBA_CACHE_DIR": str(tmp_path / "cache")}


def _run(tmp_path, quiet=False):
    cmd, env = _script(tmp_path, quiet)
    return subprocess.run(cmd, env=env, cwd=tmp_path, capture_output=True, text=True, timeout=600)


def _run_on_a_terminal(tmp_path) -> tuple[int, str]:
    """The script with its stderr on a pseudo-terminal; its exit code and all it wrote there."""
    cmd, env = _script(tmp_path)
    master, slave = pty.openpty()
    p = subprocess.Popen(cmd, env=env, cwd=tmp_path, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                         stderr=slave)
    os.close(slave)
    out = b""
    while True:
        try:
            chunk = os.read(master, 4096)
        except OSError:  # EIO: the child closed the terminal
            break
        if not chunk:
            break
        out += chunk
    os.close(master)
    return p.wait(timeout=600), out.decode()


def test_a_log_gets_one_line_then_the_summary_and_a_second_run_nothing(tmp_path):
    first = _run(tmp_path)
    assert first.returncode == 0, first.stderr
    lines = first.stderr.splitlines()
    # twice(int64) and plus_one(float64) were called from Python; plus_one(int64) inside twice;
    # before() was compiled before the command and is not counted in the estimate (50 s)
    assert lines[0] == FIRST_LINE and len(lines) == 2, first.stderr
    assert re.fullmatch(r"softpond: compiled 2 kernels in \d+\.\d s; later runs load them from the cache",
                        lines[1]), lines
    assert "\r" not in first.stderr and "\x1b" not in first.stderr
    second = _run(tmp_path)  # the same cache: every kernel loads
    assert second.returncode == 0 and second.stderr == "", second.stderr


def test_a_terminal_gets_the_line_and_a_bar_redrawn_in_place(tmp_path):
    rc, out = _run_on_a_terminal(tmp_path)
    assert rc == 0, out
    line, _, rest = out.partition("\r\n")  # the terminal writes \n as \r\n
    assert line == FIRST_LINE, out
    frames = re.findall(r"\rsoftpond: \[([#.]{%d})\] (\d)/(\d) kernels, \d+ s, about (\d+) s left\x1b\[K"
                        % firstrun.BAR_WIDTH, rest)
    assert frames, out
    assert frames[0][0] == "." * firstrun.BAR_WIDTH and frames[0][1:3] == ("0", "2")
    half = "#" * (firstrun.BAR_WIDTH // 2) + "." * (firstrun.BAR_WIDTH // 2)
    assert frames[-1][0] == half and frames[-1][1:3] == ("1", "2")  # the second kernel under way
    # the bar is erased when a kernel is done: the summary (and any line between kernels) starts
    # on an empty line, not after the bar
    assert re.search(r"left\x1b\[K\r\x1b\[Ksoftpond: compiled 2 kernels in \d+\.\d s", rest), out


def test_quiet_says_nothing_about_compiling(tmp_path):
    proc = _run(tmp_path, quiet=True)
    assert proc.returncode == 0 and proc.stderr == "", proc.stderr


def test_the_time_left_follows_how_fast_this_machine_compiles(monkeypatch):
    """The estimate is rescaled by the kernels compiled so far: a machine that took twice the
    estimate for the first kernel is expected to take twice it for the rest."""
    clock = [100.0]
    monkeypatch.setattr(firstrun.time, "perf_counter", lambda: clock[0])

    class Out(list):
        def write(self, text):
            self.append(text)

        def flush(self):
            pass

    out = Out()
    p = firstrun.Progress(out, {"x.a": 1.0, "x.b": 4.0}, tty=True, factor=1.5)
    assert p.remaining_s() == pytest.approx(7.5)  # before any kernel: the load factor
    p.start("x.a")
    assert out[0] == "softpond: compiling 2 kernels for this CPU, about 8 s (first run only; later runs load " \
                     "them from the cache)\n"
    clock[0] += 2.0
    p.end("x.a")
    assert p.remaining_s() == pytest.approx(8.0)  # b: 4 s estimated, at 2 s per estimated second
    assert out[-1] == firstrun.ERASE
    p.start("x.other")  # a kernel without an estimate joins the count
    assert out[-1].startswith("\rsoftpond: [" + "#" * (firstrun.BAR_WIDTH // 3) + ".")
    assert "1/3 kernels, 2 s, about 8 s left" in out[-1]
    clock[0] += 1.0
    p.tick()
    assert "1/3 kernels, 3 s, about 8 s left" in out[-1]
    p.end("x.other")
    assert p.remaining_s() == pytest.approx(8.0)  # no estimate: the rate is untouched
    assert out[-1] == firstrun.ERASE and p.summary().startswith("softpond: compiled 2 kernels in 3.0 s")


def test_the_shipped_estimates_name_kernels_of_softpond():
    """Every name is a kernel of softpond (a renamed or removed kernel would be counted as still
    to come in every first run): rerun ``python scripts/compile_times.py --write-estimates``."""
    from numba.core.registry import CPUDispatcher

    from softpond.tools.warmup import dispatcher

    table = firstrun.estimates()
    assert table and all(v >= 0 for v in table.values())
    assert "softpond.shading.water_kernel._water_kernel" in table
    for name in table:
        assert name.startswith("softpond.") and isinstance(dispatcher(name), CPUDispatcher), name
