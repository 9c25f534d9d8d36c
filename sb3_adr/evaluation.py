"""Scores: D4RL-style normalised returns (x100), Kitchen's task count, Adroit's success rate."""

from __future__ import annotations

import warnings
from typing import Any

import gymnasium as gym
import numpy as np
from minari import MinariDataset
from stable_baselines3.common.evaluation import evaluate_policy

from sb3_adr.data import dataset_name, resolve_dataset

# D4RL reference (random, expert) returns, measured on the old v2 envs (docs/datasets.md).
D4RL_REFERENCE_SCORES: dict[str, tuple[float, float]] = {
    "hopper": (-20.272305, 3234.3),
    "halfcheetah": (-280.178953, 12135.0),
    "walker2d": (1.629008, 4592.3),
    "ant": (-325.6, 3879.7),
    "door": (-56.512833, 2880.5693087298737),
    "pen": (96.262799, 3076.8331017826877),
    "hammer": (-274.856578, 12794.134825156867),
    "relocate": (-6.425911, 4233.877797728884),
    "kitchen": (0.0, 4.0),
}

_ENV_FAMILY = {
    "Hopper": "hopper",
    "HalfCheetah": "halfcheetah",
    "Walker2d": "walker2d",
    "Ant": "ant",
    "AdroitHandDoor": "door",
    "AdroitHandPen": "pen",
    "AdroitHandHammer": "hammer",
    "AdroitHandRelocate": "relocate",
    "FrankaKitchen": "kitchen",
}


def env_family(env_id: str) -> str | None:
    """``"Hopper-v5"`` -> ``"hopper"``; ``None`` for envs without D4RL reference scores."""
    return _ENV_FAMILY.get(env_id.split("-v")[0])


def _is_dataset_id(source: str) -> bool:
    """Whether a string names a Minari dataset rather than an env id.

    Env ids may have a namespace too (``"ALE/Pong-v5"``), and are in ``gym.registry`` only once their package is
    imported: a string with one slash is a dataset id only when that dataset is local. ``ns/name/kind-vN`` is never
    an env id, so it is a dataset id, local or not (``resolve_dataset`` then says how to get it).
    """
    if source.count("/") >= 2:
        return True
    from sb3_adr.datasets.writer import dataset_exists

    return source not in gym.registry and dataset_exists(source)


def reference_scores(source: MinariDataset | str, download: bool = False) -> tuple[float, float]:
    """(random, expert) reference returns: from the dataset's metadata, else the D4RL table (with a warning).

    :param source: a Minari dataset, a dataset id (``"embedded/hopper/medium-v0"``, or any id of a local dataset:
        loaded from the local datasets, for its ``ref_min_score`` / ``ref_max_score``), or an env id
        (``"Hopper-v5"``: the D4RL table)
    :param download: for a dataset id that is not local, try Minari's download (off by default: reading two
        numbers should not start a download of a whole dataset)
    """
    if isinstance(source, str) and _is_dataset_id(source):
        source = resolve_dataset(source, "source", download=download)
    env_id = source
    if isinstance(source, MinariDataset):
        metadata = source.storage.metadata
        if metadata.get("ref_min_score") is not None and metadata.get("ref_max_score") is not None:
            return float(metadata["ref_min_score"]), float(metadata["ref_max_score"])
        env_spec = source.spec.env_spec
        env_id = env_spec.id if env_spec is not None else ""
    family = env_family(str(env_id))
    if family is None:
        raise ValueError(_no_reference_scores(source, str(env_id)))
    warnings.warn(
        f"Using D4RL's reference scores for {family} {D4RL_REFERENCE_SCORES[family]}, which were measured on older "
        "env versions (v2); normalised scores on newer envs are only approximately comparable."
    )
    return D4RL_REFERENCE_SCORES[family]


def _no_reference_scores(source: MinariDataset | str, env_id: str) -> str:
    """Why ``source`` has no reference scores; an unknown id is named as such (a typo, or an env not imported)."""
    if isinstance(source, MinariDataset):
        what = (
            f"dataset {dataset_name(source)!r}: its metadata has no ref_min_score / ref_max_score and its env "
            f"{env_id!r} is"
        )
    elif env_id in gym.registry:
        what = f"{env_id!r}: the env is"
    else:
        what = (
            f"{env_id!r}: it is neither a local Minari dataset nor a registered env (check the id; envs such as "
            "ALE/... are registered only once their package is imported), and it is"
        )
    return (
        f"No reference scores for {what} not one of D4RL's {sorted(D4RL_REFERENCE_SCORES)}. Pass a Minari dataset "
        "(or its id) whose metadata has ref_min_score and ref_max_score."
    )


def normalized_score(returns: Any, reference: tuple[float, float]) -> np.ndarray:
    """D4RL normalised score x 100: ``100 * (return - random) / (expert - random)``."""
    low, high = reference
    return 100.0 * (np.asarray(returns, dtype=np.float64) - low) / (high - low)


def kitchen_tasks_completed(infos: list[dict[str, Any]]) -> int:
    """Number of distinct Kitchen subtasks completed in an episode (from ``info["episode_task_completions"]``)."""
    done: set[str] = set()
    for info in infos:
        done.update(info.get("episode_task_completions", []))
        done.update(info.get("step_task_completions", []))
    return len(done)


def success_rate(model: Any, env: Any, n_eval_episodes: int = 10, deterministic: bool = True) -> float:
    """Share of episodes in which ``info["success"]`` was ever true (Adroit's success metric)."""
    successes: list[bool] = []
    for episode in range(n_eval_episodes):
        obs, _ = env.reset(seed=episode)
        succeeded, done = False, False
        while not done:
            action, _ = model.predict(obs, deterministic=deterministic)
            obs, _, terminated, truncated, info = env.step(action)
            succeeded = succeeded or bool(info.get("success", False))
            done = terminated or truncated
        successes.append(succeeded)
    return float(np.mean(successes))


def evaluate_normalized(
    model: Any, env: Any, reference: tuple[float, float], n_eval_episodes: int = 10, deterministic: bool = True
) -> tuple[float, float]:
    """Mean and std of the normalised score over ``n_eval_episodes`` (SB3's ``evaluate_policy``)."""
    returns, _ = evaluate_policy(
        model, env, n_eval_episodes=n_eval_episodes, deterministic=deterministic, return_episode_rewards=True
    )
    scores = normalized_score(returns, reference)
    return float(scores.mean()), float(scores.std())
