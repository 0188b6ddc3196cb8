#!/usr/bin/env python3
"""Fit a balance policy by the cross-entropy method in the Gymnasium environment, then run
the same policy object offline and as the external controller of an emulated rig.

1. **Fit.** A :class:`pendulab.policy.LinearPolicy` u = clip(−K e, ±limit), e the error to
   upright at rest in RealAIGym's coordinates, four gains. The cross-entropy method
   (Rubinstein; a Gaussian over K, refit each generation to its best ``--elite``
   candidates) scores ``--population`` candidates on ``--episodes`` episodes each, all of
   them at once in one :class:`pendulab.gym.PendubotVectorEnv` (one native call a step):
   starts within ±0.08 rad and ±0.2 rad/s of upright, link 2's mass drawn within ±10 %,
   noise on the observation and the torque, 1.5 s at 500 Hz. A candidate scores its return
   until it falls (an angle more than 0.6 rad from upright), and loses 100 per step not
   balanced.
2. **Environment.** The fitted object, unchanged, balances ``pendulab/Pendubot-v0``
   (``gymnasium.make``) from a tilted start for 3 s.
3. **Offline.** ``core.run_policy`` runs the Table 1 configuration with an external
   controller, at 500 Hz, from the same tilt: each period the native loop calls the policy
   with the EKF's estimate.
4. **Rig** (with ``--server``): ``pendulab emulate-device`` (the CLI, ``--cli``) emulates
   Table 1's rig at 500 Hz from the tilt; the server registers it and a device session
   runs its 3 s maneuver with the policy answering every observation on the WebSocket
   (``pendulab.policy.serve``). The session's fallback is ``hold`` (a late period keeps
   the last torque, no feedback), so a balanced finish is the policy's.

    python cem_balance.py                                     # fit, environment, offline
    python cem_balance.py --server http://127.0.0.1:8080 --cli target/debug/pendulab

``--json`` prints one JSON report: the gains, the fit's time and generations, the
environment's and the offline run's outcome, and the rig session's (fallbacks included).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import threading
import time
from typing import Any

import gymnasium
import httpx
import numpy as np

import pendulab
from pendulab import core
from pendulab.gym import PendubotVectorEnv
from pendulab.policy import LinearPolicy, run_env, run_offline, serve, upright_error

#: The start: upright tilted (RealAIGym's [q1, q2, q̇1, q̇2]).
TILT = (math.pi + 0.05, -0.03, 0.0, 0.0)
#: Fell: an angle this far from upright (rad).
FALLEN_RAD = 0.6
#: Table 1's emulated rig clamps at its preset's u_max, else 5 N·m.
LIMIT_NM = 5.0
DT = 0.002


def fit(
    *, seed: int, generations: int, population: int, elite: int, episodes: int, steps: int
) -> tuple[LinearPolicy, dict[str, Any]]:
    """The cross-entropy method over K (see the module doc)."""
    rng = np.random.default_rng(seed)
    n = population * episodes
    env = PendubotVectorEnv(
        n,
        max_episode_steps=steps + 1,
        dt=DT,
        torque_limit=LIMIT_NM,
        torque_noise=0.02,
        obs_noise=[0.002, 0.002, 0.02, 0.02],
        randomize={"m2": (0.45, 0.55)},
        x0=(math.pi, 0.0, 0.0, 0.0),
        x0_noise=[0.08, 0.08, 0.2, 0.2],
    )
    mean = np.zeros(4)
    std = np.array([60.0, 60.0, 10.0, 10.0])
    history = []
    t0 = time.monotonic()
    best_k, best_score = mean, -math.inf
    for g in range(generations):
        ks = mean + std * rng.standard_normal((population, 4))
        gains = np.repeat(ks, episodes, axis=0)  # plant i runs candidate i // episodes
        policy = LinearPolicy(gains, LIMIT_NM)
        obs, _ = env.reset(seed=seed * 1000 + g)
        ret = np.zeros(n)
        alive = np.ones(n, dtype=bool)
        for _ in range(steps):
            obs, reward, terminated, _, _ = env.step(policy.batch(obs))
            e = upright_error(obs)
            alive &= ~terminated & (np.abs(e[:, 0]) < FALLEN_RAD) & (np.abs(e[:, 1]) < FALLEN_RAD)
            ret += np.where(alive, reward, -100.0)
        score = ret.reshape(population, episodes).mean(axis=1)
        order = np.argsort(score)[::-1]
        elites = ks[order[:elite]]
        mean = elites.mean(axis=0)
        std = elites.std(axis=0) + 0.05 * np.abs(mean) / (1 + g) + 1e-3
        if score[order[0]] > best_score:
            best_score, best_k = float(score[order[0]]), ks[order[0]]
        history.append(float(score[order[0]]))
    # The mean of the last elites is the fit; the best single candidate if it scored better.
    final = LinearPolicy(mean, LIMIT_NM)
    return final, {
        "fit_s": time.monotonic() - t0,
        "generations": generations,
        "plant_steps": generations * n * steps,
        "best_per_generation": history,
        "best_single_k": [float(v) for v in best_k],
    }


def in_env(policy: LinearPolicy, seconds: float = 3.0) -> dict[str, Any]:
    """The policy in ``pendulab/Pendubot-v0`` from the tilt, with observation noise."""
    env = gymnasium.make(
        "pendulab/Pendubot-v0",
        torque_limit=LIMIT_NM,
        obs_noise=[0.002, 0.002, 0.02, 0.02],
        x0=TILT,
        max_episode_steps=int(seconds / DT),
    )
    out = run_env(policy, env, seed=7)
    e = upright_error(out["obs"])
    return {
        "steps": out["steps"],
        "terminated": out["terminated"],
        "final_error": [float(v) for v in e[-1]],
        "max_angle_error_last_s": float(np.abs(e[-int(1 / DT) :, :2]).max()),
    }


def tilt_absolute() -> list[float]:
    """The tilt in pendulab's absolute state (θ1 = q1 − π/2, θ2 = q1 + q2 − π/2)."""
    q1, q2, qd1, qd2 = TILT
    return [q1 - math.pi / 2, qd1, q1 + q2 - math.pi / 2, qd1 + qd2]


def session_parts(deadline_us: int, seconds: float) -> dict[str, Any]:
    """The run configuration of the offline run and the rig session, as merge-patch parts."""
    up = [math.pi / 2, 0.0, math.pi / 2, 0.0]
    return {
        "controller": {"kind": "external", "deadline_us": deadline_us, "fallback": "hold"},
        "maneuver": {"initial": up, "final": up, "duration_s": seconds},
        "loop": {"ts": DT, "u_max": LIMIT_NM},
    }


def offline(policy: LinearPolicy, seconds: float = 3.0) -> dict[str, Any]:
    """The policy as the external controller of a native closed-loop run from the tilt."""
    parts = session_parts(1500, seconds)
    parts["maneuver"]["initial"] = tilt_absolute()
    summary, s = run_offline(policy, core.config(parts))
    assert s is not None
    return {
        "diverged": summary["diverged"],
        "divergence": summary.get("divergence"),
        "steps": summary["steps"],
        "max_theta2_dev": summary["max_theta2_dev"],
        "final_state": summary["final_state"],
    }


def _drain(stream: Any) -> None:
    for _ in stream:
        pass


def start_emulator(cli: str) -> tuple[subprocess.Popen[str], str]:
    """``pendulab emulate-device`` for Table 1 at 500 Hz, held at the tilt until enabled."""
    tilt = ",".join(repr(v) for v in tilt_absolute())
    proc = subprocess.Popen(
        [
            cli,
            "emulate-device",
            "--udp",
            "127.0.0.1:0",
            "--preset",
            "table1",
            "--set",
            f"ts={DT}",
            "--set",
            f"maneuver.initial=[{tilt}]",
            "--torque-limit",
            str(LIMIT_NM),
            "--noise-std",
            "0.0005",
            # A loaded 2-core machine can stall the host's loop for tens of ms.
            "--watchdog-ms",
            "250",
        ],
        stdout=subprocess.PIPE,
        text=True,
    )
    assert proc.stdout is not None
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line:
            break
        if line.startswith("udp: "):
            # Keep draining its stdout so the emulator never blocks on a full pipe.
            threading.Thread(target=_drain, args=(proc.stdout,), daemon=True).start()
            return proc, "udp://" + line.split()[1]
    proc.kill()
    raise RuntimeError("the emulator printed no address within 30 s")


def on_rig(
    policy: LinearPolicy, server: str, token: str | None, cli: str, seconds: float, deadline_us: int
) -> dict[str, Any]:
    """The policy as the external controller of an emulated rig's session."""
    emu, url = start_emulator(cli)
    try:
        with pendulab.Lab(server, token) as lab:
            headers = {"Authorization": f"Bearer {lab.token}"} if lab.token else {}
            r = httpx.post(f"{lab.url}/api/v1/devices", json={"url": url}, headers=headers, timeout=30)
            r.raise_for_status()
            device = r.json()["id"]
            # The link is up once the rig has said Hello.
            for _ in range(100):
                d = httpx.get(f"{lab.url}/api/v1/devices/{device}", headers=headers, timeout=30).json()
                if d.get("link") == "up":
                    break
                time.sleep(0.1)
            parts = session_parts(deadline_us, seconds)
            session = lab.sessions.create(plant={"kind": "device", "device": device}, **parts)
            try:
                client = serve(policy, session, start=True)
                run = session.wait(timeout=60)
                ext = dict(session.stats().get("external") or {})
                summary = dict(run.summary or {})
            finally:
                session.delete()
                httpx.delete(f"{lab.url}/api/v1/devices/{device}", headers=headers, timeout=30)
    finally:
        emu.terminate()
        try:
            emu.wait(timeout=10)
        except subprocess.TimeoutExpired:
            emu.kill()
    steps = summary.get("steps", 0)
    return {
        "state": run.state,
        "reason": run.reason,
        "steps": steps,
        "diverged": summary.get("diverged"),
        "max_theta2_dev": summary.get("max_theta2_dev"),
        "final_state": summary.get("final_state"),
        "commands": ext.get("commands", 0),
        "fallbacks": ext.get("fallbacks", 0),
        "fallback_fraction": (ext.get("fallbacks", 0) / steps) if steps else None,
        "rtt_us": ext.get("rtt_us"),
        "policy_calls": policy.calls,
        "client": client,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--generations", type=int, default=20)
    ap.add_argument("--population", type=int, default=48)
    ap.add_argument("--elite", type=int, default=8)
    ap.add_argument("--episodes", type=int, default=4, help="episodes per candidate")
    ap.add_argument("--steps", type=int, default=750, help="steps per episode (500 Hz)")
    ap.add_argument("--seconds", type=float, default=3.0, help="length of the checks (s)")
    ap.add_argument("--server", help="a lab server: also balance an emulated rig there")
    ap.add_argument(
        "--token", help="bearer token (default: PENDULAB_TOKEN, then ./pendulab-data/admin.token)"
    )
    ap.add_argument("--cli", default=os.environ.get("PENDULAB_CLI_BIN", "pendulab"), help="the pendulab CLI")
    ap.add_argument(
        "--deadline-us", type=int, default=1500, help="the session's deadline for each torque (µs)"
    )
    ap.add_argument("--save", help="write the fitted policy here (JSON)")
    ap.add_argument("--json", action="store_true", help="print the report as JSON")
    a = ap.parse_args(argv)

    policy, fitted = fit(
        seed=a.seed,
        generations=a.generations,
        population=a.population,
        elite=a.elite,
        episodes=a.episodes,
        steps=a.steps,
    )
    report: dict[str, Any] = {"k": [float(v) for v in policy.k], **fitted}
    if a.save:
        with open(a.save, "w") as f:
            json.dump(policy.to_dict(), f)
    report["env"] = in_env(policy, a.seconds)
    report["offline"] = offline(policy, a.seconds)
    if a.server:
        report["rig"] = on_rig(policy, a.server, a.token, a.cli, a.seconds, a.deadline_us)
    if a.json:
        print(json.dumps(report))
    else:
        print(
            f"fitted K = {np.round(policy.k, 3).tolist()} in {fitted['fit_s']:.1f} s "
            f"({fitted['plant_steps'] / fitted['fit_s'] / 1e6:.1f} M plant-steps/s)"
        )
        env, off = report["env"], report["offline"]
        print(
            f"environment: {env['steps']} steps, terminated {env['terminated']}, "
            f"max angle error over the last second {env['max_angle_error_last_s']:.4f} rad"
        )
        print(f"offline: diverged {off['diverged']}, max |θ2 − π/2| {off['max_theta2_dev']:.4f} rad")
        if "rig" in report:
            rig = report["rig"]
            print(
                f"rig: run {rig['state']}{' (' + rig['reason'] + ')' if rig['reason'] else ''}, "
                f"{rig['steps']} steps, {rig['fallbacks']} fallbacks, "
                f"max |θ2 − π/2| {rig['max_theta2_dev']:.4f} rad"
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
