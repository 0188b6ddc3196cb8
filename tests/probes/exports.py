#!/usr/bin/env python3
"""Issue 14, finding 4: the server's memory while it exports a long run.

    python3 tests/probes/exports.py target/release/pendulab-server [SECONDS]

Starts the server (no auth, no zenoh, a fresh data dir), records one batch run of SECONDS
at 1 kHz (default 300: 300,000 samples), then downloads its samples as CSV, JSON and MCAP
one after the other, then three MCAP exports at once (two stream, the third is refused
with 503), while sampling the server's RSS every 10 ms. Prints bytes, time, the first
byte's delay and the peak RSS above the idle RSS for each format. Loopback only.
"""
import json
import re
import subprocess
import sys
import tempfile
import threading
import time
import urllib.error
import urllib.request


def main(binary, seconds):
    data = tempfile.mkdtemp(prefix="pendulab-probe-")
    srv = subprocess.Popen(
        [binary, "--listen", "127.0.0.1:0", "--data-dir", data, "--no-zenoh", "--no-auth"],
        stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    base = srv.stdout.readline().split()[-1]

    def rss_mb():
        with open(f"/proc/{srv.pid}/status") as f:
            return int(re.search(r"VmRSS:\s+(\d+)", f.read()).group(1)) / 1024

    try:
        body = json.dumps({"config": {"maneuver": {"duration_s": seconds}}}).encode()
        req = urllib.request.Request(base + "/api/v1/runs/simulate", data=body,
                                     headers={"content-type": "application/json"})
        t = time.time()
        run = json.load(urllib.request.urlopen(req, timeout=3600))
        print(f"recorded {run['summary']['steps']} samples in {time.time() - t:.1f} s; "
              f"rss {rss_mb():.1f} MB")
        url = f"{base}/api/v1/runs/{run['run_id']}/samples?format="

        def download(fmt, out):
            t = time.time()
            n, first = 0, None
            try:
                with urllib.request.urlopen(url + fmt, timeout=3600) as r:
                    while chunk := r.read1(1 << 20):
                        if first is None:
                            first = time.time() - t
                        n += len(chunk)
                out.append((200, n, first, time.time() - t))
            except urllib.error.HTTPError as e:
                out.append((e.code, 0, None, time.time() - t))

        def measured(jobs):
            time.sleep(1)
            idle = rss_mb()
            peak = [idle]
            done = threading.Event()

            def watch():
                while not done.is_set():
                    peak[0] = max(peak[0], rss_mb())
                    time.sleep(0.01)

            w = threading.Thread(target=watch)
            w.start()
            out = []
            ts = [threading.Thread(target=download, args=(fmt, out)) for fmt in jobs]
            for t in ts:
                t.start()
            for t in ts:
                t.join()
            done.set()
            w.join()
            return idle, peak[0], out

        for fmt in ["csv", "json", "mcap"]:
            idle, peak, [(st, n, first, took)] = measured([fmt])
            print(f"{fmt:5} {n / 1e6:8.1f} MB in {took:5.1f} s, first byte after "
                  f"{first * 1e3:.0f} ms; peak RSS {peak:.1f} MB = idle {idle:.1f} + "
                  f"{peak - idle:.1f} MB")
        idle, peak, out = measured(["mcap"] * 3)
        print(f"3 MCAP at once: statuses {[o[0] for o in out]}; peak RSS {peak:.1f} MB = "
              f"idle {idle:.1f} + {peak - idle:.1f} MB")
    finally:
        srv.terminate()
        srv.wait(timeout=30)


if __name__ == "__main__":
    main(sys.argv[1], float(sys.argv[2]) if len(sys.argv) > 2 else 300.0)
