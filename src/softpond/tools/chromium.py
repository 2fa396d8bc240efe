"""Headless Chromium for ``softpond port webgl``: driven over the DevTools protocol through a pipe,
and stopped with every process it started whatever happens to its caller.

- **A keeper process owns the browser.** ``Browser`` starts a small Python process (``KEEPER``,
  in its own session, deaf to SIGINT and SIGTERM) that makes itself a child subreaper, spawns
  Chromium in a new session and waits on a pipe from the caller. When the caller says ``stop``,
  or dies in any way (SIGKILL included: ``softpond port-check --timeout`` kills a port like
  that), the pipe ends and the keeper kills the browser's process group, kills and reaps every
  process left below it (the orphans of the browser's children come to it, as subreaper), and
  removes the browser's profile folder. A terminal's Ctrl-C reaches the caller only; the caller
  then stops the browser through the keeper.
- **The DevTools protocol over ``--remote-debugging-pipe``**: JSON messages ended by a NUL byte,
  the browser reading its fd 3 and writing its fd 4. No debugging port is opened, so no other
  local process can drive the browser, and no WebSocket library is needed.
- **The flags** (``FLAGS``): headless, WebGL 2 through ANGLE on SwiftShader by default (a CPU
  renderer, ``--angle`` picks another ANGLE backend), nothing fetched from the network on its
  own (no component updates, sync, background networking, QUIC), a fresh profile folder.
  ``--no-sandbox``: Chromium's sandbox cannot start as root, which CI is.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
import threading
from pathlib import Path

FLAGS = ("--headless=new", "--no-sandbox", "--no-first-run", "--no-default-browser-check",
         "--disable-background-networking", "--disable-component-update", "--disable-sync", "--disable-quic",
         "--disable-extensions", "--disable-default-apps", "--disable-dev-shm-usage", "--mute-audio",
         "--disable-features=Translate,OptimizationHints,MediaRouter", "--remote-debugging-pipe")
GRACE = 1.0  # seconds between the keeper's SIGTERM and SIGKILL of the browser's group

# The keeper (run as ``python -I -c KEEPER SPEC``; SPEC a JSON object: argv, env, log, folders
# (the temporary folders of the profile, the log and the browser's TMPDIR, removed at the end),
# fd_in, fd_out, grace).
# It prints the browser's pid, waits for a line or the end of its stdin, stops everything below
# it and prints "stopped".
KEEPER = r"""
import ctypes, json, os, shutil, signal, sys, time
signal.signal(signal.SIGINT, signal.SIG_IGN)
signal.signal(signal.SIGTERM, signal.SIG_IGN)
spec = json.loads(sys.argv[1])
ctypes.CDLL(None, use_errno=True).prctl(36, 1, 0, 0, 0)  # PR_SET_CHILD_SUBREAPER: orphans below come here

def children():
    me, found = str(os.getpid()), []
    for d in os.listdir("/proc"):
        try:
            with open(f"/proc/{d}/stat") as f:
                ppid = f.read().rsplit(")", 1)[1].split()[1]
        except (OSError, IndexError, ValueError):
            continue
        if d.isdigit() and ppid == me:
            found.append(int(d))
    return found

log = os.open(spec["log"], os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o600)
for fd in (spec["fd_in"], spec["fd_out"]):
    os.set_inheritable(fd, False)  # the browser gets them as 3 and 4 only
pid = os.posix_spawn(spec["argv"][0], spec["argv"], spec["env"], setsid=True,
                     setsigdef=(signal.SIGINT, signal.SIGTERM, signal.SIGPIPE),
                     file_actions=[(os.POSIX_SPAWN_OPEN, 0, os.devnull, os.O_RDONLY, 0),
                                   (os.POSIX_SPAWN_DUP2, log, 1), (os.POSIX_SPAWN_DUP2, log, 2),
                                   (os.POSIX_SPAWN_DUP2, spec["fd_in"], 3), (os.POSIX_SPAWN_DUP2, spec["fd_out"], 4)])
for fd in (log, spec["fd_in"], spec["fd_out"]):
    os.close(fd)
print(pid, flush=True)
sys.stdin.readline()  # "stop", or the caller is gone
try:
    os.killpg(pid, signal.SIGTERM)
except OSError:
    pass
end = time.monotonic() + spec["grace"]
while time.monotonic() < end and os.waitpid(pid, os.WNOHANG) == (0, 0):
    time.sleep(0.05)
for _ in range(200):  # every process left below the keeper: the group, and any that left it
    try:
        os.killpg(pid, signal.SIGKILL)
    except OSError:
        pass
    left = children()
    for c in left:
        try:
            os.kill(c, signal.SIGKILL)
        except OSError:
            pass
    while True:
        try:
            if os.waitpid(-1, os.WNOHANG) == (0, 0):
                break
        except ChildProcessError:
            break
    if not left and not children():
        break
    time.sleep(0.05)
for folder in spec["folders"]:
    shutil.rmtree(folder, ignore_errors=True)
try:
    print("stopped", flush=True)
except OSError:
    pass
"""


def find_browser() -> str | None:
    """Debian's ``chromium`` (or another Chromium) on PATH, or None; nothing is ever downloaded."""
    from .report import find_browser as find

    return find()


def _high_fd(fd: int) -> int:
    """``fd`` moved to a number of 10 or more, so that the keeper's dup2 to 3 and 4 cannot clobber it."""
    import fcntl

    new = fcntl.fcntl(fd, fcntl.F_DUPFD_CLOEXEC, 10)
    os.close(fd)
    return new


class Browser:
    """``with Browser(exe, on_message, extra_flags) as b``: Chromium started; ``b.send(...)``
    sends a DevTools command; ``on_message(msg)`` is called (on a reader thread) with every message
    from the browser, then with None when its pipe closes (the browser is gone). ``stop()`` (also
    on exit) ends it and everything it started, and removes its profile folder."""

    def __init__(self, exe: str, on_message, extra_flags=()):
        self.folder = Path(tempfile.mkdtemp(prefix="softpond-chromium-"))
        self.profile, self.log = self.folder / "profile", self.folder / "browser.log"
        self.on_message = on_message
        self._next_id = 0
        self._lock = threading.Lock()
        to_browser_r, to_browser_w = os.pipe()
        from_browser_r, from_browser_w = os.pipe()
        to_browser_r, from_browser_w = _high_fd(to_browser_r), _high_fd(from_browser_w)
        argv = [exe, *FLAGS, *extra_flags, f"--user-data-dir={self.profile}", "about:blank"]
        # everything the browser writes by itself (its temporary files, crash database, caches,
        # certificate store) goes into the folders too, and is removed with them. Its TMPDIR holds
        # a Unix socket, whose path may have 107 bytes at most: a short folder of its own.
        self.tmp = Path(tempfile.mkdtemp(prefix="spc-", dir="/tmp" if os.access("/tmp", os.W_OK) else self.folder))
        env = {**os.environ, "TMPDIR": str(self.tmp), **{k: str(self.folder / d) for k, d in
                                                         (("HOME", "home"), ("XDG_CONFIG_HOME", "config"),
                                                          ("XDG_CACHE_HOME", "cache"))}}
        for d in ("home", "config", "cache"):
            (self.folder / d).mkdir()
        spec = dict(argv=argv, env=env, log=str(self.log), folders=[str(self.folder), str(self.tmp)],
                    fd_in=to_browser_r, fd_out=from_browser_w, grace=GRACE)
        try:
            self.keeper = subprocess.Popen([sys.executable, "-I", "-c", KEEPER, json.dumps(spec)], stdin=subprocess.PIPE,
                                           stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
                                           start_new_session=True, pass_fds=(to_browser_r, from_browser_w))
        except BaseException:
            for folder in (self.folder, self.tmp):
                shutil.rmtree(folder, ignore_errors=True)
            os.close(to_browser_w)
            os.close(from_browser_r)
            raise
        finally:
            os.close(to_browser_r)
            os.close(from_browser_w)
        self._write = to_browser_w
        self._read = from_browser_r
        try:
            line = self.keeper.stdout.readline().strip()
            if not line.isdigit():
                raise OSError(f"{exe}: the browser could not be started ({self.log_tail() or 'no output'})")
            self.pid = int(line)
            self._reader = threading.Thread(target=self._pump, name="softpond-devtools", daemon=True)
            self._reader.start()
        except BaseException:  # Ctrl-C while it starts, too: nothing is left running
            self.stop()
            raise

    def __enter__(self) -> "Browser":
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    def _pump(self) -> None:
        buf = b""
        while True:
            try:
                chunk = os.read(self._read, 1 << 16)
            except OSError:
                chunk = b""
            if not chunk:
                self.on_message(None)
                return
            buf += chunk
            *messages, buf = buf.split(b"\0")
            for m in messages:
                try:
                    self.on_message(json.loads(m))
                except ValueError:
                    continue

    def send(self, method: str, params: dict | None = None, session: str | None = None) -> int:
        """Send a DevTools command; its id (the answer, a message with that id, comes to on_message)."""
        with self._lock:
            self._next_id += 1
            msg = {"id": self._next_id, "method": method, "params": params or {}}
            if session is not None:
                msg["sessionId"] = session
            data = json.dumps(msg).encode() + b"\0"
            try:
                while data:
                    data = data[os.write(self._write, data):]
            except OSError:  # the browser is gone; its pipe's end is reported by the reader
                pass
            return self._next_id

    def log_tail(self, n: int = 5) -> str:
        """The last lines of the browser's own output (stderr), minus its D-Bus complaints."""
        try:
            lines = self.log.read_text(errors="replace").splitlines()
        except OSError:
            return ""
        return " | ".join([ln for ln in lines if "dbus" not in ln.lower()][-n:])

    def stop(self) -> None:
        """End the browser and every process below it (the keeper's work), remove its profile
        and log. The log's last lines are read before, by whoever needs them (``log_tail``)."""
        keeper = getattr(self, "keeper", None)
        if keeper is not None and keeper.poll() is None:
            try:
                keeper.stdin.write("stop\n")
                keeper.stdin.flush()
            except OSError:
                pass
            try:
                keeper.wait(timeout=GRACE + 15)
            except subprocess.TimeoutExpired:  # never seen; the keeper is then killed, and the group with it
                keeper.kill()
                keeper.wait()
                if getattr(self, "pid", None):
                    try:
                        os.killpg(self.pid, 9)
                    except OSError:
                        pass
        for stream in (keeper.stdin, keeper.stdout) if keeper is not None else ():
            try:
                stream.close()
            except OSError:
                pass
        for fd in ("_write", "_read"):
            if getattr(self, fd, None) is not None:
                try:
                    os.close(getattr(self, fd))
                except OSError:
                    pass
                setattr(self, fd, None)
        if getattr(self, "_reader", None) is not None:
            self._reader.join(timeout=5)
        for folder in (self.folder, getattr(self, "tmp", None)):
            if folder is not None:
                shutil.rmtree(folder, ignore_errors=True)
