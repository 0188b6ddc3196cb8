"""HTTPS: the client reaches a server whose certificate the lab's own CA signed when given
``ca_cert=`` (or ``PENDULAB_CA_CERT``), for requests and the wss stream; without it the
TLS handshake fails. The CA and the server certificate are made with Debian's openssl."""

from __future__ import annotations

import os
import queue
import shutil
import subprocess
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from conftest import START_TIMEOUT_S, server_binary

import pendulab

pytestmark = pytest.mark.skipif(shutil.which("openssl") is None, reason="needs the openssl command")


def _openssl(*args: str, cwd: Path) -> None:
    subprocess.run(["openssl", *args], cwd=cwd, check=True, capture_output=True, timeout=60)


def _pki(d: Path) -> None:
    """ca.pem, and server.pem/server.key for 127.0.0.1 signed by it."""
    ec = ("-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:P-256", "-nodes")
    _openssl("req", "-x509", *ec, "-keyout", "ca.key", "-out", "ca.pem", "-days", "2",
             "-subj", "/CN=pendulab test CA", cwd=d)  # fmt: skip
    _openssl("req", *ec, "-keyout", "server.key", "-out", "server.csr", "-subj", "/CN=127.0.0.1", cwd=d)
    (d / "ext").write_text("subjectAltName=IP:127.0.0.1\nextendedKeyUsage=serverAuth\n")
    _openssl("x509", "-req", "-in", "server.csr", "-CA", "ca.pem", "-CAkey", "ca.key",
             "-CAcreateserial", "-out", "server.pem", "-days", "2", "-extfile", "ext", cwd=d)  # fmt: skip


@pytest.fixture(scope="module")
def https(tmp_path_factory: pytest.TempPathFactory) -> Iterator[tuple[str, str, Path]]:
    """A server on HTTPS: (url, token, CA file)."""
    d = tmp_path_factory.mktemp("tls")
    _pki(d)
    data = d / "data"
    proc = subprocess.Popen(
        [str(server_binary()), "--listen", "127.0.0.1:0", "--data-dir", str(data), "--no-zenoh",
         "--tls-cert", str(d / "server.pem"), "--tls-key", str(d / "server.key")],
        stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
    )  # fmt: skip
    lines: queue.Queue[str | None] = queue.Queue()

    def pump() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            lines.put(line)
        lines.put(None)

    threading.Thread(target=pump, daemon=True).start()
    deadline = time.monotonic() + START_TIMEOUT_S
    try:
        while True:
            line = lines.get(timeout=max(deadline - time.monotonic(), 0.01))
            assert line is not None, "the server exited before listening"
            if line.startswith("listening on "):
                url = line.split()[-1].strip()
                break
        assert url.startswith("https://"), url
        yield url, (data / "admin.token").read_text().strip(), d / "ca.pem"
    finally:
        proc.terminate()
        proc.wait(timeout=15)


def test_https_with_the_labs_ca_for_requests_and_the_stream(https: tuple[str, str, Path]) -> None:
    url, token, ca = https
    with pendulab.Lab(url, token=token, ca_cert=ca) as lab:
        assert lab.whoami()["role"] == "admin"
        s = lab.sessions.create(maneuver={"duration_s": 0.5})
        with s.stream() as st:
            s.start()
            frames = next(iter(st.frames(idle_timeout=10.0)))
            assert frames["samples"], frames
        s.delete()


def test_ca_from_the_environment(https: tuple[str, str, Path], monkeypatch: pytest.MonkeyPatch) -> None:
    url, token, ca = https
    monkeypatch.setenv("PENDULAB_CA_CERT", os.fspath(ca))
    with pendulab.Lab(url, token=token) as lab:
        assert lab.sessions.list() is not None


def test_a_client_without_the_ca_is_refused_in_the_handshake(https: tuple[str, str, Path]) -> None:
    url, token, _ = https
    os.environ.pop("PENDULAB_CA_CERT", None)
    with pendulab.Lab(url, token=token) as lab, pytest.raises(pendulab.ConnectionFailed) as e:
        lab.sessions.list()
    assert "CERTIFICATE_VERIFY_FAILED" in str(e.value) or "certificate" in str(e.value).lower()
