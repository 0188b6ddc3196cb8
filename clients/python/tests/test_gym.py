"""The Gymnasium environments: the checker, seeding, the vector form against the single
one, perturbations and domain randomisation, refusals."""

from __future__ import annotations

import math

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import pendulab  # noqa: F401  (registers pendulab/Pendubot-v0)
from pendulab import core
from pendulab.gym import PendubotEnv, PendubotVectorEnv

PERTURBED = {
    "torque_noise": 0.05,
    "obs_noise": [0.001, 0.001, 0.01, 0.01],
    "disturbance": {"pulses": [{"joint": "a", "amplitude_nm": 0.1, "center_s": 0.02, "width_s": 0.01}]},
    "randomize": {"m2": (0.4, 0.6), "d1": (0.0, 0.02)},
    "x0_noise": 0.05,
}


@pytest.mark.parametrize("kw", [{}, PERTURBED], ids=["plain", "perturbed"])
def test_the_environment_passes_gymnasiums_checker(kw: dict) -> None:
    env = gymnasium.make("pendulab/Pendubot-v0", **kw)
    assert env.spec is not None and env.spec.max_episode_steps == 5000
    check_env(env.unwrapped, skip_render_check=True)
    check_env(env, skip_render_check=True)
    assert env.observation_space.shape == (4,) and env.action_space.shape == (1,)
    assert env.action_space.high[0] == 6.0


def test_the_step_is_the_realaigym_plant_and_the_reward_is_the_documented_cost() -> None:
    env = PendubotEnv(x0=[math.pi - 0.1, 0.05, 0.2, -0.1])
    obs, _ = env.reset(seed=0)
    np.testing.assert_array_equal(obs, [math.pi - 0.1, 0.05, 0.2, -0.1])
    obs2, reward, terminated, truncated, _ = env.step(np.array([0.3]))
    # The same RK4 period through the model in absolute coordinates (realaigym.md §5).
    q1, q2, qd1, qd2 = obs
    x_abs = np.array([q1 - math.pi / 2, qd1, q1 + q2 - math.pi / 2, qd1 + qd2])
    nxt = core.Model(plant=True).step(x_abs, 0.3, 0.002)
    expect = [nxt[0] + math.pi / 2, nxt[2] - nxt[0], nxt[1], nxt[3] - nxt[1]]
    np.testing.assert_allclose(obs2, expect, rtol=0, atol=1e-14)
    e = np.array([obs2[0] - math.pi, obs2[1], obs2[2], obs2[3]])
    assert reward == pytest.approx(
        -(10 * e[0] ** 2 + 10 * e[1] ** 2 + 0.1 * e[2] ** 2 + 0.1 * e[3] ** 2 + 0.01 * 0.09)
    )
    assert not terminated and not truncated
    # Clipped to the box: 100 N·m acts as 6.
    a = PendubotEnv()
    b = PendubotEnv()
    a.reset(seed=1)
    b.reset(seed=1)
    np.testing.assert_array_equal(a.step(np.array([100.0]))[0], b.step(np.array([6.0]))[0])


def test_seeded_resets_draw_the_same_episode_and_other_seeds_another() -> None:
    env = PendubotEnv(**PERTURBED)

    def episode(seed: int) -> tuple[np.ndarray, dict]:
        obs, info = env.reset(seed=seed)
        out = [obs]
        for _ in range(50):
            out.append(env.step(np.array([0.5]))[0])
        return np.array(out), info

    a, ia = episode(3)
    b, ib = episode(3)
    c, ic = episode(4)
    np.testing.assert_array_equal(a, b)
    assert ia == ib and ia != ic
    assert not np.array_equal(a, c)
    assert 0.4 <= ia["params"]["m2"] <= 0.6 and 0.0 <= ia["params"]["d1"] <= 0.02
    assert env.plants.params(0)["m2"] == ic["params"]["m2"]  # the last episode drawn


def test_the_vector_environment_steps_each_plant_as_the_single_one() -> None:
    n = 8
    x0 = [math.pi - 0.2, 0.1, 0.0, 0.0]
    venv = PendubotVectorEnv(n, x0=x0, max_episode_steps=30)
    obs, _ = venv.reset(seed=0)
    assert obs.shape == (n, 4) and venv.action_space.shape == (n, 1)
    single = PendubotEnv(x0=x0)
    single.reset(seed=0)
    actions = np.linspace(-1.0, 1.0, n)
    for _ in range(10):
        obs, reward, terminated, truncated, _ = venv.step(actions)
    for i in (0, n - 1):
        single.reset(seed=0)
        for _ in range(10):
            o, r, *_ = single.step(np.array([actions[i]]))
        np.testing.assert_array_equal(obs[i], o)
        assert reward[i] == r
    # Truncation at max_episode_steps, then next-step autoreset to x0 with reward 0.
    for _ in range(20):
        obs, reward, terminated, truncated, _ = venv.step(actions)
    assert truncated.all() and not terminated.any()
    obs, reward, terminated, truncated, _ = venv.step(actions)
    np.testing.assert_array_equal(obs, np.tile(x0, (n, 1)))
    assert (reward == 0).all() and not truncated.any()


def test_a_delayed_observation_is_the_state_n_steps_old() -> None:
    x0 = [math.pi - 0.2, 0.1, 0.3, 0.0]
    now = PendubotEnv(x0=x0)
    late = PendubotEnv(x0=x0, delay_steps=3)
    seen = [now.reset(seed=0)[0]]
    delayed = [late.reset(seed=0)[0]]
    for k in range(10):
        a = np.array([0.1 * k])
        o, r_now, *_ = now.step(a)
        d, r_late, *_ = late.step(a)
        seen.append(o)
        delayed.append(d)
        assert r_late == r_now  # the reward reads the current state
    for k, d in enumerate(delayed):
        np.testing.assert_array_equal(d, seen[max(k - 3, 0)])


def test_make_vec_builds_the_native_vector_environment() -> None:
    envs = gymnasium.make_vec("pendulab/Pendubot-v0", num_envs=16, vectorization_mode="vector_entry_point")
    obs, _ = envs.reset(seed=5)
    obs, reward, *_ = envs.step(np.zeros((16, 1)))
    assert obs.shape == (16, 4) and reward.shape == (16,)
    assert isinstance(envs.unwrapped, PendubotVectorEnv)
    envs.close()


def test_a_plant_that_spins_up_terminates() -> None:
    env = PendubotEnv(speed_limit=5.0)
    env.reset(seed=0)
    terminated = False
    for _ in range(2000):
        *_, terminated, _, _ = env.step(np.array([6.0]))
        if terminated:
            break
    assert terminated


@pytest.mark.parametrize(
    ("action", "field"),
    [
        (np.array([np.nan]), "action"),
        (np.array([0.0, 1.0]), "action"),
        (np.array([1], dtype=np.int64), "action"),
        ("x", "action"),
    ],
)
def test_bad_actions_are_value_errors_and_change_nothing(action: object, field: str) -> None:
    env = PendubotEnv(x0=[3.0, 0.0, 0.0, 0.0])
    env.reset(seed=0)
    before = env.plants.states().copy()
    with pytest.raises(core.InputError) as e:
        env.step(action)  # type: ignore[arg-type]
    assert isinstance(e.value, ValueError) and e.value.field == field
    np.testing.assert_array_equal(env.plants.states(), before)


def test_bad_vector_actions_and_configurations_are_value_errors() -> None:
    venv = PendubotVectorEnv(4)
    venv.reset(seed=0)
    for bad in (np.zeros(3), np.array([0, 0, np.inf, 0]), np.zeros(4, dtype=np.int32), np.zeros((4, 2))):
        with pytest.raises(core.InputError, match="actions"):
            venv.step(bad)
    # float32 (what many agents emit) is widened; a strided view is read as it is.
    a = venv.step(np.zeros(4, dtype=np.float32))[0]
    b = PendubotVectorEnv(4)
    b.reset(seed=0)
    np.testing.assert_array_equal(b.step(np.zeros(8)[::2])[0], a)
    with pytest.raises(core.ConfigError, match="params.m2"):
        PendubotEnv({"m2": 0.0})
    with pytest.raises(core.ConfigError, match="params.mass"):
        PendubotEnv(randomize={"mass": (1.0, 2.0)})
    with pytest.raises(core.InputError, match="randomize.m2"):
        PendubotEnv(randomize={"m2": (0.6, 0.4)})
    with pytest.raises(core.ConfigError, match="disturbance"):
        PendubotEnv(disturbance={"pulses": [{"joint": "b", "amplitude_nm": 1, "center_s": 0, "width_s": 1}]})
    with pytest.raises(core.InputError, match="dt"):
        PendubotEnv(dt=0.0)
