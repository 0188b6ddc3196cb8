#!/usr/bin/env python3
"""The Python core's speed beside a numpy baseline of the same equations, measured in one
run; every figure is the median of ``--repeats`` trials.

- **numpy baseline**: RK4 of the paper's model (eqs. 1–5, Table 1, uniform rods, no
  friction), dt 0.002 s, the torque held, state and stages as numpy arrays, one Python
  call per stage: the shape of a researcher's own numpy simulator. Checked against
  ``core.Model.step`` before it is timed.
- ``env.unwrapped.step`` of ``pendulab/Pendubot-v0`` (goal ≥ 20× the baseline);
- ``env.step`` through ``gymnasium.make``'s default wrappers (TimeLimit, OrderEnforcing,
  the passive checker; goal ≥ 5×);
- a vector step of 1024 plants, ``PendubotVectorEnv.step`` on this thread (goal ≥ 5 M
  plant-steps/s per core);
- batch closed-loop LQG through the module (``core.study_points``, one thread) against
  the Rust CLI's ``pendulab study FILE --threads 1`` on the same request, points/s (goal:
  within 10 %). The CLI's time includes its start and its CSV (a few ms of seconds).

    python bench_core.py [--cli target/release/pendulab] [--repeats 5] [--json]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium
import numpy as np

import pendulab  # noqa: F401  (registers the environment)
from pendulab import core
from pendulab.gym import PendubotVectorEnv

DT = 0.002


class NumpyPendubot:
    """The paper's model, eqs. (1)–(5) with g in the m2 l1 cos θ1 term, in numpy."""

    def __init__(
        self,
        m1: float = 0.3,
        m2: float = 0.5,
        l1: float = 0.3,
        l2: float = 0.3,
        d1: float = 0.01,
        d2: float = 0.01,
        g: float = 9.81,
    ) -> None:
        self.m11 = m1 * l1 * l1 / 3.0 + m2 * l1 * l1
        self.m22 = m2 * l2 * l2 / 12.0 + m2 * l2 * l2 / 4.0
        self.h = 0.5 * m2 * l1 * l2
        self.k1 = (0.5 * m1 + m2) * g * l1
        self.k2 = 0.5 * m2 * l2 * g
        self.d1, self.d2 = d1, d2

    def f(self, x: np.ndarray, u: float) -> np.ndarray:
        t1, w1, t2, w2 = x
        s, c = np.sin(t2 - t1), np.cos(t2 - t1)
        m12 = self.h * c
        n1 = -u + self.d1 * w1 - self.d2 * (w2 - w1) + self.k1 * np.cos(t1) - self.h * w2 * w2 * s
        n2 = self.d2 * (w2 - w1) + self.k2 * np.cos(t2) + self.h * w1 * w1 * s
        det = self.m11 * self.m22 - m12 * m12
        a1 = -(self.m22 * n1 - m12 * n2) / det
        a2 = -(-m12 * n1 + self.m11 * n2) / det
        return np.array([w1, a1, w2, a2])

    def step(self, x: np.ndarray, u: float, h: float = DT) -> np.ndarray:
        k1 = self.f(x, u)
        k2 = self.f(x + 0.5 * h * k1, u)
        k3 = self.f(x + 0.5 * h * k2, u)
        k4 = self.f(x + h * k3, u)
        return x + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


def median_rate(trial: Callable[[], tuple[int, float]], repeats: int) -> float:
    """Median over trials of items/s; a trial returns (items, seconds)."""
    rates = []
    for _ in range(repeats):
        n, s = trial()
        rates.append(n / s)
    return statistics.median(rates)


def numpy_trial(n: int) -> Callable[[], tuple[int, float]]:
    sim = NumpyPendubot()

    def run() -> tuple[int, float]:
        x = np.array([-math.pi / 2 + 0.1, 0.0, -math.pi / 2 + 0.1, 0.0])
        t0 = time.perf_counter()
        for _ in range(n):
            x = sim.step(x, 0.1)
        return n, time.perf_counter() - t0

    return run


def env_trial(env: Any, n: int) -> Callable[[], tuple[int, float]]:
    a = np.array([0.1])

    def run() -> tuple[int, float]:
        env.reset(seed=0)
        t0 = time.perf_counter()
        for _ in range(n):
            _, _, terminated, truncated, _ = env.step(a)
            if terminated or truncated:
                env.reset()
        return n, time.perf_counter() - t0

    return run


def vector_trial(venv: PendubotVectorEnv, steps: int) -> Callable[[], tuple[int, float]]:
    actions = np.full(venv.num_envs, 0.1)

    def run() -> tuple[int, float]:
        venv.reset(seed=0)
        t0 = time.perf_counter()
        for _ in range(steps):
            venv.step(actions)
        return steps * venv.num_envs, time.perf_counter() - t0

    return run


def lqg_request(seeds: int) -> tuple[dict[str, Any], str]:
    """N seeds of Table 1's 10 s LQG maneuver: the module's request and the CLI's TOML."""
    base = core.preset("table1")
    base["maneuver"]["duration_s"] = 10.0
    toml = f'preset = "table1"\nseeds_per_point = {seeds}\n\n[base.maneuver]\nduration_s = 10.0\n'
    return {"base": base, "seeds_per_point": seeds}, toml


def module_lqg_trial(req: dict[str, Any], n: int) -> Callable[[], tuple[int, float]]:
    def run() -> tuple[int, float]:
        t0 = time.perf_counter()
        core.study_points(req, 0, n, threads=1)
        return n, time.perf_counter() - t0

    return run


def cli_lqg_trial(cli: str, toml: str, n: int, tmp: Path) -> Callable[[], tuple[int, float]]:
    study = tmp / "lqg.toml"
    study.write_text(toml)

    def run() -> tuple[int, float]:
        t0 = time.perf_counter()
        subprocess.run(
            [cli, "study", str(study), "--threads", "1", "--csv", str(tmp / "out.csv")],
            check=True,
            capture_output=True,
        )
        return n, time.perf_counter() - t0

    return run


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--steps", type=int, default=200_000, help="single-env steps per trial")
    ap.add_argument("--cli", default=os.environ.get("PENDULAB_CLI_BIN"), help="the pendulab CLI (release)")
    ap.add_argument("--lqg-runs", type=int, default=40, help="10 s LQG runs per batch trial")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)

    sim = NumpyPendubot()
    x = np.array([0.3, 0.2, 1.2, -0.4])
    ref = core.Model(plant=True).step(x, 0.1, DT)
    np.testing.assert_allclose(sim.step(x, 0.1), ref, rtol=1e-12, atol=1e-12)

    out: dict[str, Any] = {"repeats": a.repeats}
    out["numpy_steps_per_s"] = median_rate(numpy_trial(a.steps // 10), a.repeats)
    env = gymnasium.make("pendulab/Pendubot-v0")
    out["unwrapped_steps_per_s"] = median_rate(env_trial(env.unwrapped, a.steps), a.repeats)
    out["make_steps_per_s"] = median_rate(env_trial(env, a.steps), a.repeats)
    venv = PendubotVectorEnv(1024)
    out["vector_1024_plant_steps_per_s"] = median_rate(vector_trial(venv, 500), a.repeats)
    out["unwrapped_vs_numpy"] = out["unwrapped_steps_per_s"] / out["numpy_steps_per_s"]
    out["make_vs_numpy"] = out["make_steps_per_s"] / out["numpy_steps_per_s"]
    req, toml = lqg_request(a.lqg_runs)
    out["module_lqg_runs_per_s"] = median_rate(module_lqg_trial(req, a.lqg_runs), a.repeats)
    if a.cli:
        with tempfile.TemporaryDirectory() as tmp:
            out["cli_lqg_runs_per_s"] = median_rate(
                cli_lqg_trial(a.cli, toml, a.lqg_runs, Path(tmp)), a.repeats
            )
        out["module_vs_cli_lqg"] = out["module_lqg_runs_per_s"] / out["cli_lqg_runs_per_s"]
    goals = {
        "unwrapped ≥ 20× numpy": out["unwrapped_vs_numpy"] >= 20,
        "gymnasium.make ≥ 5× numpy": out["make_vs_numpy"] >= 5,
        "vector ≥ 5 M plant-steps/s/core": out["vector_1024_plant_steps_per_s"] >= 5e6,
    }
    if "module_vs_cli_lqg" in out:
        goals["module LQG within 10 % of the CLI"] = out["module_vs_cli_lqg"] >= 0.9
    out["goals"] = goals
    if a.json:
        print(json.dumps(out))
    else:
        o = out
        rows = [
            ("numpy baseline", f"{o['numpy_steps_per_s']:>12,.0f} steps/s"),
            (
                "env.unwrapped.step",
                f"{o['unwrapped_steps_per_s']:>12,.0f} steps/s ({o['unwrapped_vs_numpy']:.1f}×)",
            ),
            ("gymnasium.make step", f"{o['make_steps_per_s']:>12,.0f} steps/s ({o['make_vs_numpy']:.1f}×)"),
            ("vector step, 1024", f"{o['vector_1024_plant_steps_per_s']:>12,.0f} plant-steps/s"),
            ("LQG batch, module", f"{o['module_lqg_runs_per_s']:>12.2f} runs/s (10 s maneuvers, 1 thread)"),
        ]
        if "cli_lqg_runs_per_s" in o:
            rows.append(
                (
                    "LQG batch, CLI",
                    f"{o['cli_lqg_runs_per_s']:>12.2f} runs/s (module/CLI {o['module_vs_cli_lqg']:.3f})",
                )
            )
        for name, value in rows:
            print(f"{name:<22}{value}")
        for g, ok in goals.items():
            print(f"  {'met ' if ok else 'MISSED'} {g}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
