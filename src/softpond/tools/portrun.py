"""A port's process, as ``softpond port-check`` runs it: in a session of its own, its output kept
bounded, and ended whole, so that no process of it outlives the case.

- **Its own process group.** The port starts a new session (``start_new_session``), and every
  process it starts joins its process group unless it makes a session of its own. port-check
  ends that group: at ``--timeout``, when port-check itself is interrupted, and when the port
  exits but left processes running (they would keep its output pipes open, and a CI runner
  waiting on them). Ending is SIGTERM to the group, then SIGKILL to whatever is still running
  ``GRACE`` seconds later. stdin is /dev/null: a port in CI reads nothing from a terminal.
- **Bounded output.** stdout and stderr are read as they come, as bytes (a port may print any
  bytes, UTF-8 or not). Of each, the first ``HEAD`` and the last ``TAIL`` bytes are kept and
  the rest only counted: a port that prints gigabytes costs port-check about 2 MB.
"""

from __future__ import annotations

import os
import selectors
import shlex
import signal
import subprocess
import time
from dataclasses import dataclass, field

HEAD = 64 * 1024  # bytes kept from the start of each stream
TAIL = 1024 * 1024  # bytes kept from its end
GRACE = 2.0  # seconds between SIGTERM and SIGKILL
LINGER = 0.5  # seconds the pipes may stay open after the port exits before its group is ended
_CHUNK = 64 * 1024


class Capture:
    """One output stream, bounded: its first ``HEAD`` bytes, its last ``TAIL`` bytes, its length."""

    def __init__(self):
        self.head, self._tail, self.total = bytearray(), bytearray(), 0

    def add(self, data: bytes) -> None:
        self.total += len(data)
        room = HEAD - len(self.head)
        if room > 0:
            self.head += data[:room]
            data = data[room:]
        self._tail += data
        if len(self._tail) > 2 * TAIL:  # trimmed now and then, not at every read
            del self._tail[:-TAIL]

    @property
    def tail(self) -> bytes:
        return bytes(self._tail[-TAIL:])

    @property
    def left_out(self) -> int:
        return self.total - len(self.head) - len(self.tail)

    def data(self) -> bytes:
        """What was kept, with a line where the middle was left out."""
        gap = f"\n[... {self.left_out} bytes left out ...]\n".encode() if self.left_out else b""
        return bytes(self.head) + gap + self.tail

    def text(self) -> str:
        """What was kept, decoded (bytes that are not UTF-8 as U+FFFD)."""
        return self.data().decode("utf-8", errors="replace")


@dataclass
class PortRun:
    argv: list[str]
    returncode: int | None = None  # None: it did not end by itself (timed out) or did not start
    timed_out: bool = False
    start_error: OSError | None = None
    left_running: int = 0  # processes of its group still running after it exited (then ended)
    seconds: float = 0.0
    stdout: Capture = field(default_factory=Capture)
    stderr: Capture = field(default_factory=Capture)

    def how_it_ended(self) -> str:
        """One line: how the port's process ended."""
        if self.start_error is not None:
            return f"could not start: {self.start_error.strerror or self.start_error}"
        if self.timed_out:
            return f"ended after {self.seconds:.1f} s (past the timeout)"
        rc = self.returncode
        how = f"exit {rc}" if rc >= 0 else f"killed by signal {-rc} ({_signal_name(-rc)})"
        return how + (f"; {self.left_running} processes it left running were ended" if self.left_running else "")

    def log(self) -> bytes:
        """The log file: the command line, how it ended, both streams (bounded)."""
        head = f"$ {shlex.join(map(str, self.argv))}\n# {self.how_it_ended()}\n"
        parts = [head.encode()]
        for name, cap in (("stdout", self.stdout), ("stderr", self.stderr)):
            parts.append(f"--- {name} ({cap.total} bytes)\n".encode())
            parts.append(cap.data())
            if cap.total and not cap.data().endswith(b"\n"):
                parts.append(b"\n")
        return b"".join(parts)


def _signal_name(n: int) -> str:
    try:
        return signal.Signals(n).name
    except ValueError:
        return "unknown signal"


def group_members(pgid: int) -> list[int]:
    """The processes of group ``pgid`` that still run (zombies, which only wait to be reaped,
    are not counted); from /proc, else from whether the group can be signalled."""
    try:
        entries = os.listdir("/proc")
    except OSError:
        try:
            os.killpg(pgid, 0)
        except (ProcessLookupError, PermissionError):
            return []
        return [pgid]
    found = []
    for e in entries:
        if not e.isdigit():
            continue
        try:
            with open(f"/proc/{e}/stat", "rb") as f:
                fields = f.read().rsplit(b")", 1)[1].split()
        except (OSError, IndexError):
            continue
        if len(fields) > 2 and fields[0] not in (b"Z", b"X") and int(fields[2]) == pgid:
            found.append(int(e))
    return found


def run(argv: list[str], timeout: float | None = None, env=None) -> PortRun:
    """Run the port's command line to its end (or ``timeout`` seconds), reading its output as it
    comes; whatever of its process group is left afterwards is ended (``end_group``)."""
    res = PortRun(list(argv))
    t0 = time.monotonic()
    try:
        proc = subprocess.Popen(argv, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                env=env, start_new_session=True)
    except OSError as e:
        res.start_error = e
        return res
    sel = selectors.DefaultSelector()
    sel.register(proc.stdout, selectors.EVENT_READ, res.stdout)
    sel.register(proc.stderr, selectors.EVENT_READ, res.stderr)
    try:
        deadline = None if timeout is None else t0 + timeout
        exited = None
        while True:
            now = time.monotonic()
            if proc.poll() is not None:
                if not sel.get_map():
                    break
                exited = now if exited is None else exited
                if now - exited > LINGER:  # its pipes are held by a process it left running
                    break
            elif deadline is not None and now >= deadline:
                res.timed_out = True
                break
            _pump(sel, 0.1 if deadline is None else max(0.0, min(0.1, deadline - now)))
    finally:
        try:
            ended = end_group(proc, lambda: _pump(sel, 0.05))
            if not res.timed_out and ended:
                res.left_running = ended
            _pump_until_closed(sel, time.monotonic() + 1.0)
        finally:
            for key in list(sel.get_map().values()):
                sel.unregister(key.fileobj)
            sel.close()
            proc.stdout.close()
            proc.stderr.close()
    res.returncode = None if res.timed_out else proc.returncode
    res.seconds = time.monotonic() - t0
    return res


def _pump(sel: selectors.BaseSelector, wait: float) -> None:
    """Read what the pipes hold now (waiting up to ``wait`` s for something); a closed pipe is
    unregistered."""
    if not sel.get_map():
        time.sleep(wait)
        return
    for key, _ in sel.select(wait):
        data = os.read(key.fd, _CHUNK)
        if data:
            key.data.add(data)
        else:
            sel.unregister(key.fileobj)


def _pump_until_closed(sel: selectors.BaseSelector, deadline: float) -> None:
    while sel.get_map() and time.monotonic() < deadline:
        _pump(sel, 0.05)


def end_group(proc: subprocess.Popen, wait=lambda: time.sleep(0.05), grace: float = GRACE) -> int:
    """End what runs of the port's process group: SIGTERM, then SIGKILL after ``grace`` seconds
    to what is left; the port itself is reaped. ``wait`` runs between looks (it keeps reading
    the pipes, so a process that writes while it ends is not blocked). Returns how many
    processes were running when it began, its leader not counted."""
    pgid = proc.pid
    proc.poll()
    running = group_members(pgid)
    if not running:
        proc.wait()
        return 0
    _signal_group(pgid, signal.SIGTERM)
    end = time.monotonic() + grace
    while time.monotonic() < end:
        wait()
        proc.poll()
        if not group_members(pgid):
            break
    else:
        _signal_group(pgid, signal.SIGKILL)
        end = time.monotonic() + 1.0  # SIGKILL cannot be refused, but dying takes a moment
        while group_members(pgid) and time.monotonic() < end:
            wait()
            proc.poll()
    proc.wait()
    return len([p for p in running if p != pgid])


def _signal_group(pgid: int, sig: int) -> None:
    try:
        os.killpg(pgid, sig)
    except (ProcessLookupError, PermissionError):
        pass
