"""The container lab of docker/compose.yaml under faults, from the host.

Started by docker/tests/run.sh, which builds the images, picks the compose command and
the project name, and tears the lab down whatever happens here. This file brings the lab
up and runs the checks in order, each with bounded waits and a message naming what it
waited for; a check that fails does not stop the next ones (they start from a lab put
back in shape). The last line is `N passed, M failed`.

What the host sees: each node's REST API on a loopback port, and the router's zenoh
port, joined as the `viewer` user of docker/zenoh-viewer.json5 (the client every
dashboard would be). Python's standard library for HTTP, `eclipse-zenoh` for zenoh.
"""

from __future__ import annotations

import json
import math
import os
import re
import ssl
import subprocess
import sys
import threading
import time
import urllib.error
import urllib.request
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

import zenoh

DOCKER_DIR = Path(__file__).resolve().parent.parent
COMPOSE = os.environ.get("PENDULAB_COMPOSE", "docker compose").split()
PROJECT = os.environ["PENDULAB_PROJECT"]
# The compose files, in order, separated by ':' (docker/tests/tls.py adds compose.tls.yaml).
COMPOSE_FILES = os.environ.get(
    "PENDULAB_COMPOSE_FILES", f"{DOCKER_DIR / 'compose.yaml'}:{DOCKER_DIR / 'tests' / 'compose.faults.yaml'}"
).split(":")
NODES = ("rig-a", "rig-b")
DATA_DIR = "/var/lib/pendulab"

# The rigs' link: a debug server and a debug emulator share the machine's cores with the
# router, the other node and whatever else runs, so a measurement may be late by more than
# the default 20 ms without the rig being gone. The emulator-kill check holds the link to
# this bound.
MAX_MEASUREMENT_AGE_MS = int(os.environ.get("PENDULAB_LAB_MAX_AGE_MS", "200"))
# The emulated rigs' settings that differ from Table 1 (compose.faults.yaml): each
# session is designed for the rig it drives.
RIG_PARAMS = {"d2": 0.5}
# The bounds the checks hold the lab to.
ROUTER_REJOIN_S = 5.0  # router back up → telemetry of every node through it again
CUT_S = 10.0  # how long a node is cut off the lab network
CUT_RESUME_S = 5.0  # cut healed → its telemetry through the router again
LIVELINESS_GONE_S = 5.0  # a node killed → its liveliness token gone at the router
EMU_FAULT_S = 1.0  # a rig's emulator killed → its session faulted (seen over REST)

T0 = time.monotonic()


def log(msg: str) -> None:
    print(f"[{time.monotonic() - T0:7.1f} s] {msg}", flush=True)


class CheckFailed(Exception):
    pass


def require(cond: bool, msg: str) -> None:
    if not cond:
        raise CheckFailed(msg)


T = TypeVar("T")


def wait_for(what: str, timeout: float, probe: Callable[[], T | None], every: float = 0.2) -> T:
    """Calls `probe` until it returns something truthy; CheckFailed naming `what` after
    `timeout` seconds (with the probe's last error, if it raised)."""
    deadline = time.monotonic() + timeout
    last: str = ""
    while True:
        try:
            got = probe()
            if got:
                return got
        except (OSError, ValueError, KeyError, subprocess.SubprocessError, CheckFailed, zenoh.ZError) as e:
            last = f" (last: {e})"
        if time.monotonic() >= deadline:
            raise CheckFailed(f"no {what} within {timeout:g} s{last}")
        time.sleep(every)


# --- docker and compose -----------------------------------------------------------------


def sh(*cmd: str, timeout: float = 60, check: bool = True) -> str:
    try:
        p = subprocess.run(cmd, check=False, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired as e:
        raise CheckFailed(f"`{' '.join(cmd)}` did not return within {timeout:g} s") from e
    if check and p.returncode != 0:
        raise CheckFailed(f"`{' '.join(cmd)}` exited {p.returncode}: {p.stderr.strip()[-800:]}")
    return p.stdout


def compose(*args: str, timeout: float = 120, check: bool = True) -> str:
    return sh(
        *COMPOSE,
        *(arg for f in COMPOSE_FILES for arg in ("-f", f)),
        "-p",
        PROJECT,
        *args,
        timeout=timeout,
        check=check,
    )


def container(service: str) -> str:
    cid = compose("ps", "-q", service, timeout=30).strip()
    require(bool(cid), f"no container for service {service}")
    return cid


def health(service: str) -> str:
    out = sh(
        "docker",
        "inspect",
        "--format",
        "{{.State.Status}} {{if .State.Health}}{{.State.Health.Status}}{{end}}",
        container(service),
        timeout=20,
        check=False,
    )
    return out.strip()


def wait_healthy(services: tuple[str, ...], timeout: float) -> None:
    for service in services:
        seen = [""]

        def healthy(service: str = service, seen: list[str] = seen) -> bool:
            seen[0] = health(service)
            return seen[0] == "running healthy"

        try:
            wait_for(f"healthy {service}", timeout, healthy, every=0.5)
        except CheckFailed as e:
            raise CheckFailed(f"{e} (docker inspect: {seen[0]!r})") from e


def lab_network() -> str:
    # compose v1 and v2 both name a project's network <project>_<name>.
    return f"{PROJECT}_lab"


# --- the nodes' REST API ----------------------------------------------------------------


class Node:
    def __init__(self, name: str, port: int, tls: ssl.SSLContext | None = None) -> None:
        self.name = name
        self.tls = tls
        self.base = f"{'https' if tls else 'http'}://127.0.0.1:{port}"
        self.token = ""
        self.device = ""
        self.session = ""

    def read_token(self) -> None:
        # Written on the node's first start, in its volume (mode 0600, the image's user).
        self.token = wait_for(
            f"{self.name}'s admin.token",
            30,
            lambda: compose("exec", "-T", self.name, "cat", f"{DATA_DIR}/admin.token", timeout=20).strip(),
        )

    def call(self, method: str, path: str, body: Any = None, timeout: float = 5) -> tuple[int, Any]:
        data = None if body is None else json.dumps(body).encode()
        req = urllib.request.Request(self.base + path, data=data, method=method)
        req.add_header("authorization", f"Bearer {self.token}")
        if data is not None:
            req.add_header("content-type", "application/json")
        try:
            with urllib.request.urlopen(req, timeout=timeout, context=self.tls) as r:
                raw = r.read()
                status = r.status
        except urllib.error.HTTPError as e:
            raw, status = e.read(), e.code
        return status, (json.loads(raw) if raw.strip() else None)

    def ok(self, method: str, path: str, body: Any = None, want: tuple[int, ...] = (200, 201)) -> Any:
        status, doc = self.call(method, path, body)
        require(status in want, f"{self.name}: {method} {path} → {status}: {doc}")
        return doc

    def healthz(self) -> bool:
        try:
            return self.call("GET", "/healthz", timeout=2)[0] == 200
        except OSError:
            return False

    # devices and sessions

    def register_rig(self) -> None:
        if not self.device:
            doc = self.ok(
                "POST",
                "/api/v1/devices",
                {
                    "url": f"udp://{self.name}-emu:9000",
                    "name": f"{self.name}'s emulator",
                    "max_measurement_age_ms": MAX_MEASUREMENT_AGE_MS,
                },
            )
            self.device = doc["id"]
        self.wait_rig_up()

    def device_doc(self) -> Any:
        return self.ok("GET", f"/api/v1/devices/{self.device}")

    def wait_rig_up(self, timeout: float = 20) -> None:
        wait_for(f"{self.name}'s rig link up", timeout, lambda: self.device_doc()["link"] == "up", every=0.25)

    def new_session(self, maneuver: dict[str, Any]) -> str:
        """A fresh device session (a rig serves one session at a time: the previous one is
        deleted first, which gives the rig back)."""
        if self.session:
            self.call("DELETE", f"/api/v1/sessions/{self.session}", timeout=15)
            self.session = ""
        doc = self.ok(
            "POST",
            "/api/v1/sessions",
            {
                "plant": {"kind": "device", "device": self.device},
                "params": RIG_PARAMS,
                "maneuver": maneuver,
            },
        )
        self.session = str(doc["id"])
        return self.session

    def start(self) -> None:
        doc = self.ok("POST", f"/api/v1/sessions/{self.session}/start", {})
        require(doc.get("state") == "running", f"{self.name}: start → {doc}")

    def state(self) -> Any:
        return self.ok("GET", f"/api/v1/sessions/{self.session}")

    def wait_ended(self, timeout: float) -> Any:
        def ended() -> Any:
            doc = self.state()
            return doc if doc.get("state") in ("finished", "stopped", "faulted") else None

        return wait_for(f"end of {self.name}'s run", timeout, ended, every=0.25)

    def run(self, run_id: str) -> Any:
        """The recorded run, once it has ended in the store (with its summary, unless the
        server died under it)."""

        def recorded() -> Any:
            status, doc = self.call("GET", f"/api/v1/runs/{run_id}")
            if status != 200:
                return None
            ended = doc.get("summary") or doc.get("state") not in ("running", "paused")
            return doc if ended else None

        return wait_for(f"{self.name}'s run {run_id} in the store", 15, recorded, every=0.25)

    def runs(self) -> dict[str, int]:
        """Every recorded run: id → samples."""
        out: dict[str, int] = {}
        offset = 0
        while True:
            page = self.ok("GET", f"/api/v1/runs?limit=100&offset={offset}")
            out.update({r["id"]: r["samples"] for r in page["runs"]})
            offset += len(page["runs"])
            if not page["runs"] or offset >= page["total"]:
                return out


# The fault checks' runs balance the pendulum where it starts (a stair's reference steps
# are the device-session check's business): what they measure is the loop going on, and a
# loop starved by a busy machine still balances a still pendulum.
def hold(duration_s: float) -> dict[str, Any]:
    return {"duration_s": duration_s, "final": [math.pi / 4, 0.0, math.pi / 2, 0.0]}


def expected_samples(run: Any) -> int:
    cfg = run["config"]
    return int(round(cfg["maneuver"]["duration_s"] / cfg["loop"]["ts"]))


def loop_figures(node: Node) -> str:
    """How the loop kept time: a loaded machine shows here, not as lost samples."""
    st = node.ok("GET", f"/api/v1/sessions/{node.session}/stats")
    return (
        f"{st['steps']} steps in {st['wall_s']:.1f} s wall, {st['deadline_misses']} misses, "
        f"{st['skipped_periods']} periods skipped, longest period "
        f"{st['period_us']['max'] / 1000:.0f} ms"
    )


# --- zenoh, through the router ----------------------------------------------------------


def zenoh_session(router_port: int) -> zenoh.Session:
    """A client of the router as the lab's `viewer` (read-only by its ACL)."""
    conf = zenoh.Config.from_file(str(DOCKER_DIR / "zenoh-viewer.json5"))
    for key, value in (
        ("connect/endpoints", [f"tcp/127.0.0.1:{router_port}"]),
        ("listen/endpoints", []),
        ("scouting/multicast/enabled", False),
        ("scouting/gossip/enabled", False),
    ):
        conf.insert_json5(key, json.dumps(value))
    return zenoh.open(conf)


def close(z: zenoh.Session) -> None:
    z.close()  # type: ignore[no-untyped-call]  # the binding's stub has no return type


def open_zenoh(router_port: int, timeout: float) -> zenoh.Session:
    return wait_for("zenoh session with the router", timeout, lambda: zenoh_session(router_port), every=0.1)


def live_nodes(z: zenoh.Session) -> set[str]:
    keys = {str(r.ok.key_expr) for r in z.liveliness().get("pendulab/*", timeout=2.0) if r.ok}
    return {k.split("/")[1] for k in keys}


class Telemetry:
    """Every telemetry message of every node that reaches this client through the router:
    arrival times per node."""

    def __init__(self, z: zenoh.Session) -> None:
        self.lock = threading.Lock()
        self.arrivals: dict[str, list[float]] = {n: [] for n in NODES}
        self.samples: dict[str, int] = dict.fromkeys(NODES, 0)
        self.sub = z.declare_subscriber("pendulab/*/sessions/*/telemetry", self._on)

    def _on(self, sample: zenoh.Sample) -> None:
        now = time.monotonic()
        node = str(sample.key_expr).split("/")[1]
        try:
            msg = json.loads(sample.payload.to_bytes())
        except ValueError:
            return
        with self.lock:
            self.arrivals.setdefault(node, []).append(now)
            if msg.get("type") == "frames":
                self.samples[node] = self.samples.get(node, 0) + len(msg.get("samples", []))

    def first_after(self, node: str, t: float) -> float | None:
        with self.lock:
            return next((a for a in self.arrivals.get(node, []) if a > t), None)

    def count_between(self, node: str, t0: float, t1: float) -> int:
        with self.lock:
            return sum(1 for a in self.arrivals.get(node, []) if t0 < a <= t1)

    def wait_first_after(self, node: str, t: float, timeout: float) -> float:
        return wait_for(
            f"telemetry of {node} through the router", timeout, lambda: self.first_after(node, t), every=0.02
        )


# --- the checks -------------------------------------------------------------------------


class Lab:
    def __init__(self) -> None:
        self.router_port = int(os.environ["PENDULAB_ROUTER_PORT"])
        self.nodes = {
            "rig-a": Node("rig-a", int(os.environ["PENDULAB_RIG_A_PORT"])),
            "rig-b": Node("rig-b", int(os.environ["PENDULAB_RIG_B_PORT"])),
        }
        self.results: list[tuple[str, bool, str]] = []

    def a(self) -> Node:
        return self.nodes["rig-a"]

    def b(self) -> Node:
        return self.nodes["rig-b"]

    def check(self, name: str, fn: Callable[[], str]) -> None:
        log(f"-- {name}")
        t = time.monotonic()
        try:
            figures = fn()
            self.results.append((name, True, figures))
            log(f"PASS {name} ({time.monotonic() - t:.1f} s): {figures}")
        except (CheckFailed, OSError, KeyError, ValueError, zenoh.ZError) as e:
            self.results.append((name, False, str(e)))
            log(f"FAIL {name} ({time.monotonic() - t:.1f} s): {type(e).__name__}: {e}")
            self.restore()

    def restore(self) -> None:
        """After a failed check: every service up and every rig linked, so the next check
        starts from a whole lab."""
        try:
            for node in self.nodes.values():
                sh(
                    "docker",
                    "network",
                    "connect",
                    "--alias",
                    node.name,
                    lab_network(),
                    container(node.name),
                    check=False,
                    timeout=30,
                )
            compose("up", "-d", timeout=180)
            wait_healthy(("router", *NODES), 90)
            for node in self.nodes.values():
                if node.device:
                    node.call("POST", f"/api/v1/devices/{node.device}/connect", {})
                    node.wait_rig_up()
        except (CheckFailed, OSError, KeyError) as e:
            log(f"could not put the lab back in shape: {e}")

    # -- 0: up ------------------------------------------------------------------------

    def up(self) -> str:
        t = time.monotonic()
        compose("up", "-d", timeout=180)
        wait_healthy(("router", *NODES), 90)
        up_s = time.monotonic() - t
        for node in self.nodes.values():
            node.read_token()
            node.register_rig()
        rt = self.a().ok("GET", "/healthz").get("rt") or {}
        return (
            f"router and both nodes healthy {up_s:.1f} s after `up -d`, rigs linked; "
            f"the nodes' scheduling: {rt.get('policy')}, memory locked: {rt.get('mlockall')}"
        )

    # -- 1: both nodes through the router ----------------------------------------------

    def visible(self) -> str:
        z = open_zenoh(self.router_port, 10)
        try:
            t = time.monotonic()
            seen = wait_for(
                "liveliness of both nodes at the router",
                10,
                lambda: live if (live := live_nodes(z)) >= set(NODES) else None,
            )
            lively_s = time.monotonic() - t
            replies = {}
            for r in z.get("pendulab/*/sessions", timeout=5.0):
                if r.ok:
                    replies[str(r.ok.key_expr).split("/")[1]] = json.loads(r.ok.payload.to_bytes())
            require(
                set(NODES) <= set(replies),
                f"session queryable answered for {sorted(replies)}, not both nodes",
            )
        finally:
            close(z)
        return (
            f"liveliness pendulab/* → {sorted(seen)} ({lively_s:.2f} s); "
            f"get pendulab/*/sessions → one reply per node {sorted(replies)}"
        )

    # -- 1b: one dashboard over both sites, in Chromium --------------------------------

    def dashboard_over_sites(self) -> str:
        """rig-a's dashboard, in Debian's Chromium on the host (its published port), shows
        rig-b's session from zenoh, sends its start and stop to rig-b itself with rig-b's
        token (rig-b admits rig-a's page by PENDULAB_ALLOWED_ORIGINS), plots it live, and
        links to rig-b's own dashboard."""
        # The checks' venv has playwright (run.sh).
        from playwright.sync_api import Error as PageError
        from playwright.sync_api import expect, sync_playwright

        a, b = self.a(), self.b()
        doc = b.ok("POST", "/api/v1/sessions", {"preset": "table1", "maneuver": {"duration_s": 60.0}})
        sid = str(doc["id"])
        try:
            def listed() -> dict | None:
                s = a.ok("GET", "/api/v1/sites")
                seen = any(
                    x["node"] == "rig-b" and any(y["id"] == sid for y in x["sessions"]) for x in s["sites"]
                )
                return s if seen else None

            t = time.monotonic()
            sites = wait_for("rig-b's session in rig-a's GET /api/v1/sites", 10, listed)
            listed_s = time.monotonic() - t
            urls = {x["node"]: x.get("url") for x in sites["sites"]}
            require(urls.get("rig-b") == b.base, f"rig-b advertises {urls.get('rig-b')}, not {b.base}")
            exe = os.environ.get("CHROMIUM", "/usr/bin/chromium")
            require(Path(exe).exists(), f"{exe} is missing: apt-get install -y chromium")
            try:
                with sync_playwright() as pw:
                    browser = pw.chromium.launch(executable_path=exe, args=["--headless", "--no-sandbox"])
                    try:
                        page = browser.new_page()
                        page.set_default_timeout(20_000)
                        errors: list[str] = []
                        page.on("pageerror", lambda e: errors.append(str(e)))
                        page.on(
                            "console",
                            lambda m: errors.append(m.text)
                            if m.type == "error" and "Failed to load resource" not in m.text
                            else None,
                        )
                        page.goto(f"{a.base}/#/sites")
                        page.wait_for_selector('body[data-ready="true"]')
                        page.fill("#token", a.token)
                        page.click('#login button[type="submit"]')
                        row = f'article.site[data-node="rig-b"] tr[data-session="{sid}"]'
                        page.wait_for_selector(row)
                        page.click(f"{row} a")
                        page.wait_for_selector(".remote-session")
                        href = page.get_attribute(".remote-session a.open-remote", "href")
                        require(href == f"{b.base}/#/s/{sid}", f"the link to rig-b is {href}")
                        # The command goes to rig-b, which asks for a token of its own.
                        page.click('[data-remote-action="start"]')
                        page.fill("#remote-token", b.token)
                        page.click('form.remote-login button[type="submit"]')
                        expect(page.locator(".remote-verdict")).to_have_attribute("data-outcome", "accepted")
                        state = b.ok("GET", f"/api/v1/sessions/{sid}")["state"]
                        require(state == "running", f"rig-b's session is {state} after the page's start")

                        # Polled from Python: the page's CSP forbids the eval that an expression
                        # given to wait_for_function needs at each poll.
                        def received() -> int:
                            v = page.get_attribute(".remote-session .plot-box", "data-received")
                            return int(v or 0)

                        t = time.monotonic()
                        n0 = wait_for("1000 remote samples in rig-a's plot", 20, lambda: (n := received()) > 1000 and n)
                        first_s = time.monotonic() - t
                        time.sleep(2.0)
                        n1 = received()
                        require(n1 > n0 + 500, f"the remote plot stalled: {n0} then {n1} samples 2 s later")
                        page.click('[data-remote-action="stop"]')
                        expect(page.locator("[data-remote-state]")).to_have_text("stopped")
                        state = b.ok("GET", f"/api/v1/sessions/{sid}")["state"]
                        require(state == "stopped", f"rig-b's session is {state} after the page's stop")
                        require(not errors, f"the page logged errors: {errors}")
                    finally:
                        browser.close()
            except (PageError, AssertionError) as e:
                # A wait or an expectation in the page that did not hold: one failed check.
                raise CheckFailed(f"rig-a's page: {str(e).splitlines()[0]}") from e
        finally:
            b.call("DELETE", f"/api/v1/sessions/{sid}", timeout=15)
        return (
            f"rig-b's session in rig-a's sites {listed_s:.2f} s after it was made; rig-a's Sites view "
            f"in Chromium started and stopped it on rig-b with rig-b's token, and plotted it live "
            f"(1000 samples {first_s:.1f} s after the start, {n1 - n0} more in 2 s); linked to {b.base}"
        )

    # -- 2: a device session to the end on each node -----------------------------------

    def sessions_to_the_end(self) -> str:
        # The shortened Table 1 stair of the e2e rig test: 18 stages of 0.3 s, 7 s in all.
        maneuver = {"duration_s": 7.0, "schedule": {"dwell_s": 0.3}}
        z = open_zenoh(self.router_port, 10)
        try:
            tele = Telemetry(z)
            for node in self.nodes.values():
                node.new_session(maneuver)
            for node in self.nodes.values():
                node.start()
            figures = []
            for node in self.nodes.values():
                doc = node.wait_ended(90)
                require(
                    doc["state"] == "finished", f"{node.name}'s run ended {doc['state']}: {doc.get('reason')}"
                )
                run = node.run(doc["run_id"])
                want = expected_samples(run)
                require(
                    run["samples"] == want, f"{node.name}: {run['samples']} samples recorded, {want} expected"
                )
                s = run["summary"]
                figures.append(
                    f"{node.name}: finished, {run['samples']}/{want} samples, final θ1 "
                    f"{s['final_state'][0]:.3f} rad, max |θ2−π/2| {s['max_theta2_dev']:.3f} rad, "
                    f"{loop_figures(node)}, "
                    f"{tele.samples.get(node.name, 0)} samples seen through the router"
                )
                require(
                    tele.samples.get(node.name, 0) > 0,
                    f"no telemetry of {node.name} reached the router's client",
                )
        finally:
            close(z)
        return "; ".join(figures)

    # -- 3: the router restarted ----------------------------------------------------------

    def router_restart(self) -> str:
        for node in self.nodes.values():
            node.new_session(hold(15.0))
            node.start()
        z = open_zenoh(self.router_port, 10)
        tele = Telemetry(z)
        for n in NODES:
            tele.wait_first_after(n, time.monotonic(), 5)
        close(z)
        time.sleep(1.0)
        t_stop = time.monotonic()
        sh("docker", "stop", "-t", "5", container("router"), timeout=30)
        sh("docker", "start", container("router"), timeout=30)
        # From here the router's process runs: what follows is the lab's to do.
        t_up = time.monotonic()
        z = open_zenoh(self.router_port, ROUTER_REJOIN_S)
        try:
            tele = Telemetry(z)
            rejoin = {}
            for n in NODES:
                got = tele.wait_first_after(n, t_up, ROUTER_REJOIN_S - (time.monotonic() - t_up))
                rejoin[n] = got - t_up
            figures = [f"router stopped and started in {t_up - t_stop:.1f} s"]
            figures += [f"{n}'s telemetry through it {rejoin[n]:.2f} s after its start" for n in NODES]
        finally:
            close(z)
        for node in self.nodes.values():
            doc = node.wait_ended(90)
            require(
                doc["state"] == "finished",
                f"{node.name}'s run across the router's restart ended {doc['state']}: {doc.get('reason')}",
            )
            run = node.run(doc["run_id"])
            want = expected_samples(run)
            require(
                run["samples"] == want, f"{node.name}: {run['samples']} samples recorded, {want} expected"
            )
        return "; ".join(figures) + f"; both runs finished with every sample (bound {ROUTER_REJOIN_S:g} s)"

    # -- 4: a node cut off the lab network -------------------------------------------

    def network_cut(self) -> str:
        a, b = self.a(), self.b()
        for node in (a, b):
            node.new_session(hold(20.0))
            node.start()
        z = open_zenoh(self.router_port, 10)
        try:
            tele = Telemetry(z)
            for n in NODES:
                tele.wait_first_after(n, time.monotonic(), 5)
            time.sleep(1.0)
            cid = container("rig-a")
            sh("docker", "network", "disconnect", lab_network(), cid, timeout=30)
            t_cut = time.monotonic()
            try:
                time.sleep(CUT_S)
            finally:
                sh("docker", "network", "connect", "--alias", "rig-a", lab_network(), cid, timeout=30)
            t_heal = time.monotonic()
            # The cut was real (nothing of rig-a a second into it), and rig-b went on.
            during_a = tele.count_between("rig-a", t_cut + 1.0, t_heal)
            during_b = tele.count_between("rig-b", t_cut + 1.0, t_heal)
            require(during_a == 0, f"{during_a} messages of rig-a reached the router while it was cut off")
            require(
                during_b > 0,
                f"rig-b's telemetry stopped while rig-a was cut off "
                f"(rig-b's session: {b.state().get('state')}, {b.state().get('reason')})",
            )
            try:
                resumed = tele.wait_first_after("rig-a", t_heal, CUT_RESUME_S) - t_heal
            except CheckFailed as e:
                status, doc = a.call("GET", f"/api/v1/sessions/{a.session}")
                raise CheckFailed(
                    f"{e} (rig-a's session: {doc.get('state') if status == 200 else status}, "
                    f"{(doc or {}).get('reason')})"
                ) from e
        finally:
            close(z)
        figures = [
            f"cut {t_heal - t_cut:.1f} s; rig-a's telemetry back {resumed:.2f} s after the heal "
            f"(bound {CUT_RESUME_S:g} s), rig-b's {during_b} messages went on during the cut"
        ]
        wait_for("rig-a's REST API after the heal", 20, a.healthz)
        for node in (a, b):
            doc = node.wait_ended(90)
            require(
                doc["state"] == "finished",
                f"{node.name}'s run across the cut ended {doc['state']}: {doc.get('reason')} "
                f"({loop_figures(node)})",
            )
            run = node.run(doc["run_id"])
            want = expected_samples(run)
            lost = want - run["samples"]
            figures.append(
                f"{node.name}: {run['samples']}/{want} samples recorded ({lost} lost; {loop_figures(node)})"
            )
            require(lost == 0, f"{node.name}: {lost} samples lost ({run['samples']} of {want})")
        return "; ".join(figures)

    # -- 5: a rig's emulator killed -----------------------------------------------------

    def emulator_killed(self) -> str:
        b = self.b()
        b.new_session(hold(20.0))
        b.start()
        time.sleep(2.0)
        require(b.state()["state"] == "running", f"rig-b's run is not running: {b.state()}")
        sh("docker", "kill", container("rig-b-emu"), timeout=30)
        t_kill = time.monotonic()
        doc = b.wait_ended(5)
        seen_s = time.monotonic() - t_kill
        require(doc["state"] == "faulted", f"rig-b's run ended {doc['state']}: {doc.get('reason')}")
        reason = doc.get("reason") or ""
        m = re.search(r"no frame for ([0-9.]+) ms", reason)
        require(m is not None and reason.startswith("device link lost"), f"not the link's fault: {reason!r}")
        silent_ms = float(m.group(1)) if m else float("nan")
        # The loop checks the age once a period: the bound is the age plus the longest
        # period this run had.
        longest_ms = b.ok("GET", f"/api/v1/sessions/{b.session}/stats")["period_us"]["max"] / 1000
        bound_ms = MAX_MEASUREMENT_AGE_MS + longest_ms
        require(
            silent_ms <= bound_ms,
            f"faulted after {silent_ms} ms of silence, beyond the {MAX_MEASUREMENT_AGE_MS} ms "
            f"age + the longest period {longest_ms:.0f} ms",
        )
        require(seen_s <= EMU_FAULT_S, f"the fault took {seen_s:.2f} s to show over REST")
        run = b.run(doc["run_id"])
        compose("up", "-d", "rig-b-emu", timeout=60)
        b.call("POST", f"/api/v1/devices/{b.device}/connect", {})
        b.wait_rig_up()
        return (
            f"rig-b faulted after {silent_ms:.1f} ms without a frame (bound "
            f"{MAX_MEASUREMENT_AGE_MS} ms + the run's longest period {longest_ms:.0f} ms), "
            f"seen over REST {seen_s:.2f} s after the kill; "
            f"reason {reason!r}; {run['samples']} samples kept; rig back up"
        )

    # -- 6: a node's container killed --------------------------------------------------

    def node_killed(self) -> str:
        a, b = self.a(), self.b()
        for node in (a, b):
            node.new_session(hold(15.0))
            node.start()
        time.sleep(3.0)
        run_a = a.state()["run_id"]
        z = open_zenoh(self.router_port, 10)
        try:
            require("rig-a" in live_nodes(z), "rig-a is not live at the router before the kill")
            steps_before = a.ok("GET", f"/api/v1/sessions/{a.session}/stats")["steps"]
            cid = container("rig-a")
            t_kill = time.monotonic()
            sh("docker", "kill", cid, timeout=30)
            wait_for(
                "rig-a's liveliness gone at the router",
                LIVELINESS_GONE_S,
                lambda: "rig-a" not in live_nodes(z),
                every=0.1,
            )
            gone_s = time.monotonic() - t_kill
            require("rig-b" in live_nodes(z), "rig-b left the router with rig-a")
        finally:
            close(z)
        doc = b.wait_ended(90)
        require(doc["state"] == "finished", f"rig-b's run ended {doc['state']}: {doc.get('reason')}")
        run_b = b.run(doc["run_id"])
        require(
            run_b["samples"] == expected_samples(run_b),
            f"rig-b: {run_b['samples']} of {expected_samples(run_b)} samples",
        )
        # The node comes back on its volume: the killed run is closed in its store.
        compose("up", "-d", "rig-a", timeout=60)
        wait_healthy(("rig-a",), 60)
        run = a.run(run_a)
        require(
            run["state"] == "stopped" and run.get("reason") == "server exited",
            f"rig-a's killed run is {run['state']} ({run.get('reason')})",
        )
        require(run["samples"] > 0, "rig-a's killed run kept no sample")
        a.wait_rig_up()
        dev = a.device_doc()
        # The killed run's session came back idle, holding the rig (new_session deletes it).
        require(a.state()["state"] == "idle", f"rig-a's session came back {a.state()['state']}")
        # Steps read just before the kill, against what the store kept: the recorder's
        # unflushed batch at the kill is what a crash may lose.
        return (
            f"rig-a's liveliness token left the router {gone_s:.2f} s after `docker kill` "
            f"(bound {LIVELINESS_GONE_S:g} s); rig-b's run finished with all "
            f"{run_b['samples']} samples; rig-a restarted on its volume: its run is stopped "
            f"('server exited') with {run['samples']} samples kept, {steps_before} steps "
            f"read just before the kill; its rig up again"
            f"{', device fault ' + str(dev.get('fault')) if dev.get('fault') else ''}"
        )

    # -- 7: down and up -------------------------------------------------------------------

    def down_up(self) -> str:
        before = {n: node.runs() for n, node in self.nodes.items()}
        compose("down", "-t", "10", timeout=120)
        compose("up", "-d", timeout=180)
        wait_healthy(("router", *NODES), 90)
        after = {n: node.runs() for n, node in self.nodes.items()}
        for n in NODES:
            missing = {r: s for r, s in before[n].items() if after[n].get(r) != s}
            require(not missing, f"{n}: runs missing or changed after down/up: {missing}")
        for node in self.nodes.values():
            node.wait_rig_up()
        return (
            "; ".join(f"{n}: {len(before[n])} runs, all kept with their samples" for n in NODES)
            + "; rigs re-linked from the store"
        )

    def report(self) -> int:
        passed = sum(ok for _, ok, _ in self.results)
        failed = len(self.results) - passed
        print("\n== summary", flush=True)
        for name, ok, text in self.results:
            print(f"{'PASS' if ok else 'FAIL'} {name}: {text}")
        print(f"total {time.monotonic() - T0:.0f} s")
        print(f"{passed} passed, {failed} failed", flush=True)
        return 1 if failed else 0


def main() -> int:
    lab = Lab()
    lab.check("the lab comes up (router, two nodes, two emulated rigs)", lab.up)
    if not lab.results[-1][1]:
        for name in (
            "both nodes visible through the router",
            "a node's dashboard shows the other's session live and drives it (Chromium)",
            "a device session to the end on each node",
            "the router restarted is rejoined",
            "a node cut off the network",
            "a rig's emulator killed",
            "a node's container killed",
            "down and up keep the runs",
        ):
            lab.results.append((name, False, "not run: the lab did not come up"))
        return lab.report()
    lab.check("both nodes visible through the router", lab.visible)
    lab.check("a node's dashboard shows the other's session live and drives it (Chromium)", lab.dashboard_over_sites)
    lab.check("a device session to the end on each node", lab.sessions_to_the_end)
    lab.check("the router restarted is rejoined", lab.router_restart)
    lab.check("a node cut off the network", lab.network_cut)
    lab.check("a rig's emulator killed", lab.emulator_killed)
    lab.check("a node's container killed", lab.node_killed)
    lab.check("down and up keep the runs", lab.down_up)
    return lab.report()


if __name__ == "__main__":
    sys.exit(main())
