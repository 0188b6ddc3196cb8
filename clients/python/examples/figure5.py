#!/usr/bin/env python3
"""The paper's Figure 5 from a running lab: θ1 with its reference, θ2 and u over the
Table 1 maneuver (m1 = 0.3 kg, m2 = 0.5 kg, l1 = l2 = 0.3 m, θ1 from π/4 to 3π/4,
Ts = 1 ms) under the LQG controller with ρ = 1, η = 10 (Gonçalves & Borges, §5).

The server's ``table1`` preset is exactly that configuration. By default the run is a
batch (``POST /api/v1/runs/simulate``, as fast as the server computes it); with
``--real-time`` it runs as a session on the lab's 1 kHz loop (``--speed`` times wall
clock) and the script waits for its end. Either way the samples come back from the
server's run store and are plotted with matplotlib (Agg) to a PNG.

    python figure5.py --server http://127.0.0.1:8080 -o figure5.png
    python figure5.py --server … --real-time --speed 10 -o figure5-rt.png
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

import pendulab  # noqa: E402


def run_figure5(lab: pendulab.Lab, real_time: bool, speed: float, timeout: float) -> pendulab.Run:
    """The Figure 5 run: the table1 preset, as a batch or on the real-time loop."""
    if not real_time:
        return lab.simulate("table1")
    session = lab.sessions.create(preset="table1", real_time_factor=speed)
    try:
        return session.start().wait(timeout=timeout)
    finally:
        session.delete()


def plot(run: pendulab.Run, path: str) -> dict[str, float]:
    """The three panels of Figure 5 to ``path``; returns what the panels show."""
    x = run.samples()
    t = x["t"]
    fig, axes = plt.subplots(3, 1, figsize=(7.5, 8.5), sharex=True, constrained_layout=True)
    ax1, ax2, ax3 = axes
    ax1.plot(t, x["theta1"], color="tab:blue", lw=1.2, label="θ1")
    ax1.plot(t, x["r_theta1"], color="tab:red", lw=1.0, ls="--", label="reference r1")
    ax1.set_ylabel("θ1 (rad)")
    ax1.set_title("(a) θ1")
    ax1.legend(loc="lower right")
    ax2.plot(t, x["theta2"], color="tab:blue", lw=1.0)
    ax2.axhline(math.pi / 2, color="0.6", lw=0.8, ls=":")
    ax2.set_ylabel("θ2 (rad)")
    ax2.set_title("(b) θ2")
    ax3.plot(t, x["u"], color="tab:green", lw=1.0)
    ax3.set_ylabel("u (N·m)")
    ax3.set_xlabel("t (s)")
    ax3.set_title("(c) u")
    for ax in axes:
        ax.grid(True, alpha=0.3)
    cfg = run.config
    c = cfg["controller"]
    fig.suptitle(
        f"Figure 5 — Table 1, {c['kind'].upper()} ρ = {c['rho']:g}, η = {c['eta']:g} "
        f"(run {run.id[:8]}, {run.info['kind']})",
        fontsize=10,
    )
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return {
        "samples": float(len(x)),
        "max_abs_u": float(abs(x["u"]).max()),
        "final_theta1": float(x["theta1"][-1]),
        "max_theta2_dev": float(abs(x["theta2"] - math.pi / 2).max()),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--server", default="http://127.0.0.1:8080", help="the lab's URL")
    ap.add_argument(
        "--token", help="bearer token (default: PENDULAB_TOKEN, then ./pendulab-data/admin.token)"
    )
    ap.add_argument("-o", "--output", default="figure5.png", help="PNG to write")
    ap.add_argument(
        "--real-time", action="store_true", help="run on the lab's real-time loop, not as a batch"
    )
    ap.add_argument(
        "--speed", type=float, default=10.0, help="--real-time: real_time_factor (≤ 10 at Ts = 1 ms)"
    )
    ap.add_argument("--timeout", type=float, default=120.0, help="--real-time: give up after this long (s)")
    ap.add_argument("--json", action="store_true", help="print the figures as JSON")
    a = ap.parse_args(argv)
    with pendulab.Lab(a.server, a.token) as lab:
        run = run_figure5(lab, a.real_time, a.speed, a.timeout)
        shown = plot(run, a.output)
    s: dict[str, Any] = dict(run.summary or {})
    report = {"run": run.id, "state": run.state, "png": a.output, **shown, "summary": s}
    if a.json:
        print(json.dumps(report))
    else:
        settle = s.get("settling_time_s")
        nan = float("nan")
        print(
            f"Figure 5 → {a.output}: run {run.id} {run.state}, {int(shown['samples'])} samples; "
            f"max |u| {s.get('max_abs_u', nan):.4f} N·m, RMS u {s.get('rms_u', nan):.4f} N·m, "
            f"max |θ2 − π/2| {s.get('max_theta2_dev', nan):.4f} rad, "
            f"settling {'never' if settle is None else f'{settle:.2f} s'}, "
            f"final θ1 {shown['final_theta1']:.4f} rad"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
