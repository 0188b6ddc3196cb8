#!/usr/bin/env python3
"""An external controller in Python: a session's loop asks this script for every torque.

The session's controller is ``{"kind": "external", …}``: each period the server
publishes an observation (measured angles y_k, its EKF estimate x̂_k, the reference r_k)
and waits up to ``deadline_us`` for ``{"k": k, "u": u_k}``; a late or missing torque
takes the session's fallback and is counted (``GET …/stats`` → ``external.fallbacks``).

The law is the paper's, designed here with python-control from the session's own
linearization:

- ``GET …/analysis`` gives Φ, Γ and H at the maneuver's initial θ1 (eqs. 16–20);
  ``POST /api/v1/analysis`` the same at each further point pⱼ of the gain schedule
  (pⱼ = θ1_initial + j·step, the last one θ1_final, as the server schedules it).
- ``control.dlqr(Φⱼ, Γⱼ, ρHᵀH, η)`` gives Kⱼ (eqs. 27–30, 41–42); K₀ is checked against
  the server's own K for the same weights.
- ``u_k = u0(r1) − Kⱼ (x̂_k − r_k)`` (eq. 24), with u0(θ1) = (m1/2 + m2) g l1 cos θ1
  (eq. 3 with g; eq. 22) and j the grid point the reference r1 is approached from.

Over the WebSocket (default) it reads observations on ``…/stream?observations=true``
and answers on the same socket; with ``--transport zenoh`` it subscribes to
``…/observation`` and puts on ``…/cmd/torque`` from zenoh's callback (zenoh puts carry no
token, so the session must take zenoh commands: ``"commands": {"zenoh": true}``, which
``--create`` sets and which it turns on for an existing session of this token's).

    python external_lqr.py --server http://127.0.0.1:8080 --create --duration 3 --start
    python external_lqr.py --server … --session ID --transport zenoh --zenoh-connect tcp/127.0.0.1:7447

It prints what the server counted (observations, torques applied, fallbacks) and how
the run ended; ``--json`` prints the same as one JSON document.
"""

from __future__ import annotations

import argparse
import bisect
import json
import math
import sys
import time
from dataclasses import dataclass
from typing import Any

import control
import numpy as np

import pendulab


@dataclass(frozen=True)
class GainPoint:
    """One grid point of the schedule: where it was linearized and the gain designed there."""

    theta1: float
    k_gain: tuple[float, float, float, float]


def grid(start: float, end: float, step: float) -> list[float]:
    """pⱼ from ``start`` to ``end`` spaced at most ``step``, the last one exactly ``end``
    (the server's rule, ``control/src/schedule.rs``)."""
    span = end - start
    n = max(math.ceil(abs(span) / step - 1e-9), 0)
    sign = 1.0 if span >= 0 else -1.0
    return [start + sign * step * j for j in range(n)] + [end]


class ClientLqr:
    """The gain-scheduled LQR of a session, designed on the client."""

    def __init__(self, session: pendulab.Session, rho: float | None = None, eta: float | None = None) -> None:
        cfg = session.config
        spec = cfg["controller"]
        if spec["kind"] != "external":
            raise SystemExit(f"session {session.id} runs the {spec['kind']} controller, not external")
        if not spec.get("send_estimate", True):
            raise SystemExit(
                "the session does not send its estimate x̂ (send_estimate: false); this law needs it"
            )
        self.rho = spec["rho"] if rho is None else rho
        self.eta = spec["eta"] if eta is None else eta
        p = cfg["params"]
        # eq. (3) with g, at θ2 = π/2, ω = 0: the torque that holds the arm at θ1 (eq. 22).
        self._u0_scale = (0.5 * p["m1"] + p["m2"]) * p["g"] * p["l1"]
        m = cfg["maneuver"]
        first = session.analysis()  # GET …/analysis: the initial θ1, the session's own config
        points = grid(m["initial"][0], m["final"][0], m["schedule"]["step_rad"])
        lins = [first] + [session.lab.analysis(config=cfg, theta1=th) for th in points[1:]]
        self.points = [GainPoint(a.theta1, self._design(a)) for a in lins]
        self.start = points[0]
        self.step = m["schedule"]["step_rad"]
        # The server designs its fallback LQR with the spec's ρ, η: the same K₀.
        server_k = first.K
        self.k0_rel_error = float(
            np.max(np.abs(np.array(self.points[0].k_gain) - server_k)) / np.max(np.abs(server_k))
        )
        self._ascending = points[-1] >= points[0]
        self._keys = (
            [pt.theta1 for pt in self.points] if self._ascending else [-pt.theta1 for pt in self.points]
        )

    def _design(self, a: pendulab.Analysis) -> tuple[float, float, float, float]:
        q1 = self.rho * a.H.T @ a.H  # eq. (41): Q1 = ρ HᵀH
        k_gain, _s, _e = control.dlqr(a.Phi, a.Gamma, q1, np.array([[self.eta]]))  # eq. (42): Q2 = η
        k = np.asarray(k_gain, dtype=float).reshape(4)
        return (float(k[0]), float(k[1]), float(k[2]), float(k[3]))

    def gain_for(self, r1: float) -> GainPoint:
        """The grid point the reference ``r1`` is approached from: the one before the
        first point at or beyond ``r1`` (the stair rule's stage j uses pⱼ for r = pⱼ₊₁)."""
        key = r1 if self._ascending else -r1
        i = bisect.bisect_left(self._keys, key - 1e-9)
        return self.points[min(max(i - 1, 0), len(self.points) - 1)]

    def torque(self, obs: pendulab.types.ObservationMsg) -> float:
        """u = u0(r1) − K (x̂ − r)  (eq. 24)."""
        x, r = obs["x_hat"], obs["r"]
        if x is None:
            raise ValueError("observation without x_hat")
        k = self.gain_for(r[0]).k_gain
        fb = k[0] * (x[0] - r[0]) + k[1] * (x[1] - r[1]) + k[2] * (x[2] - r[2]) + k[3] * (x[3] - r[3])
        return float(self._u0_scale * math.cos(r[0]) - fb)


def serve_ws(session: pendulab.Session, law: ClientLqr, start: bool, idle_timeout: float) -> dict[str, Any]:
    """Answers observations on the session's WebSocket until its run ends.

    A torque the server refuses is answered with an ``error`` message and counted: the
    answer to the run's last observation can arrive after the run has closed its inbox.
    """
    answered = gaps = refused = 0
    first_refusal: str | None = None
    last_k: int | None = None
    # Telemetry is not needed here: one batch a second of the step index only.
    with session.stream(observations=True, batch_hz=1, decimation=1000, fields="k", queue=16) as s:
        # The run to follow: the one started here, or (waiting for someone else to start
        # it) the next one announced.
        run_id = session.start().run_id if start else None
        while True:
            msg = s.recv(timeout=idle_timeout)
            if msg["type"] == "observation":
                s.torque(msg["k"], law.torque(msg))
                if last_k is not None and msg["k"] != last_k + 1:
                    gaps += 1
                last_k = msg["k"]
                answered += 1
            elif msg["type"] == "event":
                if msg["event"] == "run_started" and run_id is None:
                    run_id = msg.get("run")
                elif msg["event"] == "session_closed":
                    break
                elif msg["event"] == "run_ended" and msg.get("run") == run_id:
                    break
            elif msg["type"] == "error":
                refused += 1
                first_refusal = first_refusal or msg["message"]
    return {"answered": answered, "gaps": gaps, "refused": refused, "first_refusal": first_refusal}


def serve_zenoh(
    session: pendulab.Session, law: ClientLqr, start: bool, connect: str, node: str | None, timeout: float
) -> dict[str, Any]:
    """Answers observations over zenoh until the session's run ends."""
    from pendulab.zenoh_link import ZenohController

    node = node or session.lab.health()["node"]
    with ZenohController(session.id, connect, node, law.torque) as z:
        if start:
            session.start()
        session.wait(timeout=timeout)
        if z.error is not None:
            raise z.error
        # zenoh puts are not answered: a refused torque shows only in the server's log.
        return {"answered": z.answered, "gaps": z.gaps, "refused": 0, "first_refusal": None}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--server", default="http://127.0.0.1:8080", help="the lab's URL")
    ap.add_argument(
        "--token", help="bearer token (default: PENDULAB_TOKEN, then ./pendulab-data/admin.token)"
    )
    who = ap.add_mutually_exclusive_group(required=True)
    who.add_argument("--session", help="an existing session whose controller is external")
    who.add_argument("--create", action="store_true", help="create an external-controller session (Table 1)")
    ap.add_argument("--duration", type=float, default=3.0, help="--create: maneuver duration (s)")
    ap.add_argument(
        "--deadline-us", type=int, default=900, help="--create: how long the loop waits for u_k (µs)"
    )
    ap.add_argument(
        "--fallback",
        default="hold",
        choices=["hold", "zero", "lqr"],
        help="--create: what stands in for a late torque (hold: the last one; lqr would balance on its own)",
    )
    ap.add_argument("--start", action="store_true", help="start the session once connected")
    ap.add_argument("--transport", default="ws", choices=["ws", "zenoh"])
    ap.add_argument(
        "--zenoh-connect", default="tcp/127.0.0.1:7447", help="the server's --zenoh-listen endpoint"
    )
    ap.add_argument("--node", help="zenoh node name (default: the server's, from /healthz)")
    ap.add_argument("--rho", type=float, help="LQR state weight ρ (default: the session's)")
    ap.add_argument("--eta", type=float, help="LQR input weight η (default: the session's)")
    ap.add_argument("--timeout", type=float, default=120.0, help="give up after this long (s)")
    ap.add_argument("--json", action="store_true", help="print the report as JSON")
    a = ap.parse_args(argv)

    with pendulab.Lab(a.server, a.token) as lab:
        if a.create:
            session = lab.sessions.create(
                controller={"kind": "external", "deadline_us": a.deadline_us, "fallback": a.fallback},
                maneuver={"duration_s": a.duration},
                # zenoh puts carry no token: a session takes them only when its owner says so.
                commands={"zenoh": a.transport == "zenoh"},
            )
        else:
            session = lab.sessions.get(a.session)
            if a.transport == "zenoh" and not session.zenoh_commands:
                print(f"session {session.id}: turning on zenoh commands (its owner may)", file=sys.stderr)
                session.patch(commands={"zenoh": True})
        t0 = time.monotonic()
        law = ClientLqr(session, a.rho, a.eta)
        design_s = time.monotonic() - t0
        if a.transport == "ws":
            client = serve_ws(session, law, a.start, idle_timeout=min(a.timeout, 30.0))
        else:
            client = serve_zenoh(session, law, a.start, a.zenoh_connect, a.node, a.timeout)
        run = session.wait(timeout=a.timeout)
        ext: dict[str, Any] = dict(session.stats().get("external") or {})
        summary: dict[str, Any] = dict(run.summary or {})
        steps = summary.get("steps", 0)
        report = {
            "session": session.id,
            "run": run.id,
            "transport": a.transport,
            "state": run.state,
            "reason": run.reason,
            "steps": steps,
            "observations": ext.get("observations", 0),
            "commands": ext.get("commands", 0),
            "fallbacks": ext.get("fallbacks", 0),
            "late_commands": ext.get("late_commands", 0),
            "fallback_fraction": (ext.get("fallbacks", 0) / steps) if steps else None,
            "rtt_us": ext.get("rtt_us"),
            "max_theta2_dev_rad": summary.get("max_theta2_dev"),
            "final_theta1_rad": (summary.get("final_state") or [None])[0],
            "client_answered": client["answered"],
            "client_gaps": client["gaps"],
            "client_refused": client["refused"],
            "client_first_refusal": client["first_refusal"],
            "rho": law.rho,
            "eta": law.eta,
            "gain_points": len(law.points),
            "k0_rel_error_vs_server": law.k0_rel_error,
            "design_s": design_s,
        }
    if a.json:
        print(json.dumps(report))
    else:
        rtt = report["rtt_us"] or {}
        print(
            f"external LQR over {a.transport}: run {run.id} {run.state}"
            f"{' (' + run.reason + ')' if run.reason else ''}; {steps} steps, "
            f"{report['commands']} torques applied, {report['fallbacks']} fallbacks "
            f"({100 * (report['fallback_fraction'] or 0):.1f} %), {report['late_commands']} late; "
            f"rtt p50 {rtt.get('p50', 0):.0f} µs p99 {rtt.get('p99', 0):.0f} µs; "
            f"max |θ2 − π/2| {report['max_theta2_dev_rad']:.4f} rad; "
            f"K₀ vs the server's: {report['k0_rel_error_vs_server']:.1e} relative"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
