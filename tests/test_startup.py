"""What a process spends before its first frame (issue 34): a command imports what it runs.

``import softpond`` imports the pipeline (and numba with it) only when ``softpond.render`` or
``softpond.Frame`` is first used, and ``softpond CMD`` imports the module of CMD alone
(``cli.COMMAND_MODULES``), so a usage error or a render does not pay for every tool's imports.
Each check runs in a new interpreter: in this one the suite has imported everything already.
"""

import argparse
import importlib
import json
import subprocess
import sys

import pytest

from softpond import cli


def _modules_after(code: str) -> list[str]:
    """The softpond and numba modules a new interpreter has imported after running ``code``."""
    probe = code + "\nimport json, sys\nprint(json.dumps(sorted(m for m in sys.modules " \
                   "if m.split('.')[0] in ('softpond', 'numba'))))"
    p = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True)
    return json.loads(p.stdout.strip().splitlines()[-1])


def test_import_softpond_imports_no_numba_until_render_is_used():
    assert "numba" not in _modules_after("import softpond; softpond.__version__")
    after = _modules_after("import softpond; softpond.render; softpond.Frame")
    assert "numba" in after and "softpond.pipeline" in after
    assert "softpond.tools.compare" not in after  # compare_frames is its own


def test_lazy_names_are_the_pipelines_and_unknown_names_fail():
    import softpond
    from softpond import pipeline
    from softpond.tools.compare import compare_frames

    assert (softpond.render, softpond.Frame, softpond.compare_frames) == (pipeline.render, pipeline.Frame,
                                                                          compare_frames)
    assert {"render", "Frame", "compare_frames", "__version__"} <= set(dir(softpond))
    with pytest.raises(AttributeError, match="no attribute 'renderer'"):
        softpond.renderer  # noqa: B018


def test_a_render_usage_error_imports_neither_numba_nor_the_tools():
    p = subprocess.run([sys.executable, "-m", "softpond", "render", "--size", "512"], capture_output=True, text=True)
    assert p.returncode == 2 and "--size: expected WxH" in p.stderr, p.stderr
    loaded = _modules_after("from softpond import cli\ntry:\n    cli.main(['render', '--size', '512'])\n"
                            "except SystemExit:\n    pass")
    assert "numba" not in loaded, loaded
    assert not [m for m in loaded if m.startswith("softpond.tools.") and m != "softpond.tools.batch"], loaded


@pytest.mark.parametrize("command, module", [("compare", "softpond.tools.compare"), ("warmup", "softpond.tools.warmup"),
                                             ("port-lint", "softpond.tools.portlint")])
def test_a_command_builds_its_own_parser_only(command, module):
    """The command modules imported for ``command``'s parser are those its own module imports."""
    loaded = set(_modules_after(f"from softpond import cli; cli.build_parser({command!r})"))
    own = set(_modules_after(f"import {module}"))
    assert module in loaded and loaded & set(cli.COMMAND_MODULES) == own & set(cli.COMMAND_MODULES), loaded
    assert len(loaded & set(cli.COMMAND_MODULES)) < len(cli.COMMAND_MODULES)


def test_each_command_module_adds_the_commands_the_table_names():
    """``COMMAND_MODULES`` is what each module's ``register`` really adds: a command left out of
    its entry would be missing from a run's parser ("invalid choice")."""
    for module, names in cli.COMMAND_MODULES.items():
        sub = argparse.ArgumentParser().add_subparsers()
        importlib.import_module(module).register(sub)
        assert tuple(sub.choices) == names, module
    whole = cli.build_parser()
    assert set(whole.commands) == {c for names in cli.COMMAND_MODULES.values() for c in names} | {"render"}
    for command in whole.commands:
        assert list(cli.build_parser(command).commands) == (
            [command] if command == "render" else [c for names in cli.COMMAND_MODULES.values()
                                                   if command in names for c in names] + ["render"])


def test_an_unknown_command_still_lists_every_command():
    p = subprocess.run([sys.executable, "-m", "softpond", "rendr"], capture_output=True, text=True)
    assert p.returncode == 2
    assert all(c in p.stderr for c in ("render", "compare", "port-check", "examples")), p.stderr
