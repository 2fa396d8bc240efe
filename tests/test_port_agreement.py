"""scripts/port_agreement.py's records and the docs/porting.md sections it writes from them
(--json, --from-json, --runs-table, --write-doc), without running a port: the NVIDIA tables
come from records made on another machine (docs/agreement/), so they are checked here."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from script_helper import load_script

ROOT = Path(__file__).resolve().parents[1]
SCRIPT = ROOT / "scripts" / "port_agreement.py"
PAGE = ROOT / "docs" / "porting.md"
NVIDIA = {"agreement-nvidia-gl": "docs/agreement/nvidia_h200_gl.json",
          "agreement-nvidia-wgpu": "docs/agreement/nvidia_h200_wgpu.json"}


def _section(text: str, name: str) -> str:
    begin, end = f"<!-- {name}:begin -->\n", f"\n<!-- {name}:end -->"
    assert begin in text and end in text, f"docs/porting.md has no section {name}"
    return text.split(begin, 1)[1].split(end, 1)[0]


@pytest.mark.parametrize("name", sorted(NVIDIA))
def test_the_nvidia_tables_are_what_the_script_writes_from_their_records(name):
    """The section is the script's text for the committed record: the GPU, driver and date it
    names and every figure of its table, and the line that writes it again."""
    pa = load_script("port_agreement")
    record = pa.load_record(str(ROOT / NVIDIA[name]), "--from-json")
    assert record["machine"]["gpu"] and "NVIDIA" in record["machine"]["gpu"][0]["name"]
    rerun = f"python scripts/port_agreement.py --from-json {NVIDIA[name]} --write-doc docs/porting.md --section {name}"
    body = _section(PAGE.read_text(), name)
    assert body == pa.section(record, pa.summarize(record["cases"]), rerun)
    gpu = record["machine"]["gpu"][0]
    assert f"GPU {gpu['name']}, driver {gpu['driver']}" in body and record["machine"]["date"] in body


def _record(pa) -> dict:
    """A small record as --json writes it: one case whose final stage is off at some pixels."""
    stage = dict(note=None, kind="color", gated=True, passed=True, domain_pixels=1000, masked_pixels=100,
                 counted_pixels=900, ambiguous_pixels=9, ambiguous_accepted=2, share_within_2=0.99,
                 share_within_2_unambiguous=0.995, share_beyond=0.004, flip_mean=0.01, max_abs=12 / 255)
    return dict(command="python scripts/port_agreement.py wave_nearest --port gl", port="gl", renderer="SomeGPU",
                renderer_version="4.6 driver 1.2", options="", edge_mask=True, flip=True, elapsed_s=3.0,
                machine=dict(date="2026-01-02", cpu="a CPU", cores=4, python="3.12", numpy="2", numba="0.6",
                             softpond="0.1", gpu=[dict(name="SomeGPU X", driver="1.2")]),
                cases={"wave_nearest": dict(passed=True, error=None, seconds={}, renderer="SomeGPU",
                                            renderer_version="4.6 driver 1.2", stages={"final": stage})})


def test_write_doc_replaces_the_section_with_the_records_figures(tmp_path):
    pa = load_script("port_agreement")
    rec = _record(pa)
    run = tmp_path / "run.json"
    run.write_text(json.dumps(rec))
    page = tmp_path / "page.md"
    page.write_text("# Page\n\nbefore\n\n<!-- agreement-x:begin -->\nold figures\n<!-- agreement-x:end -->\n\nafter\n")
    assert pa.main(["--from-json", str(run), "--write-doc", str(page), "--section", "agreement-x"]) == 0
    text = page.read_text()
    body = _section(text, "agreement-x")
    assert "old figures" not in text and text.startswith("# Page\n\nbefore\n") and text.endswith("after\n")
    row = next(line for line in body.splitlines() if line.startswith("| `final` |"))
    assert "99.500% / 99.50% (wave_nearest)" in row and "1.00% (wave_nearest)" in row and "12.0/255" in row
    assert "GPU SomeGPU X, driver 1.2" in body and "2026-01-02" in body
    # a record outside the repository: the line that writes the section again is the run's own
    assert f"Rerun: `python scripts/port_agreement.py wave_nearest --port gl --write-doc {page} --section agreement-x`." in body
    # another record, other figures: the section follows the record
    rec["cases"]["wave_nearest"]["stages"]["final"]["share_within_2_unambiguous"] = 0.9
    rec["cases"]["wave_nearest"]["passed"] = False
    run.write_text(json.dumps(rec))
    assert pa.main(["--from-json", str(run), "--write-doc", str(page), "--section", "agreement-x"]) == 1
    body = _section(page.read_text(), "agreement-x")
    assert "90.000% / 90.00% (wave_nearest)" in body and "cases failing gpu-8bit: wave_nearest" in body
    assert page.read_text().count("agreement-x:begin") == 1


def test_the_ambiguity_over_its_limit_is_said(tmp_path, capsys):
    pa = load_script("port_agreement")
    rec = _record(pa)
    rec["cases"]["wave_nearest"]["stages"]["final"]["ambiguous_pixels"] = 27  # 3% of 900
    run = tmp_path / "run.json"
    run.write_text(json.dumps(rec))
    pa.main(["--from-json", str(run)])
    assert "ambiguity at or above 3% of a stage's counted pixels: final 3.00% (wave_nearest)" in capsys.readouterr().out


def test_runs_table_has_a_row_a_record(tmp_path):
    pa = load_script("port_agreement")
    a, b = _record(pa), _record(pa)
    b.update(port="wgpu", renderer="OtherGPU", options="--clip discard",
             command="python scripts/port_agreement.py wave_nearest --port wgpu --port-args '--clip discard'")
    b["cases"]["wave_nearest"]["stages"]["final"]["max_abs"] = 30 / 255
    files = []
    for i, rec in enumerate((a, b)):
        files.append(tmp_path / f"r{i}.json")
        files[-1].write_text(json.dumps(rec))
    page = tmp_path / "page.md"
    assert pa.main(["--runs-table", *map(str, files), "--write-doc", str(page)]) == 0
    rows = [line for line in _section(page.read_text(), "agreement-runs").splitlines() if line.startswith("| `")]
    assert len(rows) == 2
    assert rows[0].startswith("| `wave_nearest --port gl` | SomeGPU | 1 / 1 |") and "12.0/255 (`final`, wave_nearest)" in rows[0]
    assert rows[1].startswith("| `wave_nearest --port wgpu --port-args '--clip discard'` | OtherGPU |") and "30.0/255" in rows[1]


@pytest.mark.parametrize("argv, named", [
    (["--from-json", "{missing}"], "{missing}"),
    (["--from-json", "{notrecord}"], "{notrecord}"),
    (["--runs-table", "{notrecord}"], "{notrecord}"),
    (["--section", "agreement-x"], "--section"),
    (["no_such_case"], "no_such_case"),
    (["--port", "{missing}"], "--port"),
])
def test_bad_input_exits_2_naming_it_and_writes_nothing(tmp_path, argv, named):
    paths = {"missing": str(tmp_path / "missing.json"), "notrecord": str(tmp_path / "other.json")}
    (tmp_path / "other.json").write_text('{"reports": {}}')
    page = tmp_path / "page.md"
    page.write_text("unchanged\n")
    argv = [a.format(**paths) for a in argv] + (["--write-doc", str(page)] if argv[0] != "--section" else [])
    proc = subprocess.run([sys.executable, str(SCRIPT), *argv], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2, proc.stderr
    assert named.format(**paths) in proc.stderr
    assert page.read_text() == "unchanged\n" and sorted(p.name for p in tmp_path.iterdir()) == ["other.json", "page.md"]
