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

import numpy as np
import pytest

import pendulab
from conftest import EXAMPLES, ServerProc

pytestmark = pytest.mark.timeout(90)

#: Generous for a debug server on two shared cores (measured 2–11 %, and 33 % at a load
#: of 5 on 2 cores); a regression (no answers, wrong k, a stalled client) is ~100 %.
MAX_FALLBACK_FRACTION = 0.5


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


@pytest.mark.parametrize("transport", ["ws", "zenoh"])
def test_the_external_lqr_example_balances_a_session_for_3_s(
    server: ServerProc, lab: pendulab.Lab, transport: str
) -> None:
    report = run_example(
        server,
        "--create",
        "--start",
        "--duration",
        "3",
        "--fallback",
        "hold",
        "--transport",
        transport,
        "--zenoh-connect",
        server.zenoh,
    )
    print(f"external over {transport}: {report}")
    s = lab.sessions.get(report["session"])
    assert s.config["controller"]["kind"] == "external" and s.config["controller"]["fallback"] == "hold"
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
    # The client's K₀ (python-control dlqr on the server's Φ, Γ) is the server's own.
    assert report["k0_rel_error_vs_server"] < 1e-6
    assert report["client_answered"] >= commands
    s.delete()
