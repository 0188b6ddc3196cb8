"""``pendulab.core``: the Rust core in this process, held to the server's numbers bit for
bit (the same crates compute both), and its refusals of bad input."""

from __future__ import annotations

import math
import threading
import time

import numpy as np
import pytest

import pendulab
from pendulab import core

X0 = np.array([math.pi / 4, 0.0, math.pi / 2, 0.0])


def test_linearization_and_lqr_gain_equal_the_servers_analysis_bit_for_bit(lab: pendulab.Lab) -> None:
    cfg = core.config({"params": {"m2": 0.4, "cf1": 0.01, "r2": 0.12}, "controller": {"kind": "lqr"}})
    served = lab.analysis(config=cfg, theta1=0.9)
    m = core.Model(cfg["params"])
    lin = m.linearize(0.9, cfg["loop"]["ts"])
    for name in ("F", "G", "Phi", "Gamma", "H"):
        np.testing.assert_array_equal(
            lin[name], np.asarray(getattr(served, name)).reshape(lin[name].shape), err_msg=name
        )
    rho, eta = cfg["controller"]["rho"], cfg["controller"]["eta"]
    d = core.lqr(lin["Phi"], lin["Gamma"], rho * lin["H"].T @ lin["H"], eta)
    np.testing.assert_array_equal(d["K"], served.K)
    assert d["residual"] < 1e-9
    # The DARE on its own: the same S from G = Γ Γᵀ / η.
    x, _ = core.dare(lin["Phi"], np.outer(lin["Gamma"], lin["Gamma"]) / eta, rho * lin["H"].T @ lin["H"])
    np.testing.assert_allclose(x, d["S"], rtol=1e-9)


def test_a_native_run_with_every_perturbation_equals_the_servers_run(lab: pendulab.Lab) -> None:
    parts = {
        "params": {"m2": 0.45},
        "plant": {"m1": 0.3, "m2": 0.47, "l1": 0.3, "l2": 0.3, "d1": 0.012, "d2": 0.01, "cf1": 0.002},
        "actuator": {"response": 0.8, "noise_std_nm": 0.01},
        "sensor": {"noise_std_rad": [0.001, 0.001], "seed": 11, "delay_steps": 2},
        "disturbance": {"pulses": [{"joint": "a", "amplitude_nm": 0.05, "center_s": 0.5, "width_s": 0.02}]},
        "maneuver": {"duration_s": 2.0},
    }
    cfg = core.config(parts)
    summary, samples = core.simulate(cfg)
    run = lab.simulate(config=cfg)
    assert run.summary == summary
    x = run.samples()
    assert samples is not None
    np.testing.assert_array_equal(samples["u"], x["u"])
    np.testing.assert_array_equal(samples["x"][:, 0], x["theta1"])


def test_a_batch_runs_in_parallel_and_equals_one_by_one() -> None:
    cfgs = [core.config({"maneuver": {"duration_s": 1.0}, "sensor": {"seed": s}}) for s in range(1, 7)]
    batch = core.simulate_batch(cfgs, threads=2)
    assert batch == [core.simulate(c, samples=False)[0] for c in cfgs]
    assert len({b["max_abs_u"] for b in batch}) == 6  # the seeds matter
    with_samples = core.simulate_batch(cfgs[:2], threads=2, samples=True)
    assert with_samples[0][1]["x"].shape == (1000, 4)


def test_runs_release_the_interpreter() -> None:
    """A Python thread keeps running while a native batch computes."""
    cfgs = [core.config({"maneuver": {"duration_s": 5.0}, "sensor": {"seed": s}}) for s in range(4)]
    ticks = 0
    done = threading.Event()

    def count() -> None:
        nonlocal ticks
        while not done.is_set():
            ticks += 1
            time.sleep(0.001)

    t = threading.Thread(target=count)
    t.start()
    before = ticks
    core.simulate_batch(cfgs, threads=1)
    during = ticks - before
    done.set()
    t.join()
    # The batch takes tens of ms; a held interpreter would allow no tick at all.
    assert during >= 2


def test_an_integral_float_is_taken_for_an_integer_as_the_server_takes_it() -> None:
    assert core.config({"loop": {"substeps": 2.0}})["loop"]["substeps"] == 2
    with pytest.raises(core.ConfigError, match="loop.substeps"):
        core.config({"loop": {"substeps": 2.5}})


def test_rk4_step_and_model_terms() -> None:
    m = core.Model({"m2": 0.4, "ir": 1e-4, "gr": 6.0})
    x = m.step(X0, m.u0(X0[0]), 0.001)
    np.testing.assert_allclose(x, X0, atol=1e-12)  # an equilibrium held
    f_, g_ = m.jacobians(X0, 0.2)
    assert f_.shape == (4, 4) and g_.shape == (4,)
    # F is the derivative of f: a central difference agrees.
    h = 1e-6
    for j in range(4):
        dx = np.zeros(4)
        dx[j] = h
        np.testing.assert_allclose(
            (m.f(X0 + dx, 0.2) - m.f(X0 - dx, 0.2)) / (2 * h), f_[:, j], rtol=1e-5, atol=1e-6
        )
    assert m.params["gr"] == 6.0


def test_the_ekf_tracks_a_noisy_pendulum() -> None:
    m = core.Model()
    ekf = core.Ekf(X0 + [0.02, 0, -0.02, 0], 0.001)
    rng = np.random.default_rng(0)
    x = X0.copy()
    u = m.u0(X0[0])
    for _ in range(500):
        x = m.step(x, u, 0.001)
        xh = ekf.step(m, u, x[[0, 2]] + rng.normal(0, 1e-3, 2))
    assert np.abs(xh - x).max() < 5e-3
    assert ekf.P.shape == (4, 4)


def test_the_scorer_scores_a_trajectory_as_the_board_does() -> None:
    t = np.arange(0, 10.0, 0.002)
    # Straight up after 2 s and held: the v1 board scores a success.
    q1 = np.where(t < 2.0, math.pi * t / 2.0, math.pi)
    x = np.stack([q1, np.zeros_like(t), np.gradient(q1, t), np.zeros_like(t)], axis=1)
    u = np.where(t < 2.0, 1.0, 0.0)
    s = core.score("sim-v1", t, x, u)
    assert s["success"] and 1.0 < s["swingup_time_s"] < 2.0
    assert 0.0 < s["score"] <= 1.0
    with pytest.raises(core.ConfigError, match="board"):
        core.score("robust-v1", t, x, u)  # a robustness board scores runs, not one trajectory
    with pytest.raises(core.InputError, match="x"):
        core.score("sim-v1", t, x[:-1], u)


@pytest.mark.parametrize(
    ("call", "error", "field"),
    [
        (lambda: core.Model({"m2": -1.0}), core.ConfigError, "params.m2"),
        (lambda: core.Model({"m2": float("nan")}), core.ConfigError, "params.m2"),
        (lambda: core.Model({"mass": 1.0}), core.ConfigError, "params.mass"),
        (lambda: core.Model({"d1": -0.1}), core.ConfigError, "params.d1"),
        (lambda: core.config({"loop": {"ts": -1.0}}), core.ConfigError, "loop.ts"),
        # Inside a tagged union serde names the union, as the server's 422 does.
        (lambda: core.config({"controller": {"kind": "lqr", "rho": "x"}}), core.ConfigError, "controller"),
        (
            lambda: core.config({"controller": {"kind": "lqr", "rho": -1.0}}),
            core.ConfigError,
            "controller.rho",
        ),
        (lambda: core.simulate({"maneuver": {"duration_s": 0}}), core.ConfigError, "maneuver.duration_s"),
        (lambda: core.simulate_batch([core.config(), {"loop": {"ts": 9}}]), core.ConfigError, "[1].loop.ts"),
        (lambda: core.Model().step(np.zeros(3), 0.0, 0.001), core.InputError, "x"),
        (lambda: core.Model().step(np.zeros(4, dtype=np.int64), 0.0, 0.001), core.InputError, "x"),
        (lambda: core.Model().step(np.zeros(4, dtype=np.float32), 0.0, 0.001), core.InputError, "x"),
        (lambda: core.Model().step(np.array([0, np.nan, 0, 0]), 0.0, 0.001), core.InputError, "x"),
        (lambda: core.Model().step(np.zeros(4), float("inf"), 0.001), core.InputError, "u"),
        (lambda: core.Model().step(np.zeros(4), 0.0, 0.0), core.InputError, "dt"),
        (lambda: core.lqr(np.eye(3), np.zeros(4), np.eye(4), 1.0), core.InputError, "phi"),
        (lambda: core.lqr(np.eye(4), np.zeros(4), np.eye(4), 0.0), core.InputError, "q2"),
        (
            lambda: core.Ekf(
                np.zeros(4),
                0.001,
                {
                    "p0": (np.eye(4) + np.eye(4, k=1)).tolist(),
                    "q": np.eye(4).tolist(),
                    "r": np.eye(2).tolist(),
                },
            ),
            core.ConfigError,
            "spec.p0",
        ),
        (
            lambda: core.study_len({"preset": "table1", "seeds_per_point": 0}),
            core.ConfigError,
            "seeds_per_point",
        ),
        (lambda: core.preset("table9"), core.ConfigError, "preset"),
    ],
)
def test_bad_input_is_a_value_error_naming_the_field(call, error, field) -> None:  # type: ignore[no-untyped-def]
    with pytest.raises(error) as e:
        call()
    assert isinstance(e.value, ValueError)
    if isinstance(e.value, core.ConfigError):
        assert field in [f for f, _ in e.value.errors], e.value.errors
    else:
        assert e.value.field == field
    assert str(e.value).startswith(field) or field in str(e.value)


def test_a_design_that_cannot_stabilize_is_a_design_error() -> None:
    # Γ = 0: nothing to steer with, no stabilizing Riccati solution.
    phi = np.eye(4) * 1.01
    with pytest.raises(core.DesignError):
        core.lqr(phi, np.zeros(4), np.eye(4), 1.0)
