"""Outputs that never clobber, sets that are atomic (issue 12, findings 3 and 4;
docs/reproducibility.md, "Outputs: validated first, written atomically").

Validation: every output path of ``softpond render`` is checked before any work, and a target
that exists but is not a regular file (a FIFO, a device, a folder, a link to one) is refused
and left as it was.

Atomicity: real ``softpond`` processes are killed with a real SIGKILL at every step of their
writing (``SOFTPOND_FAULT_AT=N``, read by ``softpond.outputs.fault_point``) and once from
outside at a random instant; after each kill the stage folder / golden folder must be byte for
byte the old set or the new one, and the next run must remove what the killed one left.
"""

from __future__ import annotations

import json
import os
import random
import shutil
import signal
import stat
import subprocess
import sys
import time
from pathlib import Path

import pytest

import softpond
from softpond.tools import golden
from softpond.cli import main as cli_main

ENV = {**os.environ, "PYTHONPATH": str(Path(softpond.__file__).resolve().parents[1])}
for _k in ("SOFTPOND_FAULT_AT", "SOFTPOND_FAULT_TRACE", "SOFTPOND_NO_EXCHANGE"):
    ENV.pop(_k, None)
GOLDEN_CASES = ["stress_odd_size", "camera_underwater"]  # the cheapest to render


def softpond_proc(args, fault=None, trace=False, extra_env=None, **kw):
    env = dict(ENV)
    if fault is not None:
        env["SOFTPOND_FAULT_AT"] = str(fault)
    if trace:
        env["SOFTPOND_FAULT_TRACE"] = "1"
    env.update(extra_env or {})
    return subprocess.Popen([sys.executable, "-m", "softpond.cli", *map(str, args)], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw)


def run_softpond(args, **kw):
    p = softpond_proc(args, **kw)
    out, err = p.communicate(timeout=300)
    return p.returncode, out, err, p.pid


def snapshot(d: Path):
    """Every file under ``d`` (temporaries included) -> its bytes; None when ``d`` is missing."""
    if not d.exists():
        return None
    return {p.relative_to(d).as_posix(): p.read_bytes() for p in sorted(d.rglob("*")) if p.is_file()}


def debris(*folders: Path) -> list[str]:
    """Temporaries of softpond's writers (and stale staging folders) in these folders."""
    found = []
    for f in folders:
        if f.is_dir():
            found += [f"{f.name}/{e}" for e in os.listdir(f)
                      if (e.startswith(".") and e.endswith(".tmp")) or e.startswith(".golden-update-")]
    return sorted(found)


def n_steps(err: str) -> int:
    return sum(line.startswith("softpond-fault: step ") for line in err.splitlines())


def one_line_error(capsys, argv, needle):
    code = cli_main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1, err
    assert err[0].startswith("softpond: error: ") and needle in err[0], err[0]
    return err[0]


# -- finding 3: nothing that is not a regular file is replaced; paths checked before any work ----

def test_a_fifo_a_device_and_links_to_them_are_refused_and_left_alone(tmp_path, capsys):
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    to_null = tmp_path / "to_null"
    to_null.symlink_to(os.devnull)
    to_fifo = tmp_path / "to_fifo"
    to_fifo.symlink_to(fifo)
    for target in (fifo, to_null, to_fifo):
        one_line_error(capsys, ["render", "--size", "8x8", "-q", "-o", str(target)], "-o")
    assert stat.S_ISFIFO(os.lstat(fifo).st_mode)
    assert to_null.is_symlink() and os.readlink(to_null) == os.devnull
    assert to_fifo.is_symlink() and stat.S_ISCHR(os.stat(to_null).st_mode)
    try:  # a character device of our own (needs root), as /dev/null would be for root
        dev = tmp_path / "null"
        os.mknod(dev, stat.S_IFCHR | 0o666, os.makedev(1, 3))
    except PermissionError:
        dev = None
    if dev is not None:
        assert "character device" in one_line_error(capsys, ["render", "--size", "8x8", "-q", "-o", str(dev)], "-o")
        assert stat.S_ISCHR(os.lstat(dev).st_mode)
    assert debris(tmp_path) == []


@pytest.mark.parametrize("make, argv, needle", [
    (None, ["-o", ""], "-o: empty path"),
    (None, ["--stages", ""], "--stages: empty path"),
    ("dir", ["-o", "{t}/d"], "is a folder"),
    ("file", ["-o", "{t}/f/x.png"], "is not a folder"),
    (None, ["-o", "{t}/missing/x.png"], "does not exist"),
    (None, ["-o", "{t}/x/"], "names a folder"),
    ("loop", ["-o", "{t}/loop1"], "loop of symbolic links"),
    ("file", ["--stages", "{t}/f"], "--stages"),
    ("photos", ["--stages", "{t}/photos"], "not a stage folder"),
    (None, ["--stages", "{t}/missing/st"], "does not exist"),
    ("dir", ["-o", "{t}/d/o.png", "--stages", "{t}/d"], "inside --stages"),
])
def test_bad_output_paths_fail_before_any_work(tmp_path, capsys, make, argv, needle):
    t = tmp_path
    if make == "dir":
        (t / "d").mkdir()
    elif make == "file":
        (t / "f").write_text("keep me")
    elif make == "loop":
        (t / "loop1").symlink_to(t / "loop2")
        (t / "loop2").symlink_to(t / "loop1")
    elif make == "photos":
        (t / "photos").mkdir()
        (t / "photos" / "cat.jpg").write_bytes(b"not a stage")
    before = snapshot(t)
    argv = [a.format(t=t) for a in argv]
    if "-o" not in argv:
        argv += ["-o", str(t / "out.png")]
    t0 = time.perf_counter()
    # a 4096 x 4096 render takes many seconds: an error after the render would show in the time
    one_line_error(capsys, ["render", "--size", "4096x4096", "-q", *argv], needle)
    assert time.perf_counter() - t0 < 2.0
    assert snapshot(t) == before  # nothing written, nothing replaced (out.png included)


def test_a_link_to_a_regular_file_is_written_through(tmp_path, capsys):
    real = tmp_path / "renders" / "latest.png"
    real.parent.mkdir()
    real.write_bytes(b"old")
    link = tmp_path / "pond.png"
    link.symlink_to(real)
    assert cli_main(["render", "--size", "8x8", "-q", "-o", str(link)]) == 0
    assert link.is_symlink() and real.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert debris(tmp_path, real.parent) == []


def test_stages_replace_an_old_stage_folder_and_only_that(tmp_path, capsys):
    st = tmp_path / "st"
    assert cli_main(["render", "--size", "8x8", "-q", "-o", str(tmp_path / "a.png"), "--stages", str(st)]) == 0
    (st / "stale_stage.npy").write_bytes(b"from an older version")
    mode = 0o750
    st.chmod(mode)
    assert cli_main(["render", "--size", "8x8", "-q", "-o", str(tmp_path / "a.png"), "--stages", str(st)]) == 0
    assert not (st / "stale_stage.npy").exists()  # the folder is the new set, whole
    assert stat.S_IMODE(st.stat().st_mode) == mode
    (st / "notes.txt").write_text("mine")  # now not only stages: refused, left alone
    one_line_error(capsys, ["render", "--size", "8x8", "-q", "-o", str(tmp_path / "a.png"), "--stages", str(st)],
                   "not a stage folder")
    assert (st / "notes.txt").read_text() == "mine"
    assert debris(tmp_path, st) == []


# -- finding 4: a kill at any step leaves the old set or the new one, and no lasting debris ------

def _render_args(tmp_path, t):
    return ["render", "--size", "8x8", "--time", t, "-q", "-o", tmp_path / "o.png", "--stages", tmp_path / "st"]


def _kill_points(trace: str) -> list[int]:
    """The steps of a traced render to kill at: all of them but the writes of stage files into
    the temporary folder after the first two and before the last (each such kill leaves the same
    kind of state, a hidden folder with k of its files; a run costs 1.5-4 s), then one more than
    there are (the run completes)."""
    names = [line.split(": ", 2)[2] for line in trace.splitlines() if line.startswith("softpond-fault: step ")]
    inner = [k for k, name in enumerate(names) if name.startswith("write ") and name != "write o.png"]
    skip = set(inner[2:-1])
    return [k for k in range(len(names) + 1) if k not in skip]


def test_render_stages_killed_at_every_step(tmp_path):
    """Kill ``render -o o.png --stages st`` at its steps in turn (``_kill_points``), alternating
    its time so that every run replaces the other time's set."""
    st, o = tmp_path / "st", tmp_path / "o.png"
    sets = {}
    for t in ("0", "1"):
        rc, _, err, _ = run_softpond(_render_args(tmp_path, t), trace=True)
        assert rc == 0, err
        sets[t] = (snapshot(st), o.read_bytes())
        steps = n_steps(err)  # the second: replacing an existing folder
    assert sets["0"] != sets["1"] and steps >= 2 * 15 + 4
    points = _kill_points(err)
    assert points[-1] == steps and {steps - 1, steps - 2, 0, 1, 2} <= set(points)
    current, prev_pid, outcomes = "1", None, set()
    for n in points:
        t = "0" if current == "1" else "1"
        rc, _, err, pid = run_softpond(_render_args(tmp_path, t), fault=n)
        state = (snapshot(st), o.read_bytes())
        if n == steps:
            assert rc == 0, err  # one step more than there are: the run completes
        else:
            assert rc == -signal.SIGKILL, (n, rc, err)
        assert state[0] in (sets["0"][0], sets["1"][0]), f"kill at step {n}: a mix of old and new stages"
        assert state[1] in (sets["0"][1], sets["1"][1])
        if state[0] == sets[t][0]:
            outcomes.add("new")
            current = t
        else:
            outcomes.add("old")
        left = debris(tmp_path, st)
        if prev_pid is not None:  # the previous killed run's leftovers were removed by this one
            assert not [e for e in left if f".{prev_pid}-" in e], (n, left)
        prev_pid = pid
    assert outcomes == {"old", "new"}
    assert debris(tmp_path, st) == []


def test_render_stages_killed_from_outside_at_a_random_instant(tmp_path):
    st, o = tmp_path / "st", tmp_path / "o.png"
    args = ["render", "--size", "128x128", "-q", "-o", o, "--stages", st]
    t0 = time.perf_counter()
    assert run_softpond([*args, "--time", "0"])[0] == 0
    duration = time.perf_counter() - t0
    old = snapshot(st)
    seed = random.randrange(1 << 30)
    rng = random.Random(seed)
    for trial in range(2):
        p = softpond_proc([*args, "--time", str(trial + 1)])
        delay = rng.uniform(0.3, 1.1) * duration
        time.sleep(delay)
        p.send_signal(signal.SIGKILL)
        p.communicate(timeout=300)
        now = snapshot(st)
        if now != old:  # it had switched: then it is the new set whole, as a clean run writes it
            assert run_softpond([*args, "--time", str(trial + 1)])[0] == 0
            assert snapshot(st) == now, f"seed {seed}: killed at {delay:.2f} s, a mix of old and new"
        rc, _, err, _ = run_softpond([*args, "--time", str(trial + 1)])
        assert rc == 0, err
        assert debris(tmp_path, st) == [], f"seed {seed}"
        old = snapshot(st)


def test_without_the_exchange_a_kill_between_the_renames_is_rolled_back(tmp_path):
    """Where renameat2(RENAME_EXCHANGE) is not available (forced here), the old folder is
    renamed aside and the new one in; a kill between the two leaves no folder, and the next run
    (even one that then fails) puts the old one back before anything else."""
    st = tmp_path / "st"
    no_x = {"SOFTPOND_NO_EXCHANGE": "1"}
    assert run_softpond(_render_args(tmp_path, "0"))[0] == 0
    old = snapshot(st)
    rc, _, err, _ = run_softpond(_render_args(tmp_path, "1"), trace=True, extra_env=no_x)
    assert rc == 0
    between = next(int(line.split()[2].rstrip(":")) for line in err.splitlines() if "rename in st" in line)
    new = snapshot(st)
    assert run_softpond(_render_args(tmp_path, "0"))[0] == 0
    rc, _, _, _ = run_softpond(_render_args(tmp_path, "1"), fault=between, extra_env=no_x)
    assert rc == -signal.SIGKILL and not st.exists()
    rc, _, err, _ = run_softpond(["render", tmp_path / "no_such.toml", "-q", "-o", tmp_path / "o.png",
                                  "--stages", st])
    assert rc == 2 and "no_such.toml" in err
    assert snapshot(st) == old and debris(tmp_path, st) == []
    assert old != new


def _old_goldens(new: Path, old: Path) -> None:
    """A consistent golden folder as older code would have made it: other pixels, other hashes."""
    from PIL import Image

    shutil.copytree(new, old)
    m = json.loads((old / "manifest.json").read_text())
    for name, e in m["cases"].items():
        rgb = 255 - golden._read_png(old / e["png"])
        Image.fromarray(rgb).save(old / e["png"])
        e["png_sha256"] = golden.pixel_hash(rgb)
        e["stages"]["final"]["sha256"] = "0" * 64
    (old / "manifest.json").write_bytes(golden._manifest_bytes(m))


def test_golden_update_killed_at_every_step(tmp_path):
    ref_new, ref_old, gdir = tmp_path / "ref_new", tmp_path / "ref_old", tmp_path / "golden"
    rc, _, err, _ = run_softpond(["golden", "update", *GOLDEN_CASES, "--golden-dir", ref_new])
    assert rc == 0, err
    _old_goldens(ref_new, ref_old)
    (ref_old / "README.txt").write_text("not managed by update: carried over")
    (ref_new / "README.txt").write_text("not managed by update: carried over")
    old, new = snapshot(ref_old), snapshot(ref_new)
    shutil.copytree(ref_old, gdir)
    rc, _, err, _ = run_softpond(["golden", "update", *GOLDEN_CASES, "--golden-dir", gdir], trace=True)
    assert rc == 0, err
    assert snapshot(gdir) == new
    steps = n_steps(err)
    assert steps >= 2 * len(GOLDEN_CASES) + 4  # begin, the files, the switch, the old set removed
    prev_pid, outcomes = None, set()
    for n in range(steps + 1):
        if snapshot(gdir) != old:
            shutil.rmtree(gdir)
            shutil.copytree(ref_old, gdir)
        rc, _, err, pid = run_softpond(["golden", "update", *GOLDEN_CASES, "--golden-dir", gdir], fault=n)
        assert rc == (0 if n == steps else -signal.SIGKILL), (n, rc, err)
        now = snapshot(gdir)
        assert now in (old, new), f"kill at step {n}: the golden folder is a mix of old and new"
        outcomes.add("new" if now == new else "old")
        left = debris(tmp_path, gdir)
        if prev_pid is not None:
            assert not [e for e in left if f".{prev_pid}-" in e], (n, left)
        prev_pid = pid
    assert outcomes == {"old", "new"} and debris(tmp_path, gdir) == []
    out = __import__("io").StringIO()
    assert golden.check(GOLDEN_CASES, golden_dir=gdir, diff_dir=None, out=out) == 0, out.getvalue()
