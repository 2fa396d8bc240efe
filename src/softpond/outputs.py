"""Output paths and atomic writes: files that never clobber, sets that switch at once.

docs/reproducibility.md ("Outputs: validated first, written atomically") states the guarantees;
tests/test_outputs.py kills real processes with SIGKILL at every step to check them.

- **Validation before any work** (``file_target``, ``set_target``): an empty path, a missing
  parent folder or one that is not a folder or not writable, and a target that exists but is not
  what is written (a folder, FIFO, character or block device, socket for a file; anything but a
  folder for a set) end with a one-line error naming the flag. Symbolic links are followed: the
  link stays and its target is replaced, under the same rules (a link to ``/dev/null`` is a
  character device, refused; a loop is refused).
- **A file** (``write_file``) is written to ``.NAME.PID-XXXX.tmp`` beside it, fsynced and renamed
  over the target (``os.replace``), then the folder is fsynced: readers see the old file or the
  new one.
- **A set** (``AtomicSet``: a stage folder, the golden folder, a port kit) is built whole in a
  sibling folder ``.NAME.PID-XXXX.tmp``, every file and folder fsynced, then switched with the
  target in one step: ``renameat2(RENAME_EXCHANGE)`` (Linux), or a plain rename when there was
  no target. The old set ends up in the sibling and is removed. Where the exchange is not
  supported, the old folder is renamed aside (``.NAME.PID-XXXX.old.tmp``) and the new one in;
  a kill between the two renames leaves no target, and the next run renames the old one back.
- **Debris** (the temporaries of a killed run: their PID is not alive) is removed by the
  validation of the next run, before it does any work (and before its first fault step).

``SOFTPOND_FAULT_AT=N`` makes the process SIGKILL itself at its N-th step (0-based) of writing
(every temporary created, file written, rename, removal); ``SOFTPOND_FAULT_TRACE=1`` prints each
step to stderr. Tests only: nothing else reads them.
"""

from __future__ import annotations

import ctypes
import errno
import os
import shutil
import signal
import stat
import sys
import tempfile
from pathlib import Path

FAULT_ENV = "SOFTPOND_FAULT_AT"
TRACE_ENV = "SOFTPOND_FAULT_TRACE"
NO_EXCHANGE_ENV = "SOFTPOND_NO_EXCHANGE"  # tests: take the rename-aside path of AtomicSet

_step = 0


class OutputError(ValueError):
    """An output path that cannot be written: one line naming the flag (the CLI exits 2)."""


def fault_point(what: str) -> None:
    """One step of writing. With ``SOFTPOND_FAULT_AT=N`` the N-th (from 0) sends SIGKILL to this
    process: a real kill at a known instant, for the fault tests."""
    global _step
    if os.environ.get(TRACE_ENV):
        print(f"softpond-fault: step {_step}: {what}", file=sys.stderr, flush=True)
    at = os.environ.get(FAULT_ENV)
    if at is not None and at.strip() == str(_step):
        os.kill(os.getpid(), signal.SIGKILL)
    _step += 1


# -- temporaries and debris ---------------------------------------------------------------------

def _tmp_prefix(name: str) -> str:
    return f".{name}.{os.getpid()}-"


def _debris_pid(entry: str, name: str) -> int | None | bool:
    """For a temporary of ``name``: its writer's PID (None for the PID-less names of softpond
    before 0.x, always stale); False when ``entry`` is not a temporary of ``name``."""
    head = f".{name}."
    if not (entry.startswith(head) and entry.endswith(".tmp")):
        return False
    mid = entry[len(head):-len(".tmp")]
    if mid.endswith(".old"):
        mid = mid[:-len(".old")]
    pid, dash, rand = mid.partition("-")
    if dash and pid.isdigit() and rand and "." not in rand:
        return int(pid)
    if not dash and len(mid) == 8 and "." not in mid:  # tempfile's 8 characters, no PID
        return None
    return False


def _temporary_of(entry: str) -> str | None:
    """The target name a temporary (``write_file``'s, ``AtomicSet``'s) is of; None for other names."""
    if not (entry.startswith(".") and entry.endswith(".tmp")):
        return None
    core = entry[1:-len(".tmp")]
    if core.endswith(".old"):
        core = core[:-len(".old")]
    name, dot, _ = core.rpartition(".")
    return name if dot and name and _debris_pid(entry, name) is not False else None


def is_temporary(entry: str) -> bool:
    """Whether a file name is one of ``write_file``'s temporaries (of any target)."""
    return _temporary_of(entry) is not None


def _alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _remove(path: Path, step: bool = True) -> None:
    if step:
        fault_point(f"remove {path.name}")
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path, ignore_errors=True)
    else:
        try:
            path.unlink()
        except FileNotFoundError:
            pass


def remove_debris(target: Path) -> list[Path]:
    """Remove what killed runs left beside ``target`` (temporaries whose PID is dead); when the
    target is missing and a killed rename-aside left the old set, rename it back first.
    Returns what was removed."""
    target = Path(target)
    parent, name = target.parent, target.name
    try:
        entries = os.listdir(parent)
    except OSError:
        return []
    stale = []
    for e in sorted(entries):
        pid = _debris_pid(e, name)
        if pid is False or (pid is not None and _alive(pid)):
            continue
        stale.append(parent / e)
    if not os.path.lexists(target):
        olds = [p for p in stale if p.name.endswith(".old.tmp") and p.is_dir()]
        if olds:
            newest = max(olds, key=lambda p: p.stat().st_mtime_ns)
            os.rename(newest, target)
            _fsync_dir(parent)
            stale.remove(newest)
    for p in stale:  # not steps of fault_point: they come before the run's own steps
        _remove(p, step=False)
    if stale:
        _fsync_dir(parent)
    return stale


def remove_debris_in(folder) -> list[Path]:
    """``remove_debris`` for every target in ``folder`` that killed runs left temporaries of (a
    folder of many files written one by one: port-check's reports and logs)."""
    try:
        entries = os.listdir(folder)
    except OSError:
        return []
    names = {n for n in map(_temporary_of, entries) if n is not None}
    return [p for n in sorted(names) for p in remove_debris(Path(folder) / n)]


# -- validation ---------------------------------------------------------------------------------

_KINDS = ((stat.S_ISREG, "a regular file"), (stat.S_ISDIR, "a folder"), (stat.S_ISFIFO, "a FIFO"), (stat.S_ISCHR, "a character device"),
          (stat.S_ISBLK, "a block device"), (stat.S_ISSOCK, "a socket"))


def _kind(mode: int) -> str:
    for test, what in _KINDS:
        if test(mode):
            return what
    return "neither a file nor a folder"


def _resolve(text: str, flag: str) -> tuple[Path, str]:
    """The path a write lands on (symbolic links followed) and how to name it in errors."""
    if not isinstance(text, (str, os.PathLike)) or os.fspath(text) == "":
        raise OutputError(f"{flag}: empty path")
    text = os.fspath(text)
    if "\0" in text:
        raise OutputError(f"{flag}: the path contains a NUL character")
    real = Path(os.path.realpath(text))
    shown = text if os.path.abspath(text) == str(real) else f"{text} (-> {real})"
    if os.path.islink(real):
        raise OutputError(f"{flag}: {text}: a loop of symbolic links")
    return real, shown


def _check_parent(real: Path, shown: str, flag: str) -> None:
    parent = real.parent
    if parent == real:
        raise OutputError(f"{flag}: {shown}: the root folder cannot be replaced")
    try:
        st = os.stat(parent)
    except FileNotFoundError:
        raise OutputError(f"{flag}: {shown}: folder {parent} does not exist") from None
    except OSError as e:
        raise OutputError(f"{flag}: {shown}: folder {parent} cannot be read ({e.strerror})") from None
    if not stat.S_ISDIR(st.st_mode):
        raise OutputError(f"{flag}: {shown}: {parent} is not a folder")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise OutputError(f"{flag}: {shown}: folder {parent} is not writable")


def file_target(path, flag: str) -> Path:
    """Validate an output file before any work; the path to write (links followed).

    Refused with a one-line ``OutputError`` naming ``flag``: an empty path, a path ending in a
    separator, a missing or unwritable parent folder, a target that exists and is not a regular
    file (folder, FIFO, device, socket; also through a symbolic link). Removes the debris of
    killed writes of the same file."""
    if isinstance(path, str) and path.endswith(("/", os.sep)):
        raise OutputError(f"{flag}: {path} names a folder, expected a file")
    real, shown = _resolve(path, flag)
    try:
        st = os.stat(real)
    except (FileNotFoundError, NotADirectoryError):
        st = None  # (a parent that is not a folder: _check_parent says so)
    if st is not None and not stat.S_ISREG(st.st_mode):
        raise OutputError(f"{flag}: {shown} exists and is {_kind(st.st_mode)}, not a regular file; "
                          "refusing to replace it")
    _check_parent(real, shown, flag)
    remove_debris(real)
    return real


def set_target(path, flag: str, recognise=None, what: str = "set") -> Path:
    """Validate an output folder written as a set (``AtomicSet``) before any work; its path
    (links followed). ``recognise(folder) -> bool`` says whether an existing non-empty folder
    is one this command wrote (it is replaced as a whole, so nothing else may be in it).

    Also refused: a target that is not a folder, the root, a folder holding the current folder,
    a missing or unwritable parent. Removes the debris of killed runs (and rolls back a killed
    rename-aside)."""
    real, shown = _resolve(path, flag)
    _check_parent(real, shown, flag)
    remove_debris(real)
    try:
        st = os.stat(real)
    except FileNotFoundError:
        return real
    if not stat.S_ISDIR(st.st_mode):
        raise OutputError(f"{flag}: {shown} exists and is {_kind(st.st_mode)}, not a folder; refusing to replace it")
    cwd = Path(os.getcwd()).resolve()
    if cwd == real or real in cwd.parents:
        raise OutputError(f"{flag}: {shown} holds the current folder; it is replaced as a whole")
    if any(os.scandir(real)) and not (recognise is not None and recognise(real)):
        raise OutputError(f"{flag}: {shown} is not empty and not a {what} folder; refusing to replace it")
    return real


def inside(path: Path, folder: Path) -> bool:
    """Whether ``path`` (resolved) lies in ``folder`` (resolved)."""
    return Path(folder) in Path(path).parents


# -- writing ------------------------------------------------------------------------------------

def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _write_fd(fd: int, data: bytes) -> None:
    view = memoryview(data)
    while view:
        n = os.write(fd, view)
        view = view[n:]
    os.fsync(fd)


def _name_file(e: BaseException, path: Path) -> None:
    """Let an OSError of a write (ENOSPC, EIO: ``os.write`` names no file) name the file it was
    writing, so that the one-line error says which."""
    if isinstance(e, OSError) and e.filename is None:
        e.filename = str(path)


def write_file(path, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically and durably: a temporary beside it, fsync, rename
    over the target, fsync of the folder. Creates missing parent folders (callers that must not
    do so validate with ``file_target`` first); refuses to replace anything but a regular file."""
    path = Path(path)
    real = Path(os.path.realpath(path))
    if os.path.lexists(real) and not stat.S_ISREG(os.stat(real).st_mode):
        raise OutputError(f"{path}: exists and is {_kind(os.stat(real).st_mode)}, not a regular file; "
                          "refusing to replace it")
    real.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=_tmp_prefix(real.name), suffix=".tmp", dir=real.parent)
    try:
        fault_point(f"write {real.name}")
        try:
            _write_fd(fd, data)
        finally:
            os.close(fd)
        os.chmod(tmp, 0o666 & ~_umask())  # mkstemp makes 0600; give the file the usual mode
        fault_point(f"rename {real.name}")
        os.replace(tmp, real)
    except BaseException as e:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        _name_file(e, real)
        raise
    _fsync_dir(real.parent)


_RENAME_EXCHANGE = 2
_AT_FDCWD = -100


def _exchange(a: Path, b: Path) -> bool:
    """Swap two paths in one step (Linux renameat2 RENAME_EXCHANGE); False if not supported."""
    if os.environ.get(NO_EXCHANGE_ENV) or not sys.platform.startswith("linux"):
        return False
    try:
        fn = ctypes.CDLL(None, use_errno=True).renameat2
    except (OSError, AttributeError):
        return False
    fn.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p, ctypes.c_uint]
    if fn(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE) == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.ENOSYS, errno.EINVAL, errno.EOPNOTSUPP, errno.ENOTSUP):
        return False
    raise OSError(err, os.strerror(err), str(b))


class AtomicSet:
    """A folder written as a whole: ``with AtomicSet(target) as s: s.write(rel, data)``.

    Files go into a sibling temporary folder; when the block ends without an exception, it is
    fsynced and switched with ``target`` in one step (see the module docstring), and the old
    set is removed. On an exception the temporary folder is removed and ``target`` is as it
    was. ``target`` should come from ``set_target`` (validated, links followed)."""

    def __init__(self, target, mode: int | None = None):
        self.target = Path(target)
        self.mode = mode
        self.tmp: Path | None = None
        self.done = False
        self._dirs: set[Path] = set()

    def __enter__(self) -> "AtomicSet":
        parent = self.target.parent
        self.tmp = Path(tempfile.mkdtemp(prefix=_tmp_prefix(self.target.name), suffix=".tmp", dir=parent))
        fault_point(f"begin {self.target.name}")
        mode = self.mode
        if mode is None:
            try:
                mode = stat.S_IMODE(os.stat(self.target).st_mode)
            except FileNotFoundError:
                mode = 0o777 & ~_umask()
        os.chmod(self.tmp, mode)  # mkdtemp makes 0700
        self._dirs = {self.tmp}
        return self

    def _dest(self, rel) -> Path:
        rel = Path(rel)
        if rel.is_absolute() or ".." in rel.parts or not rel.parts:
            raise ValueError(f"{rel}: not a path inside the set")
        dest = self.tmp / rel
        if dest.parent not in self._dirs:
            dest.parent.mkdir(parents=True, exist_ok=True)
            d = dest.parent
            while d != self.tmp:
                self._dirs.add(d)
                d = d.parent
        return dest

    def _mkdir(self, rel) -> None:
        d = self._dest(rel)
        d.mkdir(exist_ok=True)
        self._dirs.add(d)

    def write(self, rel, data: bytes) -> None:
        """Write one file of the new set (fsynced)."""
        dest = self._dest(rel)
        fault_point(f"write {rel}")
        try:
            fd = os.open(dest, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o666)
            try:
                _write_fd(fd, data)
            finally:
                os.close(fd)
        except OSError as e:
            _name_file(e, self.target / rel)
            raise

    def keep_tree(self, src, skip=()) -> None:
        """Carry everything of the folder ``src`` over (``keep``), except the top-level names in
        ``skip`` and temporaries."""
        src = Path(src)
        for root, dirs, files in os.walk(src):
            rel_root = Path(root).relative_to(src)
            if rel_root == Path("."):
                dirs[:] = [d for d in dirs if d not in skip and not is_temporary(d)]
                files = [f for f in files if f not in skip and not is_temporary(f)]
            for f in files:
                p = Path(root) / f
                if p.is_symlink():
                    dest = self._dest(rel_root / f)
                    os.symlink(os.readlink(p), dest)
                else:
                    self.keep(rel_root / f, p)
            for d in dirs:
                if (Path(root) / d).is_symlink():
                    os.symlink(os.readlink(Path(root) / d), self._dest(rel_root / d))
                else:
                    self._mkdir(rel_root / d)  # the folder itself, even when empty

    def keep(self, rel, src) -> None:
        """Carry a file of the old set over unchanged: a hard link (same bytes, same mtime), a copy
        where links are not possible."""
        dest = self._dest(rel)
        fault_point(f"keep {rel}")
        try:
            os.link(src, dest)
        except OSError:
            shutil.copy2(src, dest)
            fd = os.open(dest, os.O_RDONLY)
            try:
                os.fsync(fd)
            finally:
                os.close(fd)

    def commit(self) -> None:
        """Switch the new set in (once; the end of the ``with`` block does it otherwise)."""
        if self.done:
            return
        self.done = True
        for d in sorted(self._dirs, key=lambda p: len(p.parts), reverse=True):
            _fsync_dir(d)
        parent = self.target.parent
        fault_point(f"switch {self.target.name}")
        if not os.path.lexists(self.target):
            os.rename(self.tmp, self.target)
            _fsync_dir(parent)
            return
        if not _exchange(self.tmp, self.target):
            old = Path(str(self.tmp)[:-len(".tmp")] + ".old.tmp")
            os.rename(self.target, old)
            fault_point(f"rename in {self.target.name}")
            os.rename(self.tmp, self.target)
            self.tmp = old
        _fsync_dir(parent)
        _remove(self.tmp)  # the old set
        _fsync_dir(parent)

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.commit()
        elif not self.done:
            shutil.rmtree(self.tmp, ignore_errors=True)
