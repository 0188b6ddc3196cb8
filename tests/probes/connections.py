#!/usr/bin/env python3
"""Issue 14, finding 3: what idle and half-sent connections cost the server.

    python3 tests/probes/connections.py target/release/pendulab-server

Starts the server (no auth, no zenoh, a fresh data dir), lowers its open-file limit to 1024
with prlimit, then: holds 1,100 half-sent request heads and times /healthz (p50/p99 over
200 requests), waits for them to be cut off, opens 15,000 idle connections and reads the
server's RSS before, during and after. Prints the accept loop's counters from /metrics.
Loopback only; everything it opens it closes.
"""
import re
import socket
import subprocess
import sys
import tempfile
import time
import urllib.request


def main(binary):
    data = tempfile.mkdtemp(prefix="pendulab-probe-")
    srv = subprocess.Popen(
        [binary, "--listen", "127.0.0.1:0", "--data-dir", data, "--no-zenoh", "--no-auth"],
        stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    base = srv.stdout.readline().split()[-1]
    host, port = base.replace("http://", "").split(":")
    port = int(port)
    subprocess.run(["prlimit", "--pid", str(srv.pid), "--nofile=1024:1024"], check=True)

    def rss_mb():
        with open(f"/proc/{srv.pid}/status") as f:
            return int(re.search(r"VmRSS:\s+(\d+)", f.read()).group(1)) / 1024

    def healthz_ms():
        t = time.perf_counter()
        try:
            ok = urllib.request.urlopen(base + "/healthz", timeout=2).status == 200
        except OSError:
            ok = False
        return (time.perf_counter() - t) * 1e3, ok

    def pct(xs, q):
        xs = sorted(xs)
        return xs[min(len(xs) - 1, int(q * len(xs)))]

    try:
        print(f"rss at start: {rss_mb():.1f} MB")
        heads = []
        for _ in range(1100):
            s = socket.create_connection((host, port))
            s.sendall(b"GET /healthz HTTP/1.1\r\nhost: x\r\n")
            heads.append(s)
        times = [healthz_ms() for _ in range(200)]
        lat = [t for t, ok in times if ok]
        print(f"1,100 half-sent heads held: /healthz {len(lat)}/200 ok, "
              f"p50 {pct(lat, 0.5):.1f} ms, p99 {pct(lat, 0.99):.1f} ms, rss {rss_mb():.1f} MB")
        for s in heads:
            s.close()
        idle = []
        for _ in range(15000):
            idle.append(socket.create_connection((host, port)))
        time.sleep(2)
        t, ok = healthz_ms()
        print(f"15,000 idle connections: rss {rss_mb():.1f} MB, /healthz ok={ok} in {t:.1f} ms")
        time.sleep(11)  # the default header timeout is 10 s
        t, ok = healthz_ms()
        print(f"after the header timeout: rss {rss_mb():.1f} MB, /healthz ok={ok} in {t:.1f} ms")
        for s in idle:
            s.close()
        metrics = urllib.request.urlopen(base + "/metrics", timeout=5).read().decode()
        for line in metrics.splitlines():
            if line.startswith(("pendulab_connections", "pendulab_accept_errors")):
                print(line)
    finally:
        srv.terminate()
        srv.wait(timeout=10)


if __name__ == "__main__":
    main(sys.argv[1])
