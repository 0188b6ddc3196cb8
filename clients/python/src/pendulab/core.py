"""pendulab's core in this process: the Rust mathematics of ``control/`` as a native module.

Everything here runs in Rust (``pendulab._native``, built by ``pip install``), reads the
same documents the CLI and the server read, and names a broken field the way a 422 does::

    from pendulab import core
    m = core.Model({"m2": 0.4})                      # general model over Table 1
    m.step(x, u=0.1, dt=0.001)                       # one RK4 period (absolute state)
    lin = m.linearize(theta1=0.785, ts=0.001)        # F, G, Phi, Gamma, H (eqs. 13–20)
    core.lqr(lin["Phi"], lin["Gamma"], q1, q2)       # K, S (eqs. 26–30)
    summary, samples = core.simulate(core.config({"maneuver": {"duration_s": 5}}))
    core.simulate_batch([cfg1, cfg2], threads=2)     # many runs, interpreter released
    core.run_policy(cfg_external, policy)            # a Python policy as the external controller
    core.score("sim-v1", t, x_rel, u)                # RealAIGym's metrics and RealAI score

States: :class:`Model`, :class:`Ekf` and the run documents use pendulab's absolute
``[θ1, ω1, θ2, ω2]`` (from the horizontal); :class:`Plants`, policies and the scorer use
RealAIGym's ``[q1, q2, q̇1, q̇2]`` (q1 from hanging, q2 relative to link 1).

Errors are ``ValueError`` subclasses: :class:`ConfigError` (``.errors``: the
``(field, rule)`` pairs), :class:`InputError` (``.field``: the argument),
:class:`DesignError` (no stabilizing design).
"""

from __future__ import annotations

from ._native import (
    ConfigError,
    DesignError,
    Ekf,
    InputError,
    Model,
    Plants,
    __version__,
    config,
    dare,
    lqr,
    preset,
    run_policy,
    score,
    simulate,
    simulate_batch,
    study_len,
    study_points,
    study_summary,
)

__all__ = [
    "ConfigError",
    "DesignError",
    "Ekf",
    "InputError",
    "Model",
    "Plants",
    "__version__",
    "config",
    "dare",
    "lqr",
    "preset",
    "run_policy",
    "score",
    "simulate",
    "simulate_batch",
    "study_len",
    "study_points",
    "study_summary",
]
