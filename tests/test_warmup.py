"""``softpond warmup`` and its kernel list (tools/warmup.py); what a first run says while it
compiles is tests/test_firstrun.py's."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from softpond.cli import main as cli_main
from softpond.tools import warmup

ROOT = Path(__file__).resolve().parents[1]
ENV = {**os.environ, "PYTHONPATH": str(ROOT / "src")}


def test_every_listed_signature_reads_back_as_the_types_it_names():
    entries = warmup.kernel_list()
    assert entries and len({(e["kernel"], e["args"]) for e in entries}) == len(entries)
    for e in entries:
        assert warmup.spell_args(warmup.signature(e["args"])) == e["args"], e["kernel"]
        assert hasattr(warmup.dispatcher(e["kernel"]), "compile"), e["kernel"]


def test_the_list_holds_no_timings():
    # the committed list is the same on every machine: a kernel and its argument types, nothing measured
    assert all(set(e) == {"kernel", "args"} for e in warmup.kernel_list())


def test_a_record_with_a_new_field_makes_the_list_stale_before_anything_compiles(monkeypatch, capsys):
    # a field added to a shader record used to reach numba with the list's old member types and
    # fail inside it (an IndexError at the suite's warm-up); the list now names the record, the
    # field and the command that rewrites it, and softpond warmup exits 2 before compiling
    from typing import NamedTuple

    from softpond.shading import uniforms

    fields = {name: uniforms.Water.__annotations__[name] for name in uniforms.Water._fields}
    grown = NamedTuple("Water", [*fields.items(), ("sun_glint", float)])
    monkeypatch.setattr(uniforms, "Water", grown)
    with pytest.raises(warmup.StaleKernelList) as e:
        warmup.kernel_list()
    assert str(e.value) == ("kernels.json is stale: softpond.shading.uniforms.Water has new field sun_glint since "
                            "the list was made: run python scripts/kernel_signatures.py")
    assert cli_main(["warmup", "--jobs", "1"]) == 2
    err = capsys.readouterr().err
    assert "kernels.json is stale: softpond.shading.uniforms.Water" in err and "kernels ready" not in err

    renamed = NamedTuple("Water", [("tex_scaling" if n == "tex_scale" else n, t) for n, t in fields.items()])
    monkeypatch.setattr(uniforms, "Water", renamed)
    with pytest.raises(warmup.StaleKernelList, match="has new field tex_scaling; no field tex_scale since"):
        warmup.kernel_list()


def test_the_lists_generator_shows_its_childs_error_and_keeps_the_list(tmp_path, monkeypatch, capfd):
    # the generator's child ran with its stderr captured and check=True: a failing workload was
    # a CalledProcessError with the child's traceback hidden
    from script_helper import load_script

    script = load_script("kernel_signatures")
    out = tmp_path / "kernels.json"
    out.write_text("the list as it was\n")
    monkeypatch.setattr(script, "OUT", out)
    monkeypatch.setattr(script, "ROOT", tmp_path)
    monkeypatch.setattr(script, "CHILD", "import sys; sys.exit('a workload failed: Water has no field sun_glint')")
    assert script.main([]) == 1
    err = capfd.readouterr().err
    assert "a workload failed: Water has no field sun_glint" in err  # the child's own words, shown
    assert "the workloads' process failed (exit 1, its error is above); kernels.json is unchanged" in err
    assert out.read_text() == "the list as it was\n"
    assert [p.name for p in tmp_path.iterdir()] == ["kernels.json"]


def test_the_lists_check_names_a_stale_record_and_passes_on_the_shipped_list():
    ok = subprocess.run([sys.executable, str(ROOT / "scripts" / "kernel_signatures.py"), "--check"], env=ENV,
                        capture_output=True, text=True, timeout=300)
    assert ok.returncode == 0, ok.stderr
    stale = subprocess.run([sys.executable, "-c", textwrap.dedent("""
        import runpy, sys
        from typing import NamedTuple
        from softpond.shading import uniforms
        uniforms.Water = NamedTuple("Water", [(f, float) for f in uniforms.Water._fields] + [("sun_glint", float)])
        sys.argv = [%r, "--check"]
        runpy.run_path(sys.argv[0], run_name="__main__")
        """ % str(ROOT / "scripts" / "kernel_signatures.py"))], env=ENV, capture_output=True, text=True, timeout=300)
    assert stale.returncode == 1, stale.stderr
    assert "kernels.json is stale: softpond.shading.uniforms.Water has new field sun_glint" in stale.stderr
    assert "run python scripts/kernel_signatures.py" in stale.stderr


def test_the_list_is_what_the_commands_call(tmp_path):
    # in a fresh process on the cache the session's warm-up filled with every listed kernel
    # (conftest): each loads, and numba counts a cache hit only for a kernel called from Python.
    # A kernel the list lacks compiles there and is seen by its compile event (so are the callees
    # it loads while it compiles: the list is stale then anyway, and the test fails either way)
    code = "import json; from softpond.tools import warmup; print(json.dumps(warmup.called_kernels()))"
    proc = subprocess.run([sys.executable, "-c", code], env=ENV, cwd=tmp_path, capture_output=True, text=True,
                          timeout=1800)
    assert proc.returncode == 0, proc.stderr[-2000:]
    called = {(k["kernel"], k["args"]) for k in json.loads(proc.stdout.splitlines()[-1])}
    listed = {(k["kernel"], k["args"]) for k in warmup.kernel_list()}
    assert called == listed, ("src/softpond/data/kernels.json is stale: run python scripts/kernel_signatures.py",
                              sorted(called - listed), sorted(listed - called))


def test_warmup_loads_every_kernel_and_says_so(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "softpond", "warmup", "--jobs", "2"], env=ENV, cwd=tmp_path,
                          capture_output=True, text=True, timeout=1800)
    assert proc.returncode == 0, proc.stderr[-2000:]
    n = len(warmup.kernel_list())
    assert f"softpond warmup: {n} kernels ready in" in proc.stderr
    assert sum(1 for line in proc.stderr.splitlines() if f"/{n}] " in line) == n


@pytest.mark.parametrize("jobs", ["0", "-3"])
def test_warmup_refuses_a_bad_job_count(jobs, capsys):
    assert cli_main(["warmup", "--jobs", jobs]) == 2
    assert "--jobs" in capsys.readouterr().err


def test_workers_warm_up_on_their_first_items_scene(tmp_path, monkeypatch):
    # a sweep of a mesh scene: the warm-up frame is that scene (its mesh kernels), not the default
    from softpond import pipeline, resources
    from softpond.tools import batch

    drawn = []
    real = pipeline.render
    monkeypatch.setattr(pipeline, "render", lambda scene=None, **kw: drawn.append((scene, kw)) or real(scene, **kw))
    scene = str(resources.example_path("obj_scene"))
    items = [batch.make_item(i, {"time": t}, scene, batch.file_sha256(scene), [], t, (32, 24), False)
             for i, t in enumerate((0.0, 1.0))]
    dataset = batch.Dataset.check(str(tmp_path / "ds"), "-o")
    assert batch.run_command(items, dataset, batch.InProcess(), ["time"], info={}, quiet=True,
                             say=lambda m: None) is not None
    warm, _ = drawn[0]  # the first frame drawn is the warm-up, before any item: the setup of the item's scene
    assert warm.sizes.output == batch.WARM_SIZE
    assert any(m.name.startswith("lighthouse") for m in warm.scene.meshes), [m.name for m in warm.scene.meshes]


_PROBE_KERNELS = textwrap.dedent("""
    import json, shutil, sys
    import numpy as np
    from numba.core.registry import CPUDispatcher
    from softpond import cli
    from softpond.tools import export, warmup

    scene, t, label = export.resolve_case("default", size=(32, 24))
    export.write_kit(scene, t, "kit", label=label)
    shutil.copytree("kit/stages", "port/stages")
    ys, xs = np.nonzero(np.load("kit/stages/water_mask.npy") > 0)
    rc = cli.main(["compare", "kit", "port", "--probe", f"{xs[0]},{ys[0]}", "--no-flip", "--json"])
    called = set()  # every kernel called from Python in this process (a cache hit, or compiled)
    for name, mod in list(sys.modules.items()):
        for obj in list(vars(mod).values()) if name.startswith("softpond.") else ():
            if isinstance(obj, CPUDispatcher) and obj.py_func.__module__ == name:
                for d in (obj._cache_hits, obj._cache_misses):
                    called |= {(f"{name}.{obj.py_func.__qualname__}", warmup.spell_args(s)) for s, n in d.items() if n}
    print(json.dumps(dict(rc=rc, called=sorted(called))))
""")


def test_warmup_covers_compare_probe(tmp_path):
    """compare --probe called kernels warmup did not compile (texture.sampler's _linear_axis for
    the probe's texel footprints): after warmup it printed the first-run notice (issue 36). Every
    kernel a real compare --probe process calls from Python is in the list warmup compiles."""
    proc = subprocess.run([sys.executable, "-c", _PROBE_KERNELS], env=ENV, cwd=tmp_path, capture_output=True,
                          text=True, timeout=1800)
    assert proc.returncode == 0, proc.stderr[-2000:]
    out = json.loads(proc.stdout.splitlines()[-1])
    called = {tuple(k) for k in out["called"]}
    listed = {(k["kernel"], k["args"]) for k in warmup.kernel_list()}
    assert out["rc"] == 0 and any(k.endswith("sampler._linear_axis") for k, _ in called)  # the probe ran
    assert called <= listed, sorted(called - listed)
