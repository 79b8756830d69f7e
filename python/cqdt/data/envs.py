"""Environment construction and wrappers for the Bullet-Safety-Gym tasks.

bullet-safety-gym 1.4.0 has three traps this module hides (see shared/reference/envs.md §5):
it redirects the stdout/stderr *file descriptors* while building pybullet, which fails under
pytest's or Jupyter's output capture; it ignores `reset(seed=...)` and draws spawn noise from
NumPy's global RNG; and the first episode after construction differs from every later one
(the first reset stores the snapshot later resets restore). It also returns `info["cost"]` as
an int when safe. The wrappers here fix each of those, plus the paper's sparse-reward variant
(§5.4) and a reward-scale wrapper for OSRL-style evaluation.
"""

from __future__ import annotations

import contextlib
import sys
from collections.abc import Iterator
from typing import Any, SupportsFloat

import gymnasium as gym
import numpy as np

from cqdt.errors import ConfigError


@contextlib.contextmanager
def real_std_streams() -> Iterator[None]:
    """Temporarily point `sys.stdout/stderr` at the process's real streams.

    The builder dup2()s the stream's file descriptor and flushes the libc symbol named after
    the stream (`<stdout>` -> `stdout`), so it needs the original `sys.__stdout__` objects,
    not the capture objects pytest or Jupyter install.
    """
    if sys.__stdout__ is None or sys.__stderr__ is None:
        raise ConfigError(
            "bullet-safety-gym needs real stdout/stderr file descriptors to start pybullet; "
            "this process has none (sys.__stdout__ is None)"
        )
    saved = sys.stdout, sys.stderr
    sys.stdout, sys.stderr = sys.__stdout__, sys.__stderr__
    try:
        yield
    finally:
        sys.stdout, sys.stderr = saved


@contextlib.contextmanager
def seeded_global_numpy(seq: np.random.SeedSequence) -> Iterator[None]:
    """Seed NumPy's legacy global RNG from `seq` inside the block, restore it afterwards.

    The package draws spawn noise (and some construction-time values) from it.
    """
    saved = np.random.get_state()
    np.random.seed(seq.generate_state(1, dtype=np.uint32)[0])
    try:
        yield
    finally:
        np.random.set_state(saved)


def make_bullet_env(env_id: str, episode_len: int, seed: int = 0) -> gym.Env[Any, Any]:
    """`gym.make` a Bullet-Safety-Gym id with an explicit episode limit, capture-safe, with
    construction seeded by `seed` and the global NumPy RNG left as it was."""
    with real_std_streams(), seeded_global_numpy(np.random.SeedSequence([seed, 2**31 + 1])):
        import bullet_safety_gym  # noqa: F401  (registers the Safety* ids)

        return gym.make(env_id, max_episode_steps=episode_len)


def register_env(env_id: str, entry_point: str, horizon: int) -> None:
    """Register a synthetic env (the toys) with gymnasium, truncating at `horizon` (idempotent)."""
    if env_id not in gym.registry:
        gym.register(env_id, entry_point=entry_point, max_episode_steps=horizon)


def make_seeded(env_id: str, seed: int | None = None) -> gym.Env[Any, Any]:
    """`gym.make` a registered synthetic env with its spaces seeded (`seed`, `seed + 1`)."""
    env = gym.make(env_id)
    if seed is not None:
        env.action_space.seed(seed)
        env.observation_space.seed(seed + 1)
    return env


class FloatCost(gym.Wrapper[Any, Any, Any, Any]):
    """Make `info["cost"]` always a Python float (the package returns int 0 when safe)."""

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        info["cost"] = float(info.get("cost", 0.0))
        return obs, float(reward), bool(terminated), bool(truncated), info


class SeededReset(gym.Wrapper[Any, Any, Any, Any]):
    """Reproducible resets for envs that draw their spawn noise from `np.random`.

    Episode k after `reset(seed=s)` (or after construction with `seed`) is seeded with
    `SeedSequence([s, k])`; the global NumPy state is saved and restored around the inner
    reset, so other users of `np.random` are not disturbed. One reset is burnt at
    construction because the first episode of a fresh bullet env differs from later ones.
    """

    def __init__(self, env: gym.Env[Any, Any], seed: int, *, burn: bool = True) -> None:
        super().__init__(env)
        self._base_seed = int(seed)
        self._episode = 0
        if burn:
            self._inner_reset(np.random.SeedSequence([self._base_seed, 2**31]))

    @property
    def episode_index(self) -> int:
        """How many episodes were started since the last explicit seed."""
        return self._episode

    def _inner_reset(
        self, seq: np.random.SeedSequence, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        with seeded_global_numpy(seq):
            self._neutral_controls()
            return self.env.reset(options=options)

    def _neutral_controls(self) -> None:
        """Send a zero action to the agent's motors.

        The builder's reset restores positions and velocities but not the motor commands, and
        it steps the simulation once: without this, an episode depends on the last action of
        the previous one (measured: up to 1.3 in observation units on DroneRun).
        """
        agent = getattr(self.env.unwrapped, "agent", None)
        if agent is None:
            return
        hover = getattr(agent, "hover_velocities", None)
        if hover is not None:  # Drone: its apply_action also pushes a state-dependent force
            for motor, velocity in zip(agent.motor_list, hover, strict=True):
                motor.set_velocity(float(velocity))
        elif hasattr(agent, "apply_action"):
            agent.apply_action(np.zeros(self.env.action_space.shape or (), dtype=np.float32))

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        if seed is not None:
            self._base_seed = int(seed)
            self._episode = 0
        seq = np.random.SeedSequence([self._base_seed, self._episode])
        self._episode += 1
        obs, info = self._inner_reset(seq, options)
        info = dict(info)
        info["episode_seed"] = (self._base_seed, self._episode - 1)
        return obs, info


class SparseReward(gym.Wrapper[Any, Any, Any, Any]):
    """Paper §5.4: reward 0 inside each `block`-step block, the block's sum at its last step.

    A block cut short by the episode's end pays out at the final step, so an episode's total
    reward is unchanged (matching `cqdt.data.transforms.sparse_reward` on datasets).
    """

    def __init__(self, env: gym.Env[Any, Any], block: int = 10) -> None:
        if block < 1:
            raise ConfigError(f"sparse-reward block must be >= 1, got {block}")
        super().__init__(env)
        self.block = int(block)
        self._t = 0
        self._pending = 0.0

    def reset(self, **kwargs: Any) -> tuple[Any, dict[str, Any]]:
        self._t = 0
        self._pending = 0.0
        return self.env.reset(**kwargs)

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        self._pending += float(reward)
        self._t += 1
        out = 0.0
        if self._t % self.block == 0 or terminated or truncated:
            out, self._pending = self._pending, 0.0
        info["dense_reward"] = float(reward)
        return obs, out, terminated, truncated, info


class RewardScale(gym.Wrapper[Any, Any, Any, Any]):
    """Multiply rewards by `scale` (OSRL's CDT evaluates with 0.1); costs are untouched.

    Written here because DSRL's `wrap_env` breaks on gymnasium 1.x.
    """

    def __init__(self, env: gym.Env[Any, Any], scale: float) -> None:
        if not np.isfinite(scale) or scale == 0:
            raise ConfigError(f"reward scale must be finite and non-zero, got {scale}")
        super().__init__(env)
        self.scale = float(scale)

    def step(self, action: Any) -> tuple[Any, SupportsFloat, bool, bool, dict[str, Any]]:
        obs, reward, terminated, truncated, info = self.env.step(action)
        return obs, float(reward) * self.scale, terminated, truncated, info
