"""``softpond port webgl KIT OUT``: run a WebGL page on a port kit in headless Chromium, and write
the stages it hands back as the other ports write theirs.

    softpond port webgl KIT OUT [--page PATH] [--param NAME=VALUE ...] [--timeout S]
        [--angle swiftshader|default|NAME] [--renderer TEXT] [--browser PATH]

The page is the shipped reference port (``ports/webgl``: ``index.html``, JavaScript modules and
GLSL ES 3.00) or, with ``--page``, the user's own (a folder with ``index.html``, or an HTML
file). The harness serves the kit, the page's folder and the shipped port folder on 127.0.0.1
(``pageserver``: nothing outside those three), opens the page in Debian's Chromium
(``chromium``: headless, WebGL 2 on SwiftShader unless ``--angle`` says otherwise) as
``PAGE?kit=/kit/&result=/result/TOKEN/`` plus every ``--param``, and waits for the stages the
page POSTs and its ``done`` (the contract: ``ports/webgl/kit.js``, docs/porting.md "The WebGL
port"). Then it writes ``OUT/stages/<stage>.npy`` and ``.png`` and ``OUT/port.json``, each file
atomically, nothing before ``done``.

Exit codes: 0 done; 1 the page failed: it reported an error, threw an uncaught exception, its
renderer crashed, the browser exited, it sent a malformed stage, sent ``done`` with no stage, or
no ``done`` came within ``--timeout``; 2 bad input (KIT, OUT, ``--page``, an option) or a kit the
page refuses (kind ``refused``); 3 no Chromium, no WebGL 2 as the page needs it (kind
``no-context``) or not the ``--renderer`` asked for; 130 and 143 on SIGINT and SIGTERM. The
browser and every process it started are stopped, its profile folder removed and the server
closed in every outcome, SIGKILL of this process included (``chromium.Browser``'s keeper).
"""

from __future__ import annotations

import argparse
import json
import queue
import re
import signal
import sys
import threading
import time
from pathlib import Path
from urllib.parse import urlencode

import numpy as np

from .pageserver import Event, PageServer

EXIT = {"error": 1, "refused": 2, "no-context": 3}
PARAM_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*$")
RESERVED = ("kit", "result")  # the harness's own parameters


class Failed(Exception):
    """The run ends with exit ``code`` and this one-line message (``detail``: lines printed before it)."""

    def __init__(self, code: int, message: str, detail: str = ""):
        super().__init__(message)
        self.code, self.detail = code, detail


class Interrupted(BaseException):
    """SIGTERM or SIGHUP: unwinds like KeyboardInterrupt, so every ``finally`` and ``with`` runs."""

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = signum


def say(msg: str) -> None:
    from ..cliargs import one_line

    print(f"softpond port webgl: {one_line(msg)}", file=sys.stderr, flush=True)


def port_dir() -> Path:
    from .. import resources

    return resources.port_script("webgl").parent


# --------------------------------------------------------------------------- inputs


def parse_args(argv):
    ap = argparse.ArgumentParser(prog="softpond port webgl", description=__doc__.split("\n\n")[0].replace("``", ""),
                                 epilog="The page contract: ports/webgl/kit.js; docs/porting.md, 'The WebGL port'.")
    ap.add_argument("kit", metavar="KIT", help="a port kit folder (softpond export CASE KIT)")
    ap.add_argument("out", metavar="OUT", help="where stages/<stage>.npy|.png and port.json go")
    ap.add_argument("--page", metavar="PATH", help="run this page instead of ports/webgl: a folder with index.html, "
                                                   "or an HTML file (its folder is served)")
    ap.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                    help="added to the page's address (ports/webgl: clip=auto|distance|discard, float_targets=auto|off, "
                         "water=auto|interpolated)")
    ap.add_argument("--timeout", type=float, default=120.0, metavar="S",
                    help="seconds from the browser's start to the page's done (default 120)")
    ap.add_argument("--angle", default="swiftshader", metavar="NAME",
                    help="Chromium's ANGLE backend: swiftshader (default, on the CPU), another (--use-angle=NAME), "
                         "or default (Chromium's own choice: a GPU where there is one)")
    ap.add_argument("--renderer", metavar="TEXT", help="refuse (exit 3) a run whose renderer (the page's done) lacks TEXT")
    ap.add_argument("--browser", metavar="PATH", help="the Chromium to run (default: chromium on PATH)")
    return ap.parse_args(argv)


def check_inputs(args) -> tuple[Path, Path, Path, str, dict]:
    """KIT, OUT, the page's folder and file, the parameters; ValueError naming the argument."""
    kit = Path(args.kit)
    manifest = kit / "manifest.json"
    if not manifest.is_file():
        raise ValueError(f"KIT: {manifest} not found (make a kit with `softpond export CASE DIR`)")
    try:
        m = json.loads(manifest.read_text())
    except (OSError, UnicodeDecodeError, ValueError) as e:
        raise ValueError(f"KIT: {manifest}: not readable JSON ({e})") from None
    if not isinstance(m, dict) or m.get("format") != "softpond-port-kit" or m.get("version") != 1:
        raise ValueError(f"KIT: {manifest}: not a version-1 softpond port kit (format/version)")
    out = Path(args.out)
    if out.exists() and not out.is_dir():
        raise ValueError(f"OUT: {out} exists and is not a folder")
    if args.page is None:
        page_root, entry = port_dir(), "index.html"
    else:
        page = Path(args.page)
        if page.is_dir():
            page_root, entry = page, "index.html"
            if not (page / entry).is_file():
                raise ValueError(f"--page: {page} has no index.html (name the HTML file instead)")
        elif page.is_file():
            page_root, entry = page.parent, page.name
        else:
            raise ValueError(f"--page: {page} is not a file or folder")
    params = {}
    for p in args.param:
        name, eq, value = p.partition("=")
        if not eq or not PARAM_RE.match(name) or name in RESERVED:
            raise ValueError(f"--param: {p!r} is not NAME=VALUE with a NAME of letters, digits and _ "
                             f"(not {' or '.join(RESERVED)})")
        params[name] = value
    if not args.timeout > 0:
        raise ValueError(f"--timeout: expected seconds > 0, got {args.timeout:g}")
    return kit, out, page_root, entry, params


def browser_flags(angle: str) -> list[str]:
    if angle == "default":
        return []
    if not PARAM_RE.match(angle):
        raise ValueError(f"--angle: {angle!r} is not a backend name (swiftshader, vulkan, gl, default ...)")
    return [f"--use-angle={angle}"] + (["--enable-unsafe-swiftshader"] if angle == "swiftshader" else [])


# --------------------------------------------------------------------------- the run


class Session:
    """One page in the browser, driven over the DevTools protocol, and what it sends back."""

    def __init__(self, browser, server: PageServer, deadline: float, timeout: float):
        self.browser, self.events, self.deadline, self.timeout = browser, server.events, deadline, timeout
        self.stages: dict[str, np.ndarray] = {}
        self.done: dict | None = None
        self.session: str | None = None
        self._answers: dict[int, dict] = {}

    def _next(self) -> Event:
        left = self.deadline - time.monotonic()
        if left <= 0:
            got = ", ".join(self.stages) or "none"
            raise Failed(1, f"the page sent no 'done' within --timeout {self.timeout:g} s (stages received: {got})")
        try:
            return self.events.get(timeout=min(left, 0.5))
        except queue.Empty:  # look at the clock again
            return Event("tick")

    def _handle(self, ev: Event) -> None:
        if ev.kind == "stage":
            if ev.name in self.stages:
                raise Failed(1, f"the page sent stage {ev.name} twice")
            self.stages[ev.name] = ev.array
        elif ev.kind == "done":
            self.done = ev.info
        elif ev.kind == "error":
            raise Failed(EXIT.get(ev.error_kind, 1), f"the page failed: {ev.message.strip()}", ev.detail)
        elif ev.kind == "browser-exit":
            raise Failed(1, f"the browser exited before the page was done ({self.browser.log_tail() or 'no output'})")
        elif ev.kind == "cdp":
            self._devtools(ev.info)

    def _devtools(self, msg: dict) -> None:
        if "id" in msg:
            self._answers[msg["id"]] = msg
            return
        method, params = msg.get("method", ""), msg.get("params", {})
        if method == "Runtime.exceptionThrown":
            d = params.get("exceptionDetails", {})
            text = (d.get("exception") or {}).get("description") or d.get("text") or "an exception"
            where = f" ({d.get('url', '?')}:{d.get('lineNumber', -1) + 1})" if d.get("url") else ""
            first, _, rest = text.partition("\n")
            raise Failed(1, f"the page threw: {first}{where}", rest)
        if method == "Runtime.consoleAPICalled":
            args = " ".join(str(a.get("value", a.get("description", a.get("type", "")))) for a in params.get("args", []))
            say(f"page console.{params.get('type', 'log')}: {args[:2000]}")
        elif method == "Log.entryAdded":
            e = params.get("entry", {})
            if e.get("url", "").endswith("/favicon.ico"):  # the browser asks for one by itself
                return
            say(f"page {e.get('source', 'log')} {e.get('level', '')}: {e.get('text', '')} {e.get('url', '')}".rstrip())
        elif method == "Page.javascriptDialogOpening":  # alert() would hold the page: answered and shown
            say(f"page dialog ({params.get('type')}): {params.get('message', '')}")
            self.browser.send("Page.handleJavaScriptDialog", {"accept": True}, self.session)
        elif method in ("Inspector.targetCrashed", "Target.targetCrashed"):
            raise Failed(1, "the page's renderer process crashed")
        elif method == "Target.detachedFromTarget" and params.get("sessionId") == self.session:
            raise Failed(1, "the page was closed before it was done")

    def call(self, method: str, params: dict | None = None, session: str | None = None) -> dict:
        """A DevTools command's result; the page's events are handled while it is waited for."""
        i = self.browser.send(method, params, session)
        while i not in self._answers:
            self._handle(self._next())
        msg = self._answers.pop(i)
        if "error" in msg:
            raise Failed(1, f"DevTools {method}: {msg['error'].get('message', msg['error'])}")
        return msg.get("result", {})

    def wait_done(self) -> None:
        while self.done is None:
            self._handle(self._next())


def run_page(exe: str, args, kit: Path, page_root: Path, entry: str, params: dict) -> tuple[dict, dict]:
    """Serve, start the browser, open the page, collect its stages: (stages, port.json info)."""
    from . import chromium

    t0 = time.monotonic()
    roots = {"kit": kit, "page": page_root, "softpond": port_dir()}
    with PageServer(roots) as server:
        def on_message(msg):
            server.events.put(Event("cdp", info=msg) if msg is not None else Event("browser-exit"))

        try:
            browser = chromium.Browser(exe, on_message, browser_flags(args.angle))
        except OSError as e:
            raise Failed(3, str(e)) from None
        with browser:
            s = Session(browser, server, t0 + args.timeout, args.timeout)
            version = s.call("Browser.getVersion").get("product", "?")
            target = s.call("Target.createTarget", {"url": "about:blank"})["targetId"]
            s.session = s.call("Target.attachToTarget", {"targetId": target, "flatten": True})["sessionId"]
            for method in ("Runtime.enable", "Log.enable", "Page.enable", "Inspector.enable"):
                s.call(method, session=s.session)
            query = urlencode({"kit": "/kit/", "result": server.result_path, **params})
            url = f"{server.url}/page/{entry}?{query}"
            nav = s.call("Page.navigate", {"url": url}, session=s.session)
            if nav.get("errorText"):
                raise Failed(1, f"the page did not load: {nav['errorText']} ({url})")
            s.wait_done()
    if not s.stages:
        raise Failed(1, "the page sent 'done' but no stage")
    info = {**s.done, "harness": "softpond port webgl", "browser": version, "angle": args.angle,
            "page": str((page_root / entry).resolve()), "params": params, "stages": sorted(s.stages),
            "seconds": round(time.monotonic() - t0, 3)}
    return s.stages, info


def write_outputs(out: Path, stages: dict, info: dict) -> None:
    """OUT/stages/<stage>.npy and .png, then OUT/port.json: each file written atomically."""
    from ..image import atomic_write_bytes, npy_bytes, png_bytes, stage_preview

    for name, a in stages.items():
        atomic_write_bytes(out / "stages" / f"{name}.npy", npy_bytes(a))
        rgb = a if a.dtype == np.uint8 and a.ndim == 3 and a.shape[2] == 3 else \
            stage_preview(name, a.astype(np.float32) / (255.0 if a.dtype == np.uint8 else 1.0))
        atomic_write_bytes(out / "stages" / f"{name}.png", png_bytes(rgb))
    atomic_write_bytes(out / "port.json", (json.dumps(info, indent=1) + "\n").encode())


class _Signals:
    """SIGTERM and SIGHUP raise Interrupted in the main thread while the run lasts (SIGINT raises
    KeyboardInterrupt already), so that the browser and the server are stopped on the way out."""

    def __enter__(self):
        self.old = {}
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGTERM, signal.SIGHUP):
                self.old[sig] = signal.signal(sig, self._raise)
        return self

    @staticmethod
    def _raise(signum, frame):
        raise Interrupted(signum)

    def __exit__(self, *exc):
        for sig, handler in self.old.items():
            signal.signal(sig, handler)


def main(argv) -> int:
    try:
        args = parse_args(argv)
    except SystemExit as e:  # argparse: --help (0) or a usage error (2)
        return int(e.code or 0)
    try:
        kit, out, page_root, entry, params = check_inputs(args)
        browser_flags(args.angle)
    except ValueError as e:
        say(f"error: {e}")
        return 2
    from . import chromium

    exe = args.browser or chromium.find_browser()
    if exe is None:
        say("error: no Chromium on PATH (Debian: apt-get install chromium); nothing is downloaded")
        return 3
    try:
        with _Signals():
            stages, info = run_page(exe, args, kit, page_root, entry, params)
    except Failed as f:
        for line in f.detail.strip().splitlines()[:40]:
            say(f"  {line}")
        say(f"error: {f}")
        return f.code
    except KeyboardInterrupt:
        say("error: interrupted (SIGINT); the browser and the server are stopped")
        return 130
    except Interrupted as i:
        say(f"error: interrupted ({signal.Signals(i.signum).name}); the browser and the server are stopped")
        return 128 + i.signum
    if args.renderer is not None and args.renderer.lower() not in str(info.get("renderer", "")).lower():
        say(f"error: --renderer {args.renderer!r}: the page ran on {info.get('renderer', '(it named no renderer)')!r}")
        return 3
    for note in info.get("notes", []) if isinstance(info.get("notes"), list) else []:
        say(f"note: {note}")
    write_outputs(out, stages, info)
    say(f"{info.get('renderer', '?')} ({info['browser']}): wrote {len(stages)} stages to {out} "
        f"({info['seconds']:.1f} s)")
    return 0
