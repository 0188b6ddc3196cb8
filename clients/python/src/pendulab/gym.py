"""Gymnasium environments on pendulab's native plant: ``pendulab/Pendubot-v0`` and its
vector form (needs the ``gym`` extra: ``pip install './clients/python[gym]'``).

Observation and action are RealAIGym's pendubot's (``/work``'s ``realaigym.md`` §1):

- observation ``[q1, q2, q̇1, q̇2]`` (float64): q1 of link 1 from hanging (0 down, π up),
  q2 of link 2 relative to link 1, and their rates; unbounded (a swing-up may turn);
- action ``[τ]`` (float64, Box ±``torque_limit``, default 6 N·m): the shoulder torque; the
  elbow is passive. An action outside the box is clipped; NaN or a wrong shape raises
  :class:`pendulab.core.InputError` (a ``ValueError``).

Each step is one native call: RK4 of the general model over ``dt`` (default 0.002 s, 500
Hz, RealAIGym's), the torque held, with the configured perturbations.

**Reward** (a RealAIGym-like quadratic cost to the goal, upright at rest)::

    r = −(eᵀ Q e + R τ²),  e = [wrap(q1 − π), wrap(q2), q̇1, q̇2]
    Q = diag(10, 10, 0.1, 0.1), R = 0.01   (arguments ``q``, ``r``)

wrap to [−π, π), τ the torque applied after noise and the limit. An episode
**terminates** when the state is no longer finite or a speed exceeds ``speed_limit``
(default 50 rad/s), and is **truncated** by ``gymnasium.make``'s ``TimeLimit`` after
``max_episode_steps`` (5000 = 10 s, a board's run).

**Configuration** (keywords of ``gymnasium.make`` or the classes):

- ``params``: the general model's members over Table 1 (m1, m2, l1, l2, d1, d2, g, i_o1,
  i_g2, r1, r2, cf1, cf2, cf_k, ir, gr), checked as a simulated truth;
- ``randomize``: domain randomisation, ``{member: (lo, hi)}`` drawn uniformly at each
  reset from the environment's seeded generator (``reset(seed=…)``);
- ``x0`` (default hanging, ``[0, 0, 0, 0]``) and ``x0_noise`` (uniform ±, per component);
- perturbations: ``torque_noise`` (σ of Gaussian noise on the torque before the limit, N·m),
  ``obs_noise`` (σ per observed component), ``disturbance`` (the run document's torque
  pulses, ``{"pulses": [{"joint": "o"|"a", "amplitude_nm", "center_s", "width_s"}]}``,
  timed from each reset), ``delay_steps`` (the observation is the state n steps old, the
  episode's first before that: RealAIGym's delay rule; reward and termination read the
  current state).

The vector environment :class:`PendubotVectorEnv` steps its N plants in one native call
(``gymnasium.make_vec("pendulab/Pendubot-v0", num_envs=N, vectorization_mode="vector_entry_point")``),
with next-step autoreset as Gymnasium's default.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any, cast

import gymnasium
import numpy as np
import numpy.typing as npt
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from . import core

#: A board's run: 10 s at 500 Hz.
MAX_EPISODE_STEPS = 5000

Randomize = Mapping[str, tuple[float, float]]


def _spaces(torque_limit: float) -> tuple[spaces.Box, spaces.Box]:
    obs = spaces.Box(-np.inf, np.inf, shape=(4,), dtype=np.float64)
    act = spaces.Box(-torque_limit, torque_limit, shape=(1,), dtype=np.float64)
    return obs, act


def _check_randomize(randomize: Randomize | None) -> dict[str, tuple[float, float]]:
    out: dict[str, tuple[float, float]] = {}
    for name, rng in (randomize or {}).items():
        try:
            lo, hi = (float(rng[0]), float(rng[1]))
        except (TypeError, ValueError, IndexError):
            raise core.InputError(f"randomize.{name}: must be a (lo, hi) pair of numbers") from None
        if not (math.isfinite(lo) and math.isfinite(hi) and lo <= hi):
            raise core.InputError(f"randomize.{name}: must satisfy lo <= hi, both finite")
        out[name] = (lo, hi)
    return out


class _Episodes:
    """What both environments share: the drawn model, the initial state, the seeds."""

    def __init__(
        self,
        params: Mapping[str, Any] | None,
        randomize: Randomize | None,
        x0: Sequence[float] | None,
        x0_noise: float | Sequence[float],
    ) -> None:
        self.params = dict(params or {})
        self.randomize = _check_randomize(randomize)
        self.x0 = np.zeros(4) if x0 is None else np.asarray(x0, dtype=np.float64)
        if self.x0.shape != (4,) or not np.all(np.isfinite(self.x0)):
            raise core.InputError("x0: must be 4 finite numbers [q1, q2, q̇1, q̇2]")
        self.x0_noise = np.broadcast_to(np.asarray(x0_noise, dtype=np.float64), (4,)).copy()
        if not np.all(self.x0_noise >= 0):
            raise core.InputError("x0_noise: must be >= 0")
        # Every member named must be a parameter: checked once, with the midpoints.
        if self.randomize:
            core.Model(
                {**self.params, **{k: 0.5 * (lo + hi) for k, (lo, hi) in self.randomize.items()}}, plant=True
            )

    def draw(self, rng: np.random.Generator) -> tuple[dict[str, Any] | None, npt.NDArray[np.float64], int]:
        """The episode's parameters (None: unchanged), initial state and noise seed."""
        params = None
        if self.randomize:
            params = dict(self.params)
            for name, (lo, hi) in self.randomize.items():
                params[name] = float(rng.uniform(lo, hi))
        x = self.x0 + self.x0_noise * rng.uniform(-1.0, 1.0, size=4)
        return params, x, int(rng.integers(0, 2**63 - 1))


class PendubotEnv(gymnasium.Env[npt.NDArray[np.float64], npt.NDArray[np.float64]]):
    """RealAIGym's pendubot on the native plant (see the module doc)."""

    metadata: dict[str, Any] = {"render_modes": []}

    def __init__(
        self,
        params: Mapping[str, Any] | None = None,
        *,
        dt: float = 0.002,
        substeps: int = 1,
        torque_limit: float = 6.0,
        torque_noise: float = 0.0,
        obs_noise: Sequence[float] | None = None,
        disturbance: Mapping[str, Any] | None = None,
        randomize: Randomize | None = None,
        x0: Sequence[float] | None = None,
        x0_noise: float | Sequence[float] = 0.0,
        q: Sequence[float] | None = None,
        r: float = 0.01,
        speed_limit: float = 50.0,
        delay_steps: int = 0,
        render_mode: str | None = None,
    ) -> None:
        if render_mode is not None:
            raise core.InputError("render_mode: this environment does not render")
        self._plants = core.Plants(
            1,
            params,
            dt=dt,
            substeps=substeps,
            torque_limit=torque_limit,
            torque_noise=torque_noise,
            obs_noise=obs_noise,
            disturbance=disturbance,
            q=q,
            r=r,
            speed_limit=speed_limit,
            delay_steps=delay_steps,
        )
        self._episodes = _Episodes(params, randomize, x0, x0_noise)
        obs_space, act_space = _spaces(torque_limit)
        self.observation_space = cast(spaces.Space[npt.NDArray[np.float64]], obs_space)
        self.action_space = cast(spaces.Space[npt.NDArray[np.float64]], act_space)
        self.dt = dt

    @property
    def plants(self) -> core.Plants:
        """The native plant (one)."""
        return self._plants

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[npt.NDArray[np.float64], dict[str, Any]]:
        super().reset(seed=seed)
        params, x, noise_seed = self._episodes.draw(self.np_random)
        if options and "x0" in options:
            x = np.asarray(options["x0"], dtype=np.float64)
        if params is not None:
            self._plants.set_params(0, params)
        obs = self._plants.reset(0, x, noise_seed)
        return obs, ({"params": params} if params is not None else {})

    def step(
        self, action: npt.NDArray[np.float64] | float
    ) -> tuple[npt.NDArray[np.float64], float, bool, bool, dict[str, Any]]:
        obs, reward, terminated = self._plants.step1(action)
        return obs, reward, terminated, False, {}


class PendubotVectorEnv(VectorEnv[npt.NDArray[np.float64], npt.NDArray[np.float64], npt.NDArray[Any]]):
    """``num_envs`` pendubots stepped in one native call, next-step autoreset.

    Each sub-environment has its own drawn model and initial state per episode and
    truncates after ``max_episode_steps``; keywords as :class:`PendubotEnv`.
    """

    metadata: dict[str, Any] = {"render_modes": [], "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(
        self,
        num_envs: int,
        params: Mapping[str, Any] | None = None,
        *,
        max_episode_steps: int = MAX_EPISODE_STEPS,
        dt: float = 0.002,
        substeps: int = 1,
        torque_limit: float = 6.0,
        torque_noise: float = 0.0,
        obs_noise: Sequence[float] | None = None,
        disturbance: Mapping[str, Any] | None = None,
        randomize: Randomize | None = None,
        x0: Sequence[float] | None = None,
        x0_noise: float | Sequence[float] = 0.0,
        q: Sequence[float] | None = None,
        r: float = 0.01,
        speed_limit: float = 50.0,
        delay_steps: int = 0,
        render_mode: str | None = None,
    ) -> None:
        if render_mode is not None:
            raise core.InputError("render_mode: this environment does not render")
        if max_episode_steps < 1:
            raise core.InputError("max_episode_steps: must be >= 1")
        self.num_envs = int(num_envs)
        self._plants = core.Plants(
            self.num_envs,
            params,
            dt=dt,
            substeps=substeps,
            torque_limit=torque_limit,
            torque_noise=torque_noise,
            obs_noise=obs_noise,
            disturbance=disturbance,
            q=q,
            r=r,
            speed_limit=speed_limit,
            delay_steps=delay_steps,
        )
        self._episodes = _Episodes(params, randomize, x0, x0_noise)
        self.single_observation_space, self.single_action_space = _spaces(torque_limit)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.max_episode_steps = int(max_episode_steps)
        self.dt = dt
        self._steps = np.zeros(self.num_envs, dtype=np.int64)
        self._autoreset = np.zeros(self.num_envs, dtype=bool)
        self._obs = np.zeros((self.num_envs, 4))

    @property
    def plants(self) -> core.Plants:
        """The native plants."""
        return self._plants

    def _reset_one(self, i: int) -> None:
        params, x, noise_seed = self._episodes.draw(self.np_random)
        if params is not None:
            self._plants.set_params(i, params)
        self._obs[i] = self._plants.reset(i, x, noise_seed)
        self._steps[i] = 0

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[npt.NDArray[np.float64], dict[str, Any]]:
        if seed is not None:
            self._np_random, self._np_random_seed = gymnasium.utils.seeding.np_random(seed)
        for i in range(self.num_envs):
            self._reset_one(i)
        self._autoreset[:] = False
        return self._obs.copy(), {}

    def step(
        self, actions: npt.NDArray[np.float64]
    ) -> tuple[
        npt.NDArray[np.float64],
        npt.NDArray[np.float64],
        npt.NDArray[np.bool_],
        npt.NDArray[np.bool_],
        dict[str, Any],
    ]:
        obs, reward, terminated = self._plants.step(actions)
        self._steps += 1
        truncated = self._steps >= self.max_episode_steps
        if self._autoreset.any():
            # Next-step autoreset: a sub-environment that ended last step starts its next
            # episode now; its action is ignored and its reward is 0.
            for i in np.flatnonzero(self._autoreset):
                self._reset_one(int(i))
                obs[i] = self._obs[i]
            reward[self._autoreset] = 0.0
            terminated[self._autoreset] = False
            truncated[self._autoreset] = False
        self._autoreset = terminated | truncated
        self._obs = obs
        return obs, reward, terminated, truncated, {}


def register() -> None:
    """Registers ``pendulab/Pendubot-v0`` (done on ``import pendulab`` when Gymnasium is
    installed)."""
    if "pendulab/Pendubot-v0" in gymnasium.registry:
        return
    gymnasium.register(
        id="pendulab/Pendubot-v0",
        entry_point="pendulab.gym:PendubotEnv",
        vector_entry_point="pendulab.gym:PendubotVectorEnv",
        max_episode_steps=MAX_EPISODE_STEPS,
    )
