"""Making the envs of the paper (Gym-MuJoCo, Adroit, Kitchen) by id."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

_ROBOTICS_REGISTERED = False
# Env id prefixes that live in gymnasium-robotics and need ``gym.register_envs(gymnasium_robotics)``.
_ROBOTICS_PREFIXES = ("FrankaKitchen", "AdroitHand", "PointMaze", "AntMaze", "Fetch", "HandManipulate")


def register_robotics_envs(env_id: str | None = None) -> None:
    """Register the gymnasium-robotics envs (Adroit, Kitchen, ...) once.

    :param env_id: if given, only register when this id needs gymnasium-robotics (a cheap no-op otherwise)
    """
    global _ROBOTICS_REGISTERED
    if _ROBOTICS_REGISTERED or (env_id is not None and not env_id.startswith(_ROBOTICS_PREFIXES)):
        return
    import gymnasium_robotics

    gym.register_envs(gymnasium_robotics)
    _ROBOTICS_REGISTERED = True


def make_env(env: str | gym.Env, **kwargs: Any) -> gym.Env:
    """Return ``env`` itself, or ``gym.make(env, **kwargs)`` for an id (registering gymnasium-robotics if needed).

    :param env: a Gymnasium env or an env id such as ``"Hopper-v5"``
    :param kwargs: keyword arguments for ``gym.make`` (only used with an id)
    :return: the env
    """
    if isinstance(env, gym.Env):
        return env
    if not isinstance(env, str):
        raise TypeError(f"env must be a gymnasium.Env or an env id string, got {type(env).__name__}")
    register_robotics_envs(env)
    try:
        return gym.make(env, **kwargs)
    except gym.error.Error as error:
        raise ValueError(
            f"Cannot make the environment {env!r}: {error}. Check the id (e.g. 'Hopper-v5', 'AdroitHandDoor-v1', "
            "'FrankaKitchen-v1') and that mujoco / gymnasium-robotics are installed."
        ) from error


class TargetReachEnv(gym.Env):
    """A small synthetic task with a known expert, for tests and sanity checks.

    A point at ``position`` moves by ``step_size * action`` towards a fixed random ``target``; the reward is
    minus the distance to the target. The expert (``expert_action``) heads straight for the target at full
    speed. Observation ``[position, target]`` in ``[-1, 1]^4``, action in ``[-1, 1]^2``, 50 steps.
    """

    metadata = {"render_modes": []}

    def __init__(self, step_size: float = 0.1) -> None:
        from gymnasium import spaces

        self.step_size = step_size
        self.observation_space = spaces.Box(-1.0, 1.0, shape=(4,), dtype=np.float32)
        self.action_space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        self._position = np.zeros(2, dtype=np.float32)
        self._target = np.zeros(2, dtype=np.float32)

    def _obs(self) -> np.ndarray:
        return np.concatenate([self._position, self._target]).astype(np.float32)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self._position = self.np_random.uniform(-1.0, 1.0, 2).astype(np.float32)
        self._target = self.np_random.uniform(-1.0, 1.0, 2).astype(np.float32)
        return self._obs(), {}

    def step(self, action):
        action = np.clip(np.asarray(action, dtype=np.float32), -1.0, 1.0)
        self._position = np.clip(self._position + self.step_size * action, -1.0, 1.0).astype(np.float32)
        distance = float(np.linalg.norm(self._position - self._target))
        return self._obs(), -distance, False, False, {"distance": distance}

    @staticmethod
    def expert_action(observation: np.ndarray, step_size: float = 0.1) -> np.ndarray:
        """The optimal action: full speed towards the target (per axis, clipped)."""
        observation = np.asarray(observation)
        return np.clip((observation[..., 2:] - observation[..., :2]) / step_size, -1.0, 1.0).astype(np.float32)


TARGET_REACH_ID = "sb3_adr/TargetReach-v0"
if TARGET_REACH_ID not in gym.registry:
    gym.register(TARGET_REACH_ID, entry_point="sb3_adr.envs:TargetReachEnv", max_episode_steps=50)
