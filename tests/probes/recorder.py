#!/usr/bin/env python3
"""Issue 14, finding 5: the server's memory and the recorder while N sessions record.

    python3 tests/probes/recorder.py target/release/pendulab-server [N] [SECONDS] [EXTRA...]

Starts the server (no auth, no zenoh, a fresh data dir, --max-sessions N), creates N
real-time sessions with a maneuver of SECONDS (default 300 sessions, 20 s), starts them
all, and samples once a second: RSS, the samples the recorder owes (and the level at
which it refuses new starts), deadline misses against steps, and /healthz latency. Starts
refused with 503 are counted with their reason. Then it stops every session, waits for
the recorder to catch up, and prints RSS after; last it checks that every stopped run's
stored sample count equals its steps, deletes every session and prints RSS once more.
EXTRA arguments go to the server. PROBE_CYCLES=K in the environment repeats all of it K
times on the same server (memory that returns plateaus; a leak grows per cycle).
Loopback only.
"""
import json
import os
import re
import subprocess
import sys
import tempfile
import time
import urllib.error
import urllib.request


def main(binary, n, seconds, extra, cycles):
    data = tempfile.mkdtemp(prefix="pendulab-probe-")
    srv = subprocess.Popen(
        [binary, "--listen", "127.0.0.1:0", "--data-dir", data, "--no-zenoh", "--no-auth",
         "--max-sessions", str(n), "--max-connections", "4096", *extra],
        stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    base = srv.stdout.readline().split()[-1]

    def call(method, path, body=None):
        req = urllib.request.Request(
            base + path, method=method,
            data=None if body is None else json.dumps(body).encode(),
            headers={"content-type": "application/json"})
        try:
            with urllib.request.urlopen(req, timeout=60) as r:
                raw = r.read()
                return r.status, json.loads(raw) if raw else None
        except urllib.error.HTTPError as e:
            return e.code, json.load(e)

    def rss_mb():
        with open(f"/proc/{srv.pid}/status") as f:
            return int(re.search(r"VmRSS:\s+(\d+)", f.read()).group(1)) / 1024

    def gauge(text, name):
        for line in text.splitlines():
            if line.startswith(name) and line[len(name)] in " {":
                return float(line.rsplit(" ", 1)[1])
        return float("nan")

    def sample(label):
        t = time.time()
        with urllib.request.urlopen(base + "/healthz", timeout=60) as r:
            r.read()
        health_ms = (time.time() - t) * 1e3
        with urllib.request.urlopen(base + "/metrics", timeout=60) as r:
            m = r.read().decode()
        owed = gauge(m, "pendulab_recorder_owed_samples")
        admit = gauge(m, "pendulab_recorder_admit_samples")
        misses = gauge(m, "pendulab_rt_deadline_misses_total")
        steps = gauge(m, "pendulab_rt_steps_total")
        print(f"{label:>8} rss {rss_mb():7.1f} MB  owed {owed:9.0f} (admit < {admit:.0f})  "
              f"misses {misses:8.0f} of {steps:9.0f} steps "
              f"({100 * misses / max(steps, 1):5.2f} %)  /healthz {health_ms:6.1f} ms",
              flush=True)
        return owed

    try:
        print(f"idle rss {rss_mb():.1f} MB")
        for cycle in range(cycles):
            print(f"-- cycle {cycle + 1} of {cycles}")
            ids = []
            for _ in range(n):
                st, v = call("POST", "/api/v1/sessions", {"maneuver": {"duration_s": seconds}})
                assert st == 201, v
                ids.append(v["id"])
            sample("created")
            refused = {}
            t0 = time.time()
            for i in ids:
                st, v = call("POST", f"/api/v1/sessions/{i}/start")
                if st != 200:
                    refused[(st, v.get("detail"))] = refused.get((st, v.get("detail")), 0) + 1
            print(f"started {n - sum(refused.values())} of {n} in {time.time() - t0:.1f} s; "
                  f"refused: {refused or 'none'}")
            while time.time() - t0 < seconds + 2:
                sample(f"{time.time() - t0:.0f} s")
                time.sleep(1)
            for i in ids:
                call("POST", f"/api/v1/sessions/{i}/stop")
            t1 = time.time()
            while sample("stopping") > 0 and time.time() - t1 < 120:
                time.sleep(1)
            time.sleep(2)
            sample("after")
            lost = 0
            checked = 0
            for i in ids:
                st, s = call("GET", f"/api/v1/sessions/{i}")
                run = s.get("run_id") or s.get("last_run_id")
                if not run:
                    continue
                st, r = call("GET", f"/api/v1/runs/{run}")
                checked += 1
                steps = (r.get("summary") or {}).get("steps")
                if steps is not None and r.get("samples") != steps:
                    lost += 1
                    print(f"run {run}: {r.get('samples')} samples stored, {steps} steps")
            print(f"runs checked {checked}; runs whose stored samples differ from steps: {lost}")
            # What stays once the sessions are gone too (the runs stay in the store).
            for i in ids:
                call("DELETE", f"/api/v1/sessions/{i}")
            time.sleep(3)
            sample("deleted")
    finally:
        srv.terminate()
        srv.wait(timeout=60)


if __name__ == "__main__":
    a = sys.argv
    main(a[1], int(a[2]) if len(a) > 2 else 300, float(a[3]) if len(a) > 3 else 20.0, a[4:],
         int(os.environ.get("PROBE_CYCLES", "1")))
