"""One policy from simulation to the rig: the cross-entropy example fits a balance policy
in the environment, and the same object balances the environment, an offline run and an
emulated rig's session (``pendulab emulate-device`` + a device session on the real
server), answering the rig's observations over the WebSocket.

The rig session's fallback is ``hold``: a period the policy misses keeps the last torque,
with no feedback, and without the policy the tilted pendulum falls (checked here in the
environment), so a balanced finish is the policy's.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import gymnasium
import numpy as np
import pytest

import pendulab  # noqa: F401
from conftest import EXAMPLES, ServerProc
from pendulab import core
from pendulab.policy import LinearPolicy, run_env, run_offline, upright_error

pytestmark = pytest.mark.timeout(180)

#: As the external-controller test: generous for a debug server on two shared cores; a
#: client that never answers in time is 100 %, and then the held torque drops the pendulum.
MAX_FALLBACK_FRACTION = 0.9


def cli_binary(server: ServerProc) -> Path:
    env = os.environ.get("PENDULAB_CLI_BIN")
    if env:
        return Path(env)
    return Path(server.proc.args[0]).parent / "pendulab"  # type: ignore[index]


def test_the_tilted_start_falls_without_a_policy() -> None:
    env = gymnasium.make("pendulab/Pendubot-v0", x0=(math.pi + 0.05, -0.03, 0.0, 0.0), max_episode_steps=1500)
    out = run_env(lambda obs: 0.0, env, seed=0)
    assert np.abs(upright_error(out["obs"])[:, :2]).max() > 0.6


def test_one_policy_object_runs_in_the_env_offline_and_counts_its_calls() -> None:
    k = np.array([-74.0, -62.0, -13.5, -7.0])
    policy = LinearPolicy(k, 5.0)
    env = gymnasium.make(
        "pendulab/Pendubot-v0", torque_limit=5.0, x0=(math.pi + 0.05, -0.03, 0.0, 0.0), max_episode_steps=500
    )
    out = run_env(policy, env, seed=0)
    assert out["truncated"] and np.abs(upright_error(out["obs"][-1])[:2]).max() < 0.02
    up = [math.pi / 2, 0.0, math.pi / 2, 0.0]
    cfg = core.config(
        {
            "controller": {"kind": "external"},
            "maneuver": {
                "initial": [math.pi / 2 + 0.05, 0.0, math.pi / 2 + 0.02, 0.0],
                "final": up,
                "duration_s": 1.0,
            },
            "loop": {"ts": 0.002, "u_max": 5.0},
        }
    )
    summary, samples = run_offline(policy, cfg)
    assert not summary["diverged"] and summary["steps"] == 500
    assert policy.calls == 1000
    # The loop applied the policy's torques (limited by u_max): u_k = policy(x̂_k).
    x_hat = samples["x_hat"]
    rel = np.stack(
        [x_hat[:, 0] + math.pi / 2, x_hat[:, 2] - x_hat[:, 0], x_hat[:, 1], x_hat[:, 3] - x_hat[:, 1]], 1
    )
    np.testing.assert_allclose(samples["u"], policy.batch(rel), rtol=0, atol=1e-12)
    # The policy's errors reach the caller, and a NaN torque is refused by name.
    with pytest.raises(ZeroDivisionError):
        core.run_policy(cfg, lambda obs: 1 / 0)
    with pytest.raises(core.InputError, match="policy"):
        core.run_policy(cfg, lambda obs: float("nan"))
    with pytest.raises(core.ConfigError, match="controller.kind"):
        core.run_policy(core.config(), policy)


def test_the_example_fits_a_policy_that_balances_the_emulated_rig(server: ServerProc) -> None:
    env = dict(os.environ)
    if server.token:
        env["PENDULAB_TOKEN"] = server.token
    cli = cli_binary(server)
    assert cli.is_file(), f"no CLI at {cli} (PENDULAB_CLI_BIN)"
    r = subprocess.run(
        [
            sys.executable,
            str(EXAMPLES / "cem_balance.py"),
            "--generations",
            "12",
            "--server",
            server.url,
            "--cli",
            str(cli),
            "--json",
        ],
        capture_output=True,
        text=True,
        timeout=170,
        env=env,
    )
    assert r.returncode == 0, f"cem_balance.py failed ({r.returncode}):\n{r.stdout}\n{r.stderr}"
    report = json.loads(r.stdout.strip().splitlines()[-1])
    # The fit improved on its first generation and balances the environment from the tilt.
    assert report["best_per_generation"][-1] > report["best_per_generation"][0]
    assert not report["env"]["terminated"] and report["env"]["max_angle_error_last_s"] < 0.05
    assert not report["offline"]["diverged"] and report["offline"]["max_theta2_dev"] < 0.2
    rig = report["rig"]
    assert rig["state"] == "finished", rig
    assert not rig["diverged"] and rig["steps"] == 1500
    assert rig["max_theta2_dev"] < 0.2
    final = rig["final_state"]
    assert abs(final[0] - math.pi / 2) < 0.1 and abs(final[2] - math.pi / 2) < 0.1
    assert rig["commands"] > 0 and rig["fallback_fraction"] < MAX_FALLBACK_FRACTION
    assert rig["client"]["answered"] >= rig["commands"]
    # One object in all three: its calls add up to the env's, the offline run's and the rig's.
    assert (
        rig["policy_calls"] == report["env"]["steps"] + report["offline"]["steps"] + rig["client"]["answered"]
    )
