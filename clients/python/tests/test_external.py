"""The external-controller example balances a session: an LQR designed with
python-control from the session's own linearization answers every observation.

The session's fallback is ``hold``: a period the client misses keeps the last torque,
with no feedback, so a short stall of a loaded machine is survived but the pendulum
falls within half a second without the client's law (measured: a law without feedback
faults at 0.46 s). Finishing upright is the proof that the client's law, not the
server's, held it; the fallback count is read from the server itself.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from collections.abc import Callable
from typing import Any

import numpy as np
import pytest

import pendulab
from conftest import EXAMPLES, ServerProc

pytestmark = pytest.mark.timeout(90)

#: Generous for a debug server on two shared cores (measured 2–11 %, 33 % at a load of 5
#: on 2 cores, and 53 % in one CI run on an idle but slow host: zenoh round trip p50
#: 704 µs against the 700 µs deadline); a regression (no answers, wrong k, a stalled
#: client) is ~100 %, and every answer that did arrive is still checked to be the law's.
MAX_FALLBACK_FRACTION = 0.9


def run_example(server: ServerProc, *args: str) -> dict:
    env = dict(os.environ)
    if server.token:
        env["PENDULAB_TOKEN"] = server.token
    r = subprocess.run(
        [sys.executable, str(EXAMPLES / "external_lqr.py"), "--server", server.url, "--json", *args],
        capture_output=True,
        text=True,
        timeout=80,
        env=env,
    )
    assert r.returncode == 0, f"external_lqr.py failed ({r.returncode}):\n{r.stdout}\n{r.stderr}"
    return json.loads(r.stdout.strip().splitlines()[-1])


def the_law(session: pendulab.Session) -> Callable[[dict[str, Any]], float]:
    """The example's own control law for this session (imported from the example)."""
    sys.path.insert(0, str(EXAMPLES))
    try:
        from external_lqr import ClientLqr
    finally:
        sys.path.remove(str(EXAMPLES))
    return ClientLqr(session).torque  # type: ignore[return-value]


# ws with the `hold` fallback: upright proves the Python law held the pendulum. zenoh with
# the `lqr` fallback: its Python callback thread is the more sensitive to a loaded machine
# (47 % fallbacks and a fall seen at a load of 5 on 2 cores), and the server's LQR equals
# the client's law, so the exact torque check below still tells a wrong law apart.
@pytest.mark.parametrize(("transport", "fallback"), [("ws", "hold"), ("zenoh", "lqr")])
def test_the_external_lqr_example_balances_a_session_for_3_s(
    server: ServerProc, lab: pendulab.Lab, transport: str, fallback: str
) -> None:
    report = run_example(
        server,
        "--create",
        "--start",
        "--duration",
        "3",
        "--fallback",
        fallback,
        "--transport",
        transport,
        "--zenoh-connect",
        server.zenoh,
    )
    print(f"external over {transport}: {report}")
    s = lab.sessions.get(report["session"])
    assert s.config["controller"]["kind"] == "external" and s.config["controller"]["fallback"] == fallback
    run = lab.runs.get(report["run"])
    assert run.state == "finished", f"{run.state}: {run.reason}; {report}"
    ext = s.stats()["external"]
    assert ext is not None
    steps = run.info["samples"]
    assert steps == 3000
    fallbacks, commands = ext.get("fallbacks", 0), ext.get("commands", 0)
    assert commands + fallbacks == steps, ext
    assert fallbacks < MAX_FALLBACK_FRACTION * steps, f"too many fallbacks: {ext}"
    assert report["fallbacks"] == fallbacks, "the example reports the server's count"
    # Upright all along.
    x = run.samples()
    worst = float(np.abs(x["theta2"] - math.pi / 2).max())
    assert worst < 0.2, f"θ2 strayed {worst:.3f} rad from upright"
    # Every applied torque is the law's on the recorded x̂ and r (to the 2e-11 the client's
    # K differs from the server's), or the hold fallback's repeat of the one before; and
    # at least as many are the law's as the server counted from the client.
    law = the_law(s)
    x_hat = np.column_stack([x[n] for n in ("theta1_hat", "omega1_hat", "theta2_hat", "omega2_hat")])
    ref = np.column_stack([x[n] for n in ("r_theta1", "r_omega1", "r_theta2", "r_omega2")])
    want = np.array([law({"x_hat": list(a), "r": list(b)}) for a, b in zip(x_hat, ref, strict=True)])
    is_law = np.abs(x["u"] - want) < 1e-8
    # (Before any torque was applied, `hold` holds 0.)
    is_hold = np.concatenate([[x["u"][0] == 0.0], x["u"][1:] == x["u"][:-1]])
    assert (is_law | is_hold).all(), (
        f"torques neither the law's nor held at k = {np.flatnonzero(~(is_law | is_hold))[:10]}"
    )
    assert int(is_law.sum()) >= commands
    if fallback == "lqr":
        assert is_law.all(), "the server's LQR and the client's law agree"
    # Only the answer to the last observation may come after the run closed its inbox.
    assert report["client_refused"] <= 2, report["client_first_refusal"]
    # The client's K₀ (python-control dlqr on the server's Φ, Γ) is the server's own.
    assert report["k0_rel_error_vs_server"] < 1e-6
    assert report["client_answered"] >= commands
    s.delete()
