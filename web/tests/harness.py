"""The browser tests' harness: the real pendulab-server on 127.0.0.1:0 with a fresh data
directory, Debian's chromium (never a downloaded browser) driven by playwright's sync API,
and a small REST client that carries the server's admin token when it wrote one.

Every wait here ends: a hang is a failure with a message, not a stuck CI.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import queue
import re
import shutil
import signal
import subprocess
import tempfile
import threading
import time
import urllib.error
import urllib.parse
import urllib.request
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from playwright.sync_api import BrowserContext, ConsoleMessage, Page, Playwright, Route

#: The repository root.
ROOT = Path(__file__).resolve().parents[2]
#: Screenshots and other artifacts of the run.
ARTIFACTS = ROOT / "target" / "web-artifacts"

#: A debug build prints its address in about a second; a loaded CI host takes longer.
START_TIMEOUT_S = 60.0
STOP_TIMEOUT_S = 30.0
REQUEST_TIMEOUT_S = 30.0
BROWSER_START_TIMEOUT_MS = 60_000
#: The default for every page action and wait that names no timeout of its own.
PAGE_TIMEOUT_MS = 20_000


class _Admin:
    """The default token of a call: the admin's, whatever it is (None when auth is off)."""


ADMIN: Any = _Admin()


def server_binary() -> Path:
    env = os.environ.get("PENDULAB_SERVER_BIN")
    if env:
        return Path(env)
    target = Path(os.environ.get("CARGO_TARGET_DIR") or ROOT / "target")
    if not target.is_absolute():
        target = ROOT / target
    return target / "debug" / "pendulab-server"


@dataclass
class Response:
    status: int
    #: The parsed JSON, or the text when it is not JSON (CSV, 204).
    body: Any
    headers: dict[str, str]


class Server:
    """One running server."""

    def __init__(self, proc: subprocess.Popen[bytes], base: str, data_dir: Path, token: str | None):
        self.proc = proc
        self.base = base
        self.data_dir = data_dir
        self.token = token

    @classmethod
    def start(
        cls, extra: list[str] | None = None, *, listen: str = "127.0.0.1:0", data_dir: Path | None = None
    ) -> Server:
        """A server on `listen` with `data_dir` (default: a new one, removed by `stop`)."""
        binary = server_binary()
        if not binary.is_file():
            raise RuntimeError(
                f"no server binary at {binary}: cargo build --workspace --bins --examples, or set PENDULAB_SERVER_BIN"
            )
        fresh = data_dir is None
        data_dir = Path(tempfile.mkdtemp(prefix="pendulab-web-")) if data_dir is None else data_dir
        # stderr is inherited: pytest captures it and shows it with a failing test.
        proc = subprocess.Popen(
            [
                str(binary),
                "--listen",
                listen,
                "--data-dir",
                str(data_dir),
                "--zenoh-listen",
                "tcp/127.0.0.1:0",
                *(extra or []),
            ],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            env={**os.environ, "PENDULAB_LOG": "warn"},
        )
        lines: queue.Queue[str | None] = queue.Queue()

        # Drains stdout for the server's whole life, so its prints never block on a full pipe.
        def pump() -> None:
            assert proc.stdout is not None
            for raw in proc.stdout:
                lines.put(raw.decode(errors="replace"))
            lines.put(None)

        threading.Thread(target=pump, daemon=True).start()
        deadline = time.monotonic() + START_TIMEOUT_S
        base = None
        try:
            while base is None:
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    raise TimeoutError(
                        f"timed out after {START_TIMEOUT_S} s: the server printing its address"
                    )
                try:
                    line = lines.get(timeout=remaining)
                except queue.Empty:
                    continue
                if line is None:
                    code = proc.wait(timeout=STOP_TIMEOUT_S)
                    raise RuntimeError(f"the server exited with {code} before listening")
                m = re.search(r"listening on (http://\S+)", line)
                if m:
                    base = m.group(1)
        except BaseException:
            _end(proc)
            if fresh:
                shutil.rmtree(data_dir, ignore_errors=True)
            raise
        # The server writes its admin token before it prints its address (auth on).
        token_file = data_dir / "admin.token"
        token = token_file.read_text().strip() if token_file.exists() else None
        return cls(proc, base, data_dir, token or None)

    @property
    def listen(self) -> str:
        """The address it listens on (`127.0.0.1:PORT`), to start a successor on."""
        return urllib.parse.urlsplit(self.base).netloc

    def api(self, method: str, path: str, body: Any = None, token: str | None = ADMIN) -> Response:
        """A REST call, as the admin unless `token` says otherwise (None: no token)."""
        if token is ADMIN:
            token = self.token
        headers = {}
        if token:
            headers["Authorization"] = f"Bearer {token}"
        data = None
        if body is not None:
            headers["Content-Type"] = (
                "application/merge-patch+json" if method == "PATCH" else "application/json"
            )
            data = json.dumps(body).encode()
        req = urllib.request.Request(self.base + path, data=data, method=method, headers=headers)
        try:
            with urllib.request.urlopen(req, timeout=REQUEST_TIMEOUT_S) as resp:
                status, raw, hdrs = resp.status, resp.read(), dict(resp.headers)
        except urllib.error.HTTPError as e:
            status, raw, hdrs = e.code, e.read(), dict(e.headers)
        text = raw.decode()
        try:
            parsed = json.loads(text)
        except ValueError:
            parsed = text
        return Response(status, parsed, hdrs)

    def halt(self) -> None:
        """Ends the process and keeps the data directory (a successor may open it)."""
        _end(self.proc)

    def stop(self) -> None:
        _end(self.proc)
        shutil.rmtree(self.data_dir, ignore_errors=True)


def _end(proc: subprocess.Popen[bytes]) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=STOP_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=STOP_TIMEOUT_S)


#: The flags every browser starts with: headless, offline, nothing phoned home.
CHROMIUM_FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--no-first-run",
]


#: The dashboard's own files (`/` and `/assets/…`) on this machine, whatever the port.
_PAGE_URL = re.compile(r"^http://127\.0\.0\.1:\d+/(assets/[^?#]*)?([?#].*)?$")
_MEDIA_TYPES = {
    ".html": "text/html; charset=utf-8",
    ".js": "text/javascript; charset=utf-8",
    ".css": "text/css; charset=utf-8",
    ".json": "application/json",
    ".svg": "image/svg+xml",
    ".png": "image/png",
}


def _serve_page_from(context: BrowserContext, web: Path) -> None:
    """Answers the page and its assets from the folder `web` instead of the server's
    embedded copy, with the server's own headers (its CSP), so an edit to `web/` is tried
    without rebuilding the server (PENDULAB_WEB_DIR)."""

    def handle(route: Route) -> None:
        path = urllib.parse.urlsplit(route.request.url).path
        file = web / ("index.html" if path == "/" else path.lstrip("/"))
        if not file.is_file():
            route.continue_()
            return
        served = route.fetch()
        headers = {
            k: v
            for k, v in served.headers.items()
            if k.lower() not in ("etag", "content-length", "content-type", "cache-control")
        }
        headers["content-type"] = _MEDIA_TYPES.get(file.suffix, "application/octet-stream")
        headers["cache-control"] = "no-store"
        route.fulfill(status=200, headers=headers, body=file.read_bytes())

    context.route(_PAGE_URL, handle)


@dataclass
class Browser:
    context: BrowserContext
    page: Page
    #: Uncaught errors and console errors the page logged.
    problems: list[str] = field(default_factory=list)


@contextlib.contextmanager
def browser(pw: Playwright, width: int = 1280, height: int = 800) -> Iterator[Browser]:
    """Debian's chromium with a fresh profile, removed on exit."""
    exe = os.environ.get("CHROMIUM", "/usr/bin/chromium")
    if not Path(exe).exists():
        raise RuntimeError(f"{exe} is missing: apt-get install -y chromium")
    web_dir = os.environ.get("PENDULAB_WEB_DIR")
    # A page answered by the test (not by a server on the loopback) is not known to live on
    # the loopback: chromium would refuse its WebSocket to 127.0.0.1 as a local-network access.
    flags = [*CHROMIUM_FLAGS, "--disable-features=LocalNetworkAccessChecks"] if web_dir else CHROMIUM_FLAGS
    profile = tempfile.mkdtemp(prefix="pendulab-chromium-")
    try:
        context = pw.chromium.launch_persistent_context(
            profile,
            executable_path=exe,
            headless=True,
            args=flags,
            viewport={"width": width, "height": height},
            accept_downloads=True,
            timeout=BROWSER_START_TIMEOUT_MS,
        )
        try:
            if web_dir:
                _serve_page_from(context, Path(web_dir).resolve())
            page = context.pages[0] if context.pages else context.new_page()
            page.set_default_timeout(PAGE_TIMEOUT_MS)
            b = Browser(context, page)
            # A CSP violation or an uncaught error in the page fails the test that saw it.
            page.on("pageerror", lambda e: b.problems.append(f"page error: {e.message}"))

            def on_console(m: ConsoleMessage) -> None:
                if m.type == "error" and "Failed to load resource" not in m.text:
                    b.problems.append(f"console: {m.text}")

            page.on("console", on_console)
            yield b
        finally:
            # A browser that died already is closed.
            with contextlib.suppress(Exception):
                context.close()
    finally:
        shutil.rmtree(profile, ignore_errors=True)


@contextlib.contextmanager
def lab(pw: Playwright, width: int = 1280, height: int = 800) -> Iterator[tuple[Server, Browser]]:
    """A server and a browser, always both cleaned up; the page must log no errors."""
    server = Server.start()
    try:
        with browser(pw, width, height) as b:
            yield server, b
            assert b.problems == [], f"the page logged errors (a CSP violation shows here too): {b.problems}"
    finally:
        server.stop()


def open_dashboard(page: Page, server: Server, token: str | None = ADMIN, hash: str = "#/sessions") -> None:
    """Opens the dashboard, logs in with `token` (default: the admin's) when there is one,
    and waits until it is ready."""
    if token is ADMIN:
        token = server.token
    page.goto(f"{server.base}/{hash}")
    page.wait_for_selector('body[data-ready="true"]')
    # A tab that logged in before keeps its token (session storage): no second login.
    if token and page.is_visible("#token"):
        page.fill("#token", token)
        page.click('#login button[type="submit"]')
        page.wait_for_function("() => document.body.dataset.role && document.body.dataset.role !== 'none'")


def wait_until(what: str, probe: Callable[[], Any], timeout_s: float = PAGE_TIMEOUT_MS / 1000) -> Any:
    """Calls `probe` from Python until it returns something truthy, and returns that.

    For waits on the page's state under the server's CSP (no 'unsafe-eval'): playwright's
    `wait_for_function` with an expression that is not a function (`"x() > 1000"`)
    evaluates it again at every poll, from the page's own animation frame, where the CSP
    refuses the eval (EvalError) unless it held the first time; a function (`"() => …"`)
    is compiled once, inside playwright's own call, and may poll."""
    deadline = time.monotonic() + timeout_s
    while True:
        got = probe()
        if got:
            return got
        if time.monotonic() >= deadline:
            raise AssertionError(f"timed out after {timeout_s:g} s waiting for {what} (last: {got!r})")
        time.sleep(0.05)


def screenshot(page: Page, name: str, **opts: Any) -> Path:
    """Saves a screenshot under target/web-artifacts/."""
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    file = ARTIFACTS / f"{name}.png"
    page.screenshot(path=file, **opts)
    return file


#: What `Number()` reads as a number (after trimming): decimals with an optional sign,
#: Infinity, and unsigned hex, octal and binary literals.
_JS_NUMBER = re.compile(
    r"[+-]?(Infinity|(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?)|0[xX][0-9a-fA-F]+|0[oO][0-7]+|0[bB][01]+"
)


def js_number(text: str | None) -> float:
    """JavaScript's `Number(text)` for what the DOM hands back: a missing attribute (None)
    and blank text are 0, anything else that is not a number is NaN."""
    if text is None:
        return 0.0
    s = text.strip()
    if s == "":
        return 0.0
    if not _JS_NUMBER.fullmatch(s):
        return math.nan
    if s[:2].lower() in ("0x", "0o", "0b"):
        return float(int(s, 0))
    return float(s.replace("Infinity", "inf"))


def object_is(a: Any, b: Any) -> bool:
    """JavaScript's `Object.is` (what node's strict asserts compare with): NaN is itself,
    0 is not -0, and a boolean is no number."""
    if isinstance(a, bool) or isinstance(b, bool):
        return type(a) is type(b) and a == b
    if isinstance(a, (int, float)) and isinstance(b, (int, float)):
        if math.isnan(a) or math.isnan(b):
            return math.isnan(a) and math.isnan(b)
        if a == 0 and b == 0:
            return math.copysign(1, a) == math.copysign(1, b)
    return a == b


def strict_json(value: Any) -> Any:
    """`value` with its booleans tagged, so that == on two JSON documents is node's
    `deepStrictEqual` (Python's True == 1 otherwise)."""
    if isinstance(value, bool):
        return ("bool", value)
    if isinstance(value, dict):
        return {k: strict_json(v) for k, v in value.items()}
    if isinstance(value, list):
        return [strict_json(v) for v in value]
    return value
