"""``softpond ARGV`` run in this process, for the tests of what the command line says."""

from __future__ import annotations

from softpond.cli import main as cli_main


def run(argv, capsys) -> tuple[int, list[str]]:
    """(exit code, stderr lines) of ``softpond ARGV`` (paths allowed among ARGV); argparse's
    SystemExit gives its code."""
    try:
        code = cli_main([str(a) for a in argv])
    except SystemExit as e:
        code = e.code
    return code, capsys.readouterr().err.strip().splitlines()
