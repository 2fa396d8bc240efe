"""``softpond port-check``: a port's command run on golden cases, JUnit XML, an HTML index and
an exit code, in real processes. The ports here are small Python scripts (a faithful copy of the
kit's stages, one that spoils a stage, one that crashes, one that hangs, one that prints bytes
that are not UTF-8, floods its output, leaves processes behind or rewrites its kit);
tests/test_gl_port.py runs it on the GL port, passing and broken.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
CASES = "fig5_perturbed,murk"

PORT = r"""
import json, os, shutil, subprocess, sys, time
import numpy as np
kit, out = sys.argv[1], sys.argv[2]
mode, args = (sys.argv[3], sys.argv[4:]) if len(sys.argv) > 3 else ("ok", [])
case = json.load(open(kit + "/manifest.json"))["case"]


def copy():
    shutil.copytree(kit + "/stages", out + "/stages", ignore=shutil.ignore_patterns("*.png"))


def flip(folder):
    for name in ("reflect_color", "final"):
        a = np.load(f"{folder}/stages/{name}.npy"); np.save(f"{folder}/stages/{name}.npy", 1 - a)


def grandchild(pidfile, ignore_term):
    code = ("import signal, time\n" + ("signal.signal(signal.SIGTERM, signal.SIG_IGN)\n" if ignore_term else "")
            + "time.sleep(60)")
    p = subprocess.Popen([sys.executable, "-c", code])
    with open(pidfile, "a") as f:
        f.write(f"{p.pid}\n")


if mode == "ok":
    copy()
elif mode == "spoil" or mode == "spoil-case" and case == args[0]:
    copy(); flip(out)
elif mode == "spoil-case":
    copy()
elif mode == "black-texels":  # a few black texels in the refraction map (under the allowance), final spoiled
    copy(); flip(out)
    sys.path.insert(0, os.environ["SOFTPOND_SRC"])
    from softpond.tools.compare import kit_masks
    a = np.load(out + "/stages/refraction_map.npy")
    ys, xs = np.nonzero(~kit_masks(kit)["refraction_map"] & (a.max(axis=2) > 0.5))
    a[ys[:5], xs[:5]] = 0.0; np.save(out + "/stages/refraction_map.npy", a)
elif mode == "crash":
    print("port: no device", file=sys.stderr); sys.exit(3)
elif mode == "hang":
    time.sleep(60)
elif mode == "nothing":
    os.makedirs(out, exist_ok=True); open(out + "/README", "w").close()
elif mode == "noisy":  # bytes that are not UTF-8, terminal escapes, characters XML 1.0 forbids
    sys.stdout.buffer.write(b"Ger\xe4t \x1b]0;title\x07\x0c ready\n")
    sys.stderr.buffer.write(b"\x1b[31mGer\xe4t\x00\x07 \xed\xa0\x80\x1b[0m port: no device\n")
    if case == args[0]:
        sys.exit(4)
    copy()
elif mode == "orphan":  # a grandchild that ignores SIGTERM, then hangs
    grandchild(args[0], ignore_term=True); time.sleep(60)
elif mode == "leave":  # passes, and leaves a process holding its stdout
    copy(); grandchild(args[0], ignore_term=False)
elif mode == "flood":  # MiB of output, then the stages
    block = b"x" * (1 << 20)
    for _ in range(int(args[0])):
        sys.stdout.buffer.write(block)
    sys.stdout.buffer.write(b"\nthe end of the flood\n"); copy()
elif mode == "tamper":  # flips its kit's stages, then copies them: it would pass against that kit
    flip(kit); copy()
elif mode == "wait-on":  # hangs on case args[0], saying its pid
    if case == args[0]:
        open(args[1] + ".t", "w").write(str(os.getpid())); os.replace(args[1] + ".t", args[1]); time.sleep(60)
    copy()
"""


def softpond(*args, cwd=None, env=None, script=None):
    env = {**os.environ, "PYTHONPATH": str(ROOT / "src"), "SOFTPOND_SRC": str(ROOT / "src"), **(env or {})}
    head = [sys.executable, *([str(script)] if script else ["-m", "softpond"])]
    return subprocess.run([*head, *map(str, args)], capture_output=True, text=True, cwd=cwd, env=env)


def _running(pid: int) -> bool:
    """Whether process ``pid`` runs (a zombie, which only waits for its parent, does not)."""
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except FileNotFoundError:
        return False
    return state not in ("Z", "X")


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    """The module's folder with port.py, and its kits' folder holding the kits of CASES (written
    here, in this process's warm kernels: the runs then reuse them, and write nothing else)."""
    from softpond.tools import export

    work = tmp_path_factory.mktemp("portcheck")
    (work / "port.py").write_text(PORT)
    for case in CASES.split(","):
        scene, t, label = export.resolve_case(case)
        export.write_kit(scene, t, work / "kits" / case, label=label)
    return work, work / "kits"


def _junit(path):
    root = ET.parse(path).getroot()
    assert root.tag == "testsuites"
    suite = root.find("testsuite")
    cases = {c.get("name"): c for c in suite.findall("testcase")}
    return suite, cases


def test_a_faithful_port_passes(setup):
    work, kits = setup
    p = softpond("port-check", "-o", work / "ok", "--cases", CASES, "--kits", kits, "--no-flip", "-q", "--",
                 sys.executable, work / "port.py")
    assert p.returncode == 0, p.stdout + p.stderr
    suite, cases = _junit(work / "ok" / "junit.xml")
    assert (suite.get("tests"), suite.get("failures"), suite.get("errors")) == ("2", "0", "0")
    assert set(cases) == set(CASES.split(","))
    assert all(c.find("failure") is None and c.find("error") is None for c in cases.values())
    index = (work / "ok" / "index.html").read_text()
    for case in CASES.split(","):
        assert f'href="reports/{case}.html"' in index and (work / "ok" / "reports" / f"{case}.html").is_file()
        rep = json.loads((work / "ok" / "reports" / f"{case}.json").read_text())
        assert (rep["passed"], rep["status"], rep["exit_code"], rep["case"]) == (True, "pass", 0, case)
    assert "2 of 2 cases pass" in p.stdout


def test_a_port_that_departs_before_its_first_failing_stage_says_where(setup):
    """Black texels in a few of the refraction map's texels (under the allowance) and the final
    frame spoiled: the JUnit message names final and where the port first departs."""
    work, kits = setup
    p = softpond("port-check", "-o", work / "depart", "--cases", "fig5_perturbed", "--kits", kits, "--no-flip", "-q",
                 "--", sys.executable, work / "port.py", "{kit}", "{out}", "black-texels")
    assert p.returncode == 1, p.stdout + p.stderr
    _, cases = _junit(work / "depart" / "junit.xml")
    f = cases["fig5_perturbed"].find("failure")
    assert f.get("message") == "first stage beyond tolerance: reflect_color; first departs at: refraction_map; " \
                               "failing: final", f.get("message")
    assert "where the port first departs (pipeline order): refraction_map" in f.text


def test_a_broken_port_fails_with_its_first_stage(setup):
    work, kits = setup
    p = softpond("port-check", "-o", work / "bad", "--cases", CASES, "--kits", kits, "--no-flip", "-q", "--",
                 sys.executable, work / "port.py", "{kit}", "{out}", "spoil")
    assert p.returncode == 1, p.stdout + p.stderr
    suite, cases = _junit(work / "bad" / "junit.xml")
    assert (suite.get("tests"), suite.get("failures"), suite.get("errors")) == ("2", "2", "0")
    for c in cases.values():
        f = c.find("failure")
        assert f.get("message") == "first stage beyond tolerance: reflect_color; failing: final"
        assert "first stage beyond tolerance (pipeline order): reflect_color" in f.text
    index = (work / "bad" / "index.html").read_text()
    assert 'data-passed="false"' in index and 'data-status="fail"' in index
    rep = json.loads((work / "bad" / "reports" / "murk.json").read_text())
    assert (rep["passed"], rep["status"], rep["exit_code"]) == (False, "fail", 1)


def test_a_crashing_a_hanging_and_an_empty_port_are_errors(setup):
    work, kits = setup
    for mode, expect in (("crash", "the port exited 3: port: no device"), ("hang", "the port ran past --timeout 5 s"),
                         ("nothing", "compare: TEST:")):
        out = work / mode
        p = softpond("port-check", "-o", out, "--cases", "murk", "--kits", kits, "--no-flip", "-q",
                     "--timeout", "5", "--", sys.executable, work / "port.py", "{kit}", "{out}", mode)
        assert p.returncode == 1, p.stdout + p.stderr
        suite, cases = _junit(out / "junit.xml")
        assert (suite.get("failures"), suite.get("errors")) == ("0", "1")
        err = cases["murk"].find("error")
        assert err.get("message").startswith(expect), err.get("message")
        rep = json.loads((out / "reports" / "murk.json").read_text())
        # the code port-check gives this outcome, the one it exits with (not compare's 2)
        assert (rep["status"], rep["exit_code"], rep["passed"]) == ("error", 1, False)
        assert rep["error"] == err.get("message")
        assert (out / "logs" / "murk.txt").is_file()


def test_a_second_run_does_not_compare_the_first_runs_output(setup):
    """The port's output folder is emptied before each run: a port that writes nothing the
    second time errs instead of passing on what the first run left."""
    work, kits = setup
    out = work / "again"
    assert softpond("port-check", "-o", out, "--cases", "murk", "--kits", kits, "--no-flip", "-q", "--",
                    sys.executable, work / "port.py").returncode == 0
    p = softpond("port-check", "-o", out, "--cases", "murk", "--kits", kits, "--no-flip", "-q", "--",
                 sys.executable, "-c", "pass")
    assert p.returncode == 1, p.stdout + p.stderr
    assert not (out / "reports" / "murk.html").exists()


@pytest.mark.parametrize("args, expect", [
    (["--cases", "no_such_case", "--", "true"], "unknown golden case 'no_such_case'"),
    (["--cases", "murk"], "port-check: no port command"),
    (["--cases", "murk", "--timeout", "0", "--", "true"], "--timeout: expected seconds > 0"),
])
def test_bad_input_is_exit_2_before_any_work(tmp_path, args, expect):
    p = softpond("port-check", "-o", tmp_path / "o", *args)
    assert p.returncode == 2 and expect in p.stderr and "Traceback" not in p.stderr, p.stderr
    assert not (tmp_path / "o").exists()


def test_a_folder_it_did_not_write_is_refused(tmp_path):
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "thesis.tex").write_text("precious")
    p = softpond("port-check", "-o", tmp_path / "mine", "--cases", "murk", "--", "true")
    assert p.returncode == 2 and "not a port-check folder" in p.stderr
    assert (tmp_path / "mine" / "thesis.tex").read_text() == "precious"


def test_a_cached_kit_of_another_version_is_written_again(setup):
    work, kits = setup
    out = work / "stale"
    assert softpond("port-check", "-o", out, "--cases", "murk", "--kits", kits, "--no-flip", "-q", "--",
                    sys.executable, work / "port.py").returncode == 0
    m = json.loads((kits / "murk" / "manifest.json").read_text())
    m["softpond_version"] = "0.0.0-old"
    (kits / "murk" / "manifest.json").write_text(json.dumps(m))
    assert softpond("port-check", "-o", out, "--cases", "murk", "--kits", kits, "--no-flip", "-q", "--",
                    sys.executable, work / "port.py").returncode == 0
    from softpond import __version__

    assert json.loads((kits / "murk" / "manifest.json").read_text())["softpond_version"] == __version__


def _check(out, *port, cases="murk", kits=None, extra=(), env=None, quiet=True):
    """softpond port-check into ``out`` running port.py in ``port``'s mode (the kit and output
    folders first)."""
    work = Path(out).parent
    return softpond("port-check", "-o", out, "--cases", cases, *(["--kits", kits] if kits else []), "--no-flip",
                    *(["-q"] if quiet else []), *extra, "--", sys.executable, PORT_FILE(work), "{kit}", "{out}",
                    *port, env=env)


def PORT_FILE(work: Path) -> Path:  # noqa: N802 - the port script, written once per folder
    path = work / "port.py"
    if not path.exists():
        path.write_text(PORT)
    return path


def test_a_case_whose_optional_extra_is_missing_errs_and_the_rest_run(setup, tmp_path):
    """example_gltf needs pygltflib (softpond[gltf]); without it that case is an <error> naming
    the install line, the other cases run, the report is written, exit 1 (not 2, "nothing run")."""
    shim = tmp_path / "shim"
    shim.mkdir()
    (shim / "sitecustomize.py").write_text("import sys\nsys.modules['pygltflib'] = None  # import fails\n")
    p = _check(tmp_path / "o", cases="example_gltf,murk", kits=setup[1],
               env={"PYTHONPATH": f"{shim}{os.pathsep}{ROOT / 'src'}"})
    assert p.returncode == 1, p.stdout + p.stderr
    assert "Traceback" not in p.stderr
    suite, cases = _junit(tmp_path / "o" / "junit.xml")
    assert (suite.get("tests"), suite.get("failures"), suite.get("errors")) == ("2", "0", "1")
    msg = cases["example_gltf"].find("error").get("message")
    assert msg.startswith("its kit could not be written:") and "pip install 'softpond[gltf]'" in msg, msg
    assert cases["murk"].find("error") is None and cases["murk"].find("failure") is None
    assert 'data-status="error"' in (tmp_path / "o" / "index.html").read_text()
    assert json.loads((tmp_path / "o" / "reports" / "example_gltf.json").read_text())["exit_code"] == 1


def test_bytes_that_are_not_utf8_and_terminal_escapes_reach_the_report_escaped(setup, tmp_path):
    """A port printing b'Ger\\xe4t', ANSI colours, NUL and BEL: port-check goes on, the passing
    case passes, junit.xml parses and holds none of those characters raw."""
    p = _check(tmp_path / "o", "noisy", "murk", cases="murk,fig5_perturbed", kits=setup[1])
    assert p.returncode == 1, p.stdout + p.stderr
    raw = (tmp_path / "o" / "junit.xml").read_bytes()
    for bad in (b"\x1b", b"\x00", b"\x07", b"\x0c", b"\xed\xa0\x80"):
        assert bad not in raw and bad not in (tmp_path / "o" / "index.html").read_bytes()
    suite, cases = _junit(tmp_path / "o" / "junit.xml")
    assert (suite.get("failures"), suite.get("errors")) == ("0", "1")
    assert cases["fig5_perturbed"].find("error") is None  # it printed the same bytes, and passed
    msg = cases["murk"].find("error").get("message")
    assert msg == "the port exited 4: Ger\ufffdt\\x00\\x07 \ufffd\ufffd\ufffd port: no device", msg
    assert b"Ger\xe4t" in (tmp_path / "o" / "logs" / "murk.txt").read_bytes()  # the log keeps the bytes


def test_junit_holds_any_text_and_parses():
    from softpond.tools.portcheck import CaseResult, index_html, junit_xml

    nasty = "\x1b[31mred\x1b[0m \x00\x07\x08\x0b\x1b \udce4\ud800 \ufffe\uffff \x9b \x1b]8;;http://x\x1b\\ end"
    results = [CaseResult(nasty, "error", message=nasty, text=nasty), CaseResult("p", "pass", text=nasty),
               CaseResult("f", "fail", message=nasty, text=nasty)]
    for brief in (False, True):  # brief: the report of a nearly full disk, messages only
        root = ET.fromstring(junit_xml(results, nasty, **({"brief": True} if brief else {})).encode())
        err = root.find("testsuite").find("testcase").find("error")
        assert "red" in err.get("message") and "\\x00" in err.get("message") and "\\udce4" in err.get("message")
        assert "\x1b" not in err.get("message") and "[31m" not in err.get("message")
    page = index_html(results, [nasty], "gpu-8bit")
    page.encode()  # no lone surrogate left
    assert not any(c in page for c in "\x00\x07\x1b\ud800")


def test_a_timeout_ends_the_ports_whole_process_group(setup, tmp_path):
    """The port hangs and its child ignores SIGTERM: after --timeout, both are gone (SIGTERM to
    the group, then SIGKILL), and the case is an <error>."""
    pids = tmp_path / "pids"
    t0 = time.monotonic()
    p = _check(tmp_path / "o", "orphan", pids, kits=setup[1], extra=["--timeout", "3"])
    assert p.returncode == 1, p.stdout + p.stderr
    assert time.monotonic() - t0 < 40
    (child,) = map(int, pids.read_text().split())
    assert not _running(child), f"the port's child {child} outlived port-check"
    _, cases = _junit(tmp_path / "o" / "junit.xml")
    assert cases["murk"].find("error").get("message").startswith("the port ran past --timeout 3 s")


def test_what_a_port_leaves_running_is_ended_not_waited_for(setup, tmp_path):
    """A port that passes and exits, leaving a process that holds its stdout for a minute: the
    case passes at once and that process is ended."""
    pids = tmp_path / "pids"
    t0 = time.monotonic()
    p = _check(tmp_path / "o", "leave", pids, kits=setup[1], extra=["--timeout", "50"])
    assert p.returncode == 0, p.stdout + p.stderr
    assert time.monotonic() - t0 < 40  # not the minute the process would hold the pipe
    (child,) = map(int, pids.read_text().split())
    assert not _running(child)
    assert "1 processes it left running were ended" in (tmp_path / "o" / "logs" / "murk.txt").read_text()


def _peak_rss_mb(args: list, env: dict) -> tuple[int, float]:
    """(exit code, peak resident memory in MB) of a process, from its own rusage (wait4)."""
    with open(os.devnull, "wb") as null:
        p = subprocess.Popen(args, stdout=null, stderr=null, env=env)
        _, status, usage = os.wait4(p.pid, 0)
    p.returncode = os.waitstatus_to_exitcode(status)
    return p.returncode, usage.ru_maxrss / 1024


def test_a_port_that_floods_its_output_costs_bounded_memory(setup, tmp_path):
    """A port printing 200 MiB: port-check's peak memory is within a few MB of a quiet port's,
    and the log holds the output's start and end, with the middle counted."""
    env = {**os.environ, "PYTHONPATH": str(ROOT / "src")}

    def run(mib, out):
        return _peak_rss_mb([sys.executable, "-m", "softpond", "port-check", "-o", out, "--cases", "murk", "--kits",
                             setup[1], "--no-flip", "-q", "--", sys.executable, PORT_FILE(tmp_path), "{kit}", "{out}",
                             "flood", str(mib)], env)

    rc0, quiet = run(0, tmp_path / "quiet")
    rc1, flood = run(200, tmp_path / "flood")
    assert (rc0, rc1) == (0, 0)
    assert flood - quiet < 48, (quiet, flood)  # the output held whole would be 200 MB and more
    log = (tmp_path / "flood" / "logs" / "murk.txt").read_bytes()
    assert len(log) < 4 << 20 and b"the end of the flood" in log and b"bytes left out ...]" in log
    assert f"--- stdout ({200 * (1 << 20) + len(chr(10) * 2 + 'the end of the flood')} bytes)".encode() in log


def test_a_killed_run_leaves_a_failing_report_and_the_next_run_cleans_up(setup, tmp_path):
    """A run killed between writing and renaming its junit.xml leaves a temporary, which the next
    run removes; SIGKILL after the first case leaves junit.xml and index.html not saying the
    previous run's PASS but holding a report of one <error>."""
    out, kits = tmp_path / "o", setup[1]
    unfinished = ["port-check did not finish"]  # the one testcase of a report a run starts with
    trace = _check(out, kits=kits, env={"SOFTPOND_FAULT_TRACE": "1"})
    assert trace.returncode == 0, trace.stdout + trace.stderr
    # the same steps as the traced run (its kit was there too), killed at its final rename
    steps = [int(line.split()[2].rstrip(":")) for line in trace.stderr.splitlines()
             if line.startswith("softpond-fault:") and line.endswith("rename junit.xml")]
    killed = _check(out, kits=kits, env={"SOFTPOND_FAULT_AT": str(steps[-1])})
    assert killed.returncode == -signal.SIGKILL, killed.stderr
    assert list(_junit(out / "junit.xml")[1]) == unfinished
    assert list(out.glob(".junit.xml.*.tmp")), "the kill left no temporary: the step was not the rename"
    again = _check(out, kits=kits)  # the previous run of the kill below: PASS
    assert again.returncode == 0, again.stdout + again.stderr
    assert _junit(out / "junit.xml")[0].get("errors") == "0"
    assert not [p for p in out.rglob("*.tmp")], "a killed run's temporaries were left"

    pidfile = tmp_path / "port.pid"
    cmd = [sys.executable, "-m", "softpond", "port-check", "-o", out, "--cases", "murk,fig5_perturbed", "--kits",
           kits, "--no-flip", "-q", "--", sys.executable, PORT_FILE(tmp_path), "{kit}", "{out}", "wait-on",
           "fig5_perturbed", pidfile]
    run = subprocess.Popen(list(map(str, cmd)), env={**os.environ, "PYTHONPATH": str(ROOT / "src")},
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        end = time.monotonic() + 120
        while not pidfile.exists() and time.monotonic() < end and run.poll() is None:
            time.sleep(0.05)
        assert pidfile.exists(), "the second case's port never started"
        time.sleep(0.2)
        run.send_signal(signal.SIGKILL)
        run.wait()
    finally:
        if pidfile.exists():
            os.killpg(int(pidfile.read_text()), signal.SIGKILL)  # the port, left in its own group
    assert (out / "reports" / "murk.json").stat().st_mtime_ns > (out / "junit.xml").stat().st_mtime_ns  # murk ran
    suite, cases = _junit(out / "junit.xml")
    assert (suite.get("tests"), suite.get("errors")) == ("1", "1") and list(cases) == unfinished
    index = (out / "index.html").read_text()
    assert 'data-passed="false"' in index and "has not written its results" in index


def test_a_port_that_rewrites_its_kit_errs_and_the_next_port_gets_a_whole_kit(setup, tmp_path):
    """A port flipping stages in {kit} and writing the same: an <error> (not a pass against the
    kit it changed); the next, correct port passes on a kit written again."""
    kits = setup[1]
    p = _check(tmp_path / "a", "tamper", kits=kits)
    assert p.returncode == 1, p.stdout + p.stderr
    msg = _junit(tmp_path / "a" / "junit.xml")[1]["murk"].find("error").get("message")
    assert msg.startswith("the port changed its kit") and "stages/final.npy" in msg, msg
    p = _check(tmp_path / "b", kits=kits)
    assert p.returncode == 0, p.stdout + p.stderr


def test_a_kit_changed_between_runs_is_not_reused(setup, tmp_path):
    """A cached kit whose stage file no longer matches its manifest's hash is written again, with
    a note; a correct port then passes."""
    import numpy as np

    kits = setup[1]
    final = kits / "murk" / "stages" / "final.npy"
    np.save(final, 1 - np.load(final))
    p = _check(tmp_path / "a", kits=kits, quiet=False)
    assert p.returncode == 0, p.stdout + p.stderr
    assert "not reusing the kit" in p.stderr and "stages/final.npy" in p.stderr


@pytest.mark.parametrize("kits, output, expect", [
    ("o/out", "o", "--kits {d}/o/out: lies in -o DIR's out/"),
    ("o/reports/k", "o", "--kits {d}/o/reports/k: lies in -o DIR's reports/"),
    ("o", "o", "--kits {d}/o: is -o DIR itself"),
    ("k", "k/murk", "-o {d}/k/murk: lies in --kits {d}/k"),
])
def test_overlapping_folders_are_refused_before_any_work(tmp_path, kits, output, expect):
    """--kits DIR/out would have its kits emptied with the port's output and blamed on the port."""
    p = softpond("port-check", "-o", tmp_path / output, "--kits", tmp_path / kits, "--cases", "murk", "--", "true")
    assert p.returncode == 2 and expect.format(d=tmp_path) in p.stderr and "Traceback" not in p.stderr, p.stderr
    assert not (tmp_path / output).exists()


FULL_DISK = r"""
import errno, os, sys
root, room = os.path.realpath(sys.argv[1]), int(sys.argv[2])
write = os.write


def full(fd, data):  # a disk with `room` bytes free for the files of port-check's folder
    try:
        path = os.readlink(f"/proc/self/fd/{fd}")
    except OSError:
        path = ""
    if path.startswith(root + os.sep) and len(data) > room:
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
    return write(fd, data)


os.write = full
from softpond.cli import main
sys.exit(main(sys.argv[3:]))
"""


@pytest.mark.parametrize("room", [100_000, 0])
def test_a_full_disk_ends_with_a_clear_line_and_the_report_it_could_write(setup, tmp_path, room):
    """Writes into DIR fail with ENOSPC: with room for small files, the cases whose HTML reports
    do not fit err naming the file, junit.xml is written, exit 1; with none, exit 2 before any
    case, one line naming the file. No temporaries either way."""
    (tmp_path / "full.py").write_text(FULL_DISK)
    out = tmp_path / "o"
    out.mkdir()
    p = softpond(out, room, "port-check", "-o", out, "--cases", "murk", "--kits", setup[1], "--no-flip", "-q", "--",
                 sys.executable, PORT_FILE(tmp_path), script=tmp_path / "full.py")
    assert "Traceback" not in p.stderr, p.stderr
    if room:
        assert p.returncode == 1, p.stdout + p.stderr
        msg = _junit(out / "junit.xml")[1]["murk"].find("error").get("message")
        assert msg.startswith("port-check could not write reports/murk.html: No space left on device"), msg
        assert json.loads((out / "reports" / "murk.json").read_text())["status"] == "error"
    else:
        assert p.returncode == 2 and "index.html: No space left on device" in p.stderr, p.stderr
        assert not (out / "junit.xml").exists()
    assert not list(out.rglob("*.tmp"))


def test_lean_keeps_html_and_output_only_for_what_fails_and_reuses_dir_kits(tmp_path):
    """--lean: the passing case keeps its JSON and log, no HTML report, no out/; the failing one
    all of them. Without --kits, a second run reuses DIR/kits rather than writing them again."""
    out = tmp_path / "o"
    p = _check(out, "spoil-case", "murk", cases=CASES, extra=["--lean"])
    assert p.returncode == 1, p.stdout + p.stderr
    suite, cases = _junit(out / "junit.xml")
    assert (suite.get("tests"), suite.get("failures")) == ("2", "1")
    assert (out / "reports" / "murk.html").is_file() and (out / "out" / "murk" / "stages").is_dir()
    assert not (out / "reports" / "fig5_perturbed.html").exists() and not (out / "out" / "fig5_perturbed").exists()
    assert (out / "reports" / "fig5_perturbed.json").is_file() and (out / "logs" / "fig5_perturbed.txt").is_file()
    index = (out / "index.html").read_text()
    assert 'href="reports/murk.html"' in index and 'href="reports/fig5_perturbed.html"' not in index
    stamp = (out / "kits" / "murk" / "manifest.json").stat().st_mtime_ns
    p = _check(out, cases="murk", extra=["--lean"])
    assert p.returncode == 0, p.stdout + p.stderr
    assert (out / "kits" / "murk" / "manifest.json").stat().st_mtime_ns == stamp
    assert not (out / "reports" / "murk.html").exists() and not (out / "out" / "murk").exists()
