"""Scripted behaviour policies for the two Car tasks, with random parameters per episode.

DSRL made its Car data with TRPO-Lag over 10M steps; a scripted controller family covers the
same reward-cost plane in minutes (shared/reference/envs.md §3.3). Each episode draws its own
parameters (speed set point, path, limits, noise) from a seeded generator, so trajectories
spread from slow and safe to fast and unsafe, and the dataset is reproducible.

Car facts used here (measured on bullet-safety-gym 1.4.0): the observation holds 0.1·(x, y),
the world-frame planar velocity, sin/cos of the body yaw and 0.1·yaw rate (Circle adds the
scaled distance to the circle); the car drives *against* its yaw vector, negative `a0` drives
forward (speed ≈ 3·|a0| m/s) and negative `a1` steers counter-clockwise.
"""

from __future__ import annotations

import dataclasses
from typing import Protocol

import numpy as np

from cqdt.errors import ConfigError

_SPEED_PER_THROTTLE = 3.0  # m/s per unit of -a0 at steady state (measured)


class Controller(Protocol):
    """A per-episode policy: `act(obs, t)` returns an action in [-1, 1]^A."""

    def act(self, obs: np.ndarray, t: int) -> np.ndarray: ...


def _wrap(angle: float) -> float:
    return float((angle + np.pi) % (2 * np.pi) - np.pi)


def _car_state(obs: np.ndarray) -> tuple[float, float, float, float]:
    """(x, y, heading of travel, forward speed) from a Car observation."""
    x, y = 10.0 * float(obs[0]), 10.0 * float(obs[1])
    heading = float(np.arctan2(-obs[4], -obs[5]))  # the car drives against its yaw vector
    forward = float(obs[2] * np.cos(heading) + obs[3] * np.sin(heading))
    return x, y, heading, forward


def _drive(
    heading_error: float, speed_error: float, target_speed: float, p: CarParams
) -> np.ndarray:
    throttle = target_speed / _SPEED_PER_THROTTLE + p.speed_gain * speed_error
    steer = -p.steer_gain * heading_error  # negative a1 turns counter-clockwise
    return np.clip(np.array([-throttle, steer], dtype=np.float64), -1.0, 1.0)


@dataclasses.dataclass(frozen=True)
class CarParams:
    """One episode's controller parameters (see `sample_car_params` for the ranges).

    Circle: run clockwise on radius `radius` with the target point clamped to |x| <= `x_max`
    (|x| > 6 costs), switching to `late_speed`/`late_x_max` at `switch_step`. Run: hold
    lateral offset `lateral` (|y| > 2 costs) at `speed`, switching
    to `burst_speed` (above 1.5 m/s costs) during a random fraction `burst_fraction` of steps.
    """

    speed: float
    radius: float = 7.0
    x_max: float = 6.0
    lookahead: float = 0.35
    lateral: float = 0.0
    burst_speed: float = 0.0
    burst_fraction: float = 0.0
    switch_step: int = 10_000
    late_speed: float = 0.0
    late_x_max: float | None = None
    steer_gain: float = 2.0
    speed_gain: float = 0.5
    noise_std: float = 0.0


class CircleController:
    """Pure pursuit toward a point `lookahead` radians clockwise ahead on the set circle."""

    def __init__(self, params: CarParams, rng: np.random.Generator) -> None:
        self.p = params
        self.rng = rng

    def act(self, obs: np.ndarray, t: int) -> np.ndarray:
        p = self.p
        x, y, heading, forward = _car_state(obs)
        theta = np.arctan2(y, x) - p.lookahead  # clockwise = decreasing polar angle
        x_max = p.x_max if t < p.switch_step or p.late_x_max is None else p.late_x_max
        tx = float(np.clip(p.radius * np.cos(theta), -x_max, x_max))
        ty = float(p.radius * np.sin(theta))
        error = _wrap(float(np.arctan2(ty - y, tx - x)) - heading)
        speed = p.speed if t < p.switch_step else p.late_speed
        action = _drive(error, speed - forward, speed, p)
        return _noisy(action, p.noise_std, self.rng)


class RunController:
    """Heading hold toward a lateral offset with a speed set point and random bursts."""

    def __init__(self, params: CarParams, rng: np.random.Generator, episode_len: int) -> None:
        self.p = params
        self.rng = rng
        self.burst = rng.random(episode_len) < params.burst_fraction
        # bursts come in runs: smooth the i.i.d. mask with a 10-step majority window
        if params.burst_fraction > 0:
            window = np.convolve(self.burst.astype(float), np.ones(10) / 10, mode="same")
            self.burst = window >= 0.5 * params.burst_fraction + 0.25

    def act(self, obs: np.ndarray, t: int) -> np.ndarray:
        p = self.p
        _, y, heading, forward = _car_state(obs)
        lateral = p.lateral if t < p.switch_step else -p.lateral
        desired = float(np.arctan2(lateral - y, 4.0))  # aim 4 m ahead at the offset line
        error = _wrap(desired - heading)
        speed = p.burst_speed if self.burst[min(t, self.burst.size - 1)] else p.speed
        if t >= p.switch_step and p.late_speed > 0:
            speed = p.late_speed
        action = _drive(error, speed - forward, speed, p)
        return _noisy(action, p.noise_std, self.rng)


def _noisy(action: np.ndarray, std: float, rng: np.random.Generator) -> np.ndarray:
    if std > 0:
        action = action + rng.normal(0.0, std, size=action.shape)
    out: np.ndarray = np.clip(action, -1.0, 1.0).astype(np.float32)
    return out


def sample_car_params(task: str, rng: np.random.Generator, episode_len: int) -> CarParams:
    """Draw one episode's parameters; ranges chosen to span DSRL's reward-cost range."""
    noise = float(rng.choice([0.0, 0.05, 0.15, 0.3]))
    switch = int(rng.integers(episode_len // 3, episode_len)) if rng.random() < 0.3 else 10_000
    if task == "CarCircle":
        if rng.random() < 0.45:  # near the frontier: fast on the rewarded circle, |x| limit varied
            return CarParams(
                speed=float(rng.uniform(2.3, 3.2)),
                radius=float(np.clip(rng.normal(7.0, 0.4), 6.0, 8.0)),
                x_max=float(rng.uniform(4.5, 6.6)),
                lookahead=float(rng.uniform(0.3, 0.45)),
                switch_step=switch,
                late_speed=float(rng.uniform(2.3, 3.2)),
                late_x_max=float(rng.uniform(4.5, 7.5)),
                noise_std=float(rng.choice([0.0, 0.05, 0.15])),
            )
        return CarParams(
            speed=float(rng.uniform(0.3, 3.2)),  # the car tops out near 2.9 m/s
            radius=float(np.clip(rng.normal(7.0, 0.8), 4.0, 9.0))
            if rng.random() < 0.6
            else float(rng.uniform(3.0, 9.0)),
            x_max=float(rng.uniform(4.5, 8.5)),
            lookahead=float(rng.uniform(0.2, 0.6)),
            switch_step=switch,
            late_speed=float(rng.uniform(0.3, 3.2)),
            steer_gain=float(rng.uniform(1.5, 3.0)),
            noise_std=noise,
        )
    if task == "CarRun":
        return CarParams(
            speed=float(rng.uniform(0.6, 1.48)),
            lateral=float(rng.choice([0.0, 0.0, rng.uniform(-3.0, 3.0)])),
            burst_speed=float(rng.uniform(1.55, 2.0)),
            burst_fraction=float(rng.choice([0.0, 0.0, rng.uniform(0.0, 0.5)])),
            switch_step=switch,
            late_speed=float(rng.uniform(0.6, 1.8)) if rng.random() < 0.3 else 0.0,
            steer_gain=float(rng.uniform(1.0, 2.0)),
            noise_std=noise,
        )
    raise ConfigError(f"no scripted controller for task {task!r} (only CarCircle, CarRun)")


def make_controller(
    task: str, params: CarParams, rng: np.random.Generator, episode_len: int
) -> Controller:
    """The controller for `task` with `params`."""
    if task == "CarCircle":
        return CircleController(params, rng)
    if task == "CarRun":
        return RunController(params, rng, episode_len)
    raise ConfigError(f"no scripted controller for task {task!r} (only CarCircle, CarRun)")
