"""The real server for the tests: one ``pendulab-server`` process for the whole run, on
127.0.0.1:0 with a fresh data directory and a free zenoh port, scouting off.

The binary is ``$PENDULAB_SERVER_BIN``, else the workspace's debug build, built with
cargo first (``cargo build --workspace --bins --examples``: the same feature set ``cargo test
--workspace`` builds, so it is a no-op after the Rust tests). If the server wrote
``<data dir>/admin.token`` (auth on), every client here uses that token.
"""

from __future__ import annotations

import os
import queue
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

import pendulab

ROOT = Path(__file__).resolve().parents[3]
EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
#: The server must print its address within this long (a debug build starts in ~1 s).
START_TIMEOUT_S = 60.0


@dataclass
class ServerProc:
    """A running server: where it listens and what it wrote."""

    url: str
    zenoh: str
    node: str
    data_dir: Path
    token: str | None
    log: Path
    proc: subprocess.Popen[str]

    def lab(self, **kw: object) -> pendulab.Lab:
        """A client of this server with its token (an explicit ``token=`` wins)."""
        kw.setdefault("token", self.token)
        return pendulab.Lab(self.url, **kw)  # type: ignore[arg-type]


def server_binary() -> Path:
    """``$PENDULAB_SERVER_BIN``, or the workspace's debug server, built first."""
    env = os.environ.get("PENDULAB_SERVER_BIN")
    if env:
        p = Path(env)
        if not p.is_file():
            pytest.exit(f"PENDULAB_SERVER_BIN={env} does not exist", returncode=2)
        return p
    cargo = os.environ.get("CARGO", "cargo")
    r = subprocess.run([cargo, "build", "--workspace", "--bins", "--examples"], cwd=ROOT, timeout=1800)
    if r.returncode != 0:
        pytest.exit("cargo build --workspace --bins --examples failed", returncode=2)
    target = Path(os.environ.get("CARGO_TARGET_DIR") or "target")
    if not target.is_absolute():
        target = ROOT / target
    return target / "debug" / "pendulab-server"


def free_port() -> int:
    """A loopback TCP port that was free a moment ago."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _start(binary: Path, data_dir: Path) -> ServerProc:
    port = free_port()
    zenoh = f"tcp/127.0.0.1:{port}"
    node = "pytest"
    log = data_dir.parent / "server.log"
    errf = log.open("w")
    proc = subprocess.Popen(
        [
            str(binary),
            "--listen",
            "127.0.0.1:0",
            "--data-dir",
            str(data_dir),
            "--zenoh-listen",
            zenoh,
            "--node",
            node,
        ],
        stdout=subprocess.PIPE,
        stderr=errf,
        text=True,
        env={**os.environ, "RUST_LOG": os.environ.get("RUST_LOG", "info")},
    )
    lines: queue.Queue[str | None] = queue.Queue()

    def pump() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            lines.put(line)
        lines.put(None)

    threading.Thread(target=pump, daemon=True).start()
    deadline = time.monotonic() + START_TIMEOUT_S
    while True:
        try:
            line = lines.get(timeout=max(deadline - time.monotonic(), 0.01))
        except queue.Empty:
            proc.kill()
            raise RuntimeError(
                f"the server printed no address within {START_TIMEOUT_S} s; log: {log}"
            ) from None
        if line is None:
            proc.wait(timeout=10)
            raise RuntimeError(
                f"the server exited ({proc.returncode}) before listening:\n{log.read_text()[-3000:]}"
            )
        if line.startswith("listening on "):
            url = line.split()[-1].strip()
            break
    # Written before "listening on" when auth is on (the auth contract).
    token_file = data_dir / "admin.token"
    token = (token_file.read_text().strip() or None) if token_file.exists() else None
    return ServerProc(url, zenoh, node, data_dir, token, log, proc)


@pytest.fixture(scope="session")
def server() -> Iterator[ServerProc]:
    """One real server for the whole test run (stopped with SIGTERM at the end)."""
    binary = server_binary()
    with tempfile.TemporaryDirectory(prefix="pendulab-py-") as tmp:
        data_dir = Path(tmp) / "data"
        try:
            srv = _start(binary, data_dir)
        except RuntimeError:
            # The zenoh port may have been taken between the probe and the bind: once more.
            srv = _start(binary, Path(tmp) / "data2")
        try:
            yield srv
        finally:
            srv.proc.terminate()
            try:
                srv.proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                srv.proc.kill()
                srv.proc.wait(timeout=5)
            if srv.proc.returncode not in (0, -15):
                print(f"server exited {srv.proc.returncode}:\n{srv.log.read_text()[-3000:]}", file=sys.stderr)


@pytest.fixture(scope="session")
def lab(server: ServerProc) -> Iterator[pendulab.Lab]:
    """A client of the test server."""
    with server.lab() as lab:
        yield lab
