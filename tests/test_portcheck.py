"""``softpond port-check``: a port's command run on golden cases, JUnit XML, an HTML index and
an exit code, in real processes. The ports here are small Python scripts (a faithful copy of the
kit's stages, one that spoils a stage, one that crashes, one that hangs); tests/test_gl_port.py
runs it on the GL port, passing and broken.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
CASES = "fig5_perturbed,murk"

PORT = """
import shutil, sys, numpy as np
kit, out = sys.argv[1], sys.argv[2]
shutil.copytree(kit + "/stages", out + "/stages", ignore=shutil.ignore_patterns("*.png"))
mode = sys.argv[3] if len(sys.argv) > 3 else "ok"
if mode == "spoil":
    a = np.load(out + "/stages/reflect_color.npy"); np.save(out + "/stages/reflect_color.npy", 1 - a)
    a = np.load(out + "/stages/final.npy"); np.save(out + "/stages/final.npy", 1 - a)
elif mode == "crash":
    print("port: no device", file=sys.stderr); sys.exit(3)
elif mode == "hang":
    import time; time.sleep(60)
elif mode == "nothing":
    shutil.rmtree(out + "/stages"); open(out + "/README", "w").close()
"""


def softpond(*args, cwd=None):
    env = {**os.environ, "PYTHONPATH": str(ROOT / "src")}
    return subprocess.run([sys.executable, "-m", "softpond", *map(str, args)], capture_output=True, text=True,
                          cwd=cwd, env=env)


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    work = tmp_path_factory.mktemp("portcheck")
    (work / "port.py").write_text(PORT)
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
        assert json.loads((work / "ok" / "reports" / f"{case}.json").read_text())["passed"] is True
    assert "2 of 2 cases pass" in p.stdout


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
        assert rep["exit_code"] == 2 and rep["error"] == err.get("message")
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
