#!/usr/bin/env python3
"""Issue 14, finding 6: the server's memory while N WebSocket clients never read.

    python3 tests/probes/slow_clients.py target/release/pendulab-server [N] [SECONDS] [EXTRA...]

Starts the server (no auth, no zenoh, a fresh data dir, stream limits raised to N), runs
one real-time session, and opens N stream WebSockets on it (default 400) that finish the
handshake and then never read, each with a 4 KiB receive buffer. Samples once a second
for SECONDS (default 30): RSS, the bytes queued for subscribers and the budget's share,
frames dropped, the session's misses. Then it closes every socket and prints RSS after.
EXTRA arguments go to the server. Loopback only.
"""
import base64
import json
import os
import re
import socket
import subprocess
import sys
import tempfile
import time
import urllib.request


def main(binary, n, seconds, extra):
    data = tempfile.mkdtemp(prefix="pendulab-probe-")
    srv = subprocess.Popen(
        [binary, "--listen", "127.0.0.1:0", "--data-dir", data, "--no-zenoh", "--no-auth",
         "--max-streams-per-session", str(n), "--max-streams", str(n),
         "--max-connections", str(n + 64), *extra],
        stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    base = srv.stdout.readline().split()[-1]
    host, port = base.removeprefix("http://").rsplit(":", 1)

    def call(method, path, body=None):
        req = urllib.request.Request(
            base + path, method=method,
            data=None if body is None else json.dumps(body).encode(),
            headers={"content-type": "application/json"})
        with urllib.request.urlopen(req, timeout=60) as r:
            return json.load(r)

    def rss_mb():
        with open(f"/proc/{srv.pid}/status") as f:
            return int(re.search(r"VmRSS:\s+(\d+)", f.read()).group(1)) / 1024

    def metric(text, name):
        for line in text.splitlines():
            if line.startswith(name) and line[len(name)] in " {":
                return float(line.rsplit(" ", 1)[1])
        return float("nan")

    def sample(label, sid):
        with urllib.request.urlopen(base + "/metrics", timeout=60) as r:
            m = r.read().decode()
        st = call("GET", f"/api/v1/sessions/{sid}/stats")
        print(f"{label:>8} rss {rss_mb():7.1f} MB  queued "
              f"{metric(m, 'pendulab_stream_queued_bytes') / 2**20:7.2f} MiB  share "
              f"{metric(m, 'pendulab_stream_share_bytes') / 1024:6.1f} KiB  subscribers "
              f"{metric(m, 'pendulab_stream_subscribers'):4.0f}  dropped "
              f"{metric(m, 'pendulab_stream_dropped_total'):9.0f}  misses "
              f"{st['deadline_misses']} of {st['steps']}", flush=True)

    def open_stream(sid):
        s = socket.socket()
        s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        s.connect((host, int(port)))
        key = base64.b64encode(os.urandom(16)).decode()
        s.sendall((f"GET /api/v1/sessions/{sid}/stream HTTP/1.1\r\nHost: {host}:{port}\r\n"
                   "Upgrade: websocket\r\nConnection: Upgrade\r\n"
                   f"Sec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n\r\n").encode())
        head = b""
        while b"\r\n\r\n" not in head:
            chunk = s.recv(1)
            if not chunk:
                raise RuntimeError("closed during the handshake")
            head += chunk
        if not head.startswith(b"HTTP/1.1 101"):
            raise RuntimeError(head.split(b"\r\n")[0].decode())
        return s

    try:
        print(f"idle rss {rss_mb():.1f} MB")
        sid = call("POST", "/api/v1/sessions", {"maneuver": {"duration_s": seconds + 30}})["id"]
        call("POST", f"/api/v1/sessions/{sid}/start")
        socks, refused = [], 0
        for _ in range(n):
            try:
                socks.append(open_stream(sid))
            except (RuntimeError, OSError):
                refused += 1
        print(f"{len(socks)} clients that never read; {refused} refused")
        t0 = time.time()
        while time.time() - t0 < seconds:
            sample(f"{time.time() - t0:.0f} s", sid)
            time.sleep(1)
        for s in socks:
            s.close()
        time.sleep(3)
        sample("closed", sid)
        call("POST", f"/api/v1/sessions/{sid}/stop")
        time.sleep(2)
        sample("after", sid)
    finally:
        srv.terminate()
        srv.wait(timeout=60)


if __name__ == "__main__":
    a = sys.argv
    main(a[1], int(a[2]) if len(a) > 2 else 400, float(a[3]) if len(a) > 3 else 30.0, a[4:])
