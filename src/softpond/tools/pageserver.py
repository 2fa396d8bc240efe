"""The local HTTP server of ``softpond port webgl``: a page's files, the kit, and the stages it posts back.

It listens on 127.0.0.1 on a port the OS picks, for one run, and serves GET/HEAD only from its
roots (``/kit/``, ``/page/``, ``/softpond/``: the kit, the page's folder, the shipped
``ports/webgl`` folder with the contract module ``kit.js``). A path is refused (404) unless it
resolves, symbolic links followed, to a file inside its root: ``..`` segments (also
percent-encoded), a backslash, a NUL, an absolute path given as a segment, a link that leads out.

The page hands its stages back by POST under ``/result/TOKEN/`` (``kit.js`` documents the
contract; TOKEN is random per run, so no other local process can post into a run):
``stage/NAME?dtype=uint8|float32&shape=H,W[,C]`` with the raw little-endian values, ``done``
with a JSON object, ``error`` with ``{"message", "kind", "detail"}``. Each becomes an event on
the server's queue, which ``webport`` reads; a malformed stage is answered 400 and also queued
as the page's error, so a page that ignores the answer still fails.
"""

from __future__ import annotations

import json
import queue
import secrets
import shutil
import threading
from dataclasses import dataclass
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from urllib.parse import parse_qs, unquote, urlsplit

import numpy as np

from ..outputs import inside
from ..stages import BY_NAME

MAX_BODY = 256 * 1024 * 1024  # one stage: 4096 x 4096 x 4 float32 is 256 MiB
DTYPES = {"uint8": np.dtype(np.uint8), "float32": np.dtype("<f4")}
TYPES = {".html": "text/html; charset=utf-8", ".js": "text/javascript; charset=utf-8", ".mjs": "text/javascript; charset=utf-8",
         ".json": "application/json", ".css": "text/css", ".png": "image/png", ".md": "text/plain; charset=utf-8",
         ".glsl": "text/plain; charset=utf-8", ".vert": "text/plain; charset=utf-8", ".frag": "text/plain; charset=utf-8",
         ".wasm": "application/wasm"}


@dataclass
class Event:
    """What the page did: ``stage`` (name, array), ``done`` (info), ``error`` (message, kind, detail)."""
    kind: str
    name: str = ""
    array: np.ndarray | None = None
    info: dict | None = None
    message: str = ""
    error_kind: str = "error"
    detail: str = ""


def confined(root: Path, rel: str) -> Path | None:
    """The file that URL path ``rel`` names under ``root``, or None when it is not a file inside
    ``root`` once percent-decoded and resolved (links followed)."""
    parts = unquote(rel, errors="strict").split("/")
    if any(p in ("..", ".") or "\\" in p or "\0" in p for p in parts):
        return None
    parts = [p for p in parts if p]
    if not parts:
        return None
    try:
        path = root.joinpath(*parts).resolve(strict=True)
    except (OSError, RuntimeError, ValueError):  # missing, a link loop, an odd name
        return None
    return path if inside(path, root) and path.is_file() else None


def parse_stage(name: str, query: str, body: bytes) -> np.ndarray:
    """A posted stage as an array, or ValueError naming what is wrong."""
    if name not in BY_NAME:
        raise ValueError(f"stage {name!r}: not one of softpond's stages ({', '.join(BY_NAME)})")
    q = parse_qs(query)
    dtype = (q.get("dtype") or [""])[0]
    if dtype not in DTYPES:
        raise ValueError(f"stage {name}: dtype {dtype!r} is not one of {', '.join(DTYPES)}")
    try:
        shape = tuple(int(v) for v in (q.get("shape") or [""])[0].split(","))
    except ValueError:
        raise ValueError(f"stage {name}: shape {(q.get('shape') or [''])[0]!r} is not H,W or H,W,C") from None
    if not (len(shape) in (2, 3) and all(v >= 1 for v in shape) and (len(shape) == 2 or shape[2] <= 4)):
        raise ValueError(f"stage {name}: shape {shape} is not H,W or H,W,C with C in 1..4")
    want = int(np.prod(shape)) * DTYPES[dtype].itemsize
    if len(body) != want:
        raise ValueError(f"stage {name}: {len(body)} bytes, its shape {shape} of {dtype} is {want}")
    return np.frombuffer(body, DTYPES[dtype]).reshape(shape).copy()


class PageServer:
    """``with PageServer({"kit": dir, "page": dir, "softpond": dir}) as s``: serving at ``s.url``,
    events on ``s.events``, posts under ``s.result_path``. Stopped (its socket closed) on exit."""

    def __init__(self, roots: dict[str, Path]):
        self.roots = {k: Path(v).resolve() for k, v in roots.items()}
        self.token = secrets.token_hex(16)
        self.result_path = f"/result/{self.token}/"
        self.events: queue.Queue[Event] = queue.Queue()
        self.httpd = ThreadingHTTPServer(("127.0.0.1", 0), _handler(self))
        self.httpd.daemon_threads = True
        self.url = f"http://127.0.0.1:{self.httpd.server_address[1]}"
        self.thread = threading.Thread(target=self.httpd.serve_forever, name="softpond-pageserver", daemon=True)

    def __enter__(self) -> "PageServer":
        self.thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self.httpd.shutdown()
        self.httpd.server_close()
        self.thread.join(timeout=5)

    def file_for(self, url_path: str) -> Path | None:
        """The file a GET of ``url_path`` serves, or None (404)."""
        head, _, rest = url_path.lstrip("/").partition("/")
        root = self.roots.get(head)
        return confined(root, rest) if root is not None else None


def _handler(server: PageServer):
    class Handler(BaseHTTPRequestHandler):
        server_version = "softpond-port-webgl"

        def log_message(self, fmt, *args):  # the page's console and failures are reported instead
            pass

        def _answer(self, code: int, text: str = "") -> None:
            data = text.encode()
            self.send_response(code)
            self.send_header("Content-Type", "text/plain; charset=utf-8")
            self.send_header("Content-Length", str(len(data)))
            self.end_headers()
            if self.command != "HEAD":
                self.wfile.write(data)

        def do_GET(self):
            try:
                path = server.file_for(urlsplit(self.path).path)
            except UnicodeDecodeError:
                path = None
            if path is None:
                self._answer(404, "not found")
                return
            self.send_response(200)
            self.send_header("Content-Type", TYPES.get(path.suffix, "application/octet-stream"))
            self.send_header("Content-Length", str(path.stat().st_size))
            self.send_header("Cache-Control", "no-store")
            self.end_headers()
            if self.command != "HEAD":
                with path.open("rb") as f:
                    shutil.copyfileobj(f, self.wfile)

        do_HEAD = do_GET

        def do_POST(self):
            url = urlsplit(self.path)
            if not url.path.startswith(server.result_path):
                self._answer(403, "not this run's result path")
                return
            what = url.path[len(server.result_path):]
            try:
                n = int(self.headers.get("Content-Length", ""))
            except ValueError:
                self._answer(411, "Content-Length required")
                return
            if not 0 <= n <= MAX_BODY:
                self._fail(413, f"a body of {n} bytes: at most {MAX_BODY} a request")
                return
            body = self.rfile.read(n)
            if what.startswith("stage/"):
                name = unquote(what[len("stage/"):])
                try:
                    array = parse_stage(name, url.query, body)
                except ValueError as e:
                    self._fail(400, str(e))
                    return
                server.events.put(Event("stage", name=name, array=array))
            elif what in ("done", "error"):
                try:
                    data = json.loads(body or b"{}")
                    if not isinstance(data, dict):
                        raise ValueError("not a JSON object")
                except ValueError as e:
                    self._fail(400, f"{what}: its body is not a JSON object ({e})")
                    return
                if what == "done":
                    server.events.put(Event("done", info=data))
                else:
                    server.events.put(Event("error", message=str(data.get("message", "(no message)")),
                                            error_kind=str(data.get("kind", "error")), detail=str(data.get("detail", ""))))
            else:
                self._answer(404, f"{what!r}: post stage/NAME, done or error")
                return
            self._answer(204)

        def _fail(self, code: int, message: str) -> None:
            server.events.put(Event("error", message=message))
            self._answer(code, message)

    return Handler

