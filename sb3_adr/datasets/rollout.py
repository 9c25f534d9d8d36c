"""Roll out a policy in a Gymnasium environment and collect Minari episode buffers.

Episodes are stored the way ``minari.data_collector.EpisodeBuffer`` expects them: T+1 observations
(the reset observation, then one per step), T actions, rewards, terminations and truncations. Nested ``Dict``
observations (``FrankaKitchen-v1``) become nested dicts of arrays, one array per leaf.
"""

from __future__ import annotations

import copy
from collections.abc import Callable, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from minari.data_collector import EpisodeBuffer
from tqdm.auto import tqdm

from sb3_adr.envs import make_env, register_robotics_envs  # noqa: F401 (re-exported)

Policy = Callable[[Any], np.ndarray]


def random_policy(action_space: gym.Space, seed: int = 0) -> Policy:
    """Uniformly random actions from ``action_space`` (seeded), ignoring the observation.

    :param action_space: the environment's action space
    :param seed: seed of the action space's random generator
    :return: a callable ``obs -> action``
    """
    space = copy.deepcopy(action_space)
    space.seed(seed)

    def policy(_obs: Any) -> np.ndarray:
        return space.sample()

    return policy


def _reset_policy(policy: Policy) -> None:
    """Call ``policy.reset()`` at the start of an episode when the policy has one (stateful scripted controllers)."""
    reset = getattr(policy, "reset", None)
    if callable(reset):
        reset()


def _copy_obs(obs: Any) -> Any:
    """Deep copy of an observation (some envs, e.g. FrankaKitchen, reuse the same arrays between steps)."""
    if isinstance(obs, dict):
        return {key: _copy_obs(value) for key, value in obs.items()}
    if isinstance(obs, tuple):
        return tuple(_copy_obs(value) for value in obs)
    return np.array(obs, copy=True)


def _stack(items: Sequence[Any]) -> Any:
    """Stack a list of (possibly nested dict/tuple) observations into one (nested) structure of arrays."""
    first = items[0]
    if isinstance(first, dict):
        return {key: _stack([item[key] for item in items]) for key in first}
    if isinstance(first, tuple):
        return tuple(_stack([item[i] for item in items]) for i in range(len(first)))
    return np.stack([np.asarray(item) for item in items])


def _leaf_like_false(value: Any) -> Any:
    """A zero of the same shape/dtype as ``value`` (used for an info key missing from the reset info)."""
    return np.zeros_like(np.asarray(value))


class _EpisodeRecorder:
    """Accumulates one episode's data and turns it into an ``EpisodeBuffer``."""

    def __init__(self, episode_id: int, seed: int | None, obs: Any, reset_info: dict, info_keys: Sequence[str]):
        self.episode_id = episode_id
        self.seed = seed
        self.observations = [_copy_obs(obs)]
        self.actions: list[np.ndarray] = []
        self.rewards: list[float] = []
        self.terminations: list[bool] = []
        self.truncations: list[bool] = []
        self.info_keys = tuple(info_keys)
        self.reset_info = {key: reset_info[key] for key in self.info_keys if key in reset_info}
        self.step_infos: dict[str, list[Any]] = {key: [] for key in self.info_keys}

    def add(self, action: Any, obs: Any, reward: float, terminated: bool, truncated: bool, info: dict) -> None:
        self.actions.append(np.array(action, copy=True))
        self.observations.append(_copy_obs(obs))
        self.rewards.append(float(reward))
        self.terminations.append(bool(terminated))
        self.truncations.append(bool(truncated))
        for key in self.info_keys:
            if key not in info:
                raise KeyError(f"info key {key!r} is missing from the step info (keys: {sorted(info)}); fix info_keys")
            self.step_infos[key].append(np.asarray(info[key]))

    def __len__(self) -> int:
        return len(self.rewards)

    def to_buffer(self) -> EpisodeBuffer:
        infos = None
        if self.info_keys and len(self) > 0:
            infos = {}
            for key, values in self.step_infos.items():
                first = self.reset_info.get(key, _leaf_like_false(values[0]))
                infos[key] = np.stack([np.asarray(first)] + values)
        return EpisodeBuffer(
            id=self.episode_id,
            seed=self.seed,
            observations=_stack(self.observations),
            actions=np.stack(self.actions),
            rewards=np.asarray(self.rewards, dtype=np.float64),
            terminations=np.asarray(self.terminations, dtype=bool),
            truncations=np.asarray(self.truncations, dtype=bool),
            infos=infos,
        )


def _check_budget(n_transitions: int | None, n_episodes: int | None) -> None:
    if n_transitions is None and n_episodes is None:
        raise ValueError("Pass n_transitions or n_episodes (or both) to say when to stop collecting")
    if n_transitions is not None and n_transitions < 1:
        raise ValueError(f"n_transitions must be >= 1, got {n_transitions}")
    if n_episodes is not None and n_episodes < 1:
        raise ValueError(f"n_episodes must be >= 1, got {n_episodes}")


def collect_episodes(
    env: str | gym.Env,
    policy: Policy | None,
    *,
    n_transitions: int | None = None,
    n_episodes: int | None = None,
    seed: int = 0,
    progress: bool = False,
    drop_partial: bool = True,
    info_keys: Sequence[str] = (),
    first_episode_id: int = 0,
    desc: str | None = None,
) -> list[EpisodeBuffer]:
    """Roll out ``policy`` in ``env`` and return the episodes as Minari episode buffers.

    An episode ends when the env reports ``terminated`` or ``truncated`` (its ``TimeLimit``). Collection stops
    after ``n_transitions`` steps in total or ``n_episodes`` episodes, whichever comes first. Episode ``i`` is
    reset with ``seed + i`` (recorded as the episode's seed).

    :param env: a Gymnasium environment or an environment id
    :param policy: callable ``obs -> action``; ``None`` for uniformly random actions (seeded with ``seed``); its
        ``reset()`` method, if any, is called after each ``env.reset``
    :param n_transitions: stop after this many environment steps in total
    :param n_episodes: stop after this many episodes
    :param seed: base seed of the episode resets (and of the random policy)
    :param progress: show a tqdm progress bar
    :param drop_partial: drop the trailing episode cut short by ``n_transitions`` (so the total may be a bit
        less than ``n_transitions``); if False it is kept, marked as truncated at its last step
    :param info_keys: keys of the step ``info`` dict to store (e.g. ``("success",)`` for Adroit); T+1 entries
        per episode, the first from the reset info (zeros when the reset info lacks the key)
    :param first_episode_id: id of the first episode buffer (ids are sequential)
    :param desc: label of the progress bar
    :return: list of episode buffers
    """
    _check_budget(n_transitions, n_episodes)
    env = make_env(env)
    if policy is None:
        policy = random_policy(env.action_space, seed)
    episodes: list[EpisodeBuffer] = []
    total_steps = 0
    bar_total = n_transitions if n_transitions is not None else n_episodes
    unit = "step" if n_transitions is not None else "episode"
    with tqdm(total=bar_total, disable=not progress, desc=desc or "rollout", unit=unit, dynamic_ncols=True) as bar:
        while n_episodes is None or len(episodes) < n_episodes:
            episode_seed = seed + len(episodes)
            obs, info = env.reset(seed=episode_seed)
            _reset_policy(policy)
            recorder = _EpisodeRecorder(first_episode_id + len(episodes), episode_seed, obs, info, info_keys)
            done = budget_hit = False
            while not done:
                action = policy(obs)
                obs, reward, terminated, truncated, info = env.step(action)
                recorder.add(action, obs, reward, terminated, truncated, info)
                total_steps += 1
                done = terminated or truncated
                budget_hit = n_transitions is not None and total_steps >= n_transitions
                if unit == "step":
                    bar.update(1)
                if budget_hit and not done:
                    break
            if done:
                episodes.append(recorder.to_buffer())
                if unit == "episode":
                    bar.update(1)
            elif not drop_partial:
                recorder.truncations[-1] = True
                episodes.append(recorder.to_buffer())
            if budget_hit:
                break
    return episodes


def require_episodes(episodes: Sequence[EpisodeBuffer], what: str, n_transitions: int) -> None:
    """Raise a ``ValueError`` naming the budget when a rollout holds no complete episode.

    :param episodes: the collected episodes
    :param what: name of the dataset (for the message)
    :param n_transitions: the transition budget that was too small
    """
    if not episodes:
        raise ValueError(f"{what}: {n_transitions} transitions hold no complete episode; pass a larger size (--size)")


def evaluate_returns(
    env: str | gym.Env,
    policy: Policy | None,
    n_episodes: int,
    seed: int = 0,
    *,
    progress: bool = False,
    desc: str | None = None,
) -> np.ndarray:
    """Undiscounted return of each of ``n_episodes`` episodes of ``policy`` (``None``: uniform random actions).

    Episode ``i`` is reset with ``seed + i``.

    :param env: a Gymnasium environment or an environment id
    :param policy: callable ``obs -> action``, or ``None`` for uniformly random actions
    :param n_episodes: number of episodes
    :param seed: base seed of the resets (and of the random policy)
    :param progress: show a tqdm progress bar
    :param desc: label of the progress bar
    :return: array of shape ``(n_episodes,)`` with the episode returns
    """
    if n_episodes < 1:
        raise ValueError(f"n_episodes must be >= 1, got {n_episodes}")
    env = make_env(env)
    if policy is None:
        policy = random_policy(env.action_space, seed)
    returns = np.zeros(n_episodes, dtype=np.float64)
    for i in tqdm(range(n_episodes), disable=not progress, desc=desc or "evaluate", unit="episode"):
        obs, _ = env.reset(seed=seed + i)
        _reset_policy(policy)
        done = False
        while not done:
            obs, reward, terminated, truncated, _ = env.step(policy(obs))
            returns[i] += float(reward)
            done = terminated or truncated
    return returns


def episode_returns(episodes: Sequence[EpisodeBuffer]) -> np.ndarray:
    """Undiscounted return of each episode buffer.

    :param episodes: episode buffers
    :return: array of returns
    """
    return np.asarray([float(np.sum(ep.rewards)) for ep in episodes], dtype=np.float64)
