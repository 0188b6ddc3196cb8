#!/usr/bin/env python3
"""The batch closed loop's numpy baseline: the Table 1 LQG period written as a researcher
writes it in numpy, one Python call per stage, timed per step.

One period, as pendulab's (`control::closed_loop`): the measured angles with Gaussian
noise (eq. 33); the EKF's prediction with the Euler model and its analytic Jacobian
Φ = I + Ts ∂f/∂x (eqs. 31, 37) and its correction in the Joseph form (eqs. 39–44, P0 = Q
of eq. 43, R of eq. 44); the LQR law u = u0 − K (x̂ − r) (eq. 22); an RK4 step of the
plant (eqs. 1–6, uniform rods, g restored in N1). K is the discrete LQR gain at
θ1 = π/4 (ρ = 1, η = 10), found here by iterating the Riccati difference equation on the
zero-order hold of the linearization. The reference is held at θ1 = π/4, so the loop
regulates; a loop that leaves upright by 0.2 rad fails the run (exit 1), so a fast but
wrong baseline cannot be timed.

    python lqg_loop.py [--steps 20000] [--repeats 5] [--cli target/release/pendulab] [--json]

Prints steps/s (the median of the repeats), or one JSON object with every trial. With
`--cli`, the same run also times that CLI's whole `simulate --preset table1` of 300 s
(300,000 periods: start, design, the loop, the summary) as many times, and prints its
steps/s and the ratio of the two medians: the batch closed loop's speed against numpy.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import subprocess
import sys
import time

import numpy as np

TS = 1e-3
M1, M2, L1, L2, D1, D2, G = 0.3, 0.5, 0.3, 0.3, 0.01, 0.01, 9.81
M11 = M1 * L1 * L1 / 3.0 + M2 * L1 * L1
M22 = M2 * L2 * L2 / 12.0 + M2 * L2 * L2 / 4.0
H = M2 * L1 * L2 / 2.0
K1 = (M1 / 2.0 + M2) * G * L1
K2 = M2 * G * L2 / 2.0
SENSOR = math.pi / 1620.0
Q_EKF = np.diag([1.0, 0.1, 1.0, 0.1])
R_EKF = SENSOR * np.eye(2)
HM = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0]])


def f(x: np.ndarray, u: float) -> np.ndarray:
    """Eq. (6): [ω1, α1, ω2, α2] from M α = −N (eqs. 1–5), M⁻¹ in closed form."""
    th1, w1, th2, w2 = x
    s, c = np.sin(th2 - th1), np.cos(th2 - th1)
    m12 = H * c
    n1 = -u + D1 * w1 - D2 * (w2 - w1) + K1 * np.cos(th1) - H * w2 * w2 * s
    n2 = D2 * (w2 - w1) + K2 * np.cos(th2) + H * w1 * w1 * s
    det = M11 * M22 - m12 * m12
    return np.array([w1, -(M22 * n1 - m12 * n2) / det, w2, -(-m12 * n1 + M11 * n2) / det])


def jacobian(x: np.ndarray, u: float) -> np.ndarray:
    """∂f/∂x from ∂α/∂xj = −M⁻¹(∂M/∂xj α + ∂N/∂xj)."""
    th1, w1, th2, w2 = x
    s, c = np.sin(th2 - th1), np.cos(th2 - th1)
    m12 = H * c
    det = M11 * M22 - m12 * m12
    i11, i12, i22 = M22 / det, -m12 / det, M11 / det
    _, a1, _, a2 = f(x, u)
    dm12 = np.array([H * s, 0.0, -H * s, 0.0])
    dn1 = np.array(
        [-K1 * np.sin(th1) + H * w2 * w2 * c, D1 + D2, -H * w2 * w2 * c, -D2 - 2 * H * w2 * s]
    )
    dn2 = np.array(
        [-H * w1 * w1 * c, -D2 + 2 * H * w1 * s, -K2 * np.sin(th2) + H * w1 * w1 * c, D2]
    )
    r1, r2 = dm12 * a2 + dn1, dm12 * a1 + dn2
    fx = np.zeros((4, 4))
    fx[0, 1] = 1.0
    fx[2, 3] = 1.0
    fx[1] = -(i11 * r1 + i12 * r2)
    fx[3] = -(i12 * r1 + i22 * r2)
    return fx


def rk4(x: np.ndarray, u: float) -> np.ndarray:
    k1 = f(x, u)
    k2 = f(x + 0.5 * TS * k1, u)
    k3 = f(x + 0.5 * TS * k2, u)
    k4 = f(x + TS * k3, u)
    return x + TS / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)


def lqr_gain(x0: np.ndarray, u0: float) -> np.ndarray:
    """K of the discrete LQR (Q = diag(ρ, 1, ρ, 1)-shaped weights with ρ = 1, R = η = 10)
    on the zero-order hold of (∂f/∂x, ∂f/∂u) at the equilibrium, by Riccati iteration."""
    a = jacobian(x0, u0)
    eps = 1e-6
    b = (f(x0, u0 + eps) - f(x0, u0 - eps)) / (2 * eps)
    # ZOH by the series of exp([[A, B], [0, 0]] Ts).
    blk = np.zeros((5, 5))
    blk[:4, :4], blk[:4, 4] = a * TS, b * TS
    e, term = np.eye(5), np.eye(5)
    for k in range(1, 20):
        term = term @ blk / k
        e = e + term
    phi, gam = e[:4, :4], e[:4, 4:5]
    q, r = np.diag([1.0, 1.0, 1.0, 1.0]), np.array([[10.0]])
    p = q.copy()
    for _ in range(200_000):
        k = np.linalg.solve(r + gam.T @ p @ gam, gam.T @ p @ phi)
        p_next = q + phi.T @ p @ (phi - gam @ k)
        if np.max(np.abs(p_next - p)) < 1e-10 * np.max(np.abs(p)):
            return k[0]
        p = p_next
    raise RuntimeError("the Riccati iteration did not converge")


def trial(steps: int, k: np.ndarray, seed: int) -> float:
    rng = np.random.default_rng(seed)
    ref = np.array([math.pi / 4, 0.0, math.pi / 2, 0.0])
    u0 = K1 * math.cos(ref[0])
    x = ref + np.array([0.02, 0.0, -0.01, 0.0])
    xh, p, u = ref.copy(), Q_EKF.copy(), u0
    started = False
    t0 = time.perf_counter()
    for _ in range(steps):
        y = HM @ x + rng.normal(0.0, SENSOR, 2)
        if started:
            fx = jacobian(xh, u)
            phi = np.eye(4) + TS * fx
            xh = xh + TS * f(xh, u)
            p = phi @ p @ phi.T + Q_EKF
        started = True
        s = HM @ p @ HM.T + R_EKF
        lg = p @ HM.T @ np.linalg.inv(s)
        xh = xh + lg @ (y - HM @ xh)
        g = np.eye(4) - lg @ HM
        p = g @ p @ g.T + lg @ R_EKF @ lg.T
        p = 0.5 * (p + p.T)
        u = u0 - float(k @ (xh - ref))
        x = rk4(x, u)
    elapsed = time.perf_counter() - t0
    if not abs(x[2] - math.pi / 2) < 0.2:
        raise RuntimeError(f"the numpy loop left upright: θ2 = {x[2]:.3f}")
    return steps / elapsed


CLI_SECONDS = 300


def cli_trial(cli: str) -> float:
    """Periods per second of one whole CLI run of the Table 1 maneuver stretched to 300 s."""
    cmd = [cli, "simulate", "--preset", "table1", "--set", f"maneuver.duration_s={CLI_SECONDS}"]
    t0 = time.perf_counter()
    out = subprocess.run(cmd, capture_output=True, text=True, check=False)
    elapsed = time.perf_counter() - t0
    if out.returncode != 0 or "diverged      no" not in out.stdout:
        raise RuntimeError(f"{' '.join(cmd)} failed: {out.stderr.strip() or out.stdout[-200:]}")
    return CLI_SECONDS / TS / elapsed


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--steps", type=int, default=20_000)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--cli", help="a pendulab binary to time in the same run")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    if a.steps < 100 or a.repeats < 1:
        print("lqg_loop.py: --steps must be >= 100 and --repeats >= 1", file=sys.stderr)
        return 2
    ref = np.array([math.pi / 4, 0.0, math.pi / 2, 0.0])
    k = lqr_gain(ref, K1 * math.cos(ref[0]))
    rates, cli_rates = [], []
    try:
        # Interleaved, so a busy minute slows both sides alike.
        for seed in range(a.repeats):
            rates.append(trial(a.steps, k, seed))
            if a.cli:
                cli_rates.append(cli_trial(a.cli))
    except (RuntimeError, OSError) as e:
        print(f"lqg_loop.py: {e}", file=sys.stderr)
        return 1
    median = statistics.median(rates)
    report = {"steps": a.steps, "steps_per_s": median, "trials": rates}
    if cli_rates:
        cli_median = statistics.median(cli_rates)
        report |= {
            "cli_steps_per_s": cli_median,
            "cli_trials": cli_rates,
            "ratio": cli_median / median,
        }
    if a.json:
        print(json.dumps(report))
    elif cli_rates:
        print(
            f"numpy {median:.0f} steps/s, CLI {report['cli_steps_per_s']:.0f} steps/s: "
            f"{report['ratio']:.1f}x"
        )
    else:
        print(f"{median:.0f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
