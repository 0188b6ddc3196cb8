"""One policy from simulation to the rig.

A policy is any callable ``policy(obs) -> torque``: ``obs`` is RealAIGym's state
``[q1, q2, q̇1, q̇2]`` (a float64 array of 4; q1 from hanging, q2 of link 2 relative to
link 1), the torque a float in N·m at the shoulder. The same object runs, unchanged:

- in the environment: :func:`run_env` (``pendulab/Pendubot-v0``; the observation is the
  plant's state, with the environment's noise);
- offline, in a closed-loop run of a configuration: :func:`run_offline`
  (``core.run_policy``: the native loop calls the policy each period with the EKF's
  estimate x̂_k);
- on a server session as its external controller: :func:`serve` answers each period's
  observation on the session's WebSocket with ``policy(x̂_k)``, within the session's
  ``deadline_us`` (a late answer takes the session's fallback and is counted by the
  server, ``GET …/stats`` → ``external``), against a simulated session or a rig.

:class:`LinearPolicy` is a small one: state feedback about upright at rest.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from . import core

Policy = Callable[[npt.NDArray[np.float64]], float]

HALF_PI = 0.5 * math.pi


def wrap(a: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """Angles wrapped to [−π, π)."""
    return (np.asarray(a, dtype=np.float64) + math.pi) % (2.0 * math.pi) - math.pi


def upright_error(obs: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """e = [wrap(q1 − π), wrap(q2), q̇1, q̇2] of one state (4,) or many (N, 4)."""
    x = np.asarray(obs, dtype=np.float64)
    e = x.copy()
    e[..., 0] = wrap(x[..., 0] - math.pi)
    e[..., 1] = wrap(x[..., 1])
    return e


def relative(x_abs: npt.ArrayLike) -> npt.NDArray[np.float64]:
    """pendulab's absolute [θ1, ω1, θ2, ω2] as RealAIGym's [q1, q2, q̇1, q̇2]
    (realaigym.md §5: q1 = θ1 + π/2, q2 = θ2 − θ1, q̇1 = ω1, q̇2 = ω2 − ω1)."""
    t1, w1, t2, w2 = (float(v) for v in np.asarray(x_abs, dtype=np.float64))
    return np.array([t1 + HALF_PI, t2 - t1, w1, w2 - w1])


@dataclass
class LinearPolicy:
    """u = clip(−K e, ±limit) with e the error to upright at rest (:func:`upright_error`).

    ``batch(obs)`` evaluates N states at once (N, 4) → (N,), or N policies at once when
    ``k`` is (N, 4) — the form a population-based search steps a vector environment with.
    """

    k: npt.NDArray[np.float64]
    limit: float = 6.0
    calls: int = field(default=0, compare=False)

    def __post_init__(self) -> None:
        self.k = np.asarray(self.k, dtype=np.float64)
        if self.k.shape[-1:] != (4,) or not np.all(np.isfinite(self.k)):
            raise core.InputError("k: must be finite gains of shape (4,) or (N, 4)")

    def __call__(self, obs: npt.NDArray[np.float64]) -> float:
        self.calls += 1
        e = upright_error(obs)
        u = -float(self.k @ e)
        return max(-self.limit, min(self.limit, u))

    def batch(self, obs: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
        """The torques of N states (N, 4); with k of shape (N, 4), each row its own gain."""
        e = upright_error(obs)
        u = -np.einsum("...j,...j->...", self.k, e) if self.k.ndim == 2 else -(e @ self.k)
        return np.clip(u, -self.limit, self.limit)

    def to_dict(self) -> dict[str, Any]:
        return {"kind": "linear", "k": [float(v) for v in self.k], "limit": self.limit}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> LinearPolicy:
        if d.get("kind") != "linear":
            raise core.InputError("kind: must be 'linear'")
        return cls(np.asarray(d["k"], dtype=np.float64), float(d.get("limit", 6.0)))


def torque_of(u: Any) -> float:
    """A policy's answer as a finite float (a number, or an array of one)."""
    a = np.asarray(u, dtype=np.float64).reshape(-1)
    if a.shape != (1,) or not math.isfinite(float(a[0])):
        raise core.InputError(f"policy(obs): must be one finite torque, got {u!r}")
    return float(a[0])


def run_env(
    policy: Policy, env: Any, *, seed: int | None = None, max_steps: int | None = None
) -> dict[str, Any]:
    """One episode of ``env`` (a Gymnasium environment) under ``policy``: the return, the
    steps, how it ended, and the observations and torques (arrays)."""
    obs, _ = env.reset(seed=seed)
    total, n = 0.0, 0
    observations, torques = [obs], []
    terminated = truncated = False
    while not (terminated or truncated):
        u = torque_of(policy(obs))
        obs, reward, terminated, truncated, _ = env.step(np.array([u]))
        total += float(reward)
        observations.append(obs)
        torques.append(u)
        n += 1
        if max_steps is not None and n >= max_steps:
            break
    return {
        "return": total,
        "steps": n,
        "terminated": bool(terminated),
        "truncated": bool(truncated),
        "obs": np.asarray(observations),
        "u": np.asarray(torques),
    }


def run_offline(
    policy: Policy, config: Mapping[str, Any], *, samples: bool = True
) -> tuple[dict[str, Any], Any]:
    """A closed-loop run of ``config`` (its controller ``{"kind": "external", …}``) with
    ``policy`` as the external controller: ``(summary, samples)``, see ``core.run_policy``."""
    summary, s = core.run_policy(dict(config), policy, samples=samples)
    return summary, s


def serve(
    policy: Policy,
    session: Any,
    *,
    start: bool = True,
    idle_timeout: float = 30.0,
) -> dict[str, Any]:
    """Answers every observation of ``session`` (a :class:`pendulab.Session` whose
    controller is external and sends its estimate) with ``policy(x̂_k)`` until its run
    ends; starts the run first when ``start``. Returns what the client counted: answers,
    gaps in k, refusals (a torque the server refused: the answer to the last observation
    may arrive after the run closed its inbox)."""
    spec = session.config["controller"]
    if spec.get("kind") != "external":
        raise core.InputError(f"session: its controller is {spec.get('kind')!r}, not 'external'")
    if not spec.get("send_estimate", True):
        raise core.InputError("session: it does not send its estimate x̂ (send_estimate: false)")
    answered = gaps = refused = 0
    first_refusal: str | None = None
    last_k: int | None = None
    with session.stream(observations=True, batch_hz=1, decimation=1000, fields="k", queue=16) as s:
        run_id = session.start().run_id if start else None
        while True:
            msg = s.recv(timeout=idle_timeout)
            kind = msg["type"]
            if kind == "observation":
                x_hat = msg.get("x_hat")
                if x_hat is None:
                    raise core.InputError("observation: no x_hat")
                s.torque(msg["k"], torque_of(policy(relative(x_hat))))
                if last_k is not None and msg["k"] != last_k + 1:
                    gaps += 1
                last_k = msg["k"]
                answered += 1
            elif kind == "event":
                if msg["event"] == "run_started" and run_id is None:
                    run_id = msg.get("run")
                elif msg["event"] == "session_closed":
                    break
                elif msg["event"] == "run_ended" and msg.get("run") == run_id:
                    break
            elif kind == "error":
                refused += 1
                first_refusal = first_refusal or msg["message"]
    return {"answered": answered, "gaps": gaps, "refused": refused, "first_refusal": first_refusal}
